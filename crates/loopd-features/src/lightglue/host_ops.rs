//! Row-wise pieces of LightGlue's blocks on the host (burn's CPU device), on row-major
//! `[n, d]` slices: the rotary encoding in place, layer norm and the exact GELU.
//! They let a whole block run with one download and one upload; the math is the one stated
//! in `layers.rs`.

use rayon::prelude::*;

use pulp::Simd;

use super::layers::Arch;
use super::softmax_cpu::{LaneFn, exp2, map_lanes};

/// In place, the rotary encoding of the queries and keys of a row-major `[n, 3·256]` matrix
/// `[q | k | v]` (heads of 64 side by side) whose query and key heads are in the **split
/// layout** ([`super::layers::split_rotary_pairs`]): head dimensions `2p` and `2p + 1` of the
/// reference stored at `p` and `32 + p`. With `lo`, `hi` a head's two halves and `c`, `s` the
/// row's 32 frequencies' cosines and sines (`[n, 32]` each), the reference's
/// `t·cos + rotate_half(t)·sin` (`rotate_half(t)₂ₚ = −t₂ₚ₊₁`, `rotate_half(t)₂ₚ₊₁ = t₂ₚ`, the
/// encoding equal at `2p` and `2p + 1`) is `lo' = lo·c − hi·s`, `hi' = hi·c + lo·s`: whole
/// registers, no lane shuffles. Rows in parallel; the values stay where the attention reads
/// them.
pub(crate) fn rotate_qk(qkv: &mut [f32], (cos, sin): (&[f32], &[f32]), arch: Arch) {
    let half = arch.head_dim() / 2;
    qkv.par_chunks_mut(16 * 3 * arch.dim)
        .zip(cos.par_chunks(16 * half).zip(sin.par_chunks(16 * half)))
        .for_each(|(rows, (c, s))| {
            pulp::Arch::new().dispatch(RotateRows {
                rows,
                cos: c,
                sin: s,
                arch,
            });
        });
}

struct RotateRows<'a> {
    rows: &'a mut [f32],
    cos: &'a [f32],
    sin: &'a [f32],
    arch: Arch,
}

impl pulp::WithSimd for RotateRows<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let (dim, hd) = (self.arch.dim, self.arch.head_dim());
        let half = hd / 2;
        let rows = self.rows.chunks_exact_mut(3 * dim);
        for (row, (c, s)) in rows.zip(self.cos.chunks_exact(half).zip(self.sin.chunks_exact(half)))
        {
            for t in row[..2 * dim].chunks_exact_mut(hd) {
                let (lo, hi) = t.split_at_mut(half);
                let (lo_v, lo_t) = S::as_mut_simd_f32s(lo);
                let (hi_v, hi_t) = S::as_mut_simd_f32s(hi);
                let (c_v, c_t) = S::as_simd_f32s(c);
                let (s_v, s_t) = S::as_simd_f32s(s);
                for (((l, h), &cv), &sv) in lo_v.iter_mut().zip(hi_v).zip(c_v).zip(s_v) {
                    let (a, b) = (*l, *h);
                    *l = simd.sub_f32s(simd.mul_f32s(a, cv), simd.mul_f32s(b, sv));
                    *h = simd.add_f32s(simd.mul_f32s(b, cv), simd.mul_f32s(a, sv));
                }
                for (((l, h), &cv), &sv) in lo_t.iter_mut().zip(hi_t).zip(c_t).zip(s_t) {
                    let (a, b) = (*l, *h);
                    *l = a * cv - b * sv;
                    *h = b * cv + a * sv;
                }
            }
        }
    }
}

/// In place per row of `d` values: `y = (x − mean) / sqrt(var + 1e-5) · γ + β`, biased
/// variance (PyTorch's `LayerNorm`), followed by the exact GELU `y·Φ(y)`. Rows in parallel;
/// each block of rows in `pulp`'s vector operations ([`norm_row`], [`gelu_simd`]).
pub(crate) fn layer_norm_gelu(x: &mut [f32], gamma: &[f32], beta: &[f32]) {
    let d = gamma.len();
    x.par_chunks_mut(d * 16).for_each(|rows| {
        pulp::Arch::new().dispatch(NormRows {
            rows,
            gamma,
            beta,
            eps: 1e-5,
            gelu: true,
        });
    });
}

/// `(x − mean) / sqrt(var + eps) · γ + β` per row of `x` `[n, C]` (`C = γ.len()`), biased
/// variance as PyTorch's `LayerNorm`; rows in parallel, each in `pulp`'s vector operations.
pub fn layer_norm(x: &[f32], gamma: &[f32], beta: &[f32], eps: f32) -> Vec<f32> {
    let d = gamma.len();
    let mut y = x.to_vec();
    y.par_chunks_mut(d * 16).for_each(|rows| {
        pulp::Arch::new().dispatch(NormRows {
            rows,
            gamma,
            beta,
            eps,
            gelu: false,
        });
    });
    y
}

