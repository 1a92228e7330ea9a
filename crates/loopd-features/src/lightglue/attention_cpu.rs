//! LightGlue's attention on the host (burn's CPU device): heads run in parallel, each with the
//! similarity as one single-threaded faer GEMM, the softmax in place, the weighted sum as a
//! second GEMM, and the softmax's normalisation applied to the (small) result rather than to the
//! matrix. One task per head keeps a head's similarity matrix in one core's cache and costs one
//! fork–join per block instead of one per GEMM and softmax pass (at 512 points a GEMM is only
//! ~17 MFLOP).
//!
//! Inputs are row-major `[heads, n, d]` (burn's layout after `split_heads`).
//! * self: `out_h = softmax_rows(s · Q_h K_hᵀ) V_h`;
//! * cross: `S_h = A_h B_hᵀ`, `m₀_h = softmax_rows(S_h) V1_h`, `m₁_h = softmax_rows(S_hᵀ) V0_h`.
//!
//! Softmax is `exp(x − max) / Σ exp(x − max)` with the max over the same row (or column), as
//! PyTorch computes it; cross-attention's column maxima are reached block by block (see
//! [`cross_attention`]).

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

fn heads_of<'a>(
    x: &'a [f32],
    heads: usize,
    n: usize,
    d: usize,
) -> impl Iterator<Item = MatRef<'a, f32>> {
    debug_assert_eq!(x.len(), heads * n * d);
    x.chunks(n * d)
        .map(move |h| MatRef::from_row_major_slice(h, n, d))
}

/// `dst = lhs · rhsᵀ` (row-major `n × m`), on the calling thread.
fn gemm_nt(dst: &mut [f32], lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>) {
    let (n, m) = (lhs.nrows(), rhs.nrows());
    let dst = MatMut::from_row_major_slice_mut(dst, n, m);
    faer::linalg::matmul::matmul(dst, Accum::Replace, lhs, rhs.transpose(), 1.0, Par::Seq);
}

/// `dst = lhs · rhs`, `lhs` given as a row-major `n × k` slice or its transpose, on the
/// calling thread.
fn gemm(dst: &mut [f32], lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>) {
    let dst = MatMut::from_row_major_slice_mut(dst, lhs.nrows(), rhs.ncols());
    faer::linalg::matmul::matmul(dst, Accum::Replace, lhs, rhs, 1.0, Par::Seq);
}

/// Lanes of the explicit partial sums and maxima (one AVX-512 register of f32).
const LANES: usize = 16;

/// `e^x` for f32 with Cephes' `expf` polynomial: `x = k·ln 2 + r`, `|r| ≤ ln 2 / 2`,
/// `e^r = 1 + r + r²·P(r)`, `e^x = 2^k·e^r`; relative error ≈ 1e-7 (2 ulp). Inputs below −87
/// give 0 (the true value, < 1.7e-38, would be a subnormal, which is slow on x86 and
/// negligible next to a softmax denominator ≥ 1); inputs above 88 give `e^88` (every caller
/// passes `x ≤ 0`). Branch-free and without a float→int cast (Rust's saturating `as` is
/// compiled to scalar code): `k` is rounded with the 1.5·2²³ trick, whose bit pattern holds
/// `k` in its low mantissa bits, and `2^k` is built from those bits with integer adds.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const C1: f32 = 0.693_359_4;
    const C2: f32 = -2.121_944_4e-4;
    const MAGIC: f32 = 12_582_912.0;
    let xc = x.clamp(-87.0, 88.0);
    let shifted = xc * LOG2E + MAGIC;
    let k = shifted - MAGIC;
    let r = xc - k * C1 - k * C2;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_65;
    p = p * r + 0.5;
    let er = 1.0 + r + r * r * p;
    // bits(MAGIC + k) = bits(MAGIC) + k for |k| < 2²²; the biased exponent is k + 127.
    let biased = shifted
        .to_bits()
        .wrapping_sub(MAGIC.to_bits())
        .wrapping_add(127);
    let two_k = f32::from_bits(biased << 23);
    if x < -87.0 { 0.0 } else { er * two_k }
}

