//! The DISK U-Net (kornia `Unet(in_features=3, size=5, down=[16,32,64,64,64], up=[64,64,64,129])`).
//!
//! Every convolution is 5×5, stride 1, zero padding 2 ("same"), with bias. A conv block is
//! `InstanceNorm2d(c_in)` (no affine, eps 1e-5, biased variance over H·W) → `PReLU(c_in)` →
//! conv; the first down block has neither norm nor PReLU. Down blocks 1–4 start with a 2×2
//! average pool (stride 2). Up blocks upsample ×2 bilinearly (half-pixel centres, i.e.
//! `align_corners=False`), concatenate `[upsampled, skip]` along channels, then run a conv block.
//! Output: 129 channels at input resolution, 0..128 descriptors, 128 the detection logits.

use burn::tensor::module::{avg_pool2d, conv2d, interpolate};
use burn::tensor::ops::{AvgPoolOptions, ConvOptions, InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor, activation::prelu};

use super::conv_cpu::{HostConv, PaddedInput};
use super::resample_cpu::{avg_pool2, upsample2};
use super::winograd_cpu::WinogradConv;
use crate::error::Result;
use crate::nn::{download, upload};
use crate::weights::Checkpoint;

/// Kernel size of every convolution.
pub const KERNEL: usize = 5;
/// Channels after each down block.
pub const DOWN: [usize; 5] = [16, 32, 64, 64, 64];
/// Channels after each up block.
pub const UP: [usize; 4] = [64, 64, 64, 129];
/// Input height and width must be multiples of this (four 2× downsamplings).
pub const SIZE_DIVISOR: usize = 16;

/// Input channels from which a block's convolution runs as Winograd F(2×2, 5×5) on the host
/// (2.8× fewer multiplications; with DISK's 3 input channels the transforms would dominate).
const WINOGRAD_MIN_CHANNELS: usize = 16;

/// A conv block's host kernels (burn's CPU device).
#[derive(Debug, Clone)]
struct HostBlock {
    /// Shifted-GEMM convolution (any map size).
    direct: HostConv,
    /// Winograd convolution, used on even map sizes.
    winograd: Option<WinogradConv>,
    /// PReLU slopes, absent in the first block.
    alpha: Option<Vec<f32>>,
}

/// Norm → PReLU → 5×5 conv.
#[derive(Debug, Clone)]
struct ConvBlock {
    /// PReLU slopes `[c_in]`, absent in the first block (which also has no norm).
    prelu: Option<Tensor<1>>,
    weight: Tensor<4>,
    bias: Tensor<1>,
    /// The fused host version of the block (burn's CPU device).
    host: Option<HostBlock>,
}

impl ConvBlock {
    fn load(
        ck: &Checkpoint,
        prefix: &str,
        c_in: usize,
        c_out: usize,
        gated: bool,
        device: &Device,
    ) -> Result<Self> {
        let alpha = if gated {
            Some(
                ck.get(&format!("{prefix}.1.weight"), &[c_in])?
                    .values
                    .clone(),
            )
        } else {
            None
        };
        let w = ck.get(
            &format!("{prefix}.3.weight"),
            &[c_out, c_in, KERNEL, KERNEL],
        )?;
        let b = ck.get(&format!("{prefix}.3.bias"), &[c_out])?;
        let host = (*device == Device::flex()).then(|| HostBlock {
            direct: HostConv::new(&w.values, &b.values, c_in, c_out),
            winograd: (c_in >= WINOGRAD_MIN_CHANNELS)
                .then(|| WinogradConv::new(&w.values, &b.values, c_in, c_out)),
            alpha: alpha.clone(),
        });
        Ok(Self {
            prelu: alpha.map(|a| upload(a, [c_in], device)),
            weight: upload(w.values.clone(), [c_out, c_in, KERNEL, KERNEL], device),
            bias: upload(b.values.clone(), [c_out], device),
            host,
        })
    }

    /// The fused host block on the channel-wise concatenation of `inputs`, each `(values, C_k)`
    /// with `C_k` row-major `h × w` planes. Only for blocks loaded on the CPU device.
    fn forward_host(&self, inputs: &[(&[f32], usize)], h: usize, w: usize) -> Vec<f32> {
        let host = self.host.as_ref().expect("host block");
        let planes: Vec<&[f32]> = inputs
            .iter()
            .flat_map(|&(v, c)| v[..c * h * w].chunks(h * w))
            .collect();
        let x = PaddedInput::new(&planes, h, w, host.alpha.as_deref());
        match &host.winograd {
            Some(wino) if h.is_multiple_of(2) && w.is_multiple_of(2) => wino.forward(&x),
            _ => host.direct.forward(&x),
        }
    }

    /// The block on the channel-wise concatenation of `inputs` (each `[B, C_k, H, W]`) with
    /// burn's operations.
    fn forward(&self, inputs: Vec<Tensor<4>>) -> Tensor<4> {
        let x = Tensor::cat(inputs, 1);
        let x = match &self.prelu {
            Some(alpha) => prelu(instance_norm(x), alpha.clone()),
            None => x,
        };
        let pad = KERNEL / 2;
        conv2d(
            x,
            self.weight.clone(),
            Some(self.bias.clone()),
            ConvOptions::new([1, 1], [pad, pad], [1, 1], 1),
        )
    }
}

