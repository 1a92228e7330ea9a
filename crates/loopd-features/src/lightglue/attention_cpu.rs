//! LightGlue's attention on the host (burn's CPU device), also DINOv2's: per head the
//! similarity as one single-threaded faer GEMM, the softmax in place, the weighted sum as a
//! second GEMM, and the softmax's normalisation applied to the (small) result rather than to the
//! matrix. Tasks (a head's block of query rows) run in parallel; a block's similarities stay in
//! one core's cache between the two GEMMs and the softmax.
//!
//! The heads are read where the projection put them and written where the output projection
//! reads them: row-major `[n, heads·d]` matrices whose columns `[h·d, (h+1)·d)` are head `h`
//! (faer views with a row stride), so no copy splits or merges heads.
//! * self: `out_h = softmax_rows(s · Q_h K_hᵀ) V_h`;
//! * cross: `S_h = A_h B_hᵀ`, `m₀_h = softmax_rows(s · S_h) V1_h`, `m₁_h = softmax_rows(s · S_hᵀ) V0_h`.
//!
//! Softmax is `exp(x − max) / Σ exp(x − max)` with the max over the same row (or column), as
//! PyTorch computes it; cross-attention's column maxima are reached block by block (see
//! [`cross_attention`]).

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use super::softmax_cpu::{exp_rows, exp_rows_and_columns, row_and_column_max};

/// Head `h` (columns `[h·d, (h+1)·d)`) of the row-major `[n, stride]` matrix `x`, starting at
/// column `offset`.
fn head(x: &[f32], n: usize, stride: usize, offset: usize, d: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice_with_stride(&x[offset..], n, d, stride)
}

/// The row-major `nrows × ncols` view of `slice` whose rows are `ld ≥ ncols` values apart.
///
/// Made as the transpose of a column-major view: faer 0.24.4's
/// `MatMut::from_row_major_slice_with_stride_mut` checks the row-major bounds but builds a
/// column-major view (row stride 1), which writes outside them (faer-rs pull request #267,
/// open). `MatRef::from_row_major_slice_with_stride` is right and stays in use.
pub(crate) fn row_major_mut(
    slice: &mut [f32],
    nrows: usize,
    ncols: usize,
    ld: usize,
) -> MatMut<'_, f32> {
    MatMut::from_column_major_slice_with_stride_mut(slice, ncols, nrows, ld).transpose_mut()
}

/// `dst = lhs · rhsᵀ` (row-major `n × m`, row stride `ld`), on the calling thread.
fn gemm_nt(dst: &mut [f32], ld: usize, lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>) {
    let (n, m) = (lhs.nrows(), rhs.nrows());
    let dst = row_major_mut(dst, n, m, ld);
    faer::linalg::matmul::matmul(dst, Accum::Replace, lhs, rhs.transpose(), 1.0, Par::Seq);
}

/// `dst (+)= lhs · rhs` on the calling thread.
fn gemm(dst: MatMut<'_, f32>, accum: Accum, lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>) {
    faer::linalg::matmul::matmul(dst, accum, lhs, rhs, 1.0, Par::Seq);
}

/// The `d`-column blocks of `out` (one per head), each split into blocks of `rows` rows:
/// `(head, first row, view)`, disjoint, for parallel tasks.
fn head_blocks(
    out: MatMut<'_, f32>,
    heads: usize,
    d: usize,
    rows: usize,
) -> Vec<(usize, usize, MatMut<'_, f32>)> {
    let n = out.nrows();
    let mut tasks = Vec::with_capacity(heads * n.div_ceil(rows.max(1)));
    let mut rest = out;
    for h in 0..heads {
        let (cols, r) = rest.split_at_col_mut(d);
        rest = r;
        let (mut left, mut r0) = (cols, 0);
        while r0 < n {
            let take = rows.min(n - r0);
            let (blk, r) = left.split_at_row_mut(take);
            left = r;
            tasks.push((h, r0, blk));
            r0 += take;
        }
    }
    tasks
}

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

/// Divide row `r` of `out` by `sums[r]`.
fn normalise_rows(mut out: MatMut<'_, f32>, sums: &[f32]) {
    for (r, &s) in sums.iter().enumerate() {
        let inv = 1.0 / s;
        for v in out.as_mut().row_mut(r).iter_mut() {
            *v *= inv;
        }
    }
}

