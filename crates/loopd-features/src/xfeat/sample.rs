//! Resampling as PyTorch computes it on the CPU, for XFeat's pre- and post-processing: bilinear
//! resizing (`F.interpolate(mode="bilinear", align_corners=False)`) and point sampling
//! (`F.grid_sample(align_corners=False, padding_mode="zeros")`, bicubic, bilinear, nearest).
//!
//! Maps are **HWC**: `h × w` pixels of `c` values each, row-major (pixel `(x, y)` at
//! `(y·w + x)·c`).
//!
//! **Grid coordinates.** XFeat normalises a pixel position `p` of an image of size `S` (width or
//! height) as `u = 2·p/(S − 1) − 1` (`InterpolateSparse2d.normgrid`), and `grid_sample` maps `u`
//! to the source index `i = ((u + 1)·n − 1)/2` of a map of size `n` (half-pixel centres). Both
//! steps are computed in f32 in the reference's order ([`source_index`]).

use rayon::prelude::*;

/// Source index in a map of `n` samples of pixel position `p` in an image of `size` pixels:
/// `u = 2·(p / (size − 1)) − 1`, then `((u + 1)·n − 1) / 2`, in f32.
pub fn source_index(p: f32, size: usize, n: usize) -> f32 {
    let u = 2.0 * (p / (size as f32 - 1.0)) - 1.0;
    ((u + 1.0) * n as f32 - 1.0) / 2.0
}

/// `F.interpolate(x, (ho, wo), mode="bilinear", align_corners=False)` on an HWC map: the source
/// coordinate of output index `o` is `max(0, s·(o + ½) − ½)` with `s = n_in / n_out` (in f32),
/// split into `(lo, lo + 1 clamped, λ)`; the value is `(1 − λy)·((1 − λx)·a + λx·b) + λy·(…)`.
pub fn resize_bilinear(
    x: &[f32],
    (h, w, c): (usize, usize, usize),
    (ho, wo): (usize, usize),
) -> Vec<f32> {
    assert_eq!(x.len(), h * w * c, "x is h × w × c");
    let taps = |o: usize, n_in: usize, n_out: usize| {
        let scale = n_in as f32 / n_out as f32;
        let src = (scale * (o as f32 + 0.5) - 0.5).max(0.0);
        let lo = (src as usize).min(n_in - 1);
        let hi = if lo < n_in - 1 { lo + 1 } else { lo };
        (lo, hi, src - lo as f32)
    };
    let xs: Vec<(usize, usize, f32)> = (0..wo).map(|o| taps(o, w, wo)).collect();
    let mut out = vec![0.0f32; ho * wo * c];
    out.par_chunks_mut(wo * c).enumerate().for_each(|(y, row)| {
        let (y0, y1, ly) = taps(y, h, ho);
        let (r0, r1) = (
            &x[y0 * w * c..(y0 + 1) * w * c],
            &x[y1 * w * c..(y1 + 1) * w * c],
        );
        for (px, &(x0, x1, lx)) in row.chunks_exact_mut(c).zip(&xs) {
            for (k, v) in px.iter_mut().enumerate() {
                let top = (1.0 - lx) * r0[x0 * c + k] + lx * r0[x1 * c + k];
                let bottom = (1.0 - lx) * r1[x0 * c + k] + lx * r1[x1 * c + k];
                *v = (1.0 - ly) * top + ly * bottom;
            }
        }
    });
    out
}

/// A map to sample: HWC values and the size `(h, w, c)`.
#[derive(Debug, Clone, Copy)]
pub struct Map<'a> {
    /// `h·w·c` values.
    pub values: &'a [f32],
    /// Rows.
    pub h: usize,
    /// Columns.
    pub w: usize,
    /// Values per pixel.
    pub c: usize,
}

