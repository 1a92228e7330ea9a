//! Choosing the burn device that runs the networks.

use burn::tensor::Device;

use crate::error::{PlaceError, Result};

/// `cpu` / `flex` → burn's pure-Rust CPU backend; `wgpu` / `gpu` → the default wgpu adapter
/// (only with the crate's `wgpu` feature), checked with one small computation so that a host
/// without a usable adapter gets this error instead of a panic inside the first network.
pub fn device_from_name(name: &str) -> Result<Device> {
    match name {
        "cpu" | "flex" => Ok(Device::flex()),
        #[cfg(feature = "wgpu")]
        "wgpu" | "gpu" => {
            let device = Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
            let probe = std::panic::catch_unwind(|| {
                burn::tensor::Tensor::<1>::from_floats([1.0, 2.0], &device)
                    .sum()
                    .into_scalar::<f32>()
            });
            match probe {
                Ok(s) if s == 3.0 => Ok(device),
                _ => Err(PlaceError::Config(
                    "device `wgpu`: no usable wgpu adapter (Vulkan, Metal or DX12). Install the \
                     GPU's Vulkan driver (mesa-vulkan-drivers gives the lavapipe CPU driver); in \
                     a container, run it with the NVIDIA container toolkit and the graphics \
                     capability; or set [pipeline] device = \"cpu\""
                        .into(),
                )),
            }
        }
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