struct NormRows<'a> {
    rows: &'a mut [f32],
    gamma: &'a [f32],
    beta: &'a [f32],
    eps: f32,
    gelu: bool,
}

impl pulp::WithSimd for NormRows<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        for row in self.rows.chunks_mut(self.gamma.len()) {
            norm_row(simd, row, self.gamma, self.beta, self.eps, self.gelu);
        }
    }
}

/// Sum of `v` in four registers of partial sums (a scalar running sum is one dependent
/// addition per value: 3–4 cycles each).
#[inline(always)]
fn sum_simd<S: Simd>(
    simd: S,
    v: &[f32],
    f: impl Fn(S::f32s) -> S::f32s,
    g: impl Fn(f32) -> f32,
) -> f32 {
    let (body, tail) = S::as_simd_f32s(v);
    let mut acc = [simd.splat_f32s(0.0); 4];
    let mut quads = body.chunks_exact(4);
    for q in &mut quads {
        for t in 0..4 {
            acc[t] = simd.add_f32s(acc[t], f(q[t]));
        }
    }
    for &x in quads.remainder() {
        acc[0] = simd.add_f32s(acc[0], f(x));
    }
    let acc = simd.add_f32s(simd.add_f32s(acc[0], acc[1]), simd.add_f32s(acc[2], acc[3]));
    simd.reduce_sum_f32s(acc) + tail.iter().map(|&x| g(x)).sum::<f32>()
}

/// One row of [`NormRows`]: mean, then the biased variance around it (two passes, as
/// PyTorch's CPU kernel), then `(x − mean)·inv·γ + β` and optionally the GELU.
#[inline(always)]
fn norm_row<S: Simd>(simd: S, row: &mut [f32], gamma: &[f32], beta: &[f32], eps: f32, gelu: bool) {
    let d = row.len() as f32;
    let mean = sum_simd(simd, row, |v| v, |v| v) / d;
    let m = simd.splat_f32s(mean);
    let var = sum_simd(
        simd,
        row,
        |v| {
            let c = simd.sub_f32s(v, m);
            simd.mul_f32s(c, c)
        },
        |v| (v - mean) * (v - mean),
    ) / d;
    let inv = 1.0 / (var + eps).sqrt();
    let iv = simd.splat_f32s(inv);
    let (body, tail) = S::as_mut_simd_f32s(row);
    let (g_body, g_tail) = S::as_simd_f32s(gamma);
    let (b_body, b_tail) = S::as_simd_f32s(beta);
    for ((v, &g), &b) in body.iter_mut().zip(g_body).zip(b_body) {
        let y = simd.mul_add_f32s(simd.mul_f32s(simd.sub_f32s(*v, m), iv), g, b);
        *v = if gelu { gelu_simd(simd, y) } else { y };
    }
    if !tail.is_empty() {
        // The same path through partial loads; the padding lanes are never stored.
        let (g, b) = (
            simd.partial_load_f32s(g_tail),
            simd.partial_load_f32s(b_tail),
        );
        let v = simd.partial_load_f32s(tail);
        let y = simd.mul_add_f32s(simd.mul_f32s(simd.sub_f32s(v, m), iv), g, b);
        simd.partial_store_f32s(tail, if gelu { gelu_simd(simd, y) } else { y });
    }
}

/// In place, the exact GELU `x·Φ(x) = x/2·(1 + erf(x/√2))` of every value, in parallel blocks,
/// each in `pulp`'s vector operations.
pub fn gelu(x: &mut [f32]) {
    x.par_chunks_mut(4096).for_each(map_lanes::<GeluFn>);
}

struct GeluFn;

impl LaneFn for GeluFn {
    #[inline(always)]
    fn apply<S: Simd>(simd: S, x: S::f32s) -> S::f32s {
        gelu_simd(simd, x)
    }
}

/// `x/2·(1 + erf(x/√2))` on a register.
#[inline(always)]
fn gelu_simd<S: Simd>(simd: S, x: S::f32s) -> S::f32s {
    let e = erf_simd(
        simd,
        simd.mul_f32s(x, simd.splat_f32s(std::f32::consts::FRAC_1_SQRT_2)),
    );
    simd.mul_f32s(
        simd.mul_f32s(simd.splat_f32s(0.5), x),
        simd.add_f32s(simd.splat_f32s(1.0), e),
    )
}