impl Map<'_> {
    /// Pixel `(x, y)`'s values, or `None` outside the map (zero padding).
    fn at(&self, x: i64, y: i64) -> Option<&[f32]> {
        if x < 0 || y < 0 || x >= self.w as i64 || y >= self.h as i64 {
            return None;
        }
        let i = (y as usize * self.w + x as usize) * self.c;
        Some(&self.values[i..i + self.c])
    }

    /// Nearest neighbour at source index `(ix, iy)`: the pixel `(round(ix), round(iy))`, ties to
    /// even (`nearbyint`), zeros outside.
    pub fn nearest(&self, ix: f32, iy: f32, out: &mut [f32]) {
        match self.at(ix.round_ties_even() as i64, iy.round_ties_even() as i64) {
            Some(v) => out.copy_from_slice(v),
            None => out.fill(0.0),
        }
    }

    /// Bilinear at `(ix, iy)`, as PyTorch's vectorised CPU kernel: with `w = ix − ⌊ix⌋`,
    /// `e = 1 − w`, `n = iy − ⌊iy⌋`, `s = 1 − n`: `v_nw·(s·e) + v_ne·(s·w) + v_sw·(n·e) +
    /// v_se·(n·w)`, zeros outside.
    pub fn bilinear(&self, ix: f32, iy: f32, out: &mut [f32]) {
        let (x0, y0) = (ix.floor(), iy.floor());
        let (wx, ny) = (ix - x0, iy - y0);
        let (ex, sy) = (1.0 - wx, 1.0 - ny);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let corners = [
            (x0, y0, sy * ex),
            (x0 + 1, y0, sy * wx),
            (x0, y0 + 1, ny * ex),
            (x0 + 1, y0 + 1, ny * wx),
        ];
        out.fill(0.0);
        for (x, y, weight) in corners {
            if let Some(v) = self.at(x, y) {
                for (o, &v) in out.iter_mut().zip(v) {
                    *o += v * weight;
                }
            }
        }
    }

    /// Bicubic at `(ix, iy)` (cubic convolution, `A = −0.75`): the 4 × 4 pixels around
    /// `(⌊ix⌋, ⌊iy⌋)`, interpolated along x per row, then along y; zeros outside.
    pub fn bicubic(&self, ix: f32, iy: f32, out: &mut [f32]) {
        let (x0, y0) = (ix.floor(), iy.floor());
        let cx = cubic_coefficients(ix - x0);
        let cy = cubic_coefficients(iy - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        out.fill(0.0);
        let mut row = vec![0.0f32; self.c];
        for (i, &wy) in cy.iter().enumerate() {
            row.fill(0.0);
            for (j, &wx) in cx.iter().enumerate() {
                if let Some(v) = self.at(x0 - 1 + j as i64, y0 - 1 + i as i64) {
                    for (r, &v) in row.iter_mut().zip(v) {
                        *r += v * wx;
                    }
                }
            }
            for (o, &r) in out.iter_mut().zip(&row) {
                *o += r * wy;
            }
        }
    }
}

