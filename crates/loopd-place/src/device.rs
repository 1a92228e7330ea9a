//! Choosing the burn device that runs the networks.

use burn::tensor::Device;

use crate::error::{PlaceError, Result};

/// `cpu` / `flex` → burn's pure-Rust CPU backend; `wgpu` / `gpu` → the default wgpu adapter
/// (only with the crate's `wgpu` feature).
pub fn device_from_name(name: &str) -> Result<Device> {
    match name {
        "cpu" | "flex" => Ok(Device::flex()),
        #[cfg(feature = "wgpu")]
        "wgpu" | "gpu" => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
        other => Err(PlaceError::Config(format!(
            "unknown device `{other}` (cpu{})",
            if cfg!(feature = "wgpu") {
                ", wgpu"
            } else {
                "; build with --features wgpu for wgpu"
            }
        ))),
    }
}
