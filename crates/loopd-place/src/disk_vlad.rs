//! `disk-vlad` and `xfeat-vlad`: VLAD (the same hard cosine VLAD as AnyLoc, [`crate::vlad`])
//! over the local descriptors of `loopd-features` — DISK's 128-D or XFeat's 64-D — with a
//! vocabulary trained by the same cosine k-means ([`crate::kmeans`]). They run with weights that
//! are available here, so the server can be exercised and compared without DINOv2 weights, and
//! one local-feature run per keyframe serves retrieval and verification.

use std::path::Path;

use loopd_features::{DiskConfig, Extractor, FeatureKind, ModelsDir, RgbF32};
use serde::{Deserialize, Serialize};

use crate::descriptor::{DescriptorModelId, GlobalDescriptor, sha256_files};
use crate::error::{PlaceError, Result};
use crate::vlad::Vlad;
use crate::vocab::Vocabulary;
use crate::weights::HostTensor;

/// Settings that change disk-vlad's (or xfeat-vlad's) output.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DiskVladSettings {
    /// Which local features (DISK unless set; not written for DISK, so disk-vlad's ids are
    /// those of earlier builds).
    #[serde(default, skip_serializing_if = "is_disk")]
    pub features: FeatureKind,
    /// Detector settings (default: DISK's, 2048 keypoints, window 5, threshold 0).
    pub disk: DiskConfig,
    /// If set, images whose long side exceeds it are first downscaled (Catmull-Rom) to it.
    pub max_side: Option<u32>,
}

/// The name of the VLAD backend over `features`' descriptors: `disk-vlad` or `xfeat-vlad`.
pub fn backend_name(features: FeatureKind) -> &'static str {
    match features {
        FeatureKind::Disk => "disk-vlad",
        FeatureKind::Xfeat => "xfeat-vlad",
    }
}

fn is_disk(kind: &FeatureKind) -> bool {
    *kind == FeatureKind::Disk
}

impl Default for DiskVladSettings {
    fn default() -> Self {
        Self::of(FeatureKind::Disk)
    }
}

impl DiskVladSettings {
    /// The reference detector settings of `features`, images downscaled to 640 px.
    pub fn of(features: FeatureKind) -> Self {
        Self {
            features,
            disk: features.detector_defaults(),
            max_side: Some(640),
        }
    }

    /// The backend's name: `disk-vlad` or `xfeat-vlad`.
    pub fn backend_name(&self) -> &'static str {
        backend_name(self.features)
    }
}

/// Local-descriptor extraction for disk-vlad and xfeat-vlad (also used to train their
/// vocabularies).
pub struct DiskLocal {
    extractor: Extractor,
    settings: DiskVladSettings,
}

fn feat_err(kind: FeatureKind) -> impl Fn(loopd_features::FeaturesError) -> PlaceError {
    move |e| PlaceError::Backend(format!("{kind}: {e}"))
}

impl DiskLocal {
    /// Loads the settings' extractor from a models directory (`None`: `$LOOPD_MODELS_DIR` or
    /// `~/.cache/loopd/models`).
    pub fn load(
        models_dir: Option<&Path>,
        settings: DiskVladSettings,
        device: &burn::tensor::Device,
    ) -> Result<Self> {
        let kind = settings.features;
        let extractor = Extractor::from_models_dir(kind, &ModelsDir::resolve(models_dir), device)
            .map_err(feat_err(kind))?;
        Ok(Self {
            extractor,
            settings,
        })
    }

    /// The settings.
    pub fn settings(&self) -> &DiskVladSettings {
        &self.settings
    }

    /// SHA-256 of the extractor's weights.
    pub fn weights_sha256(&self) -> String {
        self.extractor.model_id(&self.settings.disk).weights_sha256
    }

    /// The extractor's model name (`disk-depth`, `xfeat`).
    pub fn model_name(&self) -> String {
        self.extractor.model_id(&self.settings.disk).name
    }

    /// Unit-length local descriptors of an image: `[n, 128]` (DISK) or `[n, 64]` (XFeat).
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
        let kind = self.settings.features;
        let f = self
            .extractor
            .extract(&RgbF32::from_rgb8(&rgb), &self.settings.disk)
            .map_err(feat_err(kind))?;
        if f.is_empty() {
            return Err(PlaceError::Input(format!(
                "{kind} found no keypoint in the image"
            )));
        }
        HostTensor::new(vec![f.len(), f.descriptors.len() / f.len()], f.descriptors)
    }
}

/// VLAD over DISK (or XFeat) descriptors.
pub struct DiskVlad {
    local: DiskLocal,
    vlad: Vlad,
    id: DescriptorModelId,
}

impl DiskVlad {
    /// Combines the extractor with a vocabulary (`[K, 128]` for DISK, `[K, 64]` for XFeat).
    pub fn new(local: DiskLocal, vocab: &Vocabulary, vocab_sha256: &str) -> Result<Self> {
        let name = local.settings().backend_name();
        let dim = local.settings().features.descriptor_dim();
        if vocab.dim() != dim {
            return Err(PlaceError::Config(format!(
                "{name} needs a {dim}-D vocabulary, got {}-D (built for other local features? \
                 `loopd vocab build --backend {name}` makes one)",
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
            backend: name.into(),
            model: local.model_name(),
            weights_sha256: format!("{}+{vocab_sha256}", local.weights_sha256()),
            settings,
            dim: vlad.output_dim(),
        };
        Ok(Self { local, vlad, id })
    }

    /// Loads the extractor and a vocabulary file.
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