/// The four cubic-convolution weights (`A = −0.75`) at fraction `t ∈ [0, 1)`, for the taps at
/// offsets −1, 0, 1, 2 (PyTorch's `get_cubic_upsample_coefficients`).
fn cubic_coefficients(t: f32) -> [f32; 4] {
    const A: f32 = -0.75;
    let near = |x: f32| ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
    let far = |x: f32| ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A;
    [far(t + 1.0), near(t), near(1.0 - t), far(2.0 - t)]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Keys' kernel `W(x)` (`a = −0.75`), written piecewise on the distance to each tap.
    fn keys(x: f32) -> f32 {
        let (a, x) = (-0.75f32, x.abs());
        if x <= 1.0 {
            (a + 2.0) * x.powi(3) - (a + 3.0) * x.powi(2) + 1.0
        } else if x < 2.0 {
            a * x.powi(3) - 5.0 * a * x.powi(2) + 8.0 * a * x - 4.0 * a
        } else {
            0.0
        }
    }

    /// The weights are Keys' kernel at the taps' distances, sum to one (constants are
    /// reproduced) and interpolate (0, 1, 0, 0 at t = 0).
    #[test]
    fn cubic_weights_are_keys_kernel() {
        assert_eq!(cubic_coefficients(0.0), [0.0, 1.0, 0.0, 0.0]);
        for k in 0..20 {
            let t = k as f32 / 20.0;
            let c = cubic_coefficients(t);
            assert!((c.iter().sum::<f32>() - 1.0).abs() < 1e-6);
            for (i, &w) in c.iter().enumerate() {
                let want = keys(t - (i as f32 - 1.0));
                assert!((w - want).abs() < 1e-6, "t {t} tap {i}: {w} vs {want}");
            }
        }
    }

    /// Inside the map bilinear sampling of a plane `f(x, y) = 2x − 3y + 1` gives `f` at the
    /// source index; bicubic equals the separable sum `Σᵢⱼ W(iy − yᵢ) W(ix − xⱼ) f(xⱼ, yᵢ)` over
    /// the 4 × 4 taps; nearest gives the rounded pixel; outside, zeros pull values down.
    #[test]
    fn samplers_follow_their_definitions_and_pad_with_zeros() {
        let (h, w) = (9, 11);
        let f = |x: f32, y: f32| 2.0 * x - 3.0 * y + 1.0 + 0.1 * x * x;
        let values: Vec<f32> = (0..h * w)
            .map(|i| f((i % w) as f32, (i / w) as f32))
            .collect();
        let map = Map {
            values: &values,
            h,
            w,
            c: 1,
        };
        let mut out = [0.0f32];
        for &(ix, iy) in &[(3.25f32, 4.5f32), (1.0, 1.0), (7.9, 6.1), (0.3, 7.7)] {
            map.bilinear(ix, iy, &mut out);
            let (x0, y0) = (ix.floor(), iy.floor());
            let (tx, ty) = (ix - x0, iy - y0);
            let want = (1.0 - ty) * ((1.0 - tx) * f(x0, y0) + tx * f(x0 + 1.0, y0))
                + ty * ((1.0 - tx) * f(x0, y0 + 1.0) + tx * f(x0 + 1.0, y0 + 1.0));
            assert!(
                (out[0] - want).abs() < 1e-4,
                "bilinear {ix} {iy}: {} vs {want}",
                out[0]
            );
            map.bicubic(ix, iy, &mut out);
            let mut want = 0.0f32;
            for i in -1..=2 {
                for j in -1..=2 {
                    let (xj, yi) = (x0 + j as f32, y0 + i as f32);
                    let inside = xj >= 0.0 && yi >= 0.0 && xj < w as f32 && yi < h as f32;
                    let v = if inside { f(xj, yi) } else { 0.0 };
                    want += keys(iy - yi) * keys(ix - xj) * v;
                }
            }
            assert!(
                (out[0] - want).abs() < 1e-4,
                "bicubic {ix} {iy}: {} vs {want}",
                out[0]
            );
            map.nearest(ix, iy, &mut out);
            assert_eq!(out[0], f(ix.round_ties_even(), iy.round_ties_even()));
        }
        map.nearest(2.5, 0.0, &mut out);
        assert_eq!(out[0], f(2.0, 0.0), "ties go to even");
        map.bilinear(-0.5, 4.0, &mut out);
        assert!(
            (out[0] - 0.5 * f(0.0, 4.0)).abs() < 1e-5,
            "half a zero pixel"
        );
    }

    /// Resizing to the same size is the identity; ×2 in x averages neighbours at the
    /// quarter-pixel offsets (PyTorch's rule), clamped at the border.
    #[test]
    fn bilinear_resize_follows_half_pixel_centres() {
        let x: Vec<f32> = (0..12).map(|v| v as f32).collect(); // 3 × 4 × 1
        assert_eq!(resize_bilinear(&x, (3, 4, 1), (3, 4)), x);
        let y = resize_bilinear(&x, (3, 4, 1), (3, 8));
        // Row 0: sources max(0, (o + ½)/2 − ½) = 0, 0.25, 0.75, 1.25, …, 3.25 (clamped hi).
        let want = [0.0, 0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.0];
        for (g, w) in y[..8].iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{g} vs {w}");
        }
    }

    #[test]
    fn source_index_maps_the_image_corners_inside_the_map() {
        // Pixel 0 of a 640-wide image in an 80-wide map: u = −1 → −0.5; pixel 639: 79.5.
        assert_eq!(source_index(0.0, 640, 80), -0.5);
        assert_eq!(source_index(639.0, 640, 80), 79.5);
    }
}