/// `erf` on a register as PyTorch's vectorised CPU kernel computes it (Abramowitz & Stegun
/// 7.1.26: `erf(x) = sign(x)·(1 − t·P(t)·e^{−x²})`, `t = 1 / (1 + 0.3275911·|x|)`; absolute
/// error ≤ 1.5e-7), in fused multiply–adds, `e^{−x²}` by [`exp2`] of `−x²·log₂e`, the sign
/// copied from `x` by its bit.
#[inline(always)]
pub(crate) fn erf_simd<S: Simd>(simd: S, x: S::f32s) -> S::f32s {
    let sp = |v: f32| simd.splat_f32s(v);
    let bits = simd.transmute_u32s_f32s(x);
    let sign = simd.and_u32s(bits, simd.splat_u32s(0x8000_0000));
    let a = simd.transmute_f32s_u32s(simd.and_u32s(bits, simd.splat_u32s(0x7fff_ffff)));
    let t = simd.div_f32s(sp(1.0), simd.mul_add_f32s(a, sp(0.327_591_1), sp(1.0)));
    let mut p = sp(1.061_405_4);
    p = simd.mul_add_f32s(p, t, sp(-1.453_152));
    p = simd.mul_add_f32s(p, t, sp(1.421_413_8));
    p = simd.mul_add_f32s(p, t, sp(-0.284_496_72));
    p = simd.mul_add_f32s(p, t, sp(0.254_829_6));
    let p = simd.mul_f32s(p, t);
    let e = exp2(
        simd,
        simd.mul_f32s(simd.mul_f32s(a, a), sp(-std::f32::consts::LOG2_E)),
    );
    let y = simd.negate_mul_add_f32s(p, e, sp(1.0));
    simd.transmute_f32s_u32s(simd.or_u32s(simd.transmute_u32s_f32s(y), sign))
}

#[cfg(test)]
mod tests {
    use super::*;

    const DIM: usize = Arch::DISK.dim;
    const HEADS: usize = Arch::DISK.heads;
    const HEAD_DIM: usize = Arch::DISK.head_dim();

    struct ErfFn;

    impl LaneFn for ErfFn {
        #[inline(always)]
        fn apply<S: Simd>(simd: S, x: S::f32s) -> S::f32s {
            erf_simd(simd, x)
        }
    }

    /// The vector erf against the series: A&S 7.1.26's published bound (1.5e-7) plus the f32
    /// rounding of `1 − t·P(t)·e^{−x²}` (≤ 5 ulp of 1), plus exp2's 2.5e-7 relative error on
    /// `t·P(t)·e^{−x²}` (≤ 0.26); −0 keeps its sign.
    #[test]
    fn vector_erf_is_within_the_published_bound() {
        let mut x: Vec<f32> = (-4000..=4000).map(|i| i as f32 / 1000.0).collect();
        x.push(-0.0);
        let mut y = x.clone();
        map_lanes::<ErfFn>(&mut y);
        for (&x, &y) in x.iter().zip(&y) {
            let err = (f64::from(y) - libm_erf(f64::from(x))).abs();
            assert!(err < 6e-7 + 0.26 * 2.5e-7, "erf({x}): error {err:e}");
        }
        let at_neg_zero = y[y.len() - 1];
        assert!(
            at_neg_zero.is_sign_negative() && at_neg_zero.abs() < 1e-6,
            "{at_neg_zero}"
        );
    }

    /// LayerNorm + GELU and plain LayerNorm against the definition in f64, on rows whose length
    /// leaves a tail after the SIMD registers, with an offset that a one-pass variance would
    /// lose precision on.
    #[test]
    fn layer_norm_and_gelu_follow_the_definition() {
        let (n, d) = (5usize, 45usize);
        let x: Vec<f32> = (0..n * d)
            .map(|i| 100.0 + ((i * 37) % 23) as f32 * 0.25 - 2.0)
            .collect();
        let gamma: Vec<f32> = (0..d).map(|j| 0.5 + j as f32 * 0.01).collect();
        let beta: Vec<f32> = (0..d).map(|j| j as f32 * 0.02 - 0.3).collect();
        let plain = layer_norm(&x, &gamma, &beta, 1e-6);
        let mut fused = x.clone();
        layer_norm_gelu(&mut fused, &gamma, &beta);
        let mut g = plain.clone();
        gelu(&mut g);
        for i in 0..n {
            let row: Vec<f64> = x[i * d..(i + 1) * d]
                .iter()
                .map(|&v| f64::from(v))
                .collect();
            let mean = row.iter().sum::<f64>() / d as f64;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / d as f64;
            for j in 0..d {
                let z = (row[j] - mean) / var.sqrt();
                let norm = |eps: f64| {
                    (row[j] - mean) / (var + eps).sqrt() * f64::from(gamma[j]) + f64::from(beta[j])
                };
                let gelu_of = |y: f64| 0.5 * y * (1.0 + libm_erf(y / 2f64.sqrt()));
                let k = i * d + j;
                assert!(
                    (f64::from(plain[k]) - norm(1e-6)).abs() < 2e-5 * (1.0 + z.abs()),
                    "norm {k}"
                );
                assert!(
                    (f64::from(fused[k]) - gelu_of(norm(1e-5))).abs() < 3e-5 * (1.0 + z.abs()),
                    "fused {k}"
                );
                assert!(
                    (f64::from(g[k]) - gelu_of(f64::from(plain[k]))).abs() < 1e-6 * (1.0 + z.abs()),
                    "gelu {k}"
                );
            }
        }
    }

