//! The softmax passes of the host attention ([`super::attention_cpu`]), written with `pulp`'s
//! vector operations so that each step is one instruction on the host's widest f32 SIMD.
//!
//! Every exponential is a power of two: `exp(scale·(v − m)) = 2^t` with `t = (v − m)·a`,
//! `a = scale·log₂e` (`m` the row's or the column's maximum, as PyTorch subtracts it first).
//! `v − m` is exact for the terms near the maximum (Sterbenz), and rounding `t` costs a
//! relative `|t|·2⁻²⁴·ln 2` per term, so the terms that carry the sum are the most accurate.
//! [`exp2`] splits `t = k + f` (`k` the nearest integer, `|f| ≤ ½`) and returns `2^k·P(f)` with
//! a degree-5 polynomial fitted for relative error on `[−½, ½]`
//! (`tools/reference/softmax/fit_exp2.py`).
//!
//! A scalar `a * b + c` is never fused by Rust, and the exponential written with scalars
//! ([`super::attention_cpu::exp_f32`], Cephes' `expf` with its two-constant range reduction)
//! takes about twice the vector operations per register.

use pulp::Simd;

/// `P(f) = 1 + f·(C1 + f·(C2 + f·(C3 + f·(C4 + f·C5))))` ≈ `2^f` on `[−½, ½]`, relative error
/// 9.3e-8 in exact arithmetic (1.9e-7 in f32 Horner steps).
// Fitted, not ln 2 (0.693_147_2 in f32): the relative-error fit moves it by two ulp.
#[allow(clippy::approx_constant)]
const C1: f32 = 0.693_147;
const C2: f32 = 0.240_222_42;
const C3: f32 = 0.055_507_336;
const C4: f32 = 0.009_671_464;
const C5: f32 = 0.001_326_456_3;
/// `1.5·2²³`: adding it rounds a float of magnitude below 2²² to an integer, which then sits in
/// the low mantissa bits of the sum.
const MAGIC: f32 = 12_582_912.0;
/// Exponents are clamped to `[T_MIN, T_MAX]`: `2^T_MIN·P(−½)` is still a normal float
/// (≈ 1.7e-38, negligible next to a softmax denominator ≥ 1; subnormals are slow on x86), and
/// nothing above `T_MAX` is representable.
const T_MIN: f32 = -125.0;
const T_MAX: f32 = 127.0;

/// `2^t` for every lane: relative error ≤ 2.5e-7 for `t ∈ [−125, 127]`; below, `2^−125`
/// (≈ 2.4e-38, where the exact value would be smaller or 0); NaN stays NaN.
#[inline(always)]
pub(crate) fn exp2<S: Simd>(simd: S, t: S::f32s) -> S::f32s {
    let sp = |v: f32| simd.splat_f32s(v);
    // x86 `max`/`min` return their second operand when either is NaN: `t` goes second.
    let t = simd.min_f32s(sp(T_MAX), simd.max_f32s(sp(T_MIN), t));
    let shifted = simd.add_f32s(t, sp(MAGIC));
    let k = simd.sub_f32s(shifted, sp(MAGIC));
    // Exact: t and k differ by at most ½ and (for k ≠ 0) lie within a factor 2 (Sterbenz).
    let f = simd.sub_f32s(t, k);
    let mut p = sp(C5);
    p = simd.mul_add_f32s(p, f, sp(C4));
    p = simd.mul_add_f32s(p, f, sp(C3));
    p = simd.mul_add_f32s(p, f, sp(C2));
    p = simd.mul_add_f32s(p, f, sp(C1));
    let p = simd.mul_add_f32s(p, f, sp(1.0));
    // bits(MAGIC + k) = bits(MAGIC) + k; shifted left by 23, MAGIC's own bits leave the word
    // and `k` lands in the exponent field, which the bias 127 completes to 2^k.
    let bits = simd.transmute_u32s_f32s(shifted);
    let two_k = simd.add_u32s(
        simd.wrapping_dyn_shl_u32s(bits, simd.splat_u32s(23)),
        simd.splat_u32s(127 << 23),
    );
    simd.mul_f32s(p, simd.transmute_f32s_u32s(two_k))
}

/// A function of one register, applied lane-wise by [`map_lanes`].
pub(crate) trait LaneFn {
    fn apply<S: Simd>(simd: S, x: S::f32s) -> S::f32s;
}

struct MapLanes<'a, F>(&'a mut [f32], std::marker::PhantomData<F>);

