//! LightGlue's transformer pieces (cvg/LightGlue semantics), on `[n, d]` descriptor tensors of
//! one image; `d = 256`, 4 heads of 64.
//!
//! * Positional encoding (learnable Fourier features): `p = Wr · kpt` (`Wr`: 2→32, no bias) on
//!   normalised keypoints; `cos p`, `sin p`, each value repeated twice → `[n, 64]`. Applied as
//!   rotary embedding to q and k of self-attention only: `t·cos + rotate_half(t)·sin`, with
//!   `rotate_half(x₀, x₁, …) = (−x₁, x₀, −x₃, x₂, …)`.
//! * Self block: `Wqkv` 256→768 whose output is laid out `(head, dim, {q,k,v})` (interleaved);
//!   the loader reorders its rows to `[q | k | v]`. Attention `softmax(q kᵀ / 8) v`, `out_proj`,
//!   then `x + FFN([x, msg])`.
//! * Cross block: shared `to_qk`, `to_v`, one similarity `S = (qk₀/√8)(qk₁/√8)ᵀ` per head;
//!   `m₀ = softmax_rows(S) v₁`, `m₁ = softmax_rows(Sᵀ) v₀`, `to_out`, then `x + FFN([x, m])`.
//! * FFN: Linear 512→512, LayerNorm(512), GELU (exact, erf), Linear 512→256.

use burn::tensor::activation::{gelu, softmax};
use burn::tensor::{Device, Tensor};

use super::{attention_cpu, host_ops};
use crate::error::Result;
use crate::nn::{LayerNorm, Linear, upload};
use crate::weights::Checkpoint;

/// Descriptor dimension inside LightGlue.
pub const DIM: usize = 256;
/// Attention heads.
pub const HEADS: usize = 4;
/// Dimension per head.
pub const HEAD_DIM: usize = DIM / HEADS;

/// Rotary encoding of one image's keypoints: `cos` and `sin`, each `[1, n, 64]`.
#[derive(Debug, Clone)]
pub struct Encoding {
    pub(crate) cos: Tensor<3>,
    pub(crate) sin: Tensor<3>,
}

impl Encoding {
    /// Keep the rows `keep` (point pruning).
    pub(crate) fn select(self, keep: Tensor<1, burn::tensor::Int>) -> Self {
        Self {
            cos: self.cos.select(1, keep.clone()),
            sin: self.sin.select(1, keep),
        }
    }
}

/// `LearnableFourierPositionalEncoding(M=2, dim=64)`.
#[derive(Debug, Clone)]
pub struct PosEnc {
    wr: Linear,
}

impl PosEnc {
    pub(crate) fn load(ck: &Checkpoint, device: &Device) -> Result<Self> {
        Ok(Self {
            wr: Linear::load(ck, "posenc.Wr", 2, HEAD_DIM / 2, false, device)?,
        })
    }

    /// `kpts`: normalised keypoints `[n, 2]`.
    pub(crate) fn forward(&self, kpts: Tensor<2>) -> Encoding {
        let p = self.wr.forward(kpts); // [n, 32]
        let [n, f] = p.dims();
        let twice = |t: Tensor<2>| {
            let t = t.unsqueeze_dim::<3>(2);
            Tensor::cat(vec![t.clone(), t], 2).reshape([1, n, 2 * f])
        };
        Encoding {
            cos: twice(p.clone().cos()),
            sin: twice(p.sin()),
        }
    }
}

/// `rotate_half` on the last axis of `[h, n, 64]`.
fn rotate_half(x: Tensor<3>) -> Tensor<3> {
    let [h, n, d] = x.dims();
    let pairs = x.reshape([h, n, d / 2, 2]);
    let x0 = pairs.clone().slice([0..h, 0..n, 0..d / 2, 0..1]);
    let x1 = pairs.slice([0..h, 0..n, 0..d / 2, 1..2]);
    Tensor::cat(vec![x1.neg(), x0], 3).reshape([h, n, d])
}