/// `InstanceNorm2d` without affine parameters: per sample and channel,
/// `(x − mean) / sqrt(var + 1e-5)` with the biased variance over H·W.
///
/// The statistics are reduced in two stages (over W, then over H). A single f32 reduction over
/// the ~3·10⁵ pixels of a full-resolution map drifts by ~1e-4 relative, which shifted every
/// logit by ~7e-3 against PyTorch's (cascade-summed) statistics; two stages bring the whole
/// heatmap back to the reference's own f32 error.
fn instance_norm(x: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    let t = x.reshape([b * c, h, w]);
    let mean = t.clone().mean_dim(2).mean_dim(1);
    let centred = t - mean;
    let var = centred.clone().square().mean_dim(2).mean_dim(1);
    (centred / (var + 1e-5).sqrt()).reshape([b, c, h, w])
}

/// The U-Net with its weights on one device.
#[derive(Debug, Clone)]
pub struct Unet {
    down: Vec<ConvBlock>,
    up: Vec<ConvBlock>,
}

impl Unet {
    /// Load from DISK's state dict (keys `unet.path_down.{i}.1.{1,3}.*`, `unet.path_up.{i}.conv.{1,3}.*`).
    pub fn load(ck: &Checkpoint, device: &Device) -> Result<Self> {
        let mut down = Vec::new();
        let mut c_in = 3;
        for (i, &c_out) in DOWN.iter().enumerate() {
            down.push(ConvBlock::load(
                ck,
                &format!("unet.path_down.{i}.1"),
                c_in,
                c_out,
                i > 0,
                device,
            )?);
            c_in = c_out;
        }
        let mut up = Vec::new();
        let horizontal = [DOWN[3], DOWN[2], DOWN[1], DOWN[0]];
        let mut c_bot = DOWN[4];
        for (i, (&c_out, &c_hor)) in UP.iter().zip(horizontal.iter()).enumerate() {
            up.push(ConvBlock::load(
                ck,
                &format!("unet.path_up.{i}.conv"),
                c_bot + c_hor,
                c_out,
                true,
                device,
            )?);
            c_bot = c_out;
        }
        Ok(Self { down, up })
    }

    /// Run the blocks with burn's own operations instead of the fused host kernel (a no-op off
    /// the CPU device, where burn's are always used); for comparisons.
    pub fn with_burn_conv(mut self) -> Self {
        for b in self.down.iter_mut().chain(self.up.iter_mut()) {
            b.host = None;
        }
        self
    }

    /// `x`: `[B, 3, H, W]` with H, W multiples of [`SIZE_DIVISOR`] → `[B, 129, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Result<Tensor<4>> {
        if self.is_host() {
            return self.forward_host(x);
        }
        let mut skips = Vec::with_capacity(self.down.len());
        let mut f = x;
        for (i, block) in self.down.iter().enumerate() {
            if i > 0 {
                f = avg_pool2d(f, AvgPoolOptions::new([2, 2]).with_stride([2, 2]));
            }
            f = block.forward(vec![f]);
            skips.push(f.clone());
        }
        // skips = [d0 (16, 1/1), d1 (32, 1/2), d2 (64, 1/4), d3 (64, 1/8), d4 (64, 1/16)]
        skips.pop();
        for block in &self.up {
            let [_, _, h, w] = f.dims();
            let up = interpolate(
                f,
                InterpolateOptions::new(InterpolateMode::Bilinear)
                    .with_align_corners(false)
                    .with_output_size([2 * h, 2 * w]),
            );
            let hor = skips.pop().expect("one skip per up block");
            f = block.forward(vec![up, hor]);
        }
        Ok(f)
    }

    /// Whether the blocks run on the host kernels (loaded on burn's CPU device).
    pub(crate) fn is_host(&self) -> bool {
        self.down.iter().chain(&self.up).all(|b| b.host.is_some())
    }

    /// [`Unet::forward`] on the host (burn's CPU device).
    fn forward_host(&self, x: Tensor<4>) -> Result<Tensor<4>> {
        let [b, _, h, w] = x.dims();
        let device = x.device();
        let input = download(x)?;
        let per_sample = input.len() / b.max(1);
        let mut out = Vec::with_capacity(b * UP[3] * h * w);
        for sample in input.chunks(per_sample) {
            out.extend(self.forward_host_values(sample, h, w));
        }
        let c = out.len() / (b * h * w);
        Ok(upload(out, [b, c, h, w], &device))
    }

    /// One sample on the host: `[3, h, w]` row-major → `[129, h, w]` row-major, with the same
    /// operations as [`Unet::forward`] on row-major planes and each conv block fused (see
    /// `conv_cpu`, `winograd_cpu`). Only for a U-Net loaded on the CPU device.
    pub(crate) fn forward_host_values(&self, sample: &[f32], h0: usize, w0: usize) -> Vec<f32> {
        let (mut h, mut w) = (h0, w0);
        let mut f = self.down[0].forward_host(&[(sample, 3)], h, w);
        let mut skips = Vec::with_capacity(self.down.len());
        for block in &self.down[1..] {
            let c = f.len() / (h * w);
            let pooled = avg_pool2(&f, c, h, w);
            skips.push((f, h, w));
            (h, w) = (h / 2, w / 2);
            f = block.forward_host(&[(&pooled, c)], h, w);
        }
        for block in &self.up {
            let c = f.len() / (h * w);
            let up = upsample2(&f, c, h, w);
            let (hor, hh, hw) = skips.pop().expect("one skip per up block");
            (h, w) = (hh, hw);
            f = block.forward_host(&[(&up, c), (&hor, hor.len() / (h * w))], h, w);
        }
        f
    }
}
