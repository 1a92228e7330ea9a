//! DISK's conv block on the host: instance norm → PReLU → 5×5 "same" convolution, fused, as
//! shifted GEMMs (faer) over a width-padded copy of the input. Used on burn's CPU device.
//!
//! **Math.** `out[o, y, x] = b[o] + Σ_{c, i, j} W[o, c, i, j] · z[c, y + i − 2, x + j − 2]`,
//! with `z` zero outside the map and, in gated blocks, `z = prelu_c((x − μ_c) / sqrt(σ²_c + 1e-5))`
//! (μ, σ² the per-channel mean and biased variance over H·W).
//!
//! **Layout trick (no im2col).** `z` is written once into planes of `(H + 4) × Wp` values,
//! `Wp = W + 4`, with the map at offset (2, 2) and zeros around it. Computing the output on the
//! padded-width grid `p = y·Wp + x` (columns `x ≥ W` are discarded), tap `(i, j)` reads
//! `zp[c, p + i·Wp + j]`: for every tap the `C × n` input matrix of a block of columns is a
//! plain strided view of the padded planes (row stride = plane size, column stride 1). The
//! convolution is then `Σ_{i,j} W_ij · Z_ij`, 25 GEMMs of `O × C` by `C × n`, accumulated in a
//! cache-sized block of output rows; the taps never exist as a matrix, so memory traffic is the
//! input read per tap from cache plus one write of the output.
//!
//! **Threads.** The output channels are split evenly across rayon's threads (each writes its
//! own contiguous `[o, H, W]` planes); every thread walks all row blocks with a sequential GEMM.
//!
//! Measured against burn-flex's own convolution (tiled im2col + gemm) by the crate's bench
//! example; see `README.md` for the numbers.

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// Kernel size handled here (DISK's only one).
pub(crate) const K: usize = 5;
const PAD: usize = K / 2;
/// Target output columns per GEMM block (columns of the padded-width grid).
const BLOCK_COLUMNS: usize = 1024;

/// Input channels of a block, normalised and zero-padded as the module doc describes.
#[derive(Debug)]
pub(crate) struct PaddedInput {
    data: Vec<f32>,
    channels: usize,
    h: usize,
    w: usize,
}

impl PaddedInput {
    /// Padded row length.
    pub(crate) fn wp(&self) -> usize {
        self.w + 2 * PAD
    }

    /// Values per padded plane.
    pub(crate) fn plane(&self) -> usize {
        (self.h + 2 * PAD) * self.wp()
    }

    /// Map size `(h, w)` without padding.
    pub(crate) fn size(&self) -> (usize, usize) {
        (self.h, self.w)
    }

    /// Number of channels.
    pub(crate) fn channels(&self) -> usize {
        self.channels
    }

    /// The padded planes, `plane()` values each, plus slack at the end.
    pub(crate) fn data(&self) -> &[f32] {
        &self.data
    }

    /// Build from per-channel planes (`h·w` values each, row-major), applying `norm` when given:
    /// `Some(alpha)` = instance norm then PReLU with slopes `alpha[c]`; `None` = copy as is.
    pub(crate) fn new(planes: &[&[f32]], h: usize, w: usize, norm: Option<&[f32]>) -> Self {
        let channels = planes.len();
        let wp = w + 2 * PAD;
        let plane = (h + 2 * PAD) * wp;
        // `2·PAD` slack values after the last plane: the discarded columns of the last output
        // row read up to `2·PAD` values past it.
        let mut data = vec![0.0f32; channels * plane + 2 * PAD];
        data.par_chunks_mut(plane)
            .take(channels)
            .enumerate()
            .for_each(|(c, dst)| {
                let src = planes[c];
                debug_assert_eq!(src.len(), h * w);
                let map = norm.map(|alpha| (instance_stats(src), alpha[c]));
                for y in 0..h {
                    let row = &mut dst[(y + PAD) * wp + PAD..(y + PAD) * wp + PAD + w];
                    let s = &src[y * w..(y + 1) * w];
                    match map {
                        Some(((mean, inv_std), a)) => {
                            for (d, &v) in row.iter_mut().zip(s) {
                                let z = (v - mean) * inv_std;
                                *d = if z >= 0.0 { z } else { a * z };
                            }
                        }
                        None => row.copy_from_slice(s),
                    }
                }
            });
        Self {
            data,
            channels,
            h,
            w,
        }
    }
}

