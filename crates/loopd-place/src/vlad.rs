//! Hard-assignment VLAD as in AnyLoc (`demo/utilities.py: VLAD`, defaults `intra_norm=True`,
//! `norm_descs=True`, `dist_mode="cosine"`, `vlad_mode="hard"`).
//!
//! For local descriptors `d_i` (N × D) and centres `c_k` (K × D, *not* renormalised):
//! 1. `d̂_i = d_i / max(‖d_i‖, 1e-12)` (`F.normalize`);
//! 2. `k(i) = argmax_k ⟨d̂_i/(‖d̂_i‖+1e-8), c_k/(‖c_k‖+1e-8)⟩` (fast_pytorch_kmeans `cos_sim`,
//!    first index on ties);
//! 3. `v_k = Σ_{i: k(i)=k} (d̂_i − c_k)`, then `v_k ← v_k / max(‖v_k‖, 1e-12)` for every
//!    cluster with a member; empty clusters stay 0;
//! 4. `V = [v_0 … v_{K−1}] / max(‖·‖, 1e-12)` (K·D values, cluster-major).
//!
//! Two VLADs are compared by their dot product (cosine, both unit length).

use crate::error::{PlaceError, Result};
use crate::weights::HostTensor;

/// Dot product with four independent accumulators (lets the compiler vectorise).
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Scales `v` to unit L2 norm (`v / max(‖v‖, 1e-12)`, as `torch.nn.functional.normalize`).
pub fn l2_normalize(v: &mut [f32]) {
    let n = dot(v, v).sqrt().max(1e-12);
    v.iter_mut().for_each(|x| *x /= n);
}

/// Rows scaled by `1/(‖row‖ + 1e-8)` (fast_pytorch_kmeans' `cos_sim` normalisation).
pub fn cos_rows(x: &[f32], dim: usize) -> Vec<f32> {
    let mut out = x.to_vec();
    for row in out.chunks_exact_mut(dim) {
        let n = dot(row, row).sqrt() + 1e-8;
        row.iter_mut().for_each(|v| *v /= n);
    }
    out
}

/// Index of the most cosine-similar centre for each row of `x` (first on ties). `centres_cos`
/// must come from [`cos_rows`].
pub fn assign_cosine(x: &[f32], dim: usize, centres_cos: &[f32]) -> Vec<usize> {
    x.chunks_exact(dim)
        .map(|row| {
            let n = dot(row, row).sqrt() + 1e-8;
            let mut best = (0usize, f32::NEG_INFINITY);
            for (k, c) in centres_cos.chunks_exact(dim).enumerate() {
                let s = dot(row, c) / n;
                if s > best.1 {
                    best = (k, s);
                }
            }
            best.0
        })
        .collect()
}

/// A VLAD aggregator over fixed centres.
#[derive(Debug, Clone)]
pub struct Vlad {
    centres: Vec<f32>,
    centres_cos: Vec<f32>,
    clusters: usize,
    dim: usize,
}

impl Vlad {
    /// From centres `[K, D]` (as trained, not renormalised).
    pub fn new(centres: &HostTensor) -> Result<Self> {
        let [k, d] = centres.shape[..] else {
            return Err(PlaceError::Input(format!(
                "VLAD centres must be [K, D], got {:?}",
                centres.shape
            )));
        };
        if k == 0 || d == 0 || centres.data.iter().any(|v| !v.is_finite()) {
            return Err(PlaceError::Input(format!(
                "VLAD centres [{k}, {d}] are empty or not finite"
            )));
        }
        Ok(Self {
            centres_cos: cos_rows(&centres.data, d),
            centres: centres.data.clone(),
            clusters: k,
            dim: d,
        })
    }

    /// Number of clusters K.
    pub fn clusters(&self) -> usize {
        self.clusters
    }

    /// Local descriptor dimension D.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Output dimension K·D.
    pub fn output_dim(&self) -> usize {
        self.clusters * self.dim
    }

    /// Cluster index of each descriptor (descriptors need not be normalised).
    pub fn assign(&self, descs: &[f32]) -> Vec<usize> {
        assign_cosine(descs, self.dim, &self.centres_cos)
    }

    /// The unit-length VLAD of `descs` (N × D row-major, N ≥ 1).
    pub fn aggregate(&self, descs: &[f32]) -> Result<Vec<f32>> {
        let d = self.dim;
        if descs.is_empty() || !descs.len().is_multiple_of(d) {
            return Err(PlaceError::Input(format!(
                "VLAD needs N × {d} descriptors, got {} values",
                descs.len()
            )));
        }
        let mut normed = descs.to_vec();
        normed.chunks_exact_mut(d).for_each(l2_normalize);
        let labels = self.assign(&normed);
        let mut v = vec![0.0f32; self.output_dim()];
        let mut used = vec![false; self.clusters];
        for (row, &k) in normed.chunks_exact(d).zip(&labels) {
            used[k] = true;
            let acc = &mut v[k * d..(k + 1) * d];
            let c = &self.centres[k * d..(k + 1) * d];
            for ((a, x), ck) in acc.iter_mut().zip(row).zip(c) {
                *a += x - ck;
            }
        }
        for (k, _) in used.iter().enumerate().filter(|(_, u)| **u) {
            l2_normalize(&mut v[k * d..(k + 1) * d]);
        }
        l2_normalize(&mut v);
        Ok(v)
    }
}
