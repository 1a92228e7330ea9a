//! DISK keypoints and descriptors, as kornia's `DISK.from_pretrained("depth")` (kornia 0.9).
//!
//! Pipeline for one RGB image in `[0, 1]` of size `W×H`:
//! 1. zero-pad bottom and right to multiples of 16 (`pad_if_not_divisible=True`);
//! 2. U-Net → 129 maps; crop back to `H×W`; maps 0..128 are dense descriptors, map 128 the
//!    detection logits;
//! 3. keypoints = strict maxima of the logits in an NMS window, above a threshold, the `n`
//!    strongest (see [`detect`]), as integer pixels `(x, y)` (x right, y down, origin at the
//!    centre of the top-left pixel), in raster order;
//! 4. descriptor = dense descriptor at the keypoint pixel, L2-normalised (`x / max(‖x‖, 1e-12)`);
//!    score = the logit there.

mod conv_cpu;
pub mod detect;
mod resample_cpu;
pub mod unet;
mod winograd_cpu;

use std::path::Path;

use burn::tensor::{Device, Int, Tensor, TensorData};

use crate::error::{FeaturesError, Result};
use crate::features::{DetectorConfig, FeatureSet, ModelId};
use crate::image_input::RgbF32;
use crate::nn::{download, upload};
use crate::weights::{self, Checkpoint, ModelsDir};

pub use detect::{Detections, detect};
pub use unet::{SIZE_DIVISOR, Unet};

/// Descriptor dimension.
pub const DESCRIPTOR_DIM: usize = 128;

/// DISK's detector settings (the shared [`DetectorConfig`]; defaults kornia's and LightGlue's,
/// [`DetectorConfig::dpv_slam`] DPV-SLAM's).
pub type DiskConfig = DetectorConfig;

/// Model name recorded in [`ModelId`].
pub const MODEL_NAME: &str = "disk-depth";

/// The descriptor channels of the U-Net's output, `[128, Hp·Wp]`.
enum DescriptorMap {
    /// Row-major host values of the whole output (`[129, Hp·Wp]`; the first 128 rows), and `Hp·Wp`.
    Host(Vec<f32>, usize),
    /// On the model's device.
    Device(Box<Tensor<2>>),
}

impl DescriptorMap {
    /// Columns `idx` (flat padded pixel indices) as row-major `[128, n]`.
    fn columns(self, idx: &[i64], device: &Device) -> Result<Vec<f32>> {
        match self {
            Self::Host(values, plane) => {
                let mut cols = Vec::with_capacity(DESCRIPTOR_DIM * idx.len());
                for c in 0..DESCRIPTOR_DIM {
                    let row = &values[c * plane..(c + 1) * plane];
                    cols.extend(idx.iter().map(|&i| row[i as usize]));
                }
                Ok(cols)
            }
            Self::Device(map) => {
                let n = idx.len();
                let idx = Tensor::<1, Int>::from_data(TensorData::new(idx.to_vec(), [n]), device);
                download((*map).select(1, idx))
            }
        }
    }
}

/// DISK with its weights on one device.
#[derive(Debug, Clone)]
pub struct Disk {
    unet: Unet,
    device: Device,
    weights_sha256: String,
}

impl Disk {
    /// Load `disk-depth-save.pth` from a models directory (checked against its SHA-256).
    pub fn from_models_dir(dir: &ModelsDir, device: &Device) -> Result<Self> {
        let path = dir.verified(weights::DISK_DEPTH)?;
        Self::load(&path, weights::DISK_DEPTH.sha256.to_string(), device)
    }

    /// Load a DISK checkpoint (state dict under `extractor`) whose SHA-256 is `weights_sha256`.
    pub fn load(path: &Path, weights_sha256: String, device: &Device) -> Result<Self> {
        let ck = Checkpoint::read(path, Some("extractor"))?;
        Ok(Self {
            unet: Unet::load(&ck, device)?,
            device: device.clone(),
            weights_sha256,
        })
    }

    /// Run the U-Net's conv blocks with burn's own operations instead of the fused host kernel
    /// that the CPU device uses by default (for benchmarks and cross-checks).
    pub fn with_burn_conv(mut self) -> Self {
        self.unet = self.unet.with_burn_conv();
        self
    }