/// `c_out` output planes of `plane` values each, computed in parallel: the output channels are
/// split evenly across rayon's threads, and `fill(o0, out)` writes the contiguous planes
/// `o0..o0 + out.len() / plane` (each thread walks the whole map for its channels).
pub(crate) fn by_output_channels(
    c_out: usize,
    plane: usize,
    fill: impl Fn(usize, &mut [f32]) + Sync,
) -> Vec<f32> {
    let threads = rayon::current_num_threads().clamp(1, c_out);
    let per = c_out.div_ceil(threads);
    let mut out = vec![0.0f32; c_out * plane];
    out.par_chunks_mut(per * plane)
        .enumerate()
        .for_each(|(chunk, out)| fill(chunk * per, out));
    out
}

/// Mean and `1 / sqrt(var + 1e-5)` of one plane, accumulated in f64 (PyTorch reduces in f32
/// with cascade sums; f64 is at least as close to the exact value, which both approximate).
fn instance_stats(v: &[f32]) -> (f32, f32) {
    let n = v.len() as f64;
    let mean = v.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    let var = v
        .iter()
        .map(|&x| {
            let d = f64::from(x) - mean;
            d * d
        })
        .sum::<f64>()
        / n;
    (mean as f32, (1.0 / (var + 1e-5).sqrt()) as f32)
}

/// One 5×5 convolution's weights, one `[O, C]` row-major matrix per tap.
#[derive(Debug, Clone)]
pub(crate) struct HostConv {
    /// `taps[(i·K + j)·O·C + o·C + c] = W[o, c, i, j]`.
    taps: Vec<f32>,
    bias: Vec<f32>,
    c_in: usize,
    c_out: usize,
}

impl HostConv {
    /// From PyTorch's `[out, in, K, K]` weight and `[out]` bias.
    pub(crate) fn new(weight: &[f32], bias: &[f32], c_in: usize, c_out: usize) -> Self {
        debug_assert_eq!(weight.len(), c_out * c_in * K * K);
        let mut taps = vec![0.0f32; weight.len()];
        for o in 0..c_out {
            for c in 0..c_in {
                for t in 0..K * K {
                    taps[t * c_out * c_in + o * c_in + c] = weight[(o * c_in + c) * K * K + t];
                }
            }
        }
        Self {
            taps,
            bias: bias.to_vec(),
            c_in,
            c_out,
        }
    }