#[inline(always)]
fn max_of(v: &[f32]) -> f32 {
    let mut m = [f32::NEG_INFINITY; LANES];
    let mut it = v.chunks_exact(LANES);
    for c in &mut it {
        for (a, &x) in m.iter_mut().zip(c) {
            *a = if x > *a { x } else { *a };
        }
    }
    let tail = it
        .remainder()
        .iter()
        .copied()
        .fold(f32::NEG_INFINITY, f32::max);
    m.iter().copied().fold(tail, f32::max)
}

/// `row ← exp(scale·(row − max))`; returns the sum.
#[inline(always)]
fn exp_row(row: &mut [f32], max: f32, scale: f32) -> f32 {
    let mut acc = [0.0f32; LANES];
    let mut it = row.chunks_exact_mut(LANES);
    for c in &mut it {
        for (a, v) in acc.iter_mut().zip(c.iter_mut()) {
            *v = exp_f32(scale * (*v - max));
            *a += *v;
        }
    }
    let mut sum = 0.0f32;
    for v in it.into_remainder() {
        *v = exp_f32(scale * (*v - max));
        sum += *v;
    }
    acc.iter().sum::<f32>() + sum
}

/// The softmax passes below run under `pulp::Arch::dispatch`, which compiles their
/// `with_simd` bodies (and the `#[inline(always)]` helpers) with the host's widest f32 SIMD.
/// Plain indexed loops only: an iterator adapter that LLVM does not inline would be compiled
/// without those target features.
struct ExpRows<'a> {
    chunk: &'a mut [f32],
    cols: usize,
    scale: f32,
}

impl pulp::WithSimd for ExpRows<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) -> Vec<f32> {
        let mut sums = Vec::with_capacity(self.chunk.len() / self.cols);
        for row in self.chunk.chunks_mut(self.cols) {
            let max = max_of(row);
            sums.push(exp_row(row, max, self.scale));
        }
        sums
    }
}

/// Column maxima of a block of rows.
struct ColumnMax<'a> {
    chunk: &'a [f32],
    cols: usize,
}

impl pulp::WithSimd for ColumnMax<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) -> Vec<f32> {
        let cols = self.cols;
        let mut m = vec![f32::NEG_INFINITY; cols];
        for row in self.chunk.chunks(cols) {
            for j in 0..cols {
                m[j] = if row[j] > m[j] { row[j] } else { m[j] };
            }
        }
        m
    }
}

/// `dst = exp(src − max)` per column for a block of rows; returns the block's column sums.
struct ExpColumns<'a> {
    dst: &'a mut [f32],
    src: &'a [f32],
    max: &'a [f32],
}

impl pulp::WithSimd for ExpColumns<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) -> Vec<f32> {
        let cols = self.max.len();
        let mut sum = vec![0.0f32; cols];
        for (drow, row) in self.dst.chunks_mut(cols).zip(self.src.chunks(cols)) {
            for j in 0..cols {
                let e = exp_f32(row[j] - self.max[j]);
                drow[j] = e;
                sum[j] += e;
            }
        }
        sum
    }
}

/// In place, each row `r` of the row-major `rows × cols` matrix `s` becomes
/// `exp(scale·(r − max r))`; returns the row sums.
fn exp_rows(s: &mut [f32], cols: usize, scale: f32) -> Vec<f32> {
    pulp::Arch::new().dispatch(ExpRows {
        chunk: s,
        cols,
        scale,
    })
}

/// Divide row `r` of the row-major `out` (`d` columns) by `sums[r]`.
fn normalise_rows(out: &mut [f32], d: usize, sums: &[f32]) {
    for (row, &s) in out.chunks_mut(d).zip(sums) {
        let inv = 1.0 / s;
        for v in row {
            *v *= inv;
        }
    }
}

