//! The U-Net's resampling on the host, per channel plane (row-major `h × w`), as PyTorch does it:
//! 2×2 average pooling with stride 2, and ×2 bilinear upsampling with half-pixel centres
//! (`align_corners=False`).

use rayon::prelude::*;

/// `AvgPool2d(2, stride 2)`: `out[y, x] = mean(in[2y..2y+2, 2x..2x+2])`, for `c` planes of
/// `h × w` (both even) → `c` planes of `h/2 × w/2`.
pub(crate) fn avg_pool2(input: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    debug_assert!(h.is_multiple_of(2) && w.is_multiple_of(2) && input.len() == c * h * w);
    let (ho, wo) = (h / 2, w / 2);
    let mut out = vec![0.0f32; c * ho * wo];
    out.par_chunks_mut(ho * wo)
        .zip(input.par_chunks(h * w))
        .for_each(|(dst, src)| {
            for y in 0..ho {
                let (r0, r1) = (&src[2 * y * w..][..w], &src[(2 * y + 1) * w..][..w]);
                for (x, d) in dst[y * wo..(y + 1) * wo].iter_mut().enumerate() {
                    *d = (r0[2 * x] + r0[2 * x + 1] + r1[2 * x] + r1[2 * x + 1]) * 0.25;
                }
            }
        });
    out
}

/// Source taps of output index `o` of a ×2 half-pixel upsampling of `n` samples: the source
/// coordinate is `max(0, (o + ½)/2 − ½)`, split into `(lo, hi, weight of hi)` with `hi` clamped
/// to `n − 1` (PyTorch's `upsample_bilinear2d` rule).
fn taps(o: usize, n: usize) -> (usize, usize, f32) {
    let src = ((o as f32 + 0.5) * 0.5 - 0.5).max(0.0);
    let lo = src as usize;
    let hi = (lo + 1).min(n - 1);
    (lo, hi, src - lo as f32)
}

/// ×2 bilinear upsampling with half-pixel centres, `c` planes of `h × w` → `2h × 2w`:
/// `out = (1 − λy)·((1 − λx)·in[y0, x0] + λx·in[y0, x1]) + λy·((1 − λx)·in[y1, x0] + λx·in[y1, x1])`.
pub(crate) fn upsample2(input: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    debug_assert_eq!(input.len(), c * h * w);
    let (ho, wo) = (2 * h, 2 * w);
    let xs: Vec<(usize, usize, f32)> = (0..wo).map(|x| taps(x, w)).collect();
    let mut out = vec![0.0f32; c * ho * wo];
    out.par_chunks_mut(ho * wo)
        .zip(input.par_chunks(h * w))
        .for_each(|(dst, src)| {
            for y in 0..ho {
                let (y0, y1, ly) = taps(y, h);
                let (r0, r1) = (&src[y0 * w..][..w], &src[y1 * w..][..w]);
                for (d, &(x0, x1, lx)) in dst[y * wo..(y + 1) * wo].iter_mut().zip(&xs) {
                    *d = (1.0 - ly) * ((1.0 - lx) * r0[x0] + lx * r0[x1])
                        + ly * ((1.0 - lx) * r1[x0] + lx * r1[x1]);
                }
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooling_averages_each_2x2_cell() {
        let input: Vec<f32> = (0..2 * 4 * 6).map(|i| i as f32).collect();
        let out = avg_pool2(&input, 2, 4, 6);
        // Channel 1, output (1, 2): the cell of rows 2–3, columns 4–5.
        let base = 24.0;
        let want = (base
            + 2.0 * 6.0
            + 4.0
            + base
            + 2.0 * 6.0
            + 5.0
            + base
            + 3.0 * 6.0
            + 4.0
            + base
            + 3.0 * 6.0
            + 5.0)
            / 4.0;
        assert_eq!(out[6 + 3 + 2], want);
        assert_eq!(out.len(), 2 * 2 * 3);
    }

    /// Half-pixel upsampling: even outputs weigh the left/upper neighbour ¼, odd outputs the
    /// right/lower one, and the borders repeat the edge sample (known values of the rule).
    #[test]
    fn upsampling_uses_quarter_weights_and_clamps_at_the_borders() {
        let input = [0.0f32, 4.0, 8.0]; // one row, w = 3
        let out = upsample2(&input, 1, 1, 3);
        assert_eq!(
            out,
            vec![0.0, 1.0, 3.0, 5.0, 7.0, 8.0, 0.0, 1.0, 3.0, 5.0, 7.0, 8.0]
        );
        // A linear ramp in y stays linear inside and flat at the borders.
        let col = [0.0f32, 4.0];
        let out = upsample2(&col, 1, 2, 1);
        assert_eq!(out, vec![0.0, 0.0, 1.0, 1.0, 3.0, 3.0, 4.0, 4.0]);
    }
}
