//! Local features for geometric verification: DISK keypoints and descriptors with LightGlue, or
//! XFeat's with LighterGlue (the lighter pair, for CPU hosts).
//!
//! Both networks run on burn (`=0.22.1`) with the real pretrained weights (see [`weights`] and
//! `tools/fetch-models.sh`). A model is defined once and runs on any burn device: the CPU
//! backend `flex` by default, `wgpu` or `cuda` with the cargo features of the same names.
//!
//! ```no_run
//! use loopd_features::{Device, Disk, DiskConfig, LightGlue, LightGlueConfig, ModelsDir, RgbF32};
//! # fn main() -> Result<(), loopd_features::FeaturesError> {
//! let device = Device::flex();
//! let dir = ModelsDir::resolve(None);
//! let disk = Disk::from_models_dir(&dir, &device)?;
//! let glue = LightGlue::from_models_dir(&dir, &device)?;
//! let a = disk.extract(&RgbF32::open("a.jpg".as_ref())?, &DiskConfig::default())?;
//! let b = disk.extract(&RgbF32::open("b.jpg".as_ref())?, &DiskConfig::default())?;
//! let matches = glue.match_features((&a).into(), (&b).into(), &LightGlueConfig::default())?;
//! println!("{} matches", matches.pairs.len());
//! # Ok(()) }
//! ```

pub mod allocator;
pub mod cli;
pub mod disk;
pub mod draw;
pub mod error;
pub mod features;
pub mod host_kernels;
pub mod image_input;
pub mod lightglue;
pub mod local;
mod nn;
pub mod weights;
pub mod xfeat;

pub use burn;
pub use burn::tensor::Device;
pub use disk::{Disk, DiskConfig};
pub use error::{FeaturesError, Result};
pub use features::{DescriptorEncoding, DetectorConfig, FeatureSet, ModelId};
pub use image_input::RgbF32;
pub use lightglue::{Arch, LightGlue, LightGlueConfig, MatchInput, Matches};
pub use local::{Extractor, FeatureKind};
pub use weights::ModelsDir;
pub use xfeat::XFeat;