fn apply_rotary(enc: &Encoding, t: Tensor<3>) -> Tensor<3> {
    t.clone() * enc.cos.clone() + rotate_half(t) * enc.sin.clone()
}

/// `[n, 256]` → `[4, n, 64]`.
fn split_heads(x: Tensor<2>) -> Tensor<3> {
    let [n, _] = x.dims();
    x.reshape([n, HEADS, HEAD_DIM]).swap_dims(0, 1)
}

/// `[4, n, 64]` → `[n, 256]`.
fn merge_heads(x: Tensor<3>) -> Tensor<2> {
    let [_, n, _] = x.dims();
    x.swap_dims(0, 1).reshape([n, DIM])
}

/// Linear 512→512, LayerNorm, GELU, Linear 512→256.
#[derive(Debug, Clone)]
struct Ffn {
    l0: Linear,
    norm: LayerNorm,
    l3: Linear,
}

impl Ffn {
    fn load(ck: &Checkpoint, prefix: &str, device: &Device) -> Result<Self> {
        Ok(Self {
            l0: Linear::load(
                ck,
                &format!("{prefix}.ffn.0"),
                2 * DIM,
                2 * DIM,
                true,
                device,
            )?,
            norm: LayerNorm::load(ck, &format!("{prefix}.ffn.1"), 2 * DIM, device)?,
            l3: Linear::load(ck, &format!("{prefix}.ffn.3"), 2 * DIM, DIM, true, device)?,
        })
    }

    /// [`Ffn::residual`] on row-major host values (CPU device only).
    fn residual_host(&self, x: &[f32], message: &[f32]) -> Vec<f32> {
        let mut cat = Vec::with_capacity(2 * x.len());
        for (a, b) in x.chunks(DIM).zip(message.chunks(DIM)) {
            cat.extend_from_slice(a);
            cat.extend_from_slice(b);
        }
        let mut h = host_linear(&self.l0, &cat);
        host_ops::layer_norm_gelu(&mut h, &self.norm.host.0, &self.norm.host.1);
        let mut y = host_linear(&self.l3, &h);
        for (o, &v) in y.iter_mut().zip(x) {
            *o += v;
        }
        y
    }

    /// `x + FFN([x, message])`.
    fn residual(&self, x: Tensor<2>, message: Tensor<2>) -> Tensor<2> {
        let h = self.l0.forward(Tensor::cat(vec![x.clone(), message], 1));
        x + self.l3.forward(gelu(self.norm.forward(h)))
    }
}

/// Self-attention block.
#[derive(Debug, Clone)]
pub struct SelfBlock {
    wqkv: Linear,
    out_proj: Linear,
    ffn: Ffn,
}

impl SelfBlock {
    pub(crate) fn load(ck: &Checkpoint, prefix: &str, device: &Device) -> Result<Self> {
        let w = ck.get(&format!("{prefix}.Wqkv.weight"), &[3 * DIM, DIM])?;
        let b = ck.get(&format!("{prefix}.Wqkv.bias"), &[3 * DIM])?;
        let (w, b) = deinterleave_qkv(&w.values, &b.values);
        Ok(Self {
            wqkv: Linear::from_torch(&w, Some(&b), DIM, 3 * DIM, device),
            out_proj: Linear::load(ck, &format!("{prefix}.out_proj"), DIM, DIM, true, device)?,
            ffn: Ffn::load(ck, prefix, device)?,
        })
    }

    pub(crate) fn forward(&self, x: Tensor<2>, enc: &Encoding) -> Result<Tensor<2>> {
        let [n, _] = x.dims();
        let qkv = self.wqkv.forward(x.clone());
        let q = split_heads(qkv.clone().slice([0..n, 0..DIM]));
        let k = split_heads(qkv.clone().slice([0..n, DIM..2 * DIM]));
        let v = split_heads(qkv.slice([0..n, 2 * DIM..3 * DIM]));
        let q = apply_rotary(enc, q);
        let k = apply_rotary(enc, k);
        let scale = (HEAD_DIM as f64).powf(-0.5);
        let heads = softmax(q.matmul(k.swap_dims(1, 2)) * scale, 2).matmul(v);
        let message = self.out_proj.forward(merge_heads(heads));
        Ok(self.ffn.residual(x, message))
    }
}

