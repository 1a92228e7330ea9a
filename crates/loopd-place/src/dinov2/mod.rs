//! DINOv2 ViT/14 (S, B, L, G; with or without registers) on burn.

pub mod config;
mod host;
pub mod interp;
pub mod load;
pub mod model;
pub mod random;

pub use config::{DinoV2Arch, DinoV2Config, FfnKind, PosEmbedInterpolation};
pub use load::WeightLayout;
pub use model::{BlockKernels, DinoV2, Facet};
