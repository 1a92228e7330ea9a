//! XFeat's 3 × 3 convolutions on the host (burn's CPU device), on HWC maps.
//!
//! **Math.** `out[y, x, o] = b[o] + Σ_{i, j, c} W[o, c, i, j] · in[s·y + i − 1, s·x + j − 1, c]`
//! (zero padding 1, stride `s` ∈ {1, 2}), then `max(0, ·)` when the layer has a ReLU.
//!
//! **Method.** The output pixels are split into blocks (one task each, in parallel); a block
//! gathers its input patches into an im2col matrix `[n, 9·C]` (HWC makes each tap's `C` values
//! one contiguous copy) that stays in cache, and one single-threaded faer GEMM multiplies it by
//! the weights as `[9·C, O]`, accumulating onto rows that hold the bias. Channels are few (≤ 128),
//! so blocks are sized by the patch matrix (~512 KiB), not by rows of the map.

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// A 3 × 3 convolution with bias and an optional ReLU.
#[derive(Debug, Clone)]
pub(crate) struct Conv3 {
    c_in: usize,
    c_out: usize,
    stride: usize,
    /// `[9·C, O]` row-major: row `(3i + j)·C + c` holds `W[·, c, i, j]`.
    w: Vec<f32>,
    b: Vec<f32>,
    relu: bool,
}

impl Conv3 {
    /// From PyTorch's weight layout `[O, C, 3, 3]` (row-major) and bias `[O]`.
    pub(crate) fn new(
        weight: &[f32],
        bias: &[f32],
        (c_in, c_out): (usize, usize),
        stride: usize,
        relu: bool,
    ) -> Self {
        assert_eq!(weight.len(), c_out * c_in * 9, "weight is [O, C, 3, 3]");
        let mut w = vec![0.0f32; 9 * c_in * c_out];
        for o in 0..c_out {
            for c in 0..c_in {
                for t in 0..9 {
                    w[(t * c_in + c) * c_out + o] = weight[(o * c_in + c) * 9 + t];
                }
            }
        }
        Self {
            c_in,
            c_out,
            stride,
            w,
            b: bias.to_vec(),
            relu,
        }
    }

    /// Output size of an `h × w` input.
    pub(crate) fn output_size(&self, h: usize, w: usize) -> (usize, usize) {
        ((h - 1) / self.stride + 1, (w - 1) / self.stride + 1)
    }

    /// `x`: HWC `[h, w, C]` → HWC `[ho, wo, O]`.
    pub(crate) fn forward(&self, x: &[f32], h: usize, w: usize) -> Vec<f32> {
        let (c, o, s) = (self.c_in, self.c_out, self.stride);
        assert_eq!(x.len(), h * w * c, "x is [h, w, C]");
        let (ho, wo) = self.output_size(h, w);
        let k = 9 * c;
        let block = (PATCH_BYTES / 4 / k).clamp(32, 4096);
        let mut out = crate::nn::zeros(ho * wo * o);
        out.par_chunks_mut(block * o)
            .enumerate()
            .for_each(|(t, out_blk)| {
                let n = out_blk.len() / o;
                let first = t * block;
                let mut cols = vec![0.0f32; n * k];
                for (p, patch) in cols.chunks_exact_mut(k).enumerate() {
                    let (oy, ox) = ((first + p) / wo, (first + p) % wo);
                    for i in 0..3 {
                        let iy = (s * oy + i) as isize - 1;
                        if iy < 0 || iy >= h as isize {
                            continue;
                        }
                        for j in 0..3 {
                            let ix = (s * ox + j) as isize - 1;
                            if ix < 0 || ix >= w as isize {
                                continue;
                            }
                            let src = (iy as usize * w + ix as usize) * c;
                            patch[(3 * i + j) * c..(3 * i + j + 1) * c]
                                .copy_from_slice(&x[src..src + c]);
                        }
                    }
                }
                for row in out_blk.chunks_exact_mut(o) {
                    row.copy_from_slice(&self.b);
                }
                faer::linalg::matmul::matmul(
                    MatMut::from_row_major_slice_mut(out_blk, n, o),
                    Accum::Add,
                    MatRef::from_row_major_slice(&cols, n, k),
                    MatRef::from_row_major_slice(&self.w, k, o),
                    1.0,
                    Par::Seq,
                );
                if self.relu {
                    out_blk.iter_mut().for_each(|v| *v = v.max(0.0));
                }
            });
        out
    }
}

/// Target size of one block's patch matrix.
const PATCH_BYTES: usize = 512 << 10;

#[cfg(test)]
mod tests {
    use super::*;

    /// Against the definition in f64, for both strides, odd sizes (partial blocks, borders) and
    /// with and without ReLU.
    #[test]
    fn equals_the_direct_convolution() {
        let val = |i: usize, s: usize| ((i * 7919 + s * 104_729) % 2003) as f32 / 2003.0 - 0.5;
        for (c, o, h, w, stride, relu) in [
            (3, 5, 7, 9, 1, false),
            (4, 8, 11, 6, 2, true),
            (24, 64, 9, 13, 2, true),
        ] {
            let x: Vec<f32> = (0..h * w * c).map(|i| val(i, 1)).collect();
            let weight: Vec<f32> = (0..o * c * 9).map(|i| val(i, 2)).collect();
            let bias: Vec<f32> = (0..o).map(|i| val(i, 3)).collect();
            let conv = Conv3::new(&weight, &bias, (c, o), stride, relu);
            let (ho, wo) = conv.output_size(h, w);
            let got = conv.forward(&x, h, w);
            assert_eq!(got.len(), ho * wo * o);
            for y in 0..ho {
                for xx in 0..wo {
                    for oo in 0..o {
                        let mut want = f64::from(bias[oo]);
                        for i in 0..3 {
                            for j in 0..3 {
                                let (iy, ix) = (
                                    (stride * y + i) as isize - 1,
                                    (stride * xx + j) as isize - 1,
                                );
                                if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                                    continue;
                                }
                                for cc in 0..c {
                                    want += f64::from(weight[((oo * c + cc) * 3 + i) * 3 + j])
                                        * f64::from(x[(iy as usize * w + ix as usize) * c + cc]);
                                }
                            }
                        }
                        if relu {
                            want = want.max(0.0);
                        }
                        let g = f64::from(got[(y * wo + xx) * o + oo]);
                        assert!((g - want).abs() < 1e-5, "({y}, {xx}, {oo}): {g} vs {want}");
                    }
                }
            }
        }
    }
}
