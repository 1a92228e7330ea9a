//! The DINOv2 vision transformer forward pass on burn (any device: `flex` CPU, `wgpu` GPU).
//!
//! Tokens: `x = [cls; patches] + pos_embed(rows, cols)`, then the register tokens (no position
//! embedding) are inserted after CLS: `[cls; reg_1..reg_R; patches]` (row-major patch order).
//! Block i: `x += ls1 ⊙ proj(attn(norm1 x))`, `x += ls2 ⊙ ffn(norm2 x)`, LayerNorm eps 1e-6,
//! softmax attention with scale `1/√(C/heads)`. `attn.qkv` produces `[q | k | v]`, each the
//! heads concatenated (`reshape(B, N, 3, heads, C/heads)` order); these are AnyLoc's
//! "query", "key", "value" facets (bias included) and the block output is the "token" facet.
//!
//! On burn's CPU device (`flex`) the blocks run as host kernels ([`super::host`]: faer GEMMs on
//! all threads, fused row passes) between one download and one upload; other devices, and
//! [`BlockKernels::Burn`], run them as burn operations. Both are tested against PyTorch.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;

use burn::tensor::activation::{gelu, silu};
use burn::tensor::module::{attention, conv2d, layer_norm, linear};
use burn::tensor::ops::{AttentionModuleOptions, ConvOptions};
use burn::tensor::{Device, Tensor, TensorData};

use crate::dinov2::config::{DinoV2Config, FfnKind, PosEmbedInterpolation};
use crate::dinov2::host::HostBlockParams;
use crate::dinov2::interp::{axis_ratio, bicubic_hwc};
use crate::dinov2::load::{HostBlock, HostDinoV2, host_params, infer_config};
use crate::error::{PlaceError, Result};
use crate::weights::{HostTensor, WeightMap};

/// Which intermediate feature of a block to return (AnyLoc's "facets").
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Facet {
    /// Attention query projection output (`qkv[..., :C]`).
    Query,
    /// Attention key projection output (`qkv[..., C:2C]`).
    Key,
    /// Attention value projection output (`qkv[..., 2C:]`); AnyLoc's default.
    Value,
    /// The block's output tokens.
    Token,
}

impl Facet {
    /// Parses `query`, `key`, `value`, `token`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "query" => Ok(Self::Query),
            "key" => Ok(Self::Key),
            "value" => Ok(Self::Value),
            "token" => Ok(Self::Token),
            other => Err(PlaceError::Config(format!(
                "unknown facet `{other}` (expected query, key, value or token)"
            ))),
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Query => "query",
            Self::Key => "key",
            Self::Value => "value",
            Self::Token => "token",
        }
    }
}

fn upload<const D: usize>(t: HostTensor, device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(t.data, t.shape), device)
}

struct Lin {
    weight: Tensor<2>,
    bias: Tensor<1>,
}

impl Lin {
    fn new((w, b): (HostTensor, HostTensor), device: &Device) -> Self {
        Self {
            weight: upload(w, device),
            bias: upload(b, device),
        }
    }

    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        linear(x, self.weight.clone(), Some(self.bias.clone()))
    }
}

struct Norm {
    gamma: Tensor<1>,
    beta: Tensor<1>,
}

impl Norm {
    fn new((g, b): (HostTensor, HostTensor), device: &Device) -> Self {
        Self {
            gamma: upload(g, device),
            beta: upload(b, device),
        }
    }

    fn forward(&self, x: Tensor<3>, eps: f64) -> Tensor<3> {
        layer_norm(x, self.gamma.clone(), Some(self.beta.clone()), eps)
    }
}

struct Block {
    norm1: Norm,
    qkv: Lin,
    proj: Lin,
    ls1: Tensor<3>,
    norm2: Norm,
    ffn_in: Lin,
    ffn_out: Lin,
    ls2: Tensor<3>,
}

impl Block {
    fn new(b: HostBlock, device: &Device) -> Self {
        Self {
            norm1: Norm::new(b.norm1, device),
            qkv: Lin::new(b.qkv, device),
            proj: Lin::new(b.proj, device),
            ls1: upload::<1>(b.ls1, device).unsqueeze(),
            norm2: Norm::new(b.norm2, device),
            ffn_in: Lin::new(b.ffn_in, device),
            ffn_out: Lin::new(b.ffn_out, device),
            ls2: upload::<1>(b.ls2, device).unsqueeze(),
        }
    }
}