    /// `erf` from its Taylor series (|x| ≤ 4 converges in f64 with enough terms).
    fn libm_erf(x: f64) -> f64 {
        let (mut term, mut sum) = (x, x);
        for k in 1..200 {
            term *= -x * x / k as f64;
            sum += term / (2 * k + 1) as f64;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    }

    /// The split-layout rotation against the reference's interleaved definition: rows whose
    /// query and key heads are permuted by `split_rotary_pairs`' map, rotated, equal the
    /// reference's rotation of the unpermuted rows, permuted; the values are untouched; and the
    /// query–key dot products per head (all the attention reads) are the reference's.
    #[test]
    fn rotary_encoding_of_queries_and_keys_follows_the_definition() {
        use super::super::layers::split_rotary_column;
        let n = 19; // one parallel block of 16 rows and a partial one
        let x: Vec<f32> = (0..n * 3 * DIM).map(|i| (i % 17) as f32 - 8.0).collect();
        let freq = |i: usize, p: usize| ((i * 31 + p * 7) % 11) as f32 * 0.3;
        // The reference's encoding: each frequency's value at 2p and 2p + 1.
        let cos64 = |i: usize, d: usize| freq(i, d / 2).cos();
        let sin64 = |i: usize, d: usize| freq(i, d / 2).sin();
        let half = |f: fn(f32) -> f32| -> Vec<f32> {
            (0..n * HEAD_DIM / 2)
                .map(|k| f(freq(k / (HEAD_DIM / 2), k % (HEAD_DIM / 2))))
                .collect()
        };
        let (cos, sin) = (half(f32::cos), half(f32::sin));
        // Reference: interleaved rotation of the unpermuted rows.
        let mut want = x.clone();
        for i in 0..n {
            for part in 0..2 {
                for h in 0..HEADS {
                    for d in 0..HEAD_DIM {
                        let t = |k: usize| x[i * 3 * DIM + part * DIM + h * HEAD_DIM + k];
                        let rot = if d % 2 == 0 { -t(d + 1) } else { t(d - 1) };
                        want[i * 3 * DIM + part * DIM + h * HEAD_DIM + d] =
                            t(d) * cos64(i, d) + rot * sin64(i, d);
                    }
                }
            }
        }
        // Permute q and k columns into the split layout, rotate, and compare.
        let permute = |v: &[f32]| -> Vec<f32> {
            let mut out = v.to_vec();
            for i in 0..n {
                for col in 0..2 * DIM {
                    out[i * 3 * DIM + split_rotary_column(col, Arch::DISK)] = v[i * 3 * DIM + col];
                }
            }
            out
        };
        let mut y = permute(&x);
        rotate_qk(&mut y, (&cos, &sin), Arch::DISK);
        let want_split = permute(&want);
        for (k, (g, w)) in y.iter().zip(&want_split).enumerate() {
            assert!((g - w).abs() < 1e-5, "{k}: {g} vs {w}");
        }
        for i in 0..n {
            assert_eq!(
                &y[i * 3 * DIM + 2 * DIM..(i + 1) * 3 * DIM],
                &x[i * 3 * DIM + 2 * DIM..(i + 1) * 3 * DIM],
                "values are not encoded"
            );
        }
        let dot = |v: &[f32], i: usize, j: usize, h: usize| -> f64 {
            (0..HEAD_DIM)
                .map(|d| {
                    f64::from(v[i * 3 * DIM + h * HEAD_DIM + d])
                        * f64::from(v[j * 3 * DIM + DIM + h * HEAD_DIM + d])
                })
                .sum()
        };
        for h in 0..HEADS {
            for (i, j) in [(0, 0), (3, 17), (18, 5)] {
                let (g, w) = (dot(&y, i, j, h), dot(&want, i, j, h));
                assert!(
                    (g - w).abs() < 1e-3 * (1.0 + w.abs()),
                    "q{i}·k{j} head {h}: {g} vs {w}"
                );
            }
        }
    }
}
