//! Match assignment: the log double-softmax score matrix and the mutual-nearest filter.
//!
//! For descriptors `md = final_proj(x) / 256^¼` and matchability logits `z` (Linear 256→1):
//! `S = md₀ md₁ᵀ`, `P = log_softmax_rows(S) + log_softmax_cols(S) + logσ(z₀) + logσ(z₁)ᵀ`.
//! A pair `(i, j)` is a match when `j = argmaxⱼ P[i, ·]`, `i = argmaxᵢ P[·, j]` (mutual) and
//! `exp(P[i, j]) > threshold`; its score is `exp(P[i, j])`. The dustbin row/column of the
//! reference do not affect the filter and are not formed.

use burn::tensor::activation::{log_sigmoid, log_softmax, sigmoid};
use burn::tensor::{Device, Tensor};

use crate::error::Result;
use crate::nn::{Linear, download};
use crate::weights::Checkpoint;

/// `MatchAssignment` of one layer.
#[derive(Debug, Clone)]
pub struct Assignment {
    dim: usize,
    matchability: Linear,
    final_proj: Linear,
}

impl Assignment {
    pub(crate) fn load(ck: &Checkpoint, prefix: &str, dim: usize, device: &Device) -> Result<Self> {
        Ok(Self {
            dim,
            matchability: Linear::load(
                ck,
                &format!("{prefix}.matchability"),
                dim,
                1,
                true,
                device,
            )?,
            final_proj: Linear::load(ck, &format!("{prefix}.final_proj"), dim, dim, true, device)?,
        })
    }

    /// `σ(z)` per point, `[n]` on the host (used for point pruning).
    pub(crate) fn matchability(&self, x: Tensor<2>) -> Result<Vec<f32>> {
        download(sigmoid(self.matchability.forward(x)))
    }

    /// Matchability logits `z` of row-major host descriptors `[n, 256]` (CPU device only).
    pub(crate) fn matchability_logits_host(&self, x: &[f32]) -> Vec<f32> {
        self.matchability
            .forward_host(x)
            .expect("host tokens come with host weights")
    }

    /// The inner `m × n` log-assignment matrix, row-major on the host.
    pub(crate) fn log_scores(&self, x0: Tensor<2>, x1: Tensor<2>) -> Result<Vec<f32>> {
        let s = (self.dim as f64).powf(-0.25);
        let md0 = self.final_proj.forward(x0.clone()) * s;
        let md1 = self.final_proj.forward(x1.clone()) * s;
        let sim = md0.matmul(md1.transpose()); // [m, n]
        let z0 = log_sigmoid(self.matchability.forward(x0)); // [m, 1]
        let z1 = log_sigmoid(self.matchability.forward(x1)).transpose(); // [1, n]
        let p = log_softmax(sim.clone(), 1) + log_softmax(sim, 0) + z0 + z1;
        download(p)
    }

    /// [`Assignment::log_scores`] on row-major host descriptors `x0` `[m, 256]`, `x1`
    /// `[n, 256]` (CPU device only): both projections in one linear layer, `S` as one faer
    /// GEMM on all threads, and the two log-softmaxes as `log_softmax_rows(S)ᵢⱼ = Sᵢⱼ − rᵢ −
    /// ln Σⱼ e^{Sᵢⱼ − rᵢ}` (`rᵢ` the row maximum, as PyTorch) and its column counterpart, whose
    /// maxima and sums come from one read of `S` each, in blocks of rows spread over the
    /// threads.
    pub(crate) fn log_scores_host(&self, x0: &[f32], x1: &[f32]) -> Vec<f32> {
        use rayon::prelude::*;

        use super::softmax_cpu::{exp_sums, row_and_column_max};

        let dim = self.dim;
        let (m, n) = (x0.len() / dim, x1.len() / dim);
        let project = |x: &[f32]| {
            self.final_proj
                .forward_host(x)
                .expect("host tokens come with host weights")
        };
        let (md0, md1) = (project(x0), project(x1));
        // Both sides scaled by 256^-¼ in the reference: the product by 256^-½, as the GEMM's α.
        let s = (dim as f32).powf(-0.25);
        let mut sim = crate::nn::zeros(m * n);
        faer::linalg::matmul::matmul(
            faer::MatMut::from_row_major_slice_mut(&mut sim, m, n),
            faer::Accum::Replace,
            faer::MatRef::from_row_major_slice(&md0, m, dim),
            faer::MatRef::from_row_major_slice(&md1, n, dim).transpose(),
            s * s,
            faer::Par::rayon(0),
        );
        let block = ROWS_PER_TASK * n;
        let maxima: Vec<(Vec<f32>, Vec<f32>)> = sim
            .par_chunks(block)
            .map(|b| row_and_column_max(b, n, n))
            .collect();
        let row_max: Vec<f32> = maxima.iter().flat_map(|(r, _)| r.iter().copied()).collect();
        let mut col_max = vec![f32::NEG_INFINITY; n];
        for (_, c) in &maxima {
            for (a, &b) in col_max.iter_mut().zip(c) {
                *a = a.max(b);
            }
        }
        let sums: Vec<(Vec<f32>, Vec<f32>)> = sim
            .par_chunks(block)
            .zip(row_max.par_chunks(ROWS_PER_TASK))
            .map(|(b, rm)| exp_sums(b, rm, &col_max))
            .collect();
        let mut col_sum = vec![0.0f32; n];
        for (_, c) in &sums {
            for (a, &b) in col_sum.iter_mut().zip(c) {
                *a += b;
            }
        }
        // logσ(z) = −(max(−z, 0) + ln(1 + e^{−|z|})), as PyTorch's log_sigmoid.
        let log_sigmoid = |z: f32| -((-z).max(0.0) + (-z.abs()).exp().ln_1p());
        let (z0, z1) = (
            self.matchability_logits_host(x0),
            self.matchability_logits_host(x1),
        );
        let row_off: Vec<f32> = sums
            .iter()
            .flat_map(|(r, _)| r.iter().copied())
            .zip(&row_max)
            .zip(&z0)
            .map(|((sum, &mx), &z)| log_sigmoid(z) - mx - sum.ln())
            .collect();
        let col_off: Vec<f32> = col_sum
            .iter()
            .zip(&col_max)
            .zip(&z1)
            .map(|((&sum, &mx), &z)| log_sigmoid(z) - mx - sum.ln())
            .collect();
        sim.par_chunks_mut(n).zip(&row_off).for_each(|(row, &ro)| {
            for (v, &co) in row.iter_mut().zip(&col_off) {
                *v = (*v + ro) + (*v + co);
            }
        });
        sim
    }
}