/// The transformer blocks: burn tensors on the device, or host slices on burn's CPU device.
enum Blocks {
    Device(Vec<Block>),
    Host(Vec<HostBlockParams>),
}

/// Which implementation of the blocks [`DinoV2::from_host_with`] builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlockKernels {
    /// Host kernels on `flex` (faer GEMMs, fused row passes), burn operations elsewhere.
    Auto,
    /// burn operations on every device (the reference the host kernels are tested against).
    Burn,
}

/// A loaded DINOv2 ViT on one device.
pub struct DinoV2 {
    config: DinoV2Config,
    device: Device,
    patch_weight: Tensor<4>,
    patch_bias: Tensor<1>,
    cls_token: Tensor<3>,
    register_tokens: Option<Tensor<3>>,
    pos_embed: HostTensor,
    pos_cache: Mutex<HashMap<(usize, usize), Tensor<3>>>,
    blocks: Blocks,
    norm: Norm,
}

impl DinoV2 {
    /// Loads a checkpoint of either layout (official `.pth` or Hugging Face `.safetensors`),
    /// inferring the architecture from the tensor shapes. `num_heads = None` means head
    /// dimension 64 (true of all released DINOv2 models).
    pub fn load(path: &Path, num_heads: Option<usize>, device: &Device) -> Result<Self> {
        Self::load_with(path, num_heads, device, BlockKernels::Auto)
    }

    /// [`load`](Self::load) with a choice of block kernels.
    pub fn load_with(
        path: &Path,
        num_heads: Option<usize>,
        device: &Device,
        kernels: BlockKernels,
    ) -> Result<Self> {
        let mut w = WeightMap::from_file(path)?;
        w.strip_common_prefix("dinov2.");
        let config = infer_config(&w, num_heads)?;
        tracing::info!(
            path = %path.display(),
            dim = config.embed_dim,
            depth = config.depth,
            registers = config.num_register_tokens,
            "loaded DINOv2 weights"
        );
        Ok(Self::from_host_with(
            host_params(w, config)?,
            device,
            kernels,
        ))
    }

    /// Builds the model from a weight map and an explicit configuration.
    pub fn from_weights(w: WeightMap, config: DinoV2Config, device: &Device) -> Result<Self> {
        Ok(Self::from_host(host_params(w, config)?, device))
    }

    /// Uploads host parameters to `device` (blocks as [`BlockKernels::Auto`]).
    pub fn from_host(h: HostDinoV2, device: &Device) -> Self {
        Self::from_host_with(h, device, BlockKernels::Auto)
    }

    /// Uploads host parameters to `device`; on burn's CPU device with [`BlockKernels::Auto`]
    /// the blocks stay on the host and run as [`super::host`]'s kernels.
    pub fn from_host_with(h: HostDinoV2, device: &Device, kernels: BlockKernels) -> Self {
        let c = h.config.embed_dim;
        let host = kernels == BlockKernels::Auto && *device == Device::flex();
        let r = h.config.num_register_tokens;
        let register_tokens =
            (r > 0).then(|| upload::<2>(h.register_tokens, device).reshape([1, r, c]));
        Self {
            patch_weight: upload(h.patch_embed.0, device),
            patch_bias: upload(h.patch_embed.1, device),
            cls_token: upload::<1>(h.cls_token, device).reshape([1, 1, c]),
            register_tokens,
            pos_embed: h.pos_embed,
            pos_cache: Mutex::new(HashMap::new()),
            blocks: if host {
                Blocks::Host(h.blocks.into_iter().map(HostBlockParams::new).collect())
            } else {
                Blocks::Device(
                    h.blocks
                        .into_iter()
                        .map(|b| Block::new(b, device))
                        .collect(),
                )
            },
            norm: Norm::new(h.norm, device),
            config: h.config,
            device: device.clone(),
        }
    }

    /// The architecture.
    pub fn config(&self) -> &DinoV2Config {
        &self.config
    }

    /// The device the parameters live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Changes the positional-embedding resizing rule (default: official).
    pub fn set_interpolation(&mut self, mode: PosEmbedInterpolation) {
        self.config.interpolation = mode;
        if let Ok(mut cache) = self.pos_cache.lock() {
            cache.clear();
        }
    }