/// Self-attention of `qkv` (row-major `[n, 3·heads·d]`, columns `[q | k | v]`, each the heads
/// side by side) into `out` (row-major `[n, heads·d]`, the heads side by side).
pub fn self_attention(qkv: &[f32], dims: (usize, usize, usize), scale: f32, out: &mut [f32]) {
    let (heads, n, d) = dims;
    assert_eq!(out.len(), n * heads * d, "out is [n, heads·d]");
    self_attention_into(
        qkv,
        dims,
        scale,
        MatMut::from_row_major_slice_mut(out, n, heads * d),
    );
}

/// [`self_attention`] into a view `out` `[n, heads·d]` with any strides.
pub(crate) fn self_attention_into(
    qkv: &[f32],
    (heads, n, d): (usize, usize, usize),
    scale: f32,
    out: MatMut<'_, f32>,
) {
    let c = heads * d;
    assert_eq!(qkv.len(), n * 3 * c, "qkv is [n, 3·heads·d]");
    assert_eq!((out.nrows(), out.ncols()), (n, c), "out is [n, heads·d]");
    if n == 0 {
        return;
    }
    let part = |p: usize, h: usize| head(qkv, n, 3 * c, p * c + h * d, d);
    head_blocks(out, heads, d, SELF_ROWS)
        .into_par_iter()
        .for_each(|(h, r0, mut ob)| {
            let rows = ob.nrows();
            with_scratch(rows * n, |s| {
                gemm_nt(s, n, part(0, h).subrows(r0, rows), part(1, h));
                let sums = exp_rows(s, n, scale);
                let sm = MatRef::from_row_major_slice(s, rows, n);
                gemm(ob.as_mut(), Accum::Replace, sm, part(2, h));
                normalise_rows(ob, &sums);
            });
        });
}

thread_local! {
    /// Each thread's similarity block, kept between calls (at most `2 · 128 · ld` values, `ld`
    /// the padded row stride: about 2 MiB at 2048 points): a fresh `vec![0.0; ·]` per block zeroed a megabyte the GEMM then
    /// overwrote, and the allocator handed back pages that the kernel cleared again.
    static SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Runs `f` on this thread's scratch buffer of at least `len` values (contents unspecified).
/// `f` must not run rayon tasks: a task stolen while waiting could ask for the buffer again.
fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    SCRATCH.with_borrow_mut(|v| {
        if v.len() < len {
            v.resize(len, 0.0);
        }
        f(&mut v[..len])
    })
}

/// Query rows per task of [`self_attention`] (a 128 × 2048 f32 block of similarities is 1 MiB).
const SELF_ROWS: usize = 128;