impl<F: LaneFn> pulp::WithSimd for MapLanes<'_, F> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let (body, tail) = S::as_mut_simd_f32s(self.0);
        for v in body {
            *v = F::apply(simd, *v);
        }
        let y = F::apply(simd, simd.partial_load_f32s(tail));
        simd.partial_store_f32s(tail, y);
    }
}

/// In place `x ← F(x)` for every value, the tail through a partial load and store so it takes
/// the same path.
pub(crate) fn map_lanes<F: LaneFn>(x: &mut [f32]) {
    pulp::Arch::new().dispatch(MapLanes::<F>(x, std::marker::PhantomData));
}

/// `2^((v − m)·a)` for every lane of `v`.
#[inline(always)]
fn exp_shifted<S: Simd>(simd: S, v: S::f32s, m: S::f32s, a: S::f32s) -> S::f32s {
    exp2(simd, simd.mul_f32s(simd.sub_f32s(v, m), a))
}

/// The maximum of `row` (−∞ when empty), in four registers of partial maxima.
#[inline(always)]
fn row_max<S: Simd>(simd: S, row: &[f32]) -> f32 {
    let (body, tail) = S::as_simd_f32s(row);
    let mut m = [simd.splat_f32s(f32::NEG_INFINITY); 4];
    let mut quads = body.chunks_exact(4);
    for q in &mut quads {
        for t in 0..4 {
            m[t] = simd.max_f32s(m[t], q[t]);
        }
    }
    for &v in quads.remainder() {
        m[0] = simd.max_f32s(m[0], v);
    }
    let m = simd.max_f32s(simd.max_f32s(m[0], m[1]), simd.max_f32s(m[2], m[3]));
    tail.iter().copied().fold(simd.reduce_max_f32s(m), f32::max)
}

/// In place `row ← 2^((row − m)·a)`; returns the sum (two registers of partial sums; the tail
/// goes through a partial load and store so it takes the same path).
#[inline(always)]
fn exp2_row<S: Simd>(simd: S, row: &mut [f32], m: f32, a: f32) -> f32 {
    let (body, tail) = S::as_mut_simd_f32s(row);
    let (m, a) = (simd.splat_f32s(m), simd.splat_f32s(a));
    let mut acc = [simd.splat_f32s(0.0); 2];
    let mut pairs = body.chunks_exact_mut(2);
    for p in &mut pairs {
        for t in 0..2 {
            p[t] = exp_shifted(simd, p[t], m, a);
            acc[t] = simd.add_f32s(acc[t], p[t]);
        }
    }
    for v in pairs.into_remainder() {
        *v = exp_shifted(simd, *v, m, a);
        acc[0] = simd.add_f32s(acc[0], *v);
    }
    let mut sum = simd.reduce_sum_f32s(simd.add_f32s(acc[0], acc[1]));
    if !tail.is_empty() {
        let e = exp_shifted(simd, simd.partial_load_f32s(tail), m, a);
        simd.partial_store_f32s(tail, e);
        sum += tail.iter().sum::<f32>();
    }
    sum
}

struct SoftmaxRows<'a> {
    s: &'a mut [f32],
    cols: usize,
    scale: f32,
}

impl pulp::WithSimd for SoftmaxRows<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> Vec<f32> {
        let a = self.scale * std::f32::consts::LOG2_E;
        let mut sums = Vec::with_capacity(self.s.len() / self.cols);
        for row in self.s.chunks_mut(self.cols) {
            let max = row_max(simd, row);
            sums.push(exp2_row(simd, row, max, a));
        }
        sums
    }
}

/// In place, each row `r` of the row-major `rows × cols` matrix `s` becomes
/// `exp(scale·(r − max r))` (`scale > 0`); returns the row sums.
pub(crate) fn exp_rows(s: &mut [f32], cols: usize, scale: f32) -> Vec<f32> {
    pulp::Arch::new().dispatch(SoftmaxRows { s, cols, scale })
}

struct RowColumnMax<'a> {
    s: &'a [f32],
    cols: usize,
    ld: usize,
}

