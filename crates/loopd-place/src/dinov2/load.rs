//! Maps the two published DINOv2 checkpoint layouts onto one host-side parameter set.
//!
//! * **Official** (`dinov2_vit*14[_reg4]_pretrain.pth`): `patch_embed.proj`, `cls_token`,
//!   `pos_embed`, `register_tokens`, `mask_token` (unused), `norm`, and per block
//!   `blocks.{i}.{norm1, attn.qkv, attn.proj, ls1.gamma, norm2, mlp.fc1, mlp.fc2, ls2.gamma}`
//!   or `mlp.w12 / mlp.w3` (SwiGLU). `attn.qkv.weight` is `[3C, C]` with rows
//!   `[query; key; value]`, each all heads concatenated.
//! * **Hugging Face hub** (`facebook/dinov2-*`, `model.safetensors`, optionally prefixed
//!   `dinov2.`): `embeddings.{patch_embeddings.projection, cls_token, position_embeddings,
//!   register_tokens, mask_token}`, `layernorm`, per layer `encoder.layer.{i}.{norm1,
//!   attention.attention.{query,key,value}, attention.output.dense, layer_scale1.lambda1,
//!   norm2, mlp.fc1, mlp.fc2 | mlp.weights_in, mlp.weights_out, layer_scale2.lambda1}`.
//!   Files written by transformers ≥ 5 use `attention.{q,k,v,o}_proj` and
//!   `mlp.{gate,up,down}_proj` instead; both are accepted. Split q/k/v are fused in
//!   `[q; k; v]` order, and `gate; up` in that order give `weights_in` (= official `w12`).
//!
//! Linear weights are stored transposed (`[in, out]`) for `x · W`.

use crate::dinov2::config::{DinoV2Config, FfnKind, PosEmbedInterpolation, ffn_hidden};
use crate::error::{PlaceError, Result};
use crate::weights::{HostTensor, WeightMap};

/// Which key naming a checkpoint uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightLayout {
    /// facebookresearch/dinov2 `*_pretrain.pth`.
    Official,
    /// Hugging Face transformers `Dinov2Model` / `Dinov2WithRegistersModel`.
    HuggingFace,
}

impl WeightLayout {
    fn name(self) -> &'static str {
        match self {
            Self::Official => "official DINOv2",
            Self::HuggingFace => "Hugging Face",
        }
    }

    /// Detects the layout from the keys.
    pub fn detect(w: &WeightMap) -> Result<Self> {
        if w.contains("cls_token") && w.contains("pos_embed") {
            Ok(Self::Official)
        } else if w.contains("embeddings.cls_token") {
            Ok(Self::HuggingFace)
        } else {
            Err(PlaceError::bad_file(
                &w.source,
                "not a DINOv2 checkpoint: neither `cls_token` (official) nor \
                 `embeddings.cls_token` (Hugging Face) is present",
            ))
        }
    }
}

/// One transformer block's parameters, host side. Linear weights are `[in, out]`.
#[derive(Debug, Clone)]
pub struct HostBlock {
    pub norm1: (HostTensor, HostTensor),
    pub qkv: (HostTensor, HostTensor),
    pub proj: (HostTensor, HostTensor),
    pub ls1: HostTensor,
    pub norm2: (HostTensor, HostTensor),
    /// `fc1` (`[C, H]`) or `w12` (`[C, 2H]`).
    pub ffn_in: (HostTensor, HostTensor),
    /// `fc2` / `w3` (`[H, C]`).
    pub ffn_out: (HostTensor, HostTensor),
    pub ls2: HostTensor,
}

/// All DINOv2 parameters, host side, in loopd's layout.
#[derive(Debug, Clone)]
pub struct HostDinoV2 {
    pub config: DinoV2Config,
    /// `[C, 3, p, p]` and `[C]`.
    pub patch_embed: (HostTensor, HostTensor),
    /// `[C]`.
    pub cls_token: HostTensor,
    /// `[R, C]` (R may be 0).
    pub register_tokens: HostTensor,
    /// `[1 + M², C]`.
    pub pos_embed: HostTensor,
    pub blocks: Vec<HostBlock>,
    /// Final LayerNorm.
    pub norm: (HostTensor, HostTensor),
}

struct Names {
    layout: WeightLayout,
}

impl Names {
    fn global(&self, what: &str) -> &'static str {
        let official = self.layout == WeightLayout::Official;
        match (what, official) {
            ("cls", true) => "cls_token",
            ("cls", false) => "embeddings.cls_token",
            ("pos", true) => "pos_embed",
            ("pos", false) => "embeddings.position_embeddings",
            ("reg", true) => "register_tokens",
            ("reg", false) => "embeddings.register_tokens",
            ("patch", true) => "patch_embed.proj",
            ("patch", false) => "embeddings.patch_embeddings.projection",
            ("norm", true) => "norm",
            (_, false) => "layernorm",
            _ => "",
        }
    }

    fn block(&self, i: usize) -> String {
        match self.layout {
            WeightLayout::Official => format!("blocks.{i}."),
            WeightLayout::HuggingFace => format!("encoder.layer.{i}."),
        }
    }
}

