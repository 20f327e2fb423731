#!/bin/bash
# One shard of examples/sweep/grid.toml per array task; safeloop reads the shard from
# SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT (and SLURM_ARRAY_TASK_MIN). After the array:
#   safeloop sweep merge results/shard-*.jsonl --out results/all.jsonl --plot results/sweep.png
#SBATCH --job-name=safeloop-sweep
#SBATCH --array=0-3
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=4
#SBATCH --time=00:30:00
#SBATCH --output=results/slurm-%A_%a.log
set -euo pipefail
mkdir -p results
export RAYON_NUM_THREADS="${SLURM_CPUS_PER_TASK:-4}"
safeloop sweep examples/sweep/grid.toml --out "results/shard-${SLURM_ARRAY_TASK_ID}.jsonl"
