//! Small building blocks on burn tensors: host <-> device transfer, linear layers, layer norm.
//!
//! Weights are kept in burn tensors on the model's device; every layer is a plain function of
//! its inputs, so one definition runs on every burn backend (flex on CPU, wgpu, cuda).

use burn::tensor::{Device, Tensor, TensorData};

use crate::error::{FeaturesError, Result};
use crate::weights::Checkpoint;

/// Upload row-major `values` of `shape` to `device`.
pub(crate) fn upload<const D: usize>(
    values: Vec<f32>,
    shape: [usize; D],
    device: &Device,
) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

/// Download a float tensor as row-major `f32` values.
pub(crate) fn download<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    let data = t
        .try_into_data()
        .map_err(|e| FeaturesError::Backend(format!("{e:?}")))?;
    data.try_into_vec::<f32>()
        .map_err(|e| FeaturesError::Backend(format!("{e:?}")))
}

/// `y = x Wᵀ + b` over the last axis, with PyTorch's weight `W` of shape `[out, in]` stored
/// transposed (`[in, out]`) so that the forward pass is one matmul.
#[derive(Debug, Clone)]
pub(crate) struct Linear {
    w_in_out: Tensor<2>,
    bias: Option<Tensor<2>>,
    /// On burn's CPU device: `W` as row-major `[in, out]` and the bias, for a faer GEMM
    /// (multi-threaded, AVX-512 where the host has it; burn-flex's matmul measured ~2× slower).
    host: Option<(Vec<f32>, Vec<f32>)>,
}

impl Linear {
    /// From a PyTorch-layout weight `[out, in]` (row-major) and optional bias `[out]`.
    pub(crate) fn from_torch(
        weight_out_in: &[f32],
        bias: Option<&[f32]>,
        n_in: usize,
        n_out: usize,
        device: &Device,
    ) -> Self {
        let mut t = vec![0.0f32; n_in * n_out];
        for o in 0..n_out {
            for i in 0..n_in {
                t[i * n_out + o] = weight_out_in[o * n_in + i];
            }
        }
        let host = (*device == Device::flex()).then(|| {
            (
                t.clone(),
                bias.map_or_else(|| vec![0.0; n_out], <[f32]>::to_vec),
            )
        });
        Self {
            w_in_out: upload(t, [n_in, n_out], device),
            bias: bias.map(|b| upload(b.to_vec(), [1, n_out], device)),
            host,
        }
    }

    /// Read `{prefix}.weight` (and `{prefix}.bias` when `bias`) from a checkpoint.
    pub(crate) fn load(
        ck: &Checkpoint,
        prefix: &str,
        n_in: usize,
        n_out: usize,
        bias: bool,
        device: &Device,
    ) -> Result<Self> {
        let w = ck.get(&format!("{prefix}.weight"), &[n_out, n_in])?;
        let b = if bias {
            Some(ck.get(&format!("{prefix}.bias"), &[n_out])?)
        } else {
            None
        };
        Ok(Self::from_torch(
            &w.values,
            b.map(|b| b.values.as_slice()),
            n_in,
            n_out,
            device,
        ))
    }

    /// `x`: `[n, in]` -> `[n, out]`.
    pub(crate) fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        if self.host.is_some()
            && let Ok(values) = x.clone().into_data().try_into_vec::<f32>()
            && let Some(y) = self.forward_host(&values)
        {
            let n = x.dims()[0];
            let n_out = y.len() / n.max(1);
            return upload(y, [n, n_out], &x.device());
        }
        let y = x.matmul(self.w_in_out.clone());
        match &self.bias {
            Some(b) => y + b.clone(),
            None => y,
        }
    }
}

impl Linear {
    /// The layer on row-major `[n, in]` host values (CPU device only; `None` elsewhere), as a
    /// faer GEMM: `y = b + x W`.
    pub(crate) fn forward_host(&self, x: &[f32]) -> Option<Vec<f32>> {
        let (w, b) = self.host.as_ref()?;
        Some(linear(x, w, b))
    }

    /// The host weights: `W` as row-major `[in, out]` and the bias `[out]` (zeros when the layer
    /// has none); `None` off the CPU device.
    pub(crate) fn host_weights(&self) -> Option<(&[f32], &[f32])> {
        self.host
            .as_ref()
            .map(|(w, b)| (w.as_slice(), b.as_slice()))
    }
}

