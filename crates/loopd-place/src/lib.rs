//! Place recognition for loopd: global image descriptors behind one trait.
//!
//! * [`dinov2`]: the DINOv2 ViT/14 backbone (S, B, L, G; with or without registers) on burn,
//!   loading the official `dinov2_vit*14[_reg4]_pretrain.pth` checkpoints and the Hugging Face
//!   `facebook/dinov2-*` safetensors. Download (needs internet):
//!   `https://dl.fbaipublicfiles.com/dinov2/dinov2_vitg14/dinov2_vitg14_pretrain.pth`
//!   (replace `vitg14` by `vits14`, `vitb14`, `vitl14`; `_reg4_pretrain.pth` for registers).
//! * [`anyloc`]: AnyLoc-VLAD-DINOv2 (per-patch facet of one block, L2-normalised, hard
//!   cosine [`vlad`] over 32 centres). AnyLoc's vocabularies:
//!   `https://github.com/AnyLoc/DINO/releases/download/v1/dinov2_vitg14_l31_value_c32_{indoor,urban,aerial,structured,unstructured,global}_c_centers.pt`.
//! * [`kmeans`]: cosine k-means as fast_pytorch_kmeans 0.1.6, for new vocabularies.
//! * [`whiten`]: PCA-whitening of any backend's descriptors to a lower dimension.
//! * [`descriptor`]: the [`GlobalDescriptor`] trait and the [`DescriptorModelId`] stored
//!   with every descriptor.
//!
//! Backends are selected at run time through a burn [`burn::tensor::Device`] (`flex` on the
//! CPU, `wgpu` with the `wgpu` feature); burn 0.22 tensors are not generic over a backend type.

pub mod anyloc;
pub mod cli;
pub mod descriptor;
pub mod device;
pub mod dinov2;
pub mod disk_vlad;
pub mod error;
pub mod eval;
pub mod kmeans;
pub mod torch_tensor;
pub mod vlad;
pub mod vocab;
pub mod weights;
pub mod whiten;

pub use descriptor::{DescriptorModelId, GlobalDescriptor};
pub use error::{PlaceError, Result};