impl SelfBlock {
    /// [`SelfBlock::forward`] of both images on row-major host values `x0` `[n0, 256]` and `x1`
    /// `[n1, 256]`, with their encodings' `(cos, sin)` as `[n, 64]` (CPU device only). The
    /// linear layers and the FFN run once on the stacked rows; the attention per image.
    pub(crate) fn forward_host_pair(
        &self,
        (x0, r0): (&[f32], (&[f32], &[f32])),
        (x1, r1): (&[f32], (&[f32], &[f32])),
    ) -> (Vec<f32>, Vec<f32>) {
        let (n0, n1) = (x0.len() / DIM, x1.len() / DIM);
        let x = [x0, x1].concat();
        let mut qkv = host_linear(&self.wqkv, &x);
        let (qkv0, qkv1) = qkv.split_at_mut(n0 * 3 * DIM);
        let scale = (HEAD_DIM as f32).powf(-0.5);
        let mut heads = vec![0.0f32; (n0 + n1) * DIM];
        let (h0, h1) = heads.split_at_mut(n0 * DIM);
        let attend = |qkv: &mut [f32], n: usize, rotary: (&[f32], &[f32]), out: &mut [f32]| {
            host_ops::rotate_qk(qkv, rotary);
            attention_cpu::self_attention(qkv, (HEADS, n, HEAD_DIM), scale, out);
        };
        rayon::join(|| attend(qkv0, n0, r0, h0), || attend(qkv1, n1, r1, h1));
        let message = host_linear(&self.out_proj, &heads);
        split_rows(self.ffn.residual_host(&x, &message), n0)
    }
}

/// Rows `[0, n0)` and the rest of a row-major `[·, 256]` matrix.
fn split_rows(mut y: Vec<f32>, n0: usize) -> (Vec<f32>, Vec<f32>) {
    let y1 = y.split_off(n0 * DIM);
    (y, y1)
}

/// A linear layer of a block loaded on the CPU device (which keeps host weights).
fn host_linear(l: &Linear, x: &[f32]) -> Vec<f32> {
    l.forward_host(x)
        .expect("layers on the CPU device keep host weights")
}

/// Reorder `Wqkv` rows from PyTorch's `(head, dim, {q,k,v})` layout (row `h·192 + d·3 + c`) to
/// `[q | k | v]` with heads contiguous (row `c·256 + h·64 + d`).
pub fn deinterleave_qkv(weight: &[f32], bias: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let mut w = vec![0.0f32; weight.len()];
    let mut b = vec![0.0f32; bias.len()];
    for h in 0..HEADS {
        for d in 0..HEAD_DIM {
            for c in 0..3 {
                let old = h * 3 * HEAD_DIM + d * 3 + c;
                let new = c * DIM + h * HEAD_DIM + d;
                w[new * DIM..(new + 1) * DIM].copy_from_slice(&weight[old * DIM..(old + 1) * DIM]);
                b[new] = bias[old];
            }
        }
    }
    (w, b)
}

/// Cross-attention block.
#[derive(Debug, Clone)]
pub struct CrossBlock {
    to_qk: Linear,
    to_v: Linear,
    to_out: Linear,
    ffn: Ffn,
}

impl CrossBlock {
    pub(crate) fn load(ck: &Checkpoint, prefix: &str, device: &Device) -> Result<Self> {
        Ok(Self {
            to_qk: Linear::load(ck, &format!("{prefix}.to_qk"), DIM, DIM, true, device)?,
            to_v: Linear::load(ck, &format!("{prefix}.to_v"), DIM, DIM, true, device)?,
            to_out: Linear::load(ck, &format!("{prefix}.to_out"), DIM, DIM, true, device)?,
            ffn: Ffn::load(ck, prefix, device)?,
        })
    }

