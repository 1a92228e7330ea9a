//! `disk-vlad`: VLAD (the same hard cosine VLAD as AnyLoc, [`crate::vlad`]) over the 128-D
//! DISK descriptors of `loopd-features`, with a vocabulary trained by the same cosine k-means
//! ([`crate::kmeans`]). It runs with weights that are available here (DISK "depth"), so the
//! server can be exercised and compared without DINOv2 weights.

use std::path::Path;

use loopd_features::{Disk, DiskConfig, ModelsDir, RgbF32};
use serde::{Deserialize, Serialize};

use crate::descriptor::{DescriptorModelId, GlobalDescriptor, sha256_files};
use crate::error::{PlaceError, Result};
use crate::vlad::Vlad;
use crate::vocab::Vocabulary;
use crate::weights::HostTensor;

/// Settings that change disk-vlad's output.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DiskVladSettings {
    /// DISK detector settings (default: 2048 keypoints, window 5, threshold 0).
    pub disk: DiskConfig,
    /// If set, images whose long side exceeds it are first downscaled (Catmull-Rom) to it.
    pub max_side: Option<u32>,
}

impl Default for DiskVladSettings {
    fn default() -> Self {
        Self {
            disk: DiskConfig::default(),
            max_side: Some(640),
        }
    }
}

/// DISK local-descriptor extraction for disk-vlad (also used to train its vocabulary).
pub struct DiskLocal {
    disk: Disk,
    settings: DiskVladSettings,
}

fn feat_err(e: loopd_features::FeaturesError) -> PlaceError {
    PlaceError::Backend(format!("DISK: {e}"))
}

impl DiskLocal {
    /// Loads DISK from a models directory (`None`: `$LOOPD_MODELS_DIR` or `~/.cache/loopd/models`).
    pub fn load(
        models_dir: Option<&Path>,
        settings: DiskVladSettings,
        device: &burn::tensor::Device,
    ) -> Result<Self> {
        let disk =
            Disk::from_models_dir(&ModelsDir::resolve(models_dir), device).map_err(feat_err)?;
        Ok(Self { disk, settings })
    }

    /// The settings.
    pub fn settings(&self) -> &DiskVladSettings {
        &self.settings
    }

    /// SHA-256 of the DISK weights.
    pub fn weights_sha256(&self) -> String {
        self.disk.model_id(&self.settings.disk).weights_sha256
    }

    /// Unit-length DISK descriptors of an image: `[n, 128]`.
    pub fn descriptors(&self, image: &image::DynamicImage) -> Result<HostTensor> {
        let mut rgb = image.to_rgb8();
        if let Some(m) = self.settings.max_side {
            let (w, h) = rgb.dimensions();
            if w.max(h) > m {
                let (nw, nh) = if w >= h {
                    (m, (h as u64 * m as u64 / w as u64) as u32)
                } else {
                    ((w as u64 * m as u64 / h as u64) as u32, m)
                };
                rgb =
                    image::imageops::resize(&rgb, nw, nh, image::imageops::FilterType::CatmullRom);
            }
        }
        let f = self
            .disk
            .extract(&RgbF32::from_rgb8(&rgb), &self.settings.disk)
            .map_err(feat_err)?;
        if f.is_empty() {
            return Err(PlaceError::Input(
                "DISK found no keypoint in the image".into(),
            ));
        }
        HostTensor::new(vec![f.len(), f.descriptors.len() / f.len()], f.descriptors)
    }
}

/// VLAD over DISK descriptors.
pub struct DiskVlad {
    local: DiskLocal,
    vlad: Vlad,
    id: DescriptorModelId,
}

impl DiskVlad {
    /// Combines DISK with a vocabulary (`[K, 128]`).
    pub fn new(local: DiskLocal, vocab: &Vocabulary, vocab_sha256: &str) -> Result<Self> {
        if vocab.dim() != loopd_features::disk::DESCRIPTOR_DIM {
            return Err(PlaceError::Config(format!(
                "disk-vlad needs a 128-D vocabulary, got {}-D",
                vocab.dim()
            )));
        }
        let vlad = Vlad::new(&vocab.centres)?;
        let settings = serde_json::json!({
            "settings": local.settings(),
            "clusters": vlad.clusters(),
            "vlad": "hard-cosine-intranorm",
        })
        .to_string();
        let id = DescriptorModelId {
            backend: "disk-vlad".into(),
            model: loopd_features::disk::MODEL_NAME.into(),
            weights_sha256: format!("{}+{vocab_sha256}", local.weights_sha256()),
            settings,
            dim: vlad.output_dim(),
        };
        Ok(Self { local, vlad, id })
    }

    /// Loads DISK and a vocabulary file.
    pub fn load(
        models_dir: Option<&Path>,
        vocab: &Path,
        settings: DiskVladSettings,
        device: &burn::tensor::Device,
    ) -> Result<Self> {
        let local = DiskLocal::load(models_dir, settings, device)?;
        let vocabulary = Vocabulary::load(vocab, None)?;
        Self::new(local, &vocabulary, &sha256_files(&[vocab])?)
    }
}

impl GlobalDescriptor for DiskVlad {
    fn model_id(&self) -> &DescriptorModelId {
        &self.id
    }

    fn describe(&self, image: &image::DynamicImage) -> Result<Vec<f32>> {
        let d = self.local.descriptors(image)?;
        self.vlad.aggregate(&d.data)
    }
}