/// Self-attention: `q`, `k`, `v` `[heads, n, d]` → `[heads, n, d]`, heads in parallel.
pub fn self_attention(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    (heads, n, d): (usize, usize, usize),
    scale: f32,
) -> Vec<f32> {
    let mut out = vec![0.0f32; heads * n * d];
    let inputs: Vec<_> = heads_of(q, heads, n, d)
        .zip(heads_of(k, heads, n, d))
        .zip(heads_of(v, heads, n, d))
        .collect();
    out.par_chunks_mut(n * d)
        .zip(inputs)
        .for_each(|(oh, ((qh, kh), vh))| {
            // Blocks of query rows: a block's similarity rows stay in a core's cache between
            // the two GEMMs and the softmax (the softmax is per row, so the blocks are
            // independent), and long sequences give more tasks than heads.
            oh.par_chunks_mut(SELF_ROWS * d)
                .enumerate()
                .for_each(|(bi, ob)| {
                    let rows = ob.len() / d;
                    let qb = qh.subrows(bi * SELF_ROWS, rows);
                    let mut s = vec![0.0f32; rows * n];
                    gemm_nt(&mut s, qb, kh);
                    let sums = exp_rows(&mut s, n, scale);
                    gemm(ob, MatRef::from_row_major_slice(&s, rows, n), vh);
                    normalise_rows(ob, d, &sums);
                });
        });
    out
}

/// Query rows per task of [`self_attention`] (a 128 × 2048 f32 block of similarities is 1 MiB).
const SELF_ROWS: usize = 128;

/// Cross-attention of `a` (`[heads, n, d]`, image 0) and `b` (`[heads, m, d]`, image 1) with
/// values `v0`, `v1`: returns `(m₀ [heads, n, d], m₁ [heads, m, d])`, heads in parallel. The
/// similarity is used unscaled (the callers scale `a` and `b`).
///
/// Each head walks `S = A Bᵀ` in blocks of [`CROSS_ROWS`] rows, so a block of similarities stays
/// in a core's cache instead of the whole `n × m` matrix passing through memory several times:
/// * `m₀` needs whole rows, which a block has: `m₀ = softmax_rows(S_blk) V1` as in self-attention.
/// * `m₁ = softmax_cols(S)ᵀ V0` needs whole columns; it is accumulated online, as flash
///   attention does for rows: with the running column maximum `μⱼ`, sum `zⱼ` and unnormalised
///   `accⱼ`, a block with column maxima `μ'ⱼ ≥ μⱼ` first rescales `zⱼ` and `accⱼ` by
///   `e^{μⱼ − μ'ⱼ}`, then adds `Σᵢ e^{Sᵢⱼ − μ'ⱼ}` and `Σᵢ e^{Sᵢⱼ − μ'ⱼ} V0ᵢ`; at the end
///   `m₁ⱼ = accⱼ / zⱼ`. `μ` ends as the column's maximum, so the terms are PyTorch's up to rounding.
pub(crate) fn cross_attention(
    a: &[f32],
    b: &[f32],
    v0: &[f32],
    v1: &[f32],
    (heads, n, m, d): (usize, usize, usize, usize),
) -> (Vec<f32>, Vec<f32>) {
    let (mut m0, mut m1) = (vec![0.0f32; heads * n * d], vec![0.0f32; heads * m * d]);
    let inputs: Vec<_> = heads_of(a, heads, n, d)
        .zip(heads_of(b, heads, m, d))
        .zip(heads_of(v0, heads, n, d))
        .zip(heads_of(v1, heads, m, d))
        .collect();
    let arch = pulp::Arch::new();
    m0.par_chunks_mut(n * d)
        .zip(m1.par_chunks_mut(m * d))
        .zip(inputs)
        .for_each(|((m0h, m1h), (((ah, bh), v0h), v1h))| {
            let rows_max = CROSS_ROWS.min(n);
            let (mut s, mut e) = (vec![0.0f32; rows_max * m], vec![0.0f32; rows_max * m]);
            let mut col_max = vec![f32::NEG_INFINITY; m];
            let mut col_sum = vec![0.0f32; m];
            for (bi, m0b) in m0h.chunks_mut(CROSS_ROWS * d).enumerate() {
                let rows = m0b.len() / d;
                let (s, e) = (&mut s[..rows * m], &mut e[..rows * m]);
                gemm_nt(s, ah.subrows(bi * CROSS_ROWS, rows), bh);
                // Columns: raise the running maxima, rescale what was summed under the old ones.
                let block_max = arch.dispatch(ColumnMax { chunk: s, cols: m });
                for (j, &bm) in block_max.iter().enumerate() {
                    if bm > col_max[j] {
                        let alpha = exp_f32(col_max[j] - bm);
                        col_max[j] = bm;
                        col_sum[j] *= alpha;
                        for v in &mut m1h[j * d..(j + 1) * d] {
                            *v *= alpha;
                        }
                    }
                }
                let sums = arch.dispatch(ExpColumns {
                    dst: e,
                    src: s,
                    max: &col_max,
                });
                for (z, add) in col_sum.iter_mut().zip(sums) {
                    *z += add;
                }
                let v0b = v0h.subrows(bi * CROSS_ROWS, rows);
                let m1mat = MatMut::from_row_major_slice_mut(m1h, m, d);
                let eb = MatRef::from_row_major_slice(e, rows, m).transpose();
                faer::linalg::matmul::matmul(m1mat, Accum::Add, eb, v0b, 1.0, Par::Seq);
                // Rows: complete in the block.
                let row_sums = exp_rows(s, m, 1.0);
                gemm(m0b, MatRef::from_row_major_slice(s, rows, m), v1h);
                normalise_rows(m0b, d, &row_sums);
            }
            normalise_rows(m1h, d, &col_sum);
        });
    (m0, m1)
}

