//! 5×5 "same" convolution on the host as banded im2col + faer GEMM (multi-threaded).
//!
//! `out[o, y, x] = b[o] + Σ_{c, i, j} W[o, c, i, j] · in[c, y + i − 2, x + j − 2]` (zero outside),
//! computed band by band: a band of output rows gets its `(C·25) × (rows·W)` patch matrix, then one
//! GEMM `W (O × C·25) · patches` writes the band. Used for burn's CPU device, where burn-flex's
//! convolution was reported ~3× slower than PyTorch's (issue 5). Opt-in (`Disk::with_host_conv`):
//! on this 2-core machine it measured slower than burn-flex's own convolution.

use faer::{Accum, MatMut, MatRef, Par};

/// Patch-matrix budget per band, in f32 values (16 MiB).
const BAND_VALUES: usize = 4 << 20;

/// Weights of one convolution in GEMM layout.
#[derive(Debug, Clone)]
pub(crate) struct HostConv {
    /// `[out, in·k·k]` row-major (PyTorch's `[out, in, k, k]` flattened).
    weight: Vec<f32>,
    bias: Vec<f32>,
    c_in: usize,
    c_out: usize,
    k: usize,
}

impl HostConv {
    pub(crate) fn new(
        weight: Vec<f32>,
        bias: Vec<f32>,
        c_in: usize,
        c_out: usize,
        k: usize,
    ) -> Self {
        debug_assert_eq!(weight.len(), c_out * c_in * k * k);
        Self {
            weight,
            bias,
            c_in,
            c_out,
            k,
        }
    }

    /// `input`: `[c_in, h, w]` row-major → `[c_out, h, w]`.
    pub(crate) fn forward(&self, input: &[f32], h: usize, w: usize) -> Vec<f32> {
        self.forward_banded(input, h, w, BAND_VALUES)
    }

    fn forward_banded(&self, input: &[f32], h: usize, w: usize, band_values: usize) -> Vec<f32> {
        let (k, pad) = (self.k, self.k / 2);
        let rows = self.c_in * k * k;
        let hw = h * w;
        let mut out = vec![0.0f32; self.c_out * hw];
        let band = (band_values / (rows * w).max(1)).clamp(1, h);
        let mut patches = vec![0.0f32; rows * band * w];
        let weight = MatRef::from_row_major_slice(&self.weight, self.c_out, rows);
        let mut y0 = 0;
        while y0 < h {
            let bh = band.min(h - y0);
            let n = bh * w;
            let cols = &mut patches[..rows * n];
            // Row r = (c, i, j) of the patch matrix holds in[c, y0 + yy + i − pad, x + j − pad].
            for c in 0..self.c_in {
                let plane = &input[c * hw..(c + 1) * hw];
                for i in 0..k {
                    for j in 0..k {
                        let r = (c * k + i) * k + j;
                        let dst_row = &mut cols[r * n..(r + 1) * n];
                        for yy in 0..bh {
                            let dst = &mut dst_row[yy * w..(yy + 1) * w];
                            let y = (y0 + yy + i) as isize - pad as isize;
                            if y < 0 || y >= h as isize {
                                dst.fill(0.0);
                                continue;
                            }
                            let src = &plane[y as usize * w..(y as usize + 1) * w];
                            // x_src = x + j − pad.
                            let shift = j as isize - pad as isize;
                            let (lo, hi) = (
                                0isize.max(-shift) as usize,
                                (w as isize).min(w as isize - shift) as usize,
                            );
                            dst[..lo].fill(0.0);
                            dst[hi..].fill(0.0);
                            let s0 = (lo as isize + shift) as usize;
                            dst[lo..hi].copy_from_slice(&src[s0..s0 + (hi - lo)]);
                        }
                    }
                }
            }
            let patches_ref = MatRef::from_row_major_slice(&*cols, rows, n);
            let start = y0 * w;
            let len = (self.c_out - 1) * hw + n;
            // Row-major `c_out × n` view with row stride `hw`, built as the transpose of a
            // column-major view: faer 0.24.4's `from_row_major_slice_with_stride_mut` passes the
            // strides swapped (it makes a column-major view) and writes out of bounds.
            let dst = MatMut::from_column_major_slice_with_stride_mut(
                &mut out[start..start + len],
                n,
                self.c_out,
                hw,
            )
            .transpose_mut();
            faer::linalg::matmul::matmul(
                dst,
                Accum::Replace,
                weight,
                patches_ref,
                1.0,
                Par::rayon(0),
            );
            y0 += bh;
        }
        for (o, b) in self.bias.iter().enumerate() {
            for v in &mut out[o * hw..(o + 1) * hw] {
                *v += b;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Against the definition, on a map larger than one band and with non-square sizes.
    #[test]
    fn equals_direct_convolution() {
        let (c_in, c_out, k, h, w) = (3usize, 4usize, 5usize, 9usize, 7usize);
        let weight: Vec<f32> = (0..c_out * c_in * k * k)
            .map(|i| ((i * 37) % 19) as f32 / 19.0 - 0.5)
            .collect();
        let bias: Vec<f32> = (0..c_out).map(|o| o as f32 * 0.1).collect();
        let input: Vec<f32> = (0..c_in * h * w)
            .map(|i| ((i * 13) % 23) as f32 / 23.0)
            .collect();
        let conv = HostConv::new(weight.clone(), bias.clone(), c_in, c_out, k);
        // Bands of 2 rows (the last one has 1), and one band for the whole map.
        let out = conv.forward_banded(&input, h, w, c_in * k * k * w * 2);
        assert_eq!(out, conv.forward(&input, h, w));
        for o in 0..c_out {
            for y in 0..h {
                for x in 0..w {
                    let mut s = bias[o];
                    for c in 0..c_in {
                        for i in 0..k {
                            for j in 0..k {
                                let (yy, xx) =
                                    (y as isize + i as isize - 2, x as isize + j as isize - 2);
                                if yy >= 0 && xx >= 0 && (yy as usize) < h && (xx as usize) < w {
                                    s += weight[((o * c_in + c) * k + i) * k + j]
                                        * input[(c * h + yy as usize) * w + xx as usize];
                                }
                            }
                        }
                    }
                    let got = out[(o * h + y) * w + x];
                    assert!((got - s).abs() < 1e-5, "({o},{y},{x}): {got} vs {s}");
                }
            }
        }
    }
}