/// Rows of `S` per task of [`Assignment::log_scores_host`].
const ROWS_PER_TASK: usize = 64;

/// Mutual-nearest matches in a row-major `m × n` log-assignment matrix: `(i, j, exp P[i,j])`
/// for every mutual pair with score above `threshold`, in increasing `i`.
pub fn filter_matches(p: &[f32], m: usize, n: usize, threshold: f32) -> Vec<(usize, usize, f32)> {
    if m == 0 || n == 0 {
        return Vec::new();
    }
    use rayon::prelude::*;
    // Row and column argmax, first index on ties (as torch's max on CPU): each block of rows
    // gives its rows' maxima and its own column maxima, and the blocks' columns are merged in
    // row order, a later block winning only when strictly greater.
    let blocks: Vec<_> = p
        .par_chunks(ROWS_PER_TASK * n)
        .enumerate()
        .map(|(b, rows)| {
            let (mut row_max, mut row_arg) = (Vec::new(), Vec::new());
            let mut col_max = vec![f32::NEG_INFINITY; n];
            let mut col_arg = vec![0usize; n];
            for (r, row) in rows.chunks_exact(n).enumerate() {
                let i = b * ROWS_PER_TASK + r;
                let (mut best, mut arg) = (f32::NEG_INFINITY, 0usize);
                for (j, &v) in row.iter().enumerate() {
                    if v > best {
                        best = v;
                        arg = j;
                    }
                    if v > col_max[j] {
                        col_max[j] = v;
                        col_arg[j] = i;
                    }
                }
                row_max.push(best);
                row_arg.push(arg);
            }
            (row_max, row_arg, col_max, col_arg)
        })
        .collect();
    let row_max: Vec<f32> = blocks.iter().flat_map(|b| b.0.iter().copied()).collect();
    let row_arg: Vec<usize> = blocks.iter().flat_map(|b| b.1.iter().copied()).collect();
    let mut col_max = vec![f32::NEG_INFINITY; n];
    let mut col_arg = vec![0usize; n];
    for (_, _, cm, ca) in &blocks {
        for j in 0..n {
            if cm[j] > col_max[j] {
                col_max[j] = cm[j];
                col_arg[j] = ca[j];
            }
        }
    }
    let mut out = Vec::new();
    for i in 0..m {
        let j = row_arg[i];
        if col_arg[j] == i {
            let score = row_max[i].exp();
            if score > threshold {
                out.push((i, j, score));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::{ROWS_PER_TASK, filter_matches};

    /// The definition, one element at a time: first index on ties for both argmaxes.
    fn naive(p: &[f32], m: usize, n: usize, threshold: f32) -> Vec<(usize, usize, f32)> {
        let at = |i: usize, j: usize| p[i * n + j];
        let row_arg = |i: usize| (0..n).fold(0, |a, j| if at(i, j) > at(i, a) { j } else { a });
        let col_arg = |j: usize| (0..m).fold(0, |a, i| if at(i, j) > at(a, j) { i } else { a });
        (0..m)
            .filter_map(|i| {
                let j = row_arg(i);
                let score = at(i, j).exp();
                (col_arg(j) == i && score > threshold).then_some((i, j, score))
            })
            .collect()
    }

    /// Rows over several parallel blocks, values from a few levels so that rows and columns
    /// tie often, including across blocks: the same matches as the definition.
    #[test]
    fn blocks_merge_to_the_definition_with_ties() {
        let (m, n) = (3 * ROWS_PER_TASK + 5, 37);
        for seed in 0..4u64 {
            let mut x = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
            let p: Vec<f32> = (0..m * n)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    -((x % 6) as f32) * 0.5
                })
                .collect();
            let got = filter_matches(&p, m, n, 0.1);
            assert_eq!(got, naive(&p, m, n, 0.1), "seed {seed}");
            assert!(!got.is_empty());
        }
    }

    #[test]
    fn mutual_check_and_threshold() {
        // Row 0 and row 1 both prefer column 0; column 0 prefers row 1: only (1, 0) is mutual.
        // Row 2 ↔ column 1 is mutual but exp(-3) < 0.1.
        let p = [-1.0f32, -5.0, -0.5, -4.0, -6.0, -3.0];
        let m = filter_matches(&p, 3, 2, 0.1);
        assert_eq!(m.len(), 1);
        assert_eq!((m[0].0, m[0].1), (1, 0));
        assert!((m[0].2 - (-0.5f32).exp()).abs() < 1e-7);
    }
}