    /// Positional embedding `[1, 1 + rows·cols, C]` for a `rows × cols` patch grid.
    pub fn pos_embed_for(&self, rows: usize, cols: usize) -> Tensor<3> {
        let m = self.config.pos_grid;
        let c = self.config.embed_dim;
        if let Ok(cache) = self.pos_cache.lock()
            && let Some(t) = cache.get(&(rows, cols))
        {
            return t.clone();
        }
        let data = if rows * cols == m * m && rows == cols {
            self.pos_embed.data.clone()
        } else {
            let (sh, sw) = match self.config.interpolation {
                PosEmbedInterpolation::OfficialOffset => (
                    Some((rows as f64 + 0.1) / m as f64),
                    Some((cols as f64 + 0.1) / m as f64),
                ),
                PosEmbedInterpolation::Size => (None, None),
            };
            let patch = &self.pos_embed.data[c..];
            let ratios = (axis_ratio(m, rows, sh), axis_ratio(m, cols, sw));
            let resized = bicubic_hwc(patch, (m, m, c), (rows, cols), ratios);
            let mut out = self.pos_embed.data[..c].to_vec();
            out.extend(resized);
            out
        };
        let t = Tensor::<2>::from_data(TensorData::new(data, [1 + rows * cols, c]), &self.device)
            .reshape([1, 1 + rows * cols, c]);
        if let Ok(mut cache) = self.pos_cache.lock() {
            cache.insert((rows, cols), t.clone());
        }
        t
    }

    /// Token embedding of normalised pixels `[B, 3, H, W]` (H, W multiples of the patch):
    /// `[B, 1 + R + rows·cols, C]`.
    pub fn embed(&self, pixels: Tensor<4>) -> Result<Tensor<3>> {
        let [b, ch, h, w] = pixels.dims();
        let p = self.config.patch_size;
        if ch != 3 || h == 0 || w == 0 || !h.is_multiple_of(p) || !w.is_multiple_of(p) {
            return Err(PlaceError::Input(format!(
                "DINOv2 needs [B, 3, H, W] with H, W positive multiples of {p}, got [{b}, {ch}, {h}, {w}]"
            )));
        }
        let (rows, cols) = (h / p, w / p);
        let c = self.config.embed_dim;
        let x = conv2d(
            pixels,
            self.patch_weight.clone(),
            Some(self.patch_bias.clone()),
            ConvOptions::new([p, p], [0, 0], [1, 1], 1),
        );
        let x = x.reshape([b, c, rows * cols]).swap_dims(1, 2);
        let cls = self.cls_token.clone().expand([b, 1, c]);
        let x = Tensor::cat(vec![cls, x], 1) + self.pos_embed_for(rows, cols);
        Ok(match &self.register_tokens {
            Some(reg) => {
                let r = self.config.num_register_tokens;
                Tensor::cat(
                    vec![
                        x.clone().narrow(1, 0, 1),
                        reg.clone().expand([b, r, c]),
                        x.narrow(1, 1, rows * cols),
                    ],
                    1,
                )
            }
            None => x,
        })
    }

    fn qkv(&self, block: &Block, x: Tensor<3>) -> Tensor<3> {
        block
            .qkv
            .forward(block.norm1.forward(x, self.config.layer_norm_eps))
    }

    fn block_forward(&self, block: &Block, x: Tensor<3>) -> Tensor<3> {
        let [b, n, c] = x.dims();
        let heads = self.config.num_heads;
        let hd = self.config.head_dim();
        let qkv = self.qkv(block, x.clone());
        let split = |i: usize| {
            qkv.clone()
                .narrow(2, i * c, c)
                .reshape([b, n, heads, hd])
                .swap_dims(1, 2)
        };
        let a = attention(
            split(0),
            split(1),
            split(2),
            None,
            None,
            AttentionModuleOptions::default(),
        );
        let a = a.swap_dims(1, 2).reshape([b, n, c]);
        let x = x + block.proj.forward(a) * block.ls1.clone();
        let h = block.norm2.forward(x.clone(), self.config.layer_norm_eps);
        let h = block.ffn_in.forward(h);
        let h = match self.config.ffn {
            FfnKind::Mlp => gelu(h),
            FfnKind::SwiGlu => {
                let hid = self.config.ffn_hidden;
                silu(h.clone().narrow(2, 0, hid)) * h.narrow(2, hid, hid)
            }
        };
        x + block.ffn_out.forward(h) * block.ls2.clone()
    }

