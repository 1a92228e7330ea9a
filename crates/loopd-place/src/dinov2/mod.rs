//! DINOv2 ViT/14 (S, B, L, G; with or without registers) on burn.

pub mod config;
pub mod interp;
pub mod load;
pub mod model;
pub mod random;

pub use config::{DinoV2Arch, DinoV2Config, FfnKind, PosEmbedInterpolation};
pub use load::WeightLayout;
pub use model::{DinoV2, Facet};