    pub(crate) fn forward(&self, x0: Tensor<2>, x1: Tensor<2>) -> Result<(Tensor<2>, Tensor<2>)> {
        let s = (HEAD_DIM as f64).powf(-0.25);
        let qk0 = split_heads(self.to_qk.forward(x0.clone())) * s;
        let qk1 = split_heads(self.to_qk.forward(x1.clone())) * s;
        let v0 = split_heads(self.to_v.forward(x0.clone()));
        let v1 = split_heads(self.to_v.forward(x1.clone()));
        let sim = qk0.matmul(qk1.swap_dims(1, 2)); // [4, n, m]
        let m0 = softmax(sim.clone(), 2).matmul(v1);
        let m1 = softmax(sim.swap_dims(1, 2), 2).matmul(v0);
        let m0 = self.to_out.forward(merge_heads(m0));
        let m1 = self.to_out.forward(merge_heads(m1));
        Ok((self.ffn.residual(x0, m0), self.ffn.residual(x1, m1)))
    }
}

impl CrossBlock {
    /// [`CrossBlock::forward`] on row-major host values `x0` `[n, 256]`, `x1` `[m, 256]`. The
    /// linear layers and the FFN run once on the stacked rows of both images.
    pub(crate) fn forward_host(&self, x0: &[f32], x1: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let (n, m) = (x0.len() / DIM, x1.len() / DIM);
        let x = [x0, x1].concat();
        let (qk, v) = (host_linear(&self.to_qk, &x), host_linear(&self.to_v, &x));
        // Both sides scaled by d^-¼ in the reference: the similarity by d^-½.
        let scale = (HEAD_DIM as f32).powf(-0.5);
        let mut message = vec![0.0f32; (n + m) * DIM];
        attention_cpu::cross_attention(&qk, &v, (HEADS, n, m, HEAD_DIM), scale, &mut message);
        let message = host_linear(&self.to_out, &message);
        split_rows(self.ffn.residual_host(&x, &message), n)
    }
}

/// Upload a `[n, 2]` keypoint array.
pub(crate) fn upload_kpts(kpts: &[[f32; 2]], device: &Device) -> Tensor<2> {
    let n = kpts.len();
    upload(kpts.iter().flatten().copied().collect(), [n, 2], device)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference takes `Wqkv(x).unflatten(-1, (heads, -1, 3))` and reads `[..., 0|1|2]` as
    /// q|k|v. Check our reordered rows against that reading on an arbitrary matrix.
    #[test]
    fn deinterleaved_rows_give_the_reference_q_k_v() {
        let w: Vec<f32> = (0..3 * DIM * DIM)
            .map(|i| ((i * 7919) % 1009) as f32)
            .collect();
        let b: Vec<f32> = (0..3 * DIM).map(|i| i as f32).collect();
        let x: Vec<f32> = (0..DIM).map(|i| ((i * 13) % 11) as f32 - 5.0).collect();
        let y = |w: &[f32], b: &[f32], o: usize| -> f32 {
            w[o * DIM..(o + 1) * DIM]
                .iter()
                .zip(&x)
                .map(|(a, c)| a * c)
                .sum::<f32>()
                + b[o]
        };
        let (w2, b2) = deinterleave_qkv(&w, &b);
        for c in 0..3 {
            for h in 0..HEADS {
                for d in 0..HEAD_DIM {
                    // unflatten (heads, head_dim, 3): flat index = (h * head_dim + d) * 3 + c.
                    let reference = y(&w, &b, (h * HEAD_DIM + d) * 3 + c);
                    assert_eq!(y(&w2, &b2, c * DIM + h * HEAD_DIM + d), reference);
                }
            }
        }
    }
}
