//! Bicubic resampling exactly as PyTorch's `F.interpolate(mode="bicubic", align_corners=False,
//! antialias=False)` on CPU, for channels-last (`[H, W, C]`) data.
//!
//! For each output index `o` the source coordinate is `x = r · (o + 0.5) − 0.5`, with the
//! ratio `r = 1/scale` when a scale factor was given and `r = in/out` otherwise; `i = ⌊x⌋`
//! (capped at `in − 1`), `t = clamp(x − i, 0, 1)`. The four taps `i−1 … i+2` are clamped to
//! the border and weighted by Keys' cubic convolution with `A = −0.75`:
//! `w(t+1) = ((A(t+1) − 5A)(t+1) + 8A)(t+1) − 4A`, `w(t) = ((A+2)t − (A+3))t² + 1`,
//! `w(1−t)`, `w(2−t)` (PyTorch's `get_cubic_upsample_coefficients`). The filter is
//! separable; computations are in `f32`, as PyTorch's `opmath` for float input.

const A: f32 = -0.75;

fn cc1(x: f32) -> f32 {
    ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
}

fn cc2(x: f32) -> f32 {
    ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A
}

/// Tap indices and weights of one output position along one axis.
fn taps(out_index: usize, in_size: usize, ratio: f32) -> ([usize; 4], [f32; 4]) {
    let real = ratio * (out_index as f32 + 0.5) - 0.5;
    let last = in_size as i64 - 1;
    let idx = (real.floor() as i64).min(last);
    let t = (real - idx as f32).clamp(0.0, 1.0);
    let w = [cc2(t + 1.0), cc1(t), cc1(1.0 - t), cc2(2.0 - t)];
    let mut ix = [0usize; 4];
    for (k, slot) in ix.iter_mut().enumerate() {
        *slot = (idx - 1 + k as i64).clamp(0, last) as usize;
    }
    (ix, w)
}

/// Source-per-destination ratio of one axis: `1/scale` if a scale factor is given, else in/out.
pub fn axis_ratio(in_size: usize, out_size: usize, scale: Option<f64>) -> f32 {
    match scale {
        Some(s) if s > 0.0 => (1.0 / s) as f32,
        _ => in_size as f32 / out_size as f32,
    }
}

/// Resamples `src` (`[in_h, in_w, c]`, row-major) to `[out_h, out_w, c]` bicubically with the
/// given per-axis ratios (see [`axis_ratio`]).
pub fn bicubic_hwc(
    src: &[f32],
    (in_h, in_w, c): (usize, usize, usize),
    (out_h, out_w): (usize, usize),
    (ratio_h, ratio_w): (f32, f32),
) -> Vec<f32> {
    debug_assert_eq!(src.len(), in_h * in_w * c);
    // Pass 1 along the width: [in_h, out_w, c].
    let mut tmp = vec![0.0f32; in_h * out_w * c];
    for ox in 0..out_w {
        let (ix, w) = taps(ox, in_w, ratio_w);
        for y in 0..in_h {
            let dst = &mut tmp[(y * out_w + ox) * c..(y * out_w + ox + 1) * c];
            for k in 0..4 {
                let s = &src[(y * in_w + ix[k]) * c..(y * in_w + ix[k] + 1) * c];
                for (d, v) in dst.iter_mut().zip(s) {
                    *d += w[k] * v;
                }
            }
        }
    }
    // Pass 2 along the height: [out_h, out_w, c].
    let mut out = vec![0.0f32; out_h * out_w * c];
    for oy in 0..out_h {
        let (iy, w) = taps(oy, in_h, ratio_h);
        let dst = &mut out[oy * out_w * c..(oy + 1) * out_w * c];
        for k in 0..4 {
            let s = &tmp[iy[k] * out_w * c..(iy[k] + 1) * out_w * c];
            for (d, v) in dst.iter_mut().zip(s) {
                *d += w[k] * v;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_sum_to_one_and_identity_resize_is_exact() {
        for t in [0.0f32, 0.25, 0.5, 0.9] {
            let s = cc2(t + 1.0) + cc1(t) + cc1(1.0 - t) + cc2(2.0 - t);
            assert!((s - 1.0).abs() < 1e-6);
        }
        let src: Vec<f32> = (0..5 * 7 * 2).map(|i| (i as f32 * 0.37).sin()).collect();
        let out = bicubic_hwc(&src, (5, 7, 2), (5, 7), (1.0, 1.0));
        for (a, b) in src.iter().zip(&out) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn constant_fields_stay_constant_under_any_ratio() {
        // Partition of unity with border clamping: a constant image resamples to itself.
        let src = vec![0.7f32; 4 * 6 * 3];
        for ratios in [(0.37, 0.5), (1.9, 2.4), (4.0 / 5.1, 4.0 / 6.1)] {
            let out = bicubic_hwc(&src, (4, 6, 3), (9, 7), ratios);
            assert!(out.iter().all(|v| (v - 0.7).abs() < 1e-5), "{ratios:?}");
        }
    }
}
