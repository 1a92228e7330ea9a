//! Int8 scan codes with a per-row error bound, for an exact search that reads one byte per
//! component.
//!
//! Each stored row `x` (as stored: `f32`, or the `f16` values widened) is quantised
//! symmetrically: `s = max_j |x_j| / 127`, `c_j = round(x_j / s) ∈ [−127, 127]`, so
//! `x̂ = s·c`. Next to the codes the row keeps `s`, `‖x‖` and `ε = ‖x − x̂‖` (both rounded up).
//! A query `q` is quantised the same way (`q̂ = s_q·c_q`, `ε_q = ‖q − q̂‖`).
//!
//! The approximate score `â = s_q·s·Σ_j c_q,j c_j` (the sum exact in `i32`) differs from the real
//! dot product `⟨q, x⟩` by at most
//!
//! ```text
//! |⟨q, x⟩ − ⟨q̂, x̂⟩| = |⟨q − q̂, x⟩ + ⟨q̂, x − x̂⟩| ≤ ε_q·‖x‖ + ‖q̂‖·ε        (Cauchy–Schwarz)
//! ```
//!
//! and the `f32` score that the rescoring computes ([`dot_f32`]) differs from `⟨q, x⟩` by at
//! most `γ·‖q‖·‖x‖` with `γ = 2·(dim + 16)·2⁻²⁴` (recursive summation bound, `Σ|q_j x_j| ≤
//! ‖q‖‖x‖`). [`QueryCode::bound`] adds both, plus the rounding of `â` itself, so
//! `â − e ≤ f32 score ≤ â + e` holds for every row. The search keeps the `k` best lower bounds;
//! only rows whose upper bound reaches the `k`-th lower bound can be in the top `k`, and only
//! those are rescored in `f32`. The answer is therefore exactly the top `k` of the `f32` scores,
//! not an approximation.

use crate::pages::HugePageVec;

/// `n` rows of int8 codes (row-major, `dim` per row) and their per-row scale, norm and
/// quantisation error.
#[derive(Default)]
pub(crate) struct Int8Codes {
    codes: HugePageVec<i8>,
    /// Per row: `[s, ‖x‖, ε]`.
    meta: HugePageVec<[f32; 3]>,
}

/// The largest code magnitude. −128 is never used, so `c_q·c` products and their pairwise sums
/// stay within `i16`/`i32` lanes of the SIMD kernel without saturation.
const CODE_MAX: f32 = 127.0;

/// Quantises `x` into `codes`; returns `[s, ‖x‖, ε]` with `‖x‖` and `ε` rounded up.
fn quantize_into(x: &[f32], codes: &mut [i8]) -> [f32; 3] {
    let scale = codes_of(x, codes);
    meta_of(x, scale, codes)
}

/// Writes `c_j = round(x_j / s)` into `codes` and returns `s = max_j |x_j| / 127` (0 for a zero
/// row, whose codes are all 0).
fn codes_of(x: &[f32], codes: &mut [i8]) -> f32 {
    let max = x.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    if max == 0.0 {
        codes.fill(0);
        return 0.0;
    }
    let inv = CODE_MAX / max;
    for (c, &v) in codes.iter_mut().zip(x) {
        *c = (v * inv).round().clamp(-CODE_MAX, CODE_MAX) as i8;
    }
    max / CODE_MAX
}

/// `[s, ‖x‖, ε = ‖x − s·c‖]` of a row `x` with codes `c` at scale `s`, `‖x‖` and `ε` rounded up
/// (the products `s·c_j` exact in `f64`).
fn meta_of(x: &[f32], scale: f32, codes: &[i8]) -> [f32; 3] {
    let (mut norm2, mut err2) = (0.0f64, 0.0f64);
    for (&c, &v) in codes.iter().zip(x) {
        let r = f64::from(v) - f64::from(scale) * f64::from(c);
        norm2 += f64::from(v) * f64::from(v);
        err2 += r * r;
    }
    [scale, round_up(norm2.sqrt()), round_up(err2.sqrt())]
}

/// The stored value of a code at scale `s`: `fl(s·c)`, the one expression that both
/// [`Int8Codes::extend_stored`]'s bound terms and [`Int8Codes::dequantize`] use.
#[inline(always)]
fn stored_value(scale: f32, c: i8) -> f32 {
    scale * f32::from(c)
}

/// The smallest `f32` not below `v` (with a relative margin for the `f64` sums above).
fn round_up(v: f64) -> f32 {
    ((v * (1.0 + 1e-12)) as f32).next_up()
}

