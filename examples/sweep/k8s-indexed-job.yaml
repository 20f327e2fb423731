# One shard of examples/sweep/grid.toml per completion index: safeloop reads the index from
# JOB_COMPLETION_INDEX (set by Kubernetes for an Indexed Job) and the count from --shards,
# which must equal `completions`. Collect /results from the volume, then
#   safeloop sweep merge shard-*.jsonl --out all.jsonl --plot sweep.png
apiVersion: batch/v1
kind: Job
metadata:
  name: safeloop-sweep
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: sweep
          image: safeloop:latest
          workingDir: /safeloop
          command: ["sh", "-c"]
          args:
            - safeloop sweep examples/sweep/grid.toml --shards 4 --out "/results/shard-${JOB_COMPLETION_INDEX}.jsonl"
          env:
            # Kubernetes sets it for Indexed Jobs; spelled out so the manifest says where it comes from.
            - name: JOB_COMPLETION_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
            - name: RAYON_NUM_THREADS
              value: "4"
          resources:
            requests:
              cpu: "4"
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: safeloop-results