/// Cross-attention between image 0's `n` and image 1's `m` points, heads in parallel. `qk` and
/// `v` hold row-major `[n + m, heads·d]` matrices whose rows are `ld ≥ heads·d` values apart
/// (image 0's rows, then image 1's; the heads side by side; both may be views into one
/// `[n + m, 2·heads·d]` projection, `v` starting `heads·d` values into it), and `out` is
/// `[n + m, heads·d]` (any strides): `m₀` in its first `n` rows, `m₁` in the others. The similarity is `scale · A_h B_hᵀ` (LightGlue scales both sides by `d^-¼`;
/// here the product is scaled inside the exponential, which PyTorch's result equals up to
/// rounding).
///
/// Each head walks `S = A Bᵀ` in blocks of [`CROSS_ROWS`] rows, so a block of similarities stays
/// in a core's cache instead of the whole `n × m` matrix passing through memory several times:
/// * `m₀` needs whole rows, which a block has: `m₀ = softmax_rows(s·S_blk) V1` as in self-attention.
/// * `m₁ = softmax_cols(s·S)ᵀ V0` needs whole columns; it is accumulated online, as flash
///   attention does for rows: with the running column maximum `μⱼ`, sum `zⱼ` and unnormalised
///   `accⱼ`, a block with column maxima `μ'ⱼ ≥ μⱼ` first rescales `zⱼ` and `accⱼ` by
///   `e^{s(μⱼ − μ'ⱼ)}`, then adds `Σᵢ e^{s(Sᵢⱼ − μ'ⱼ)}` and `Σᵢ e^{s(Sᵢⱼ − μ'ⱼ)} V0ᵢ`; at the end
///   `m₁ⱼ = accⱼ / zⱼ`. `μ` ends as the column's maximum, so the terms are PyTorch's up to rounding.
pub(crate) fn cross_attention(
    (qk, v, row_ld): (&[f32], &[f32], usize),
    (heads, n, m, d): (usize, usize, usize, usize),
    scale: f32,
    mut out: MatMut<'_, f32>,
) {
    let c = heads * d;
    let rows_len = ((n + m).max(1) - 1) * row_ld + c;
    assert!(row_ld >= c, "rows are ld ≥ heads·d apart");
    assert!(
        qk.len() >= rows_len,
        "qk is [n + m, heads·d] with row stride ld"
    );
    assert!(
        v.len() >= rows_len,
        "v is [n + m, heads·d] with row stride ld"
    );
    assert_eq!(
        (out.nrows(), out.ncols()),
        (n + m, c),
        "out is [n + m, heads·d]"
    );
    if n == 0 || m == 0 {
        // No keys to attend to (the matcher stops before this; PyTorch would give NaN).
        out.fill(0.0);
        return;
    }
    let (qk0, qk1) = qk.split_at(n * row_ld);
    let (v0, v1) = v.split_at(n * row_ld);
    let (o0, o1) = out.split_at_row_mut(n);
    let m0 = head_blocks(o0, heads, d, n);
    let m1 = head_blocks(o1, heads, d, m);
    let ld = padded_stride(m);
    m0.into_par_iter()
        .zip(m1)
        .for_each(|((h, _, mut m0h), (_, _, mut m1h))| {
            let at = |x, rows, h: usize| head(x, rows, row_ld, h * d, d);
            let (ah, bh) = (at(qk0, n, h), at(qk1, m, h));
            let (v0h, v1h) = (at(v0, n, h), at(v1, m, h));
            m1h.fill(0.0);
            let rows_max = CROSS_ROWS.min(n);
            with_scratch(2 * rows_max * ld, |scratch| {
                let (s, e) = scratch.split_at_mut(rows_max * ld);
                let mut col_max = vec![f32::NEG_INFINITY; m];
                let mut col_sum = vec![0.0f32; m];
                let mut r0 = 0;
                while r0 < n {
                    let rows = CROSS_ROWS.min(n - r0);
                    let (s, e) = (&mut s[..rows * ld], &mut e[..rows * ld]);
                    gemm_nt(s, ld, ah.subrows(r0, rows), bh);
                    // One read for the maxima: the rows' are final, the columns' raise the
                    // running maxima, and what was summed under the old ones is rescaled.
                    let (row_max, block_max) = row_and_column_max(s, m, ld);
                    for (j, &bm) in block_max.iter().enumerate() {
                        if bm > col_max[j] {
                            let alpha = exp_f32(scale * (col_max[j] - bm));
                            col_max[j] = bm;
                            col_sum[j] *= alpha;
                            for v in m1h.as_mut().row_mut(j).iter_mut() {
                                *v *= alpha;
                            }
                        }
                    }
                    // One read for both exponentials: `e` by columns, `s` in place by rows.
                    let row_sums = exp_rows_and_columns(
                        (&mut *s, &mut *e, ld),
                        &row_max,
                        &col_max,
                        scale,
                        &mut col_sum,
                    );
                    let eb = MatRef::from_row_major_slice_with_stride(e, rows, m, ld).transpose();
                    gemm(m1h.as_mut(), Accum::Add, eb, v0h.subrows(r0, rows));
                    let mut m0b = m0h.as_mut().subrows_mut(r0, rows);
                    let sm = MatRef::from_row_major_slice_with_stride(s, rows, m, ld);
                    gemm(m0b.as_mut(), Accum::Replace, sm, v1h);
                    normalise_rows(m0b, &row_sums);
                    r0 += rows;
                }
                normalise_rows(m1h, &col_sum);
            });
        });
}