impl Int8Codes {
    pub(crate) fn len(&self) -> usize {
        self.meta.len()
    }

    pub(crate) fn reserve(&mut self, rows: usize, dim: usize) {
        self.codes.reserve_exact(rows * dim);
        self.meta.reserve_exact(rows);
    }

    /// Appends the codes of the row-major `rows` (`dim` values each).
    pub(crate) fn extend(&mut self, dim: usize, rows: &[f32]) {
        for x in rows.chunks_exact(dim) {
            let start = self.codes.len();
            self.codes.resize(start + dim, 0);
            let meta = quantize_into(x, &mut self.codes.as_mut_slice()[start..]);
            self.meta.extend_from_slice(&[meta]);
        }
    }

    /// Appends rows that are *stored* as their codes ([`crate::Precision::Int8`]): the stored
    /// row is `x̂_j = fl(s·c_j)`, what [`Int8Codes::dequantize`] returns, so the bound terms
    /// describe `x̂` itself: `‖x̂‖`, and `ε = ‖x̂ − s·c‖`, which holds only the rounding of each
    /// product to `f32` (≤ 2⁻²⁴·‖x̂‖). A search over these codes brackets the `f32` scores of
    /// `x̂`, and its rescoring computes those scores.
    pub(crate) fn extend_stored(&mut self, dim: usize, rows: &[f32]) {
        let mut stored = vec![0.0f32; dim];
        for x in rows.chunks_exact(dim) {
            let start = self.codes.len();
            self.codes.resize(start + dim, 0);
            let codes = &mut self.codes.as_mut_slice()[start..];
            let scale = codes_of(x, codes);
            for (v, &c) in stored.iter_mut().zip(codes.iter()) {
                *v = stored_value(scale, c);
            }
            let meta = meta_of(&stored, scale, codes);
            self.meta.extend_from_slice(&[meta]);
        }
    }

    /// The stored values `fl(s·c_j)` of rows `start..start+count`, row-major, into `out`
    /// (resized to `count·dim`).
    pub(crate) fn dequantize(&self, dim: usize, start: usize, count: usize, out: &mut Vec<f32>) {
        out.resize(count * dim, 0.0);
        let codes = &self.codes.as_slice()[start * dim..(start + count) * dim];
        for ((row, c), r) in out
            .chunks_exact_mut(dim.max(1))
            .zip(codes.chunks_exact(dim.max(1)))
            .zip(start..)
        {
            let scale = self.meta.as_slice()[r][0];
            for (v, &c) in row.iter_mut().zip(c) {
                *v = stored_value(scale, c);
            }
        }
    }

    /// Codes of row `r`.
    #[cfg(test)]
    pub(crate) fn row(&self, dim: usize, r: usize) -> &[i8] {
        &self.codes.as_slice()[r * dim..(r + 1) * dim]
    }

    /// `[s, ‖x‖, ε]` of row `r`.
    #[inline]
    pub(crate) fn meta(&self, r: usize) -> [f32; 3] {
        self.meta.as_slice()[r]
    }

    pub(crate) fn bytes(&self) -> usize {
        self.codes.capacity() + self.meta.capacity() * 12
    }
}

/// A quantised query: its codes and the terms of the bound.
pub(crate) struct QueryCode {
    codes: Vec<i8>,
    scale: f32,
    /// `ε_q + γ·‖q‖`: multiplies `‖x‖` in the bound.
    per_norm: f32,
    /// `‖q̂‖`: multiplies `ε` in the bound.
    per_err: f32,
}

impl QueryCode {
    pub(crate) fn new(q: &[f32]) -> Self {
        let dim = q.len();
        let mut c8 = vec![0i8; dim];
        let [scale, norm, err] = quantize_into(q, &mut c8);
        let qhat_norm = round_up(
            c8.iter()
                .map(|&c| (f64::from(scale) * f64::from(c)).powi(2))
                .sum::<f64>()
                .sqrt(),
        );
        // 2·(dim + 16)·2⁻²⁴ ≥ γ_n = n·u/(1 − n·u) for the n ≤ dim/8 + 9 roundings along any
        // path of [`dot_f32`]'s summation tree, for any dim below 2²⁰.
        let gamma = (dim as f32 + 16.0) * f32::EPSILON;
        Self {
            codes: c8,
            scale,
            per_norm: err + gamma * norm,
            per_err: qhat_norm,
        }
    }

