//! The discretized covariance space of thesis 6.6: covariances visited by sample paths with
//! random actions and random initial conditions, clustered by k-means in the Frobenius norm;
//! the centroids are the grid.

use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::EstimationError;
use crate::policy::PowerProblem;

/// A finite set of covariance matrices and the nearest-centroid lookup.
#[derive(Debug, Clone)]
pub struct CovarianceGrid {
    /// The centroids (n x n).
    pub centroids: Vec<DMatrix<f64>>,
}

impl CovarianceGrid {
    /// A grid of the given matrices (no clustering).
    pub fn from_matrices(centroids: Vec<DMatrix<f64>>) -> Result<Self, EstimationError> {
        if centroids.is_empty() {
            return Err(EstimationError::parameter("clusters", "the grid is empty"));
        }
        Ok(CovarianceGrid { centroids })
    }

    /// Visits `paths` sample paths of `length` steps under uniformly random actions, from
    /// P(0) = c Q with c uniform in [1, 10], and clusters the visited covariances into
    /// `clusters` centroids (k-means++ seeding, at most 50 Lloyd iterations).
    pub fn learn(
        problem: &PowerProblem,
        clusters: usize,
        paths: usize,
        length: usize,
        seed: u64,
    ) -> Result<Self, EstimationError> {
        if clusters == 0 || paths * length < clusters {
            return Err(EstimationError::parameter(
                "clusters",
                format!(
                    "{clusters} clusters from {} visited covariances",
                    paths * length
                ),
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut points = Vec::with_capacity(paths * length);
        for _ in 0..paths {
            let mut p = &problem.system.q * rng.random_range(1.0..10.0);
            for _ in 0..length {
                let u = rng.random_range(0..problem.actions.len());
                let outcome = draw(&problem.probs[u], &mut rng);
                p = problem.system.next(&p, outcome)?;
                points.push(p.clone());
            }
        }
        Ok(CovarianceGrid {
            centroids: kmeans(&points, clusters, 50, &mut rng),
        })
    }

    /// Number of grid points.
    pub fn len(&self) -> usize {
        self.centroids.len()
    }

    /// Whether the grid is empty (never, once built).
    pub fn is_empty(&self) -> bool {
        self.centroids.is_empty()
    }

    /// The index of the centroid nearest to `p` in the Frobenius norm.
    pub fn nearest(&self, p: &DMatrix<f64>) -> usize {
        nearest(&self.centroids, p).0
    }
}

/// Draws an outcome from its distribution.
pub(crate) fn draw<R: Rng>(probs: &[f64], rng: &mut R) -> u32 {
    let x: f64 = rng.random();
    let mut acc = 0.0;
    for (m, p) in probs.iter().enumerate() {
        acc += p;
        if x < acc {
            return m as u32;
        }
    }
    // Rounding left a sliver above the last cumulative sum: the last possible outcome.
    probs.iter().rposition(|&p| p > 0.0).unwrap_or(0) as u32
}

fn nearest(centroids: &[DMatrix<f64>], p: &DMatrix<f64>) -> (usize, f64) {
    let mut best = (0, f64::INFINITY);
    for (i, c) in centroids.iter().enumerate() {
        let d = (c - p).norm_squared();
        if d < best.1 {
            best = (i, d);
        }
    }
    best
}

/// k-means in the Frobenius norm with k-means++ seeding.
fn kmeans(
    points: &[DMatrix<f64>],
    k: usize,
    iterations: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<DMatrix<f64>> {
    let mut centroids = vec![points[rng.random_range(0..points.len())].clone()];
    let mut dist: Vec<f64> = points
        .iter()
        .map(|p| (p - &centroids[0]).norm_squared())
        .collect();
    while centroids.len() < k {
        let total: f64 = dist.iter().sum();
        let next = if total > 0.0 {
            let mut x = rng.random::<f64>() * total;
            let mut pick = points.len() - 1;
            for (i, d) in dist.iter().enumerate() {
                if x < *d {
                    pick = i;
                    break;
                }
                x -= d;
            }
            pick
        } else {
            rng.random_range(0..points.len())
        };
        let c = points[next].clone();
        for (d, p) in dist.iter_mut().zip(points) {
            *d = d.min((p - &c).norm_squared());
        }
        centroids.push(c);
    }
    let mut assign = vec![usize::MAX; points.len()];
    for _ in 0..iterations {
        let mut changed = false;
        for (a, p) in assign.iter_mut().zip(points) {
            let (i, _) = nearest(&centroids, p);
            if *a != i {
                *a = i;
                changed = true;
            }
        }
        if !changed {
            break;
        }
        let (r, c) = points[0].shape();
        let mut sums = vec![DMatrix::<f64>::zeros(r, c); k];
        let mut counts = vec![0usize; k];
        for (&a, p) in assign.iter().zip(points) {
            sums[a] += p;
            counts[a] += 1;
        }
        for ((c, s), &n) in centroids.iter_mut().zip(sums).zip(&counts) {
            // An empty cluster keeps its centroid.
            if n > 0 {
                *c = s / n as f64;
            }
        }
    }
    centroids
}