/// `len` zeros, written by all rayon threads: `vec![0.0; len]` zeroes on the calling thread
/// (or faults the pages in there), and at the matcher's sizes (2–12 MiB per buffer, several per
/// layer) that left the other core idle.
pub(crate) fn zeros(len: usize) -> Vec<f32> {
    use rayon::prelude::*;
    let mut v = Vec::with_capacity(len);
    v.par_extend(rayon::iter::repeat_n(0.0f32, len).with_min_len(1 << 15));
    v
}

/// `y = b + x W` on the host for row-major `x` `[n, in]`, `W` `[in, out]` and `b` `[out]`, as faer
/// GEMMs on all rayon threads (each output row first set to the bias, then accumulated onto).
///
/// When `W` is small (at most `SPLIT_MAX_WEIGHTS` values) the rows are split into one block
/// per thread, each a single-threaded GEMM: at LightGlue's shapes (1024 × 256 → 768, 1024 ×
/// 512 → 512) and DINOv2 S/14's (257 × 384 → 1152) that ran 10–28 % faster on 2 cores than
/// faer's own parallel GEMM, whose synchronisation costs more than packing `W` once per
/// thread. Larger weights (DINOv2 B/14's 768 ↔ 3072, 9 MiB) keep faer's split, which packs
/// `W` once: splitting 530 × 3072 → 768 was 8 % slower.
pub fn linear(x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
    linear_strided(x, w.len() / b.len(), w, b)
}

/// [`linear`] on the first `in` columns of `x`, whose `n` rows are `ld ≥ in` values apart
/// (`x.len() = n·ld`).
pub(crate) fn linear_strided(x: &[f32], ld: usize, w: &[f32], b: &[f32]) -> Vec<f32> {
    linear_residual(x, ld, w, b, None)
}

/// `y = r + b + x W`: [`linear_strided`] plus the residual `r` (`[n, out]`, row-major) when
/// given, added where each row is initialised, so a residual block's sum costs no pass of its own.
///
/// Rows are initialised by the thread whose GEMM accumulates onto them, in the split path:
/// writing `n·out` values on the calling thread first left the other core idle (at 2048
/// LightGlue points, 3–12 MiB per layer and call, about a tenth of the matcher's time with
/// the caller's sequential copies).
pub(crate) fn linear_residual(
    x: &[f32],
    ld: usize,
    w: &[f32],
    b: &[f32],
    residual: Option<&[f32]>,
) -> Vec<f32> {
    use rayon::prelude::*;
    let (n_out, n_in) = (b.len(), w.len() / b.len());
    assert!(
        ld >= n_in && x.len().is_multiple_of(ld),
        "x is [n, ld ≥ in]"
    );
    let n = x.len() / ld;
    if let Some(r) = residual {
        assert_eq!(r.len(), n * n_out, "the residual is [n, out]");
    }
    let mut y = zeros(n * n_out);
    // `y₀ = b (+ r)` on one block of rows (`first` its first row), then `y₀ += x W`.
    let block = |y: &mut [f32], x: &[f32], first: usize, par| {
        let rows = x.len() / ld;
        match residual {
            Some(r) => {
                let r = &r[first * n_out..(first + rows) * n_out];
                for (yr, rr) in y.chunks_exact_mut(n_out).zip(r.chunks_exact(n_out)) {
                    for ((o, &bv), &rv) in yr.iter_mut().zip(b).zip(rr) {
                        *o = bv + rv;
                    }
                }
            }
            None => y
                .chunks_exact_mut(n_out)
                .for_each(|yr| yr.copy_from_slice(b)),
        }
        faer::linalg::matmul::matmul(
            faer::MatMut::from_row_major_slice_mut(y, rows, n_out),
            faer::Accum::Add,
            faer::MatRef::from_row_major_slice_with_stride(x, rows, n_in, ld),
            faer::MatRef::from_row_major_slice(w, n_in, n_out),
            1.0,
            par,
        );
    };
    let threads = rayon::current_num_threads();
    if n_in * n_out <= SPLIT_MAX_WEIGHTS && threads > 1 && n >= threads * SPLIT_MIN_ROWS {
        let rows = n.div_ceil(threads);
        y.par_chunks_mut(rows * n_out)
            .zip(x.par_chunks(rows * ld))
            .enumerate()
            .for_each(|(t, (y, x))| block(y, x, t * rows, faer::Par::Seq));
    } else {
        block(&mut y, x, 0, faer::Par::rayon(0));
    }
    y
}