    /// `input` → `[c_out, h, w]` row-major.
    pub(crate) fn forward(&self, input: &PaddedInput) -> Vec<f32> {
        assert_eq!(input.channels, self.c_in, "conv input channels");
        let (h, w, wp, plane) = (input.h, input.w, input.wp(), input.plane());
        let (c_in, c_out) = (self.c_in, self.c_out);
        let rows_per_block = (BLOCK_COLUMNS / wp).clamp(1, h);
        by_output_channels(c_out, h * w, |o0, out| {
            let m = out.len() / (h * w);
            let mut block = vec![0.0f32; m * rows_per_block * wp];
            let mut y0 = 0;
            while y0 < h {
                let rows = rows_per_block.min(h - y0);
                let n = rows * wp;
                let mut dst = MatMut::from_row_major_slice_mut(&mut block[..m * n], m, n);
                for t in 0..K * K {
                    let (i, j) = (t / K, t % K);
                    let offset = (y0 + i) * wp + j;
                    let lhs = MatRef::from_row_major_slice(
                        &self.taps[t * c_out * c_in + o0 * c_in..][..m * c_in],
                        m,
                        c_in,
                    );
                    let rhs = MatRef::from_row_major_slice_with_stride(
                        &input.data[offset..offset + (c_in - 1) * plane + n],
                        c_in,
                        n,
                        plane,
                    );
                    let accum = if t == 0 { Accum::Replace } else { Accum::Add };
                    faer::linalg::matmul::matmul(dst.as_mut(), accum, lhs, rhs, 1.0, Par::Seq);
                }
                for o in 0..m {
                    let b = self.bias[o0 + o];
                    for r in 0..rows {
                        let src = &block[o * n + r * wp..o * n + r * wp + w];
                        let dst = &mut out[(o * h + y0 + r) * w..(o * h + y0 + r + 1) * w];
                        for (d, &s) in dst.iter_mut().zip(src) {
                            *d = s + b;
                        }
                    }
                }
                y0 += rows;
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn direct(
        weight: &[f32],
        bias: &[f32],
        z: &[f32],
        (c_in, c_out, h, w): (usize, usize, usize, usize),
    ) -> Vec<f32> {
        let mut out = vec![0.0f32; c_out * h * w];
        for o in 0..c_out {
            for y in 0..h {
                for x in 0..w {
                    let mut s = f64::from(bias[o]);
                    for c in 0..c_in {
                        for i in 0..K {
                            for j in 0..K {
                                let (yy, xx) =
                                    (y as isize + i as isize - 2, x as isize + j as isize - 2);
                                if yy >= 0 && xx >= 0 && (yy as usize) < h && (xx as usize) < w {
                                    s += f64::from(weight[((o * c_in + c) * K + i) * K + j])
                                        * f64::from(z[(c * h + yy as usize) * w + xx as usize]);
                                }
                            }
                        }
                    }
                    out[(o * h + y) * w + x] = s as f32;
                }
            }
        }
        out
    }

    fn pseudo(n: usize, seed: usize) -> Vec<f32> {
        (0..n)
            .map(|i| (((i * 37 + seed * 101) % 19) as f32 / 19.0 - 0.5) * (1.0 + (i % 7) as f32))
            .collect()
    }

    /// Against the definition, with blocks of several rows (the last one shorter), more output
    /// channels than one thread's share, and non-square sizes; plain and normalised input.
    #[test]
    fn equals_direct_convolution_of_the_normalised_input() {
        let (c_in, c_out, h, w) = (3usize, 37usize, 9usize, 700usize);
        let weight = pseudo(c_out * c_in * K * K, 1);
        let bias: Vec<f32> = (0..c_out).map(|o| o as f32 * 0.1).collect();
        let input = pseudo(c_in * h * w, 2);
        let alpha = [0.25f32, -0.5, 0.1];
        let planes: Vec<&[f32]> = input.chunks(h * w).collect();
        let conv = HostConv::new(&weight, &bias, c_in, c_out);
        for norm in [None, Some(&alpha[..])] {
            let z: Vec<f32> = match norm {
                None => input.clone(),
                Some(alpha) => planes
                    .iter()
                    .zip(alpha)
                    .flat_map(|(p, &a)| {
                        let n = p.len() as f64;
                        let mean = p.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
                        let var = p
                            .iter()
                            .map(|&v| (f64::from(v) - mean).powi(2))
                            .sum::<f64>()
                            / n;
                        p.iter().map(move |&v| {
                            let z = ((f64::from(v) - mean) / (var + 1e-5).sqrt()) as f32;
                            if z >= 0.0 { z } else { a * z }
                        })
                    })
                    .collect(),
            };
            let want = direct(&weight, &bias, &z, (c_in, c_out, h, w));
            let got = conv.forward(&PaddedInput::new(&planes, h, w, norm));
            for (k, (g, e)) in got.iter().zip(&want).enumerate() {
                assert!((g - e).abs() < 1e-4 * (1.0 + e.abs()), "{k}: {g} vs {e}");
            }
        }
    }
}
