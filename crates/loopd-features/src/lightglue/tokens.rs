//! One image's point tokens between LightGlue's layers: burn tensors on a device, or row-major
//! host values on burn's CPU device, where every layer (blocks, confidences, pruning) then runs
//! on the host kernels without a tensor round trip per block.

use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Int, Tensor, TensorData};

use super::assign::Assignment;
use super::layers::{Arch, CrossBlock, Encoding, SelfBlock};
use crate::error::Result;
use crate::nn::{Linear, download, upload};

/// Descriptors `[n, 256]` and their rotary encoding: on a device `cos`, `sin` as `[1, n, 64]`
/// tensors; on the host as `[n, 32]`, one value per frequency (the encoding repeats each
/// frequency's value at dimensions `2p` and `2p + 1`; [`half_frequencies`]).
// Two values per match, moved once per layer: boxing the larger variant would buy nothing.
#[allow(clippy::large_enum_variant)]
pub(crate) enum Tokens {
    Device {
        x: Tensor<2>,
        enc: Encoding,
    },
    Host {
        x: Vec<f32>,
        cos: Vec<f32>,
        sin: Vec<f32>,
    },
}

/// Host tokens as `(x, (cos, sin))`.
type HostView<'a> = (&'a [f32], (&'a [f32], &'a [f32]));

/// `σ(v)` element-wise.
fn sigmoid_host(v: Vec<f32>) -> Vec<f32> {
    v.into_iter().map(|z| 1.0 / (1.0 + (-z).exp())).collect()
}

/// `[n, 64]` rotary values `t` whose dimensions `2p`, `2p + 1` hold the same value (as
/// `LearnableFourierPositionalEncoding` builds them, `repeat_interleave(2)`) as `[n, 32]`:
/// `t[·, 2p]`.
fn half_frequencies(t: &[f32]) -> Vec<f32> {
    t.iter().step_by(2).copied().collect()
}

/// The inverse of [`half_frequencies`]: each value twice.
fn repeat_frequencies(t: &[f32]) -> Vec<f32> {
    t.iter().flat_map(|&v| [v, v]).collect()
}

impl Tokens {
    /// Tokens on `device`, moved to the host when it is the CPU device.
    pub(crate) fn new(x: Tensor<2>, enc: Encoding, device: &Device) -> Result<Self> {
        if *device == Device::flex() {
            return Ok(Self::Host {
                x: download(x)?,
                cos: half_frequencies(&download(enc.cos)?),
                sin: half_frequencies(&download(enc.sin)?),
            });
        }
        Ok(Self::Device { x, enc })
    }

    /// When both images' tokens are on the host, replaces their values with
    /// `f((x₀, (cos₀, sin₀)), (x₁, (cos₁, sin₁)))` (encodings kept); otherwise gives them back.
    // Both variants hold the same two tokens, moved once per layer (as the enum note above).
    #[allow(clippy::result_large_err)]
    fn map_host_pair(
        a: Self,
        b: Self,
        f: impl FnOnce(HostView<'_>, HostView<'_>) -> (Vec<f32>, Vec<f32>),
    ) -> std::result::Result<(Self, Self), (Self, Self)> {
        match (a, b) {
            (
                Self::Host {
                    x: x0,
                    cos: c0,
                    sin: s0,
                },
                Self::Host {
                    x: x1,
                    cos: c1,
                    sin: s1,
                },
            ) => {
                let (y0, y1) = f((&x0, (&c0, &s0)), (&x1, (&c1, &s1)));
                let host = |x, cos, sin| Self::Host { x, cos, sin };
                Ok((host(y0, c0, s0), host(y1, c1, s1)))
            }
            other => Err(other),
        }
    }

    /// The self-attention block of each image (on the host: both in one pass).
    pub(crate) fn self_blocks(a: Self, b: Self, block: &SelfBlock) -> Result<(Self, Self)> {
        match Self::map_host_pair(a, b, |x0, x1| block.forward_host_pair(x0, x1)) {
            Ok(pair) => Ok(pair),
            Err((a, b)) => Ok((a.self_block(block)?, b.self_block(block)?)),
        }
    }

    /// The self-attention block on device tokens (host tokens are moved to the device of
    /// burn's CPU backend first; [`Tokens::self_blocks`] keeps them on the host).
    fn self_block(self, block: &SelfBlock) -> Result<Self> {
        let (x, enc) = match self {
            Self::Device { x, enc } => (x, enc),
            host => {
                let Self::Device { x, enc } = host.into_device(block.arch(), &Device::flex())?
                else {
                    unreachable!("into_device returns device tokens")
                };
                (x, enc)
            }
        };
        Ok(Self::Device {
            x: block.forward(x, &enc)?,
            enc,
        })
    }

