//! The two local-feature pairs behind one interface: DISK + LightGlue (the paper's, best on a
//! GPU host) and XFeat + LighterGlue (about an order of magnitude cheaper, for CPU hosts).

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::features::{DetectorConfig, FeatureSet, ModelId};
use crate::image_input::RgbF32;
use crate::weights::{self, WeightsFile};
use crate::{Disk, LightGlue, LightGlueConfig, ModelsDir, XFeat};

/// Which local features describe and match keyframes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum FeatureKind {
    /// DISK ("depth") keypoints, 128-D descriptors, LightGlue.
    #[default]
    Disk,
    /// XFeat keypoints, 64-D descriptors, LighterGlue.
    Xfeat,
}

impl FeatureKind {
    /// Its name in configuration and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Disk => "disk",
            Self::Xfeat => "xfeat",
        }
    }

    /// Descriptor dimension (DISK 128, XFeat 64).
    pub fn descriptor_dim(self) -> usize {
        match self {
            Self::Disk => crate::disk::DESCRIPTOR_DIM,
            Self::Xfeat => crate::xfeat::DESCRIPTOR_DIM,
        }
    }

    /// The networks' names and weight files: the extractor's, then the matcher's.
    pub fn weights(self) -> [(&'static str, WeightsFile); 2] {
        match self {
            Self::Disk => [
                ("DISK", weights::DISK_DEPTH),
                ("LightGlue", weights::LIGHTGLUE_DISK),
            ],
            Self::Xfeat => [
                ("XFeat", weights::XFEAT),
                ("LighterGlue", weights::LIGHTERGLUE_XFEAT),
            ],
        }
    }

    /// The detector's reference settings (kornia's DISK: window 5, threshold 0; XFeat: window 5,
    /// threshold 0.05; 2048 keypoints both).
    pub fn detector_defaults(self) -> DetectorConfig {
        match self {
            Self::Disk => DetectorConfig::default(),
            Self::Xfeat => DetectorConfig::xfeat(),
        }
    }

    /// The matcher's reference settings.
    pub fn matcher_defaults(self) -> LightGlueConfig {
        match self {
            Self::Disk => LightGlueConfig::default(),
            Self::Xfeat => LightGlueConfig::lighterglue(),
        }
    }

    /// The matcher for these features, from a models directory.
    pub fn matcher(self, dir: &ModelsDir, device: &Device) -> Result<LightGlue> {
        match self {
            Self::Disk => LightGlue::from_models_dir(dir, device),
            Self::Xfeat => LightGlue::lighterglue_from_models_dir(dir, device),
        }
    }
}

impl std::fmt::Display for FeatureKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A keypoint detector and descriptor.
#[derive(Debug, Clone)]
pub enum Extractor {
    /// DISK.
    Disk(Disk),
    /// XFeat (boxed: its layers make it the larger of the two by far).
    XFeat(Box<XFeat>),
}

impl Extractor {
    /// The extractor of `kind` from a models directory (weights checked against their SHA-256).
    pub fn from_models_dir(kind: FeatureKind, dir: &ModelsDir, device: &Device) -> Result<Self> {
        Ok(match kind {
            FeatureKind::Disk => Self::Disk(Disk::from_models_dir(dir, device)?),
            FeatureKind::Xfeat => Self::XFeat(Box::new(XFeat::from_models_dir(dir, device)?)),
        })
    }

    /// Which features it makes.
    pub fn kind(&self) -> FeatureKind {
        match self {
            Self::Disk(_) => FeatureKind::Disk,
            Self::XFeat(_) => FeatureKind::Xfeat,
        }
    }

    /// Detect and describe keypoints.
    pub fn extract(&self, image: &RgbF32, config: &DetectorConfig) -> Result<FeatureSet> {
        match self {
            Self::Disk(d) => d.extract(image, config),
            Self::XFeat(x) => x.extract(image, config),
        }
    }

    /// Model identity for features made with `config`.
    pub fn model_id(&self, config: &DetectorConfig) -> ModelId {
        match self {
            Self::Disk(d) => d.model_id(config),
            Self::XFeat(x) => x.model_id(config),
        }
    }
}