fn shape_of(w: &WeightMap, name: &str, layout: &'static str) -> Result<Vec<usize>> {
    w.get(name)
        .map(|t| t.shape.clone())
        .ok_or_else(|| PlaceError::MissingWeight {
            name: name.to_string(),
            layout,
        })
}

/// Infers the configuration from tensor shapes. `num_heads` cannot be read from a checkpoint:
/// `None` means head dimension 64, true of every released DINOv2.
pub fn infer_config(w: &WeightMap, num_heads: Option<usize>) -> Result<DinoV2Config> {
    let layout = WeightLayout::detect(w)?;
    let n = Names { layout };
    let ln = layout.name();
    let cls = shape_of(w, n.global("cls"), ln)?;
    let dim = *cls.last().unwrap_or(&0);
    let mut depth = 0;
    while w.contains(&format!("{}norm1.weight", n.block(depth))) {
        depth += 1;
    }
    let b0 = n.block(0);
    let (ffn, hidden) = if let Some(t) = w
        .get(&format!("{b0}mlp.w12.weight"))
        .or_else(|| w.get(&format!("{b0}mlp.weights_in.weight")))
    {
        (FfnKind::SwiGlu, t.shape[0] / 2)
    } else if let Some(t) = w.get(&format!("{b0}mlp.gate_proj.weight")) {
        (FfnKind::SwiGlu, t.shape[0])
    } else {
        let s = shape_of(w, &format!("{b0}mlp.fc1.weight"), ln)?;
        (FfnKind::Mlp, s[0])
    };
    let regs = w
        .get(n.global("reg"))
        .map(|t| t.shape.get(1).copied().unwrap_or(0))
        .unwrap_or(0);
    let pos = shape_of(w, n.global("pos"), ln)?;
    let npos = pos.get(1).copied().unwrap_or(0).saturating_sub(1);
    let grid = (npos as f64).sqrt().round() as usize;
    if grid * grid != npos {
        return Err(PlaceError::bad_file(
            &w.source,
            format!("positional embedding holds {npos} patch positions, not a square grid"),
        ));
    }
    let patch = shape_of(w, &format!("{}.weight", n.global("patch")), ln)?;
    let heads = num_heads.unwrap_or(dim / 64);
    let cfg = DinoV2Config {
        embed_dim: dim,
        depth,
        num_heads: heads,
        ffn,
        ffn_hidden: hidden,
        num_register_tokens: regs,
        patch_size: patch.get(2).copied().unwrap_or(14),
        pos_grid: grid,
        layer_norm_eps: 1e-6,
        interpolation: PosEmbedInterpolation::OfficialOffset,
    };
    cfg.validate()?;
    if ffn == FfnKind::Mlp && hidden != ffn_hidden(dim, ffn) {
        tracing::warn!(hidden, dim, "MLP hidden width is not 4·C");
    }
    Ok(cfg)
}

fn cat_rows(parts: Vec<HostTensor>) -> HostTensor {
    let cols = parts[0].shape.get(1).copied();
    let rows: usize = parts.iter().map(|p| p.shape[0]).sum();
    let data = parts.into_iter().flat_map(|p| p.data).collect();
    HostTensor {
        shape: match cols {
            Some(c) => vec![rows, c],
            None => vec![rows],
        },
        data,
    }
}

/// Reads a linear layer (`weight [out, in]`, `bias [out]`) and returns `([in, out], [out])`.
fn linear(
    w: &mut WeightMap,
    prefix: &str,
    (d_in, d_out): (usize, usize),
    ln: &'static str,
) -> Result<(HostTensor, HostTensor)> {
    let weight = w.take(&format!("{prefix}.weight"), Some(&[d_out, d_in]), ln)?;
    let bias = w.take(&format!("{prefix}.bias"), Some(&[d_out]), ln)?;
    Ok((weight.transposed_2d()?, bias))
}

/// Reads several linear layers that share the input and fuses them along the output.
fn fused_linear(
    w: &mut WeightMap,
    prefixes: &[String],
    (d_in, d_out): (usize, usize),
    ln: &'static str,
) -> Result<(HostTensor, HostTensor)> {
    let mut ws = Vec::new();
    let mut bs = Vec::new();
    for p in prefixes {
        ws.push(w.take(&format!("{p}.weight"), Some(&[d_out, d_in]), ln)?);
        bs.push(w.take(&format!("{p}.bias"), Some(&[d_out]), ln)?);
    }
    Ok((cat_rows(ws).transposed_2d()?, cat_rows(bs)))
}

fn vector(w: &mut WeightMap, name: &str, dim: usize, ln: &'static str) -> Result<HostTensor> {
    w.take(name, Some(&[dim]), ln)
}

