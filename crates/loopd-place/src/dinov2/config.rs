//! DINOv2 ViT/14 architecture descriptions (S, B, L, G; with or without registers).
//!
//! Values from `facebookresearch/dinov2: dinov2/hub/backbones.py` and
//! `dinov2/models/vision_transformer.py`: patch 14, `img_size=518` (a 37 × 37 stored
//! positional-embedding grid), LayerNorm eps 1e-6, qkv bias, LayerScale (`init_values=1.0`),
//! head dimension 64, MLP ratio 4; ViT-G/14 (`vit_giant2`) uses the fused SwiGLU FFN whose
//! hidden width is `((int(4·1536·2/3) + 7) // 8) · 8 = 4096`. The `_reg4` variants add four
//! register tokens.
//!
//! Official weights (for hosts with internet access; not downloadable on the build machines):
//! `https://dl.fbaipublicfiles.com/dinov2/dinov2_vit{s,b,l,g}14/dinov2_vit{s,b,l,g}14_pretrain.pth`
//! and `.../dinov2_vit{s,b,l,g}14/dinov2_vit{s,b,l,g}14_reg4_pretrain.pth`; the Hugging Face
//! hub equivalents are `facebook/dinov2-{small,base,large,giant}` and
//! `facebook/dinov2-with-registers-{small,base,large,giant}` (`model.safetensors`).

use crate::error::{PlaceError, Result};

/// Feed-forward network of a transformer block.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum FfnKind {
    /// `fc2(GELU(fc1 x))` with exact (erf) GELU.
    Mlp,
    /// `w3(SiLU(x1) · x2)` with `[x1, x2] = w12 x` split in halves (SwiGLUFFNFused).
    SwiGlu,
}

/// How the stored positional embedding is resized to another patch grid (bicubic, A = −0.75,
/// `align_corners=False`, no antialias, CLS position kept).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum PosEmbedInterpolation {
    /// Official DINOv2: `F.interpolate(scale_factor=((rows+0.1)/M, (cols+0.1)/M))`, so the
    /// source coordinate is `(dst + 0.5) · M/(rows+0.1) − 0.5`.
    OfficialOffset,
    /// Hugging Face `Dinov2Model`: `F.interpolate(size=(rows, cols))`, coordinate
    /// `(dst + 0.5) · M/rows − 0.5`.
    Size,
}

/// The four DINOv2 ViT/14 sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum DinoV2Arch {
    /// ViT-S/14: 384 wide, 12 blocks, 6 heads (21 M parameters).
    Small,
    /// ViT-B/14: 768 wide, 12 blocks, 12 heads (86 M).
    Base,
    /// ViT-L/14: 1024 wide, 24 blocks, 16 heads (300 M).
    Large,
    /// ViT-G/14: 1536 wide, 40 blocks, 24 heads, SwiGLU 4096 (1.1 B).
    Giant,
}

impl DinoV2Arch {
    /// Short name as in the checkpoint files (`vits14`, ...).
    pub fn short_name(self) -> &'static str {
        match self {
            Self::Small => "vits14",
            Self::Base => "vitb14",
            Self::Large => "vitl14",
            Self::Giant => "vitg14",
        }
    }

    /// Parses `vits14`, `vitb14`, `vitl14`, `vitg14` (also `s`, `b`, `l`, `g`).
    pub fn parse(name: &str) -> Result<Self> {
        match name.to_ascii_lowercase().trim_start_matches("dinov2_") {
            "vits14" | "s" | "small" => Ok(Self::Small),
            "vitb14" | "b" | "base" => Ok(Self::Base),
            "vitl14" | "l" | "large" => Ok(Self::Large),
            "vitg14" | "g" | "giant" => Ok(Self::Giant),
            other => Err(PlaceError::Config(format!(
                "unknown DINOv2 architecture `{other}` (expected vits14, vitb14, vitl14 or vitg14)"
            ))),
        }
    }

    /// Official download URL of the pretrained backbone.
    pub fn official_url(self, registers: bool) -> String {
        let n = self.short_name();
        let reg = if registers { "_reg4" } else { "" };
        format!("https://dl.fbaipublicfiles.com/dinov2/dinov2_{n}/dinov2_{n}{reg}_pretrain.pth")
    }

    /// The architecture's configuration.
    pub fn config(self, registers: bool) -> DinoV2Config {
        let (dim, depth, heads, ffn) = match self {
            Self::Small => (384, 12, 6, FfnKind::Mlp),
            Self::Base => (768, 12, 12, FfnKind::Mlp),
            Self::Large => (1024, 24, 16, FfnKind::Mlp),
            Self::Giant => (1536, 40, 24, FfnKind::SwiGlu),
        };
        DinoV2Config {
            embed_dim: dim,
            depth,
            num_heads: heads,
            ffn,
            ffn_hidden: ffn_hidden(dim, ffn),
            num_register_tokens: if registers { 4 } else { 0 },
            patch_size: 14,
            pos_grid: 37,
            layer_norm_eps: 1e-6,
            interpolation: PosEmbedInterpolation::OfficialOffset,
        }
    }

    /// AnyLoc's layer and facet choice for this size. G/14: block 31 value (AnyLoc's
    /// published setting). S/B/L: no published ablation; loopd uses the value facet of the
    /// block at the same relative depth (31/40 ≈ 0.78): S/B block 9 of 12, L block 18 of 24.
    pub fn anyloc_default_layer(self) -> usize {
        match self {
            Self::Small | Self::Base => 9,
            Self::Large => 18,
            Self::Giant => 31,
        }
    }
}

/// MLP hidden width as DINOv2 computes it (`mlp_ratio = 4`).
pub fn ffn_hidden(dim: usize, ffn: FfnKind) -> usize {
    match ffn {
        FfnKind::Mlp => 4 * dim,
        FfnKind::SwiGlu => (4 * dim * 2 / 3).div_ceil(8) * 8,
    }
}

/// Shape hyper-parameters of a DINOv2 ViT.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DinoV2Config {
    /// Token width C.
    pub embed_dim: usize,
    /// Number of transformer blocks.
    pub depth: usize,
    /// Attention heads (C must be a multiple).
    pub num_heads: usize,
    /// Feed-forward kind.
    pub ffn: FfnKind,
    /// Feed-forward hidden width.
    pub ffn_hidden: usize,
    /// Register tokens inserted after CLS (0 or 4).
    pub num_register_tokens: usize,
    /// Patch side in pixels (14).
    pub patch_size: usize,
    /// Side M of the stored positional-embedding grid (pos_embed holds 1 + M² rows).
    pub pos_grid: usize,
    /// LayerNorm epsilon.
    pub layer_norm_eps: f64,
    /// Positional-embedding resizing rule.
    pub interpolation: PosEmbedInterpolation,
}

impl DinoV2Config {
    /// Checks internal consistency.
    pub fn validate(&self) -> Result<()> {
        if self.embed_dim == 0
            || self.num_heads == 0
            || !self.embed_dim.is_multiple_of(self.num_heads)
        {
            return Err(PlaceError::Config(format!(
                "embed_dim {} is not a positive multiple of num_heads {}",
                self.embed_dim, self.num_heads
            )));
        }
        if self.depth == 0 || self.patch_size == 0 || self.pos_grid == 0 {
            return Err(PlaceError::Config(
                "depth, patch_size and pos_grid must be positive".into(),
            ));
        }
        Ok(())
    }

    /// Head dimension C / heads.
    pub fn head_dim(&self) -> usize {
        self.embed_dim / self.num_heads
    }
}