    /// `(â, e)` for a row with codes `row` and `[s, ‖x‖, ε]` = `meta`: the `f32` score of that
    /// row lies in `[â − e, â + e]`.
    #[cfg(test)]
    pub(crate) fn estimate(&self, row: &[i8], meta: [f32; 3]) -> (f32, f32) {
        self.estimate_from(dot_i8(row, &self.codes), meta)
    }

    /// The code dot products of rows `start..end` with this query, into `out`.
    pub(crate) fn dots(
        &self,
        codes: &Int8Codes,
        dim: usize,
        start: usize,
        end: usize,
        out: &mut Vec<i32>,
    ) {
        out.resize(end - start, 0);
        dots_i8(
            &codes.codes.as_slice()[start * dim..end * dim],
            dim,
            &self.codes,
            out,
        );
    }

    /// `(â, e)` from a row's code dot product `dot` (see [`QueryCode::dots`]) and its
    /// `[s, ‖x‖, ε]` = `meta`: the `f32` score of that row lies in `[â − e, â + e]`.
    #[inline]
    pub(crate) fn estimate_from(&self, dot: i32, meta: [f32; 3]) -> (f32, f32) {
        let [s, norm, err] = meta;
        let approx = (self.scale * s) * dot as f32;
        // 2⁻²⁰·|â| covers the i32 → f32 conversion and the two products (≤ 3 roundings);
        // the final factor covers the rounding of the bound's own arithmetic.
        let bound = (self.per_norm * norm + self.per_err * err + approx.abs() * 2f32.powi(-20))
            * (1.0 + 2f32.powi(-20));
        (approx, bound)
    }
}

/// `out[r] = Σ_j rows[r·dim + j]·q_j` for every row of the row-major `rows`.
fn dots_i8(rows: &[i8], dim: usize, q: &[i8], out: &mut [i32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked above).
            unsafe { x86::dots_i8_avx2(rows, dim, q, out) };
            return;
        }
    }
    for (o, row) in out.iter_mut().zip(rows.chunks_exact(dim)) {
        *o = dot_i8_scalar(row, q);
    }
}

/// `Σ_j a_j·b_j` in `i32` (exact: `|a_j b_j| ≤ 127²`, so any `dim < 133 000` fits).
#[cfg(test)]
pub(crate) fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked above).
            return unsafe { x86::dot_i8_avx2(a, b) };
        }
    }
    dot_i8_scalar(a, b)
}

