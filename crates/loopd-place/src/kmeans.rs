//! Cosine k-means as `fast_pytorch_kmeans==0.1.6` `KMeans(mode="cosine")` (what AnyLoc uses for
//! its vocabularies), full batch.
//!
//! Init: K distinct data points chosen at random (seeded ChaCha8 here; NumPy's generator in the
//! original, so the same seed gives different points). Each iteration:
//! 1. `label_i = argmax_k cos(x_i, c_k)` with `cos(a, b) = ⟨a/(‖a‖+1e-8), b/(‖b‖+1e-8)⟩`;
//! 2. `g_k` = plain mean of the members' `x_i` (not renormalised); 0 for an empty cluster;
//! 3. `err = Σ_k ‖g_k − c_k‖²`, `c ← g`; stop when `err ≤ tol` (1e-4) or after `max_iter` (100).
//!
//! The returned labels are those of the last iteration's assignment step (as `fit_predict`).
//! AnyLoc L2-normalises the training descriptors first; [`kmeans_cosine`] does not, callers do.

use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;

use crate::error::{PlaceError, Result};
use crate::vlad::{assign_cosine, cos_rows};

/// k-means settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KMeansConfig {
    /// Number of clusters K.
    pub clusters: usize,
    /// Iteration cap (AnyLoc / fast_pytorch_kmeans: 100).
    pub max_iter: usize,
    /// Convergence threshold on `Σ‖c_new − c_old‖²` (1e-4).
    pub tol: f32,
    /// Seed of the initial-point draw.
    pub seed: u64,
}

impl Default for KMeansConfig {
    fn default() -> Self {
        Self {
            clusters: 32,
            max_iter: 100,
            tol: 1e-4,
            seed: 0,
        }
    }
}

/// Output of a k-means run.
#[derive(Debug, Clone, PartialEq)]
pub struct KMeansResult {
    /// `[K, D]` row-major.
    pub centres: Vec<f32>,
    /// Cluster of each point (last assignment step).
    pub labels: Vec<usize>,
    /// Iterations run.
    pub iterations: usize,
    /// Whether the tolerance was reached before `max_iter`.
    pub converged: bool,
}

/// Runs cosine k-means on `x` (`N × dim`) with a seeded random distinct-point init.
pub fn kmeans_cosine(x: &[f32], dim: usize, cfg: &KMeansConfig) -> Result<KMeansResult> {
    let n = check(x, dim, cfg.clusters)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let idx = sample(&mut rng, n, cfg.clusters).into_vec();
    let init: Vec<f32> = idx
        .iter()
        .flat_map(|&i| x[i * dim..(i + 1) * dim].iter().copied())
        .collect();
    kmeans_cosine_from(x, dim, init, cfg.max_iter, cfg.tol)
}

fn check(x: &[f32], dim: usize, k: usize) -> Result<usize> {
    if dim == 0 || !x.len().is_multiple_of(dim) {
        return Err(PlaceError::Input(format!(
            "k-means data of {} values is not N × {dim}",
            x.len()
        )));
    }
    let n = x.len() / dim;
    if k == 0 || n < k {
        return Err(PlaceError::Input(format!(
            "k-means needs at least K = {k} ≥ 1 points, got {n}"
        )));
    }
    if x.iter().any(|v| !v.is_finite()) {
        return Err(PlaceError::Input(
            "k-means data holds NaN or infinity".into(),
        ));
    }
    Ok(n)
}

/// Runs cosine k-means from the given initial centres (`K × dim`).
pub fn kmeans_cosine_from(
    x: &[f32],
    dim: usize,
    mut centres: Vec<f32>,
    max_iter: usize,
    tol: f32,
) -> Result<KMeansResult> {
    let k = centres.len() / dim.max(1);
    if k * dim != centres.len() {
        return Err(PlaceError::Input(format!(
            "initial centres of {} values are not K × {dim}",
            centres.len()
        )));
    }
    check(x, dim, k)?;
    let mut labels = Vec::new();
    let mut iterations = 0;
    let mut converged = false;
    for _ in 0..max_iter {
        iterations += 1;
        labels = assign_cosine(x, dim, &cos_rows(&centres, dim));
        let mut sums = vec![0.0f64; k * dim];
        let mut counts = vec![0usize; k];
        for (row, &l) in x.chunks_exact(dim).zip(&labels) {
            counts[l] += 1;
            for (s, v) in sums[l * dim..(l + 1) * dim].iter_mut().zip(row) {
                *s += f64::from(*v);
            }
        }
        let mut err = 0.0f64;
        for c in 0..k {
            for j in 0..dim {
                let g = if counts[c] > 0 {
                    (sums[c * dim + j] / counts[c] as f64) as f32
                } else {
                    0.0
                };
                let diff = f64::from(g - centres[c * dim + j]);
                err += diff * diff;
                centres[c * dim + j] = g;
            }
        }
        if err <= f64::from(tol) {
            converged = true;
            break;
        }
    }
    Ok(KMeansResult {
        centres,
        labels,
        iterations,
        converged,
    })
}