    /// The device the model runs on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Model identity for features made with `config`.
    pub fn model_id(&self, config: &DiskConfig) -> ModelId {
        ModelId {
            name: MODEL_NAME.to_string(),
            weights_sha256: self.weights_sha256.clone(),
            config: *config,
        }
    }

    /// Dense maps of a padded image: returns (logits `[H·W]` cropped to the image, descriptor
    /// map `[128, Hp·Wp]`, padded width `Wp`).
    fn dense(&self, image: &RgbF32) -> Result<(Vec<f32>, DescriptorMap, usize)> {
        let (w, h) = (image.width, image.height);
        if w == 0 || h == 0 || image.chw.len() != 3 * w * h {
            return Err(FeaturesError::InvalidInput(format!(
                "image is {w}×{h} with {} values, expected 3·W·H > 0",
                image.chw.len()
            )));
        }
        let wp = w.div_ceil(SIZE_DIVISOR) * SIZE_DIVISOR;
        let hp = h.div_ceil(SIZE_DIVISOR) * SIZE_DIVISOR;
        let mut padded = vec![0.0f32; 3 * hp * wp];
        for c in 0..3 {
            for y in 0..h {
                let src = &image.chw[c * h * w + y * w..c * h * w + (y + 1) * w];
                padded[c * hp * wp + y * wp..c * hp * wp + y * wp + w].copy_from_slice(src);
            }
        }
        let crop = |plane: &[f32]| {
            let mut logits = Vec::with_capacity(w * h);
            for y in 0..h {
                logits.extend_from_slice(&plane[y * wp..y * wp + w]);
            }
            logits
        };
        if self.unet.is_host() {
            // The CPU device's U-Net ends on the host: no round trip through a tensor.
            let out = self.unet.forward_host_values(&padded, hp, wp);
            let logits = crop(&out[DESCRIPTOR_DIM * hp * wp..]);
            return Ok((logits, DescriptorMap::Host(out, hp * wp), wp));
        }
        let x = upload(padded, [1, 3, hp, wp], &self.device);
        let out = self.unet.forward(x)?.reshape([DESCRIPTOR_DIM + 1, hp * wp]);
        let logits_padded = download(
            out.clone()
                .slice([DESCRIPTOR_DIM..DESCRIPTOR_DIM + 1, 0..hp * wp]),
        )?;
        let map = DescriptorMap::Device(Box::new(out.slice([0..DESCRIPTOR_DIM, 0..hp * wp])));
        Ok((crop(&logits_padded), map, wp))
    }

    /// The detection logits of an image, row-major `height × width` (before NMS).
    pub fn heatmap(&self, image: &RgbF32) -> Result<Vec<f32>> {
        Ok(self.dense(image)?.0)
    }

    /// Detect and describe keypoints.
    pub fn extract(&self, image: &RgbF32, config: &DiskConfig) -> Result<FeatureSet> {
        let (logits, desc_map, wp) = self.dense(image)?;
        let det = detect(
            &logits,
            image.width,
            image.height,
            config.nms_window,
            config.score_threshold,
            config.max_keypoints,
        );
        let n = det.flat_index.len();
        let mut keypoints = Vec::with_capacity(n);
        let mut padded_index = Vec::with_capacity(n);
        for &i in &det.flat_index {
            let (x, y) = (i % image.width, i / image.width);
            keypoints.push([x as f32, y as f32]);
            padded_index.push((y * wp + x) as i64);
        }
        let descriptors = if n == 0 {
            Vec::new()
        } else {
            // [128, n] on the host, then transpose to [n, 128] and normalise.
            let cols = desc_map.columns(&padded_index, &self.device)?;
            let mut d = vec![0.0f32; n * DESCRIPTOR_DIM];
            for k in 0..n {
                let mut sq = 0.0f32;
                for c in 0..DESCRIPTOR_DIM {
                    let v = cols[c * n + k];
                    d[k * DESCRIPTOR_DIM + c] = v;
                    sq += v * v;
                }
                let norm = sq.sqrt().max(1e-12);
                for v in &mut d[k * DESCRIPTOR_DIM..(k + 1) * DESCRIPTOR_DIM] {
                    *v /= norm;
                }
            }
            d
        };
        Ok(FeatureSet {
            model: self.model_id(config),
            image_width: image.width as u32,
            image_height: image.height as u32,
            keypoints,
            scores: det.scores,
            descriptors,
        })
    }
}