impl pulp::WithSimd for RowColumnMax<'_> {
    type Output = (Vec<f32>, Vec<f32>);
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> (Vec<f32>, Vec<f32>) {
        let cols = self.cols;
        let mut col = vec![f32::NEG_INFINITY; cols];
        let mut rows = Vec::with_capacity(self.s.len().div_ceil(self.ld));
        for row in self.s.chunks(self.ld) {
            let (body, tail) = S::as_simd_f32s(&row[..cols]);
            let (cbody, ctail) = S::as_mut_simd_f32s(&mut col);
            // One register of partial maxima: `max` has a latency of one cycle, and an array
            // indexed by the column's parity would live on the stack.
            let mut m = simd.splat_f32s(f32::NEG_INFINITY);
            for (&v, c) in body.iter().zip(cbody.iter_mut()) {
                *c = simd.max_f32s(*c, v);
                m = simd.max_f32s(m, v);
            }
            let mut rmax = simd.reduce_max_f32s(m);
            for (&v, c) in tail.iter().zip(ctail.iter_mut()) {
                *c = c.max(v);
                rmax = rmax.max(v);
            }
            rows.push(rmax);
        }
        (rows, col)
    }
}

/// The row maxima and the column maxima of the row-major `rows × cols` block `s` (row stride
/// `ld ≥ cols`), in one read.
pub(crate) fn row_and_column_max(s: &[f32], cols: usize, ld: usize) -> (Vec<f32>, Vec<f32>) {
    debug_assert!(ld >= cols && s.len().is_multiple_of(ld));
    pulp::Arch::new().dispatch(RowColumnMax { s, cols, ld })
}

struct ExpRowsAndColumns<'a> {
    s: &'a mut [f32],
    e: &'a mut [f32],
    ld: usize,
    row_max: &'a [f32],
    col_max: &'a [f32],
    scale: f32,
    col_sum: &'a mut [f32],
}

impl pulp::WithSimd for ExpRowsAndColumns<'_> {
    type Output = Vec<f32>;
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> Vec<f32> {
        let cols = self.col_max.len();
        let la = simd.splat_f32s(self.scale * std::f32::consts::LOG2_E);
        let (mc_body, mc_tail) = S::as_simd_f32s(self.col_max);
        let mut row_sums = Vec::with_capacity(self.row_max.len());
        for ((srow, erow), &rm) in self
            .s
            .chunks_mut(self.ld)
            .zip(self.e.chunks_mut(self.ld))
            .zip(self.row_max)
        {
            let mr = simd.splat_f32s(rm);
            let (s_body, s_tail) = S::as_mut_simd_f32s(&mut srow[..cols]);
            let (e_body, e_tail) = S::as_mut_simd_f32s(&mut erow[..cols]);
            let (z_body, z_tail) = S::as_mut_simd_f32s(self.col_sum);
            let mut acc = simd.splat_f32s(0.0);
            for (((v, e), z), &mc) in s_body
                .iter_mut()
                .zip(e_body.iter_mut())
                .zip(z_body.iter_mut())
                .zip(mc_body)
            {
                let ec = exp_shifted(simd, *v, mc, la);
                *e = ec;
                *z = simd.add_f32s(*z, ec);
                *v = exp_shifted(simd, *v, mr, la);
                acc = simd.add_f32s(acc, *v);
            }
            let mut sum = simd.reduce_sum_f32s(acc);
            if !s_tail.is_empty() {
                let v = simd.partial_load_f32s(s_tail);
                let ec = exp_shifted(simd, v, simd.partial_load_f32s(mc_tail), la);
                simd.partial_store_f32s(e_tail, ec);
                for (z, &x) in z_tail.iter_mut().zip(e_tail.iter()) {
                    *z += x;
                }
                simd.partial_store_f32s(s_tail, exp_shifted(simd, v, mr, la));
                sum += s_tail.iter().sum::<f32>();
            }
            row_sums.push(sum);
        }
        row_sums
    }
}

/// For the row-major `rows × cols` block `s` with the given row and column maxima, in one read:
/// `e[i][j] = exp(scale·(s[i][j] − col_max[j]))`, added into `col_sum[j]`, and in place
/// `s[i][j] ← exp(scale·(s[i][j] − row_max[i]))`; returns the row sums of the latter
/// (`scale > 0`). `s` and `e` have the row stride `ld ≥ cols`.
pub(crate) fn exp_rows_and_columns(
    (s, e, ld): (&mut [f32], &mut [f32], usize),
    row_max: &[f32],
    col_max: &[f32],
    scale: f32,
    col_sum: &mut [f32],
) -> Vec<f32> {
    debug_assert_eq!(s.len(), row_max.len() * ld);
    debug_assert!(ld >= col_max.len());
    debug_assert_eq!(e.len(), s.len());
    debug_assert_eq!(col_sum.len(), col_max.len());
    pulp::Arch::new().dispatch(ExpRowsAndColumns {
        s,
        e,
        ld,
        row_max,
        col_max,
        scale,
        col_sum,
    })
}