fn dot_i8_scalar(a: &[i8], b: &[i8]) -> i32 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| i32::from(x) * i32::from(y))
        .sum()
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// How far ahead of the row being scored the scan asks for its codes, in bytes.
    ///
    /// The hardware prefetchers alone leave the cores waiting on memory for part of each row's
    /// arithmetic. Asking for the cache lines 2 KiB ahead (four rows of 512 components) made a
    /// 1M × 512 query ~10 % faster on this project's AMD EPYC (median 18.3 against 19.8 ms over
    /// ten alternating runs of `benches/index_query.rs`, ratio to the read floor 1.07 against
    /// 1.19); 2, 8 and 16 rows ahead (one run each) were no better than 4.
    const PREFETCH_AHEAD: usize = 2048;

    /// [`dot_i8_avx2`] of every row (inlined: one call per block, not per row), prefetching
    /// [`PREFETCH_AHEAD`] bytes ahead within the block.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn dots_i8_avx2(rows: &[i8], dim: usize, q: &[i8], out: &mut [i32]) {
        let base = rows.as_ptr();
        for (r, (o, row)) in out.iter_mut().zip(rows.chunks_exact(dim)).enumerate() {
            let end = ((r + 1) * dim + PREFETCH_AHEAD).min(rows.len());
            let mut line = r * dim + PREFETCH_AHEAD;
            while line < end {
                // SAFETY: `line < rows.len()`, inside the slice; a prefetch never faults.
                unsafe { _mm_prefetch::<_MM_HINT_T0>(base.add(line).cast()) };
                line += 64;
            }
            // SAFETY: same target features as this function.
            *o = unsafe { dot_i8_avx2(row, q) };
        }
    }

    /// 32 components per instruction: `vpmaddubsw(|a|, sign(b, a))` multiplies the unsigned
    /// `|a_j|` by `b_j` with `a_j`'s sign applied (so each product is `a_j·b_j`) and sums
    /// neighbouring pairs into `i16` (at most 2·127² = 32 258: no saturation, since codes never
    /// take −128); `vpmaddwd` by ones widens the pairs to `i32`. Two accumulators.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn dot_i8_avx2(a: &[i8], b: &[i8]) -> i32 {
        let n = a.len().min(b.len());
        let (pa, pb) = (a.as_ptr(), b.as_ptr());
        let ones = _mm256_set1_epi16(1);
        let mut acc0 = _mm256_setzero_si256();
        let mut acc1 = _mm256_setzero_si256();
        let mut i = 0;
        // SAFETY (loads): every access is below `n`, within both slices.
        unsafe {
            while i + 64 <= n {
                let a0 = _mm256_loadu_si256(pa.add(i).cast());
                let b0 = _mm256_loadu_si256(pb.add(i).cast());
                let a1 = _mm256_loadu_si256(pa.add(i + 32).cast());
                let b1 = _mm256_loadu_si256(pb.add(i + 32).cast());
                acc0 = step(acc0, a0, b0, ones);
                acc1 = step(acc1, a1, b1, ones);
                i += 64;
            }
            if i + 32 <= n {
                let a0 = _mm256_loadu_si256(pa.add(i).cast());
                let b0 = _mm256_loadu_si256(pb.add(i).cast());
                acc0 = step(acc0, a0, b0, ones);
                i += 32;
            }
        }
        let acc = _mm256_add_epi32(acc0, acc1);
        let s = _mm_add_epi32(
            _mm256_castsi256_si128(acc),
            _mm256_extracti128_si256::<1>(acc),
        );
        let s = _mm_add_epi32(s, _mm_shuffle_epi32::<0b01_00_11_10>(s));
        let s = _mm_add_epi32(s, _mm_shuffle_epi32::<0b10_11_00_01>(s));
        let mut total = _mm_cvtsi128_si32(s);
        while i < n {
            total += i32::from(a[i]) * i32::from(b[i]);
            i += 1;
        }
        total
    }

    /// `acc + Σ pairs of x_j·y_j` (see [`dot_i8_avx2`]).
    #[inline]
    #[target_feature(enable = "avx2")]
    fn step(acc: __m256i, x: __m256i, y: __m256i, ones: __m256i) -> __m256i {
        let p = _mm256_maddubs_epi16(_mm256_abs_epi8(x), _mm256_sign_epi8(y, x));
        _mm256_add_epi32(acc, _mm256_madd_epi16(p, ones))
    }
}

/// `Σ_j a_j·b_j` in `f32`, eight partial sums (the rescoring of the int8 scan's candidates).
#[inline]
pub(crate) fn dot_f32(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, ra) = a.as_chunks::<8>();
    let (cb, rb) = b.as_chunks::<8>();
    for (x, y) in ca.iter().zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: u64, n: usize) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            })
            .collect()
    }

    #[test]
    fn simd_dot_equals_scalar_dot() {
        for n in [0, 1, 15, 16, 31, 32, 33, 63, 64, 65, 100, 512, 1037] {
            let a: Vec<i8> = lcg(1, n).iter().map(|v| (v * 254.0) as i8).collect();
            let b: Vec<i8> = lcg(2, n).iter().map(|v| (v * 254.0) as i8).collect();
            assert_eq!(dot_i8(&a, &b), dot_i8_scalar(&a, &b), "n = {n}");
        }
        // Extremes: every product 127·127 or −127·127.
        let a = vec![127i8; 4096];
        let b = vec![-127i8; 4096];
        assert_eq!(dot_i8(&a, &b), -127 * 127 * 4096);
    }

    /// The bound holds for every pair: the f32 rescoring score lies within `â ± e`, also for
    /// vectors with one dominant component (coarse scale) and for zero vectors.
    #[test]
    fn the_bound_contains_the_f32_score() {
        let dim = 77;
        let mut rows = lcg(3, 300 * dim);
        rows[5 * dim + 3] = 40.0; // one dominant component
        rows[7 * dim..8 * dim].fill(0.0);
        let mut codes = Int8Codes::default();
        codes.extend(dim, &rows);
        for qs in 0..20 {
            let q = lcg(100 + qs, dim);
            let qc = QueryCode::new(&q);
            for (r, x) in rows.chunks(dim).enumerate() {
                let (a, e) = qc.estimate(codes.row(dim, r), codes.meta(r));
                let exact = dot_f32(&q, x);
                assert!(
                    (exact - a).abs() <= e,
                    "row {r}: f32 {exact}, estimate {a} ± {e}"
                );
            }
        }
    }
}
