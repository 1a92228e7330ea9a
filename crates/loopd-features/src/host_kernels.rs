//! The host kernels of burn's CPU device that other networks reuse (loopd-place's DINOv2): the
//! linear layer as one faer GEMM, multi-head softmax attention with one single-threaded faer GEMM
//! pair per head (heads in parallel), LayerNorm and the exact GELU in explicit vector operations,
//! and the scalar f32 `exp`. Row-major slices throughout.

pub use crate::lightglue::attention_cpu::{exp_f32, self_attention};
pub use crate::lightglue::host_ops::{gelu, layer_norm};
pub use crate::nn::linear;
