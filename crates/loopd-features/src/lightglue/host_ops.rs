//! Row-wise pieces of LightGlue's blocks on the host (burn's CPU device), on row-major
//! `[n, d]` slices: head splitting with the rotary encoding, layer norm and the exact GELU.
//! They let a whole block run with one download and one upload; the math is the one stated
//! in `layers.rs`.

use rayon::prelude::*;

use super::attention_cpu::exp_f32;
use super::layers::{DIM, HEAD_DIM, HEADS};

/// Columns `[offset, offset + 256)` of the row-major `[n, stride]` matrix `x` as
/// `[heads, n, 64]`, each vector multiplied by `scale` and, with `rotary = Some((cos, sin))`
/// (`[n, 64]` each), rotated: `t·cos + rotate_half(t)·sin` with
/// `rotate_half(t)₂ᵢ = −t₂ᵢ₊₁`, `rotate_half(t)₂ᵢ₊₁ = t₂ᵢ`.
pub(crate) fn split_heads(
    x: &[f32],
    n: usize,
    stride: usize,
    offset: usize,
    scale: f32,
    rotary: Option<(&[f32], &[f32])>,
) -> Vec<f32> {
    let mut out = vec![0.0f32; HEADS * n * HEAD_DIM];
    for i in 0..n {
        let row = &x[i * stride + offset..i * stride + offset + DIM];
        for h in 0..HEADS {
            let t = &row[h * HEAD_DIM..(h + 1) * HEAD_DIM];
            let dst = &mut out[(h * n + i) * HEAD_DIM..(h * n + i + 1) * HEAD_DIM];
            match rotary {
                Some((cos, sin)) => {
                    let (c, s) = (
                        &cos[i * HEAD_DIM..][..HEAD_DIM],
                        &sin[i * HEAD_DIM..][..HEAD_DIM],
                    );
                    for p in 0..HEAD_DIM / 2 {
                        let (a, b) = (t[2 * p], t[2 * p + 1]);
                        dst[2 * p] = (a * c[2 * p] - b * s[2 * p]) * scale;
                        dst[2 * p + 1] = (b * c[2 * p + 1] + a * s[2 * p + 1]) * scale;
                    }
                }
                None => {
                    for (d, &v) in dst.iter_mut().zip(t) {
                        *d = v * scale;
                    }
                }
            }
        }
    }
    out
}

/// `[heads, n, 64]` → row-major `[n, 256]`.
pub(crate) fn merge_heads(x: &[f32], n: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; n * DIM];
    for h in 0..HEADS {
        for i in 0..n {
            out[i * DIM + h * HEAD_DIM..i * DIM + (h + 1) * HEAD_DIM]
                .copy_from_slice(&x[(h * n + i) * HEAD_DIM..(h * n + i + 1) * HEAD_DIM]);
        }
    }
    out
}

/// In place per row of `d` values: `y = (x − mean) / sqrt(var + 1e-5) · γ + β`, biased
/// variance (PyTorch's `LayerNorm`), followed by the exact GELU `y·Φ(y)`. Rows in parallel;
/// each block of rows under `pulp` dispatch so the erf vectorises.
pub(crate) fn layer_norm_gelu(x: &mut [f32], gamma: &[f32], beta: &[f32]) {
    let d = gamma.len();
    x.par_chunks_mut(d * 16).for_each(|rows| {
        pulp::Arch::new().dispatch(NormGelu { rows, gamma, beta });
    });
}

struct NormGelu<'a> {
    rows: &'a mut [f32],
    gamma: &'a [f32],
    beta: &'a [f32],
}

impl pulp::WithSimd for NormGelu<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let d = self.gamma.len();
        for row in self.rows.chunks_mut(d) {
            let mut mean = 0.0f32;
            for &v in row.iter() {
                mean += v;
            }
            mean /= d as f32;
            let mut var = 0.0f32;
            for &v in row.iter() {
                var += (v - mean) * (v - mean);
            }
            let inv = 1.0 / (var / d as f32 + 1e-5).sqrt();
            for ((v, &g), &b) in row.iter_mut().zip(self.gamma).zip(self.beta) {
                let y = (*v - mean) * inv * g + b;
                *v = 0.5 * y * (1.0 + erf(y * std::f32::consts::FRAC_1_SQRT_2));
            }
        }
    }
}

/// In place, the exact GELU `x·Φ(x) = x/2·(1 + erf(x/√2))` of every value, in parallel blocks,
/// each under `pulp` dispatch so the erf vectorises.
pub fn gelu(x: &mut [f32]) {
    x.par_chunks_mut(4096).for_each(|chunk| {
        pulp::Arch::new().dispatch(Gelu { chunk });
    });
}

struct Gelu<'a> {
    chunk: &'a mut [f32],
}

impl pulp::WithSimd for Gelu<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        for v in self.chunk.iter_mut() {
            *v = 0.5 * *v * (1.0 + erf(*v * std::f32::consts::FRAC_1_SQRT_2));
        }
    }
}

/// `erf` as PyTorch's vectorised CPU kernel computes it (Abramowitz & Stegun 7.1.26:
/// `erf(x) = sign(x)·(1 − t·P(t)·e^{−x²})`, `t = 1 / (1 + 0.3275911·|x|)`; absolute error
/// ≤ 1.5e-7).
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let a = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let p = ((((1.061_405_4 * t - 1.453_152) * t + 1.421_413_8) * t - 0.284_496_72) * t
        + 0.254_829_6)
        * t;
    (1.0 - p * exp_f32(-a * a)).copysign(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against erf's series: A&S 7.1.26's published bound (1.5e-7) plus the f32 rounding of `1 − t·P(t)·e^{−x²}` (≤ 5 ulp of 1).
    #[test]
    fn erf_is_within_the_published_bound() {
        for i in -4000..=4000 {
            let x = i as f64 / 1000.0;
            let err = (f64::from(erf(x as f32)) - libm_erf(x)).abs();
            assert!(err < 6e-7, "erf({x}): error {err:e}");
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

    #[test]
    fn rotary_split_and_merge_follow_the_definition() {
        let n = 3;
        let x: Vec<f32> = (0..n * 2 * DIM).map(|i| (i % 17) as f32 - 8.0).collect();
        let cos: Vec<f32> = (0..n * HEAD_DIM)
            .map(|i| ((i % 5) as f32 * 0.3).cos())
            .collect();
        let sin: Vec<f32> = (0..n * HEAD_DIM)
            .map(|i| ((i % 5) as f32 * 0.3).sin())
            .collect();
        let heads = split_heads(&x, n, 2 * DIM, DIM, 0.5, Some((&cos, &sin)));
        for i in 0..n {
            for h in 0..HEADS {
                for d in 0..HEAD_DIM {
                    let t = |k: usize| x[i * 2 * DIM + DIM + h * HEAD_DIM + k];
                    let rot = if d % 2 == 0 { -t(d + 1) } else { t(d - 1) };
                    let want = (t(d) * cos[i * HEAD_DIM + d] + rot * sin[i * HEAD_DIM + d]) * 0.5;
                    assert!((heads[(h * n + i) * HEAD_DIM + d] - want).abs() < 1e-5);
                }
            }
        }
        let plain = split_heads(&x, n, 2 * DIM, DIM, 1.0, None);
        let merged = merge_heads(&plain, n);
        for i in 0..n {
            assert_eq!(
                &merged[i * DIM..(i + 1) * DIM],
                &x[i * 2 * DIM + DIM..(i + 1) * 2 * DIM]
            );
        }
    }
}