fn norm(
    w: &mut WeightMap,
    p: &str,
    dim: usize,
    ln: &'static str,
) -> Result<(HostTensor, HostTensor)> {
    Ok((
        vector(w, &format!("{p}.weight"), dim, ln)?,
        vector(w, &format!("{p}.bias"), dim, ln)?,
    ))
}

/// Converts a checkpoint of either layout to loopd's host-side parameters.
pub fn host_params(mut w: WeightMap, config: DinoV2Config) -> Result<HostDinoV2> {
    w.strip_common_prefix("dinov2.");
    config.validate()?;
    let layout = WeightLayout::detect(&w)?;
    let ln = layout.name();
    let n = Names { layout };
    let c = config.embed_dim;
    let p = config.patch_size;
    let h = config.ffn_hidden;
    let m2 = config.pos_grid * config.pos_grid;
    let patch = n.global("patch");
    let patch_embed = (
        w.take(&format!("{patch}.weight"), Some(&[c, 3, p, p]), ln)?,
        w.take(&format!("{patch}.bias"), Some(&[c]), ln)?,
    );
    let mut cls_token = w.take(n.global("cls"), Some(&[1, 1, c]), ln)?;
    cls_token.shape = vec![c];
    let mut pos_embed = w.take(n.global("pos"), Some(&[1, 1 + m2, c]), ln)?;
    pos_embed.shape = vec![1 + m2, c];
    let r = config.num_register_tokens;
    let register_tokens = if r > 0 {
        let mut t = w.take(n.global("reg"), Some(&[1, r, c]), ln)?;
        t.shape = vec![r, c];
        t
    } else {
        HostTensor {
            shape: vec![0, c],
            data: vec![],
        }
    };
    let mut blocks = Vec::with_capacity(config.depth);
    for i in 0..config.depth {
        let b = n.block(i);
        let has = |w: &WeightMap, k: &str| w.contains(&format!("{b}{k}.weight"));
        let (qkv, proj, ls1, ls2) = match layout {
            WeightLayout::Official => (
                linear(&mut w, &format!("{b}attn.qkv"), (c, 3 * c), ln)?,
                linear(&mut w, &format!("{b}attn.proj"), (c, c), ln)?,
                vector(&mut w, &format!("{b}ls1.gamma"), c, ln)?,
                vector(&mut w, &format!("{b}ls2.gamma"), c, ln)?,
            ),
            WeightLayout::HuggingFace => {
                let (qkv_names, out_name) = if has(&w, "attention.q_proj") {
                    (
                        ["q_proj", "k_proj", "v_proj"].map(|s| format!("{b}attention.{s}")),
                        format!("{b}attention.o_proj"),
                    )
                } else {
                    (
                        ["query", "key", "value"].map(|s| format!("{b}attention.attention.{s}")),
                        format!("{b}attention.output.dense"),
                    )
                };
                (
                    fused_linear(&mut w, &qkv_names, (c, c), ln)?,
                    linear(&mut w, &out_name, (c, c), ln)?,
                    vector(&mut w, &format!("{b}layer_scale1.lambda1"), c, ln)?,
                    vector(&mut w, &format!("{b}layer_scale2.lambda1"), c, ln)?,
                )
            }
        };
        let (ffn_in, ffn_out) = match (config.ffn, layout) {
            (FfnKind::Mlp, _) => (
                linear(&mut w, &format!("{b}mlp.fc1"), (c, h), ln)?,
                linear(&mut w, &format!("{b}mlp.fc2"), (h, c), ln)?,
            ),
            (FfnKind::SwiGlu, WeightLayout::Official) => (
                linear(&mut w, &format!("{b}mlp.w12"), (c, 2 * h), ln)?,
                linear(&mut w, &format!("{b}mlp.w3"), (h, c), ln)?,
            ),
            (FfnKind::SwiGlu, WeightLayout::HuggingFace) if has(&w, "mlp.gate_proj") => (
                fused_linear(
                    &mut w,
                    &[format!("{b}mlp.gate_proj"), format!("{b}mlp.up_proj")],
                    (c, h),
                    ln,
                )?,
                linear(&mut w, &format!("{b}mlp.down_proj"), (h, c), ln)?,
            ),
            (FfnKind::SwiGlu, WeightLayout::HuggingFace) => (
                linear(&mut w, &format!("{b}mlp.weights_in"), (c, 2 * h), ln)?,
                linear(&mut w, &format!("{b}mlp.weights_out"), (h, c), ln)?,
            ),
        };
        blocks.push(HostBlock {
            norm1: norm(&mut w, &format!("{b}norm1"), c, ln)?,
            qkv,
            proj,
            ls1,
            norm2: norm(&mut w, &format!("{b}norm2"), c, ln)?,
            ffn_in,
            ffn_out,
            ls2,
        });
    }
    let norm = norm(&mut w, n.global("norm"), c, ln)?;
    Ok(HostDinoV2 {
        config,
        patch_embed,
        cls_token,
        register_tokens,
        pos_embed,
        blocks,
        norm,
    })
}
