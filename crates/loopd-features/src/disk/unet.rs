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

use super::conv_cpu::HostConv;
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

/// Norm → PReLU → 5×5 conv.
#[derive(Debug, Clone)]
struct ConvBlock {
    /// PReLU slopes `[c_in]`, absent in the first block (which also has no norm).
    prelu: Option<Tensor<1>>,
    weight: Tensor<4>,
    bias: Tensor<1>,
    /// The same convolution as im2col + faer GEMM (opt-in on burn's CPU device).
    host: Option<HostConv>,
    use_host: bool,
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
        let prelu = if gated {
            Some(upload(
                ck.get(&format!("{prefix}.1.weight"), &[c_in])?
                    .values
                    .clone(),
                [c_in],
                device,
            ))
        } else {
            None
        };
        let w = ck.get(
            &format!("{prefix}.3.weight"),
            &[c_out, c_in, KERNEL, KERNEL],
        )?;
        let b = ck.get(&format!("{prefix}.3.bias"), &[c_out])?;
        let host = (*device == Device::flex())
            .then(|| HostConv::new(w.values.clone(), b.values.clone(), c_in, c_out, KERNEL));
        Ok(Self {
            prelu,
            weight: upload(w.values.clone(), [c_out, c_in, KERNEL, KERNEL], device),
            bias: upload(b.values.clone(), [c_out], device),
            host,
            use_host: false,
        })
    }

    fn forward(&self, x: Tensor<4>) -> Result<Tensor<4>> {
        let x = match &self.prelu {
            Some(alpha) => prelu(instance_norm(x), alpha.clone()),
            None => x,
        };
        if let Some(host) = self.host.as_ref().filter(|_| self.use_host) {
            let [b, c, h, w] = x.dims();
            let device = x.device();
            let values = download(x)?;
            let mut out = Vec::with_capacity(b * self.bias.dims()[0] * h * w);
            for s in 0..b {
                out.extend(host.forward(&values[s * c * h * w..(s + 1) * c * h * w], h, w));
            }
            let c_out = out.len() / (b * h * w);
            return Ok(upload(out, [b, c_out, h, w], &device));
        }
        let pad = KERNEL / 2;
        Ok(conv2d(
            x,
            self.weight.clone(),
            Some(self.bias.clone()),
            ConvOptions::new([1, 1], [pad, pad], [1, 1], 1),
        ))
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

    /// Run the convolutions as im2col + faer GEMM on the host (CPU device only; a no-op
    /// elsewhere). Off by default: measured slower than burn-flex's convolution on this
    /// machine (see the crate's bench example).
    pub fn with_host_conv(mut self) -> Self {
        for b in self.down.iter_mut().chain(self.up.iter_mut()) {
            b.use_host = b.host.is_some();
        }
        self
    }

    /// `x`: `[B, 3, H, W]` with H, W multiples of [`SIZE_DIVISOR`] → `[B, 129, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Result<Tensor<4>> {
        let mut skips = Vec::with_capacity(self.down.len());
        let mut f = x;
        for (i, block) in self.down.iter().enumerate() {
            if i > 0 {
                f = avg_pool2d(f, AvgPoolOptions::new([2, 2]).with_stride([2, 2]));
            }
            f = block.forward(f)?;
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
            f = block.forward(Tensor::cat(vec![up, hor], 1))?;
        }
        Ok(f)
    }
}
