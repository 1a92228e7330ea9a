//! DINOv2's transformer blocks on the host, for burn's CPU device (`flex`).
//!
//! The math is [`super::model`]'s, on row-major `[N, C]` token slices of one image:
//! `x += ls1 ⊙ proj(attn(LN₁ x))`, `x += ls2 ⊙ ffn(LN₂ x)`. LayerNorm (eps from the config)
//! uses the biased variance as PyTorch does. The linear layers are faer GEMMs on all rayon
//! threads (`y = b + x·W`, `W` stored `[in, out]`); the attention is loopd-features' host
//! kernel (per head `softmax(QKᵀ/√d)·V`, heads in parallel); GELU is the exact `x·Φ(x)` with
//! PyTorch's vectorised erf; SwiGLU is `silu(h₁) ⊙ h₂` over the two halves of `w12`'s output.
//! burn-flex runs the same block with a pass over memory per elementwise operation and a
//! single-threaded matmul; here each row is normalised, activated and added in one pass.

use loopd_features::host_kernels::{exp_f32, gelu, layer_norm, linear, self_attention};
use rayon::prelude::*;

use crate::dinov2::config::{DinoV2Config, FfnKind};
use crate::dinov2::load::HostBlock;

/// One linear layer: `W` `[in, out]` row-major, bias `[out]`.
pub(crate) struct HostLinear {
    w: Vec<f32>,
    b: Vec<f32>,
}

impl HostLinear {
    fn new((w, b): (crate::weights::HostTensor, crate::weights::HostTensor)) -> Self {
        Self {
            w: w.data,
            b: b.data,
        }
    }

    /// `y = b + x·W` for row-major `x` `[n, in]`.
    fn forward(&self, x: &[f32]) -> Vec<f32> {
        linear(x, &self.w, &self.b)
    }
}

/// LayerNorm parameters.
pub(crate) struct HostNorm {
    gamma: Vec<f32>,
    beta: Vec<f32>,
}

impl HostNorm {
    fn new((g, b): (crate::weights::HostTensor, crate::weights::HostTensor)) -> Self {
        Self {
            gamma: g.data,
            beta: b.data,
        }
    }

    /// `(x − mean) / √(var + eps) · γ + β` per row of `x` `[n, C]`, rows in parallel
    /// (loopd-features' vectorised host kernel).
    pub(crate) fn forward(&self, x: &[f32], eps: f32) -> Vec<f32> {
        layer_norm(x, &self.gamma, &self.beta, eps)
    }
}

/// One block's parameters on the host.
pub(crate) struct HostBlockParams {
    norm1: HostNorm,
    qkv: HostLinear,
    proj: HostLinear,
    ls1: Vec<f32>,
    norm2: HostNorm,
    ffn_in: HostLinear,
    ffn_out: HostLinear,
    ls2: Vec<f32>,
}

impl HostBlockParams {
    pub(crate) fn new(b: HostBlock) -> Self {
        Self {
            norm1: HostNorm::new(b.norm1),
            qkv: HostLinear::new(b.qkv),
            proj: HostLinear::new(b.proj),
            ls1: b.ls1.data,
            norm2: HostNorm::new(b.norm2),
            ffn_in: HostLinear::new(b.ffn_in),
            ffn_out: HostLinear::new(b.ffn_out),
            ls2: b.ls2.data,
        }
    }

    /// `qkv(LN₁ x)`: `[n, 3C]`, columns `[q | k | v]`, each the heads concatenated.
    pub(crate) fn qkv(&self, x: &[f32], cfg: &DinoV2Config) -> Vec<f32> {
        self.qkv
            .forward(&self.norm1.forward(x, cfg.layer_norm_eps as f32))
    }

    /// The whole block, in place on `x` `[n, C]`.
    pub(crate) fn forward(&self, x: &mut [f32], cfg: &DinoV2Config) {
        let c = cfg.embed_dim;
        let n = x.len() / c;
        let heads = cfg.num_heads;
        let hd = cfg.head_dim();
        let qkv = self.qkv(x, cfg);
        // The attention reads the heads from `[n, 3C]` and writes them side by side.
        let mut merged = vec![0.0f32; n * c];
        self_attention(&qkv, (heads, n, hd), 1.0 / (hd as f32).sqrt(), &mut merged);
        drop(qkv);
        let p = self.proj.forward(&merged);
        add_scaled(x, &p, &self.ls1);
        let h = self.norm2.forward(x, cfg.layer_norm_eps as f32);
        let mut h = self.ffn_in.forward(&h);
        let h = match cfg.ffn {
            FfnKind::Mlp => {
                gelu(&mut h);
                h
            }
            FfnKind::SwiGlu => {
                let hid = cfg.ffn_hidden;
                let mut g = vec![0.0f32; n * hid];
                g.par_chunks_mut(hid)
                    .zip(h.par_chunks(2 * hid))
                    .for_each(|(o, row)| {
                        let (a, b) = row.split_at(hid);
                        for ((o, &a), &b) in o.iter_mut().zip(a).zip(b) {
                            *o = a / (1.0 + exp_f32(-a)) * b;
                        }
                    });
                g
            }
        };
        let f = self.ffn_out.forward(&h);
        add_scaled(x, &f, &self.ls2);
    }
}

/// `x += s ⊙ y` per row (`s` broadcast over rows).
fn add_scaled(x: &mut [f32], y: &[f32], s: &[f32]) {
    let c = s.len();
    x.par_chunks_mut(c * 8)
        .zip(y.par_chunks(c * 8))
        .for_each(|(xr, yr)| {
            for (xrow, yrow) in xr.chunks_mut(c).zip(yr.chunks(c)) {
                for ((xv, &yv), &sv) in xrow.iter_mut().zip(yrow).zip(s) {
                    *xv += sv * yv;
                }
            }
        });
}