/// The row stride of a block of `cols` similarities: `cols` rounded up to 16 values (64 bytes),
/// and 16 more when that is a multiple of 64 values. The column-wise product `Eᵀ V0` reads a
/// block down its columns, and with a stride of a multiple of 256 bytes those values share a
/// few cache sets: at 128 × 2048 that GEMM ran at 74 GFLOP/s on one core, with the stride 2064
/// at 88 (1536: 81 against 87).
fn padded_stride(cols: usize) -> usize {
    let ld = cols.next_multiple_of(16);
    if ld.is_multiple_of(64) { ld + 16 } else { ld }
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

    /// `[heads, n, d]` head-major values as the row-major `[n, heads·d]` layout.
    fn interleave(x: &[f32], heads: usize, n: usize, d: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; x.len()];
        for h in 0..heads {
            for i in 0..n {
                out[(i * heads + h) * d..][..d].copy_from_slice(&x[(h * n + i) * d..][..d]);
            }
        }
        out
    }

    /// Head `h` of a row-major `[rows, heads·d]` result as `[rows, d]`.
    fn head_of(x: &[f32], heads: usize, d: usize, h: usize) -> Vec<f32> {
        x.chunks(heads * d)
            .flat_map(|row| row[h * d..(h + 1) * d].iter().copied())
            .collect()
    }

    /// Cross-attention on `[heads, ·, d]` inputs, through the packed layout.
    fn cross(
        a: &[f32],
        b: &[f32],
        v0: &[f32],
        v1: &[f32],
        (heads, n, m, d): (usize, usize, usize, usize),
        scale: f32,
    ) -> Vec<f32> {
        let qk = [interleave(a, heads, n, d), interleave(b, heads, m, d)].concat();
        let v = [interleave(v0, heads, n, d), interleave(v1, heads, m, d)].concat();
        // Read as one `[n + m, 2·heads·d]` projection `[qk | v]`, as the block gives them.
        let both: Vec<f32> = qk
            .chunks(heads * d)
            .zip(v.chunks(heads * d))
            .flat_map(|(q, v)| q.iter().chain(v).copied())
            .collect();
        // Written through a view with a wider row stride, as the blocks write into the FFN's
        // input; the padding must stay untouched.
        let (c, ld) = (heads * d, heads * d + 3);
        let mut out = vec![f32::NAN; (n + m) * ld];
        let view = row_major_mut(&mut out, n + m, c, ld);
        let (c2, c) = (2 * heads * d, heads * d);
        cross_attention((&both, &both[c..], c2), (heads, n, m, d), scale, view);
        assert!(out.chunks(ld).all(|r| r[c..].iter().all(|v| v.is_nan())));
        out.chunks(ld).flat_map(|r| r[..c].to_vec()).collect()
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
            let out = cross(&a, &b, &v0, &v1, (heads, n, m, d), 0.8);
            let (m0, m1) = out.split_at(n * d);
            assert_close(m0, &reference(&a, &b, &v1, n, m, d, 0.8));
            assert_close(m1, &reference(&b, &a, &v0, m, n, d, 0.8));
        }
    }

    /// n = 300 query rows: three blocks of `SELF_ROWS`, the last one partial; two heads read
    /// from and written to the packed layout.
    #[test]
    fn attention_equals_the_definition() {
        let (heads, n, m, d) = (2usize, 300usize, 45usize, 8usize);
        let (q, k, v) = (
            pseudo(heads * n * d, 1),
            pseudo(heads * n * d, 2),
            pseudo(heads * n * d, 3),
        );
        let qkv = [
            interleave(&q, heads, n, d),
            interleave(&k, heads, n, d),
            interleave(&v, heads, n, d),
        ];
        let packed: Vec<f32> = (0..n)
            .flat_map(|i| {
                qkv.iter()
                    .flat_map(move |x| x[i * heads * d..(i + 1) * heads * d].iter().copied())
            })
            .collect();
        let mut out = vec![f32::NAN; n * heads * d];
        self_attention(&packed, (heads, n, d), 0.35, &mut out);
        for h in 0..heads {
            let r = |x: &[f32]| x[h * n * d..(h + 1) * n * d].to_vec();
            assert_close(
                &head_of(&out, heads, d, h),
                &reference(&r(&q), &r(&k), &r(&v), n, n, d, 0.35),
            );
        }
        let (b, v1) = (pseudo(heads * m * d, 4), pseudo(heads * m * d, 5));
        let out = cross(&q, &b, &v, &v1, (heads, n, m, d), 1.0);
        let (m0, m1) = out.split_at(n * heads * d);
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
                &head_of(m0, heads, d, h),
                &reference(ah, bh, v1h, n, m, d, 1.0),
            );
            assert_close(
                &head_of(m1, heads, d, h),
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
            let qk = [x.clone(), x.clone()].concat();
            let mut out = vec![0.0f32; qk.len()];
            let mut ms: Vec<f64> = (0..15)
                .map(|_| {
                    let t = std::time::Instant::now();
                    let o = MatMut::from_row_major_slice_mut(&mut out, 2 * n, heads * d);
                    cross_attention((&qk, &qk, heads * d), (heads, n, n, d), 1.0, o);
                    std::hint::black_box(&out);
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