/// Rows of `S` per block of [`cross_attention`] (a 128 × 2048 f32 block is 1 MiB; 32 and 64 rows
/// were no faster at 512–2048 points).
const CROSS_ROWS: usize = 128;

#[cfg(test)]
mod tests {
    use super::*;

    fn pseudo(len: usize, seed: u64) -> Vec<f32> {
        let mut x = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..len)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((x >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 4.0
            })
            .collect()
    }

    /// `softmax_rows(scale · A Bᵀ) V` straight from the definition, in f64.
    fn reference(
        a: &[f32],
        b: &[f32],
        v: &[f32],
        n: usize,
        m: usize,
        d: usize,
        scale: f64,
    ) -> Vec<f64> {
        let mut out = vec![0.0f64; n * d];
        for i in 0..n {
            let s: Vec<f64> = (0..m)
                .map(|j| {
                    scale
                        * (0..d)
                            .map(|t| f64::from(a[i * d + t]) * f64::from(b[j * d + t]))
                            .sum::<f64>()
                })
                .collect();
            let max = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let z: f64 = s.iter().map(|x| (x - max).exp()).sum();
            for j in 0..m {
                let p = (s[j] - max).exp() / z;
                for t in 0..d {
                    out[i * d + t] += p * f64::from(v[j * d + t]);
                }
            }
        }
        out
    }

    fn assert_close(got: &[f32], want: &[f64]) {
        for (k, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert!(
                (f64::from(g) - w).abs() < 1e-5 * (1.0 + w.abs()),
                "{k}: {g} vs {w}"
            );
        }
    }

    /// Both attentions against the definition, with more rows than one softmax task and
    /// different point counts in the two images.
    /// The polynomial `exp` against libm over the range softmax uses, and its underflow rule.
    #[test]
    fn exp_is_within_two_ulp_of_libm() {
        let mut worst = 0.0f64;
        for i in 0..=200_000 {
            let x = -87.0 + 87.0 * 1.01 * i as f32 / 200_000.0;
            let (got, want) = (f64::from(exp_f32(x)), f64::from(x).exp());
            worst = worst.max((got - want).abs() / want);
        }
        assert!(worst < 2.5e-7, "max relative error {worst:e}");
        assert_eq!(exp_f32(-88.0), 0.0);
        assert_eq!(exp_f32(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp_f32(0.0), 1.0);
        assert_eq!(exp_f32(100.0), exp_f32(88.0));
        assert!((f64::from(exp_f32(88.0)) / 88f64.exp() - 1.0).abs() < 2.5e-7);
        assert!((f64::from(exp_f32(-86.9)) / f64::from(-86.9f32).exp() - 1.0).abs() < 2.5e-7);
    }

    /// Cross-attention's online column softmax when every block raises every column's maximum
    /// far above the last (rows of `a` grow in scale down the image, so the rescaling factors
    /// reach e^-30 and below), and when the largest values come first (nothing to rescale).
    #[test]
    fn cross_attention_rescales_columns_across_blocks() {
        let (heads, n, m, d) = (1usize, 3 * CROSS_ROWS + 7, 33usize, 8usize);
        let base = pseudo(n * d, 6);
        for growing in [true, false] {
            let a: Vec<f32> = base
                .iter()
                .enumerate()
                .map(|(k, &v)| {
                    let row = (k / d) as f32 / n as f32;
                    v * if growing {
                        0.1 + 2.0 * row
                    } else {
                        2.1 - 2.0 * row
                    }
                })
                .collect();
            let (b, v0, v1) = (pseudo(m * d, 7), pseudo(n * d, 8), pseudo(m * d, 9));
            let (m0, m1) = cross_attention(&a, &b, &v0, &v1, (heads, n, m, d));
            assert_close(&m0, &reference(&a, &b, &v1, n, m, d, 1.0));
            assert_close(&m1, &reference(&b, &a, &v0, m, n, d, 1.0));
        }
    }

    /// n = 300 query rows: three blocks of `SELF_ROWS`, the last one partial.
    #[test]
    fn attention_equals_the_definition() {
        let (heads, n, m, d) = (2usize, 300usize, 45usize, 8usize);
        let (q, k, v) = (
            pseudo(heads * n * d, 1),
            pseudo(heads * n * d, 2),
            pseudo(heads * n * d, 3),
        );
        let out = self_attention(&q, &k, &v, (heads, n, d), 0.35);
        for h in 0..heads {
            let r = |x: &[f32]| x[h * n * d..(h + 1) * n * d].to_vec();
            assert_close(
                &out[h * n * d..(h + 1) * n * d],
                &reference(&r(&q), &r(&k), &r(&v), n, n, d, 0.35),
            );
        }
        let (b, v1) = (pseudo(heads * m * d, 4), pseudo(heads * m * d, 5));
        let (m0, m1) = cross_attention(&q, &b, &v, &v1, (heads, n, m, d));
        for h in 0..heads {
            let (ah, vh) = (
                &q[h * n * d..(h + 1) * n * d],
                &v[h * n * d..(h + 1) * n * d],
            );
            let (bh, v1h) = (
                &b[h * m * d..(h + 1) * m * d],
                &v1[h * m * d..(h + 1) * m * d],
            );
            assert_close(
                &m0[h * n * d..(h + 1) * n * d],
                &reference(ah, bh, v1h, n, m, d, 1.0),
            );
            assert_close(
                &m1[h * m * d..(h + 1) * m * d],
                &reference(bh, ah, vh, m, n, d, 1.0),
            );
        }
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    /// LightGlue's cross-attention (4 heads of 64) at 512–2048 points per image, with its GEMM
    /// rate: `cargo test --release -p loopd-features --lib time_cross_attention -- --ignored
    /// --nocapture`.
    #[test]
    #[ignore = "timing, not a check"]
    fn time_cross_attention() {
        let (heads, d) = (4usize, 64usize);
        for n in [512usize, 1024, 2048] {
            let x: Vec<f32> = (0..heads * n * d)
                .map(|i| ((i * 7919) % 1001) as f32 / 1000.0 - 0.5)
                .collect();
            let mut ms: Vec<f64> = (0..15)
                .map(|_| {
                    let t = std::time::Instant::now();
                    std::hint::black_box(cross_attention(&x, &x, &x, &x, (heads, n, n, d)));
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            ms.sort_by(f64::total_cmp);
            let gflop = 6.0 * (heads * n * n * d) as f64 / 1e9;
            eprintln!(
                "{n} points: {:.2} ms (median of 15), {:.0} GFLOP/s",
                ms[7],
                gflop / ms[7] * 1e3
            );
        }
    }
}