/// Largest weight matrix (values) for which [`linear`] splits rows across threads itself.
const SPLIT_MAX_WEIGHTS: usize = 1 << 20;
/// Fewest rows per thread for that split (below, one thread's GEMM would be mostly packing).
const SPLIT_MIN_ROWS: usize = 64;

/// Layer normalisation over the last axis with affine weight and bias, eps as PyTorch's 1e-5:
/// `y = (x − mean) / sqrt(var + eps) · γ + β`, with the biased variance.
#[derive(Debug, Clone)]
pub(crate) struct LayerNorm {
    gamma: Tensor<2>,
    beta: Tensor<2>,
    /// `(γ, β)` on the host, for the host kernels of the CPU device.
    pub(crate) host: (Vec<f32>, Vec<f32>),
}

impl LayerNorm {
    pub(crate) fn load(ck: &Checkpoint, prefix: &str, dim: usize, device: &Device) -> Result<Self> {
        let g = ck.get(&format!("{prefix}.weight"), &[dim])?;
        let b = ck.get(&format!("{prefix}.bias"), &[dim])?;
        Ok(Self {
            gamma: upload(g.values.clone(), [1, dim], device),
            beta: upload(b.values.clone(), [1, dim], device),
            host: (g.values.clone(), b.values.clone()),
        })
    }

    pub(crate) fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let (var, mean) = x.clone().var_mean_bias(1);
        let y = (x - mean) / (var + 1e-5).sqrt();
        y * self.gamma.clone() + self.beta.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both paths of [`linear`] (rows split per thread, and faer's parallel GEMM for a large
    /// `W`, and too few rows to split) against the definition `y_ij = b_j + Σ_k x_ik W_kj` in f64,
    /// also through a row stride and with a residual (`+ r_ij`).
    #[test]
    fn linear_equals_the_definition() {
        let value = |i: usize, s: f32| ((i as f32 * 0.618_034 + s).fract() - 0.5) * 0.5;
        for (n, n_in, n_out) in [(300, 64, 48), (7, 64, 48), (150, 1100, 1000), (129, 3, 5)] {
            let x: Vec<f32> = (0..n * n_in).map(|i| value(i, 0.1)).collect();
            let w: Vec<f32> = (0..n_in * n_out).map(|i| value(i, 0.3)).collect();
            let b: Vec<f32> = (0..n_out).map(|i| value(i, 0.7)).collect();
            let y = linear(&x, &w, &b);
            assert_eq!(y.len(), n * n_out);
            // The same rows read through a wider row stride, the padding NaN (read, it would
            // spread into the result).
            let ld = n_in + 5;
            let mut xs = vec![f32::NAN; n * ld];
            for (dst, src) in xs.chunks_mut(ld).zip(x.chunks(n_in)) {
                dst[..n_in].copy_from_slice(src);
            }
            let ys = linear_strided(&xs, ld, &w, &b);
            assert_eq!(ys.len(), n * n_out);
            // And with a residual added where the rows are initialised.
            let r: Vec<f32> = (0..n * n_out).map(|i| value(i, 0.9) * 3.0).collect();
            let yr = linear_residual(&xs, ld, &w, &b, Some(&r));
            for i in 0..n {
                for j in 0..n_out {
                    let want = f64::from(b[j])
                        + (0..n_in)
                            .map(|k| f64::from(x[i * n_in + k]) * f64::from(w[k * n_out + j]))
                            .sum::<f64>();
                    let k = i * n_out + j;
                    let cases = [
                        (y[k], 0.0, ""),
                        (ys[k], 0.0, "strided "),
                        (yr[k], f64::from(r[k]), "residual "),
                    ];
                    for (got, residual, path) in cases {
                        let (got, want) = (f64::from(got), want + residual);
                        assert!(
                            (got - want).abs() <= 1e-5 * (1.0 + want.abs()),
                            "{path}{n}×{n_in}→{n_out} [{i},{j}]: {got} vs {want}"
                        );
                    }
                }
            }
        }
    }
}