struct ExpSums<'a> {
    s: &'a [f32],
    row_max: &'a [f32],
    col_max: &'a [f32],
}

impl pulp::WithSimd for ExpSums<'_> {
    type Output = (Vec<f32>, Vec<f32>);
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> (Vec<f32>, Vec<f32>) {
        let cols = self.col_max.len();
        let la = simd.splat_f32s(std::f32::consts::LOG2_E);
        let (mc_body, mc_tail) = S::as_simd_f32s(self.col_max);
        let mut col_sum = vec![0.0f32; cols];
        let mut row_sums = Vec::with_capacity(self.row_max.len());
        for (row, &rm) in self.s.chunks(cols).zip(self.row_max) {
            let mr = simd.splat_f32s(rm);
            let (body, tail) = S::as_simd_f32s(row);
            let (z_body, z_tail) = S::as_mut_simd_f32s(&mut col_sum);
            let mut acc = simd.splat_f32s(0.0);
            for ((&v, z), &mc) in body.iter().zip(z_body.iter_mut()).zip(mc_body) {
                *z = simd.add_f32s(*z, exp_shifted(simd, v, mc, la));
                acc = simd.add_f32s(acc, exp_shifted(simd, v, mr, la));
            }
            let mut sum = simd.reduce_sum_f32s(acc);
            if !tail.is_empty() {
                // Stored to the stack so that the padding lanes (exp of −max, not 0) are not summed.
                let mut buf = [0.0f32; 16];
                let buf = &mut buf[..tail.len()];
                let v = simd.partial_load_f32s(tail);
                let ec = exp_shifted(simd, v, simd.partial_load_f32s(mc_tail), la);
                simd.partial_store_f32s(buf, ec);
                for (z, &x) in z_tail.iter_mut().zip(buf.iter()) {
                    *z += x;
                }
                simd.partial_store_f32s(buf, exp_shifted(simd, v, mr, la));
                sum += buf.iter().sum::<f32>();
            }
            row_sums.push(sum);
        }
        (row_sums, col_sum)
    }
}