    /// The `facet` of block `layer` (0-based) for all tokens `[B, 1 + R + N, C]`; blocks after
    /// `layer` are not run.
    pub fn forward_facet(
        &self,
        pixels: Tensor<4>,
        layer: usize,
        facet: Facet,
    ) -> Result<Tensor<3>> {
        if layer >= self.config.depth {
            return Err(PlaceError::Config(format!(
                "layer {layer} does not exist: the model has {} blocks (0-based)",
                self.config.depth
            )));
        }
        let x = self.embed(pixels)?;
        let c = self.config.embed_dim;
        let blocks = match &self.blocks {
            Blocks::Host(blocks) => blocks,
            Blocks::Device(blocks) => {
                let mut x = x;
                for block in &blocks[..layer] {
                    x = self.block_forward(block, x);
                }
                let block = &blocks[layer];
                return Ok(match facet {
                    Facet::Token => self.block_forward(block, x),
                    Facet::Query => self.qkv(block, x).narrow(2, 0, c),
                    Facet::Key => self.qkv(block, x).narrow(2, c, c),
                    Facet::Value => self.qkv(block, x).narrow(2, 2 * c, c),
                });
            }
        };
        self.on_host(x, |x, n| {
            for block in &blocks[..layer] {
                block.forward(x, &self.config);
            }
            let block = &blocks[layer];
            let part = match facet {
                Facet::Token => {
                    block.forward(x, &self.config);
                    return (std::mem::take(x), c);
                }
                Facet::Query => 0,
                Facet::Key => 1,
                Facet::Value => 2,
            };
            let qkv = block.qkv(x, &self.config);
            let mut out = Vec::with_capacity(n * c);
            for row in qkv.chunks(3 * c) {
                out.extend_from_slice(&row[part * c..(part + 1) * c]);
            }
            (out, c)
        })
    }

    /// Runs `f` on each image's tokens `[n, C]` on the host and uploads its `[n, width]` results
    /// as `[B, n, width]`.
    fn on_host(
        &self,
        x: Tensor<3>,
        f: impl Fn(&mut Vec<f32>, usize) -> (Vec<f32>, usize),
    ) -> Result<Tensor<3>> {
        let [b, n, c] = x.dims();
        let data = x
            .try_into_data()
            .map_err(|e| PlaceError::Backend(format!("DINOv2 tokens: {e:?}")))?
            .try_into_vec::<f32>()
            .map_err(|e| PlaceError::Backend(format!("DINOv2 tokens: {e:?}")))?;
        let mut out = Vec::new();
        let mut width = c;
        for image in data.chunks(n * c) {
            let mut tokens = image.to_vec();
            let (y, w) = f(&mut tokens, n);
            width = w;
            out.extend(y);
        }
        Ok(Tensor::from_data(
            TensorData::new(out, [b, n, width]),
            &self.device,
        ))
    }

    /// Like [`forward_facet`](Self::forward_facet) but with CLS and register tokens dropped:
    /// `[B, rows·cols, C]`, patches in row-major order.
    pub fn patch_facet(&self, pixels: Tensor<4>, layer: usize, facet: Facet) -> Result<Tensor<3>> {
        let x = self.forward_facet(pixels, layer, facet)?;
        let [_, n, _] = x.dims();
        let skip = 1 + self.config.num_register_tokens;
        Ok(x.narrow(1, skip, n - skip))
    }

    /// All blocks and the final LayerNorm (`x_norm` of the official model, the
    /// `last_hidden_state` of transformers): `[B, 1 + R + N, C]`.
    pub fn forward_features(&self, pixels: Tensor<4>) -> Result<Tensor<3>> {
        let x = self.embed(pixels)?;
        let x = match &self.blocks {
            Blocks::Host(blocks) => self.on_host(x, |x, _| {
                for block in blocks {
                    block.forward(x, &self.config);
                }
                (std::mem::take(x), self.config.embed_dim)
            })?,
            Blocks::Device(blocks) => {
                let mut x = x;
                for block in blocks {
                    x = self.block_forward(block, x);
                }
                x
            }
        };
        Ok(self.norm.forward(x, self.config.layer_norm_eps))
    }
}