    /// The cross-attention block of the two images.
    pub(crate) fn cross_block(a: Self, b: Self, block: &CrossBlock) -> Result<(Self, Self)> {
        let (a, b) = match Self::map_host_pair(a, b, |x0, x1| block.forward_host(x0.0, x1.0)) {
            Ok(pair) => return Ok(pair),
            Err(pair) => pair,
        };
        // Both images' tokens live on one device; a host side (never made together
        // with a device side) would be moved to it.
        let device = match (&a, &b) {
            (Self::Device { x, .. }, _) | (_, Self::Device { x, .. }) => x.device(),
            _ => unreachable!("the both-host case is handled above"),
        };
        let arch = block.arch();
        let (a, b) = (a.into_device(arch, &device)?, b.into_device(arch, &device)?);
        let (Self::Device { x: x0, enc: e0 }, Self::Device { x: x1, enc: e1 }) = (a, b) else {
            unreachable!("into_device returns device tokens")
        };
        let (y0, y1) = block.forward(x0, x1)?;
        Ok((
            Self::Device { x: y0, enc: e0 },
            Self::Device { x: y1, enc: e1 },
        ))
    }

    /// `σ(linear(x))` per point (token confidence), on the host.
    pub(crate) fn confidence(&self, linear: &Linear) -> Result<Vec<f32>> {
        match self {
            Self::Device { x, .. } => download(sigmoid(linear.forward(x.clone()))),
            Self::Host { x, .. } => Ok(sigmoid_host(
                linear
                    .forward_host(x)
                    .expect("host tokens come with host weights"),
            )),
        }
    }

    /// Matchability `σ(z)` per point, on the host.
    pub(crate) fn matchability(&self, assignment: &Assignment) -> Result<Vec<f32>> {
        match self {
            Self::Device { x, .. } => assignment.matchability(x.clone()),
            Self::Host { x, .. } => Ok(sigmoid_host(assignment.matchability_logits_host(x))),
        }
    }

    /// Keep the rows `keep` (point pruning).
    pub(crate) fn select(self, keep: &[usize], arch: Arch, device: &Device) -> Self {
        match self {
            Self::Device { x, enc } => {
                let idx: Vec<i64> = keep.iter().map(|&k| k as i64).collect();
                let t = Tensor::<1, Int>::from_data(TensorData::new(idx, [keep.len()]), device);
                Self::Device {
                    x: x.select(0, t.clone()),
                    enc: enc.select(t),
                }
            }
            Self::Host { x, cos, sin } => {
                // Blocks of rows gathered in parallel (on the calling thread alone, the other
                // core waited).
                let rows = |v: &[f32], d: usize| -> Vec<f32> {
                    use rayon::prelude::*;
                    let mut out = crate::nn::zeros(keep.len() * d);
                    out.par_chunks_mut(64 * d)
                        .zip(keep.par_chunks(64))
                        .for_each(|(dst, ks)| {
                            for (row, &k) in dst.chunks_exact_mut(d).zip(ks) {
                                row.copy_from_slice(&v[k * d..(k + 1) * d]);
                            }
                        });
                    out
                };
                Self::Host {
                    x: rows(&x, arch.dim),
                    cos: rows(&cos, arch.head_dim() / 2),
                    sin: rows(&sin, arch.head_dim() / 2),
                }
            }
        }
    }

    /// The descriptors `[n, 256]` when the tokens are on the host.
    pub(crate) fn host_x(&self) -> Option<&[f32]> {
        match self {
            Self::Host { x, .. } => Some(x),
            Self::Device { .. } => None,
        }
    }

    /// The descriptors as a tensor on `device`.
    pub(crate) fn into_tensor(self, arch: Arch, device: &Device) -> Tensor<2> {
        match self {
            Self::Device { x, .. } => x,
            Self::Host { x, .. } => {
                let n = x.len() / arch.dim;
                upload(x, [n, arch.dim], device)
            }
        }
    }

    /// The tokens as tensors on `device`.
    fn into_device(self, arch: Arch, device: &Device) -> Result<Self> {
        Ok(match self {
            Self::Device { .. } => self,
            Self::Host { x, cos, sin } => {
                let (n, hd) = (x.len() / arch.dim, arch.head_dim());
                Self::Device {
                    x: upload(x, [n, arch.dim], device),
                    enc: Encoding {
                        cos: upload(repeat_frequencies(&cos), [1, n, hd], device),
                        sin: upload(repeat_frequencies(&sin), [1, n, hd], device),
                    },
                }
            }
        })
    }
}