/// For the row-major `rows × cols` block `s` with the given row and column maxima, in one read
/// and without writing: the row sums `Σⱼ exp(s[i][j] − row_max[i])` and the column sums
/// `Σᵢ exp(s[i][j] − col_max[j])`.
pub(crate) fn exp_sums(s: &[f32], row_max: &[f32], col_max: &[f32]) -> (Vec<f32>, Vec<f32>) {
    debug_assert_eq!(s.len(), row_max.len() * col_max.len());
    pulp::Arch::new().dispatch(ExpSums {
        s,
        row_max,
        col_max,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Exp2;

    impl LaneFn for Exp2 {
        #[inline(always)]
        fn apply<S: Simd>(simd: S, x: S::f32s) -> S::f32s {
            exp2(simd, x)
        }
    }

    fn exp2_all(t: &[f32]) -> Vec<f32> {
        let mut v = t.to_vec();
        map_lanes::<Exp2>(&mut v);
        v
    }

    /// Against libm's `2^t` over the clamped range, the clamping, and NaN.
    #[test]
    fn exp2_is_within_its_bound_and_clamps() {
        let t: Vec<f32> = (0..=500_001)
            .map(|i| (-125.0 + 252.0 * i as f32 / 500_001.0).min(127.0))
            .collect();
        let got = exp2_all(&t);
        let worst = t
            .iter()
            .zip(&got)
            .map(|(&t, &g)| (f64::from(g) / f64::from(t).exp2() - 1.0).abs())
            .fold(0.0f64, f64::max);
        assert!(worst < 2.5e-7, "max relative error {worst:e}");
        let edge = exp2_all(&[-200.0, f32::NEG_INFINITY, 0.0, 1.0, -1.0, 200.0, f32::NAN]);
        let floor = 2f32.powi(-125);
        assert_eq!(&edge[..5], &[floor, floor, 1.0, 2.0, 0.5]);
        assert!((f64::from(edge[5]) / 127f64.exp2() - 1.0).abs() < 2.5e-7);
        assert!(edge[6].is_nan());
    }

    fn pseudo(len: usize, seed: u64) -> Vec<f32> {
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                ((x >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 40.0
            })
            .collect()
    }

    /// Relative error of a term `e^x`: [`exp2`]'s 2.5e-7 plus three roundings of `t = (v − m)·a`
    /// (the difference, `a = scale·log₂e` and the product), each a relative 2⁻²⁴ of `t`, i.e.
    /// `|t|·2⁻²⁴·ln 2 = |x|·2⁻²⁴` of the result.
    fn close(got: f32, want: f64) -> bool {
        let x = want.ln().abs();
        (f64::from(got) - want).abs() <= (2.5e-7 + 3.0 * x * 2f64.powi(-24)) * want
    }

    fn close_sum(got: f32, want: f64) -> bool {
        (f64::from(got) - want).abs() <= 1e-6 * want
    }

    /// Row and column softmax terms against the definition in f64, with a column count that
    /// leaves a tail after the SIMD registers and values spread over ±20 (terms down to e^-40).
    #[test]
    fn row_and_column_passes_equal_the_definition() {
        let (rows, cols) = (7usize, 45usize);
        let s0 = pseudo(rows * cols, 3);
        let at = |i: usize, j: usize| f64::from(s0[i * cols + j]);
        let scale = 0.37f32;

        let mut s = s0.clone();
        let sums = exp_rows(&mut s, cols, scale);
        for i in 0..rows {
            let max = (0..cols)
                .map(|j| at(i, j))
                .fold(f64::NEG_INFINITY, f64::max);
            let want: Vec<f64> = (0..cols)
                .map(|j| (f64::from(scale) * (at(i, j) - max)).exp())
                .collect();
            for j in 0..cols {
                assert!(
                    close(s[i * cols + j], want[j]),
                    "row {i} col {j}: {} vs {}",
                    s[i * cols + j],
                    want[j]
                );
            }
            assert!(close_sum(sums[i], want.iter().sum()), "row sum {i}");
        }

        // The strided passes on a copy whose padding (row stride `ld > cols`) holds a value
        // that would be every maximum if it were read, and must come out unchanged.
        let ld = cols + 3;
        const PAD: f32 = 1e30;
        let mut padded = vec![PAD; rows * ld];
        for i in 0..rows {
            padded[i * ld..i * ld + cols].copy_from_slice(&s0[i * cols..(i + 1) * cols]);
        }
        let (rmax, cmax) = row_and_column_max(&padded, cols, ld);
        for i in 0..rows {
            let want = (0..cols)
                .map(|j| s0[i * cols + j])
                .fold(f32::NEG_INFINITY, f32::max);
            assert_eq!(rmax[i], want);
        }
        for j in 0..cols {
            let want = (0..rows)
                .map(|i| s0[i * cols + j])
                .fold(f32::NEG_INFINITY, f32::max);
            assert_eq!(cmax[j], want);
        }
        let (srow, scol) = exp_sums(&s0, &rmax, &cmax);
        for i in 0..rows {
            let want: f64 = (0..cols)
                .map(|j| (at(i, j) - f64::from(rmax[i])).exp())
                .sum();
            assert!(close_sum(srow[i], want), "exp_sums row {i}");
        }
        for j in 0..cols {
            let want: f64 = (0..rows)
                .map(|i| (at(i, j) - f64::from(cmax[j])).exp())
                .sum();
            assert!(close_sum(scol[j], want), "exp_sums col {j}");
        }
        let mut s = padded;
        let mut e = vec![PAD; rows * ld];
        let mut zsum = vec![1.0f32; cols];
        let row_sums = exp_rows_and_columns((&mut s, &mut e, ld), &rmax, &cmax, scale, &mut zsum);
        for i in 0..rows {
            assert!(s[i * ld + cols..(i + 1) * ld].iter().all(|&v| v == PAD));
            assert!(e[i * ld + cols..(i + 1) * ld].iter().all(|&v| v == PAD));
        }
        // Back to the dense layout for the checks below.
        let dense =
            |x: &[f32]| -> Vec<f32> { x.chunks(ld).flat_map(|r| r[..cols].to_vec()).collect() };
        let (s, e) = (dense(&s), dense(&e));
        for j in 0..cols {
            let mut z = 1.0f64;
            for i in 0..rows {
                let want = (f64::from(scale) * (at(i, j) - f64::from(cmax[j]))).exp();
                assert!(close(e[i * cols + j], want), "col term {i} {j}");
                z += want;
            }
            assert!(close_sum(zsum[j], z), "col sum {j}");
        }
        for i in 0..rows {
            let mut z = 0.0f64;
            for j in 0..cols {
                let want = (f64::from(scale) * (at(i, j) - f64::from(rmax[i]))).exp();
                assert!(close(s[i * cols + j], want), "row term {i} {j}");
                z += want;
            }
            assert!(close_sum(row_sums[i], z), "row sum {i}");
        }
    }
}
