//! `[pipeline]` and its sections: loop detection, thresholds and optimisation (verification
//! and DISK are in [`super::verification`]).

use serde::{Deserialize, Serialize};

use super::verification::{DetectorParams, DiskParams, VerifyParams, XfeatParams};
use crate::loops::ThresholdMode;

/// `[pipeline]`: loop detection, verification and optimisation (see deploy/loopd.toml).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    /// The place-recognition backend (`auto`: the first whose files exist).
    pub backend: Backend,
    /// Vocabulary file (empty: the backend's default path).
    pub vocabulary: String,
    /// DINOv2 weights for anyloc.
    pub dinov2_weights: String,
    /// AnyLoc resize rule.
    pub anyloc_resize: String,
    /// PCA-whitening file applied to dense descriptors (empty: raw descriptors).
    pub whitening: String,
    /// DISK/LightGlue and XFeat/LighterGlue weights folder (empty: default).
    pub models_dir: String,
    /// Local features of verification (and of disk-vlad / xfeat-vlad retrieval).
    pub features: Features,
    /// Where the networks run.
    pub device: Device,
    /// Candidates per query.
    pub top_k: usize,
    /// How the descriptor index scans a map: `full` (f32 GEMM over every row) or `int8`
    /// (int8 codes with an error bound, f32 rescoring; the same exact answer).
    pub index_scan: IndexScan,
    /// How the descriptor index stores the values it rescores (or scans, with `full`): `f32`,
    /// or `f16` for half the memory.
    pub index_precision: IndexPrecision,
    /// Temporal exclusion, keyframes (0: off).
    pub temporal_exclusion: usize,
    /// Temporal exclusion, seconds of keyframe timestamps (0: off).
    pub temporal_exclusion_secs: f64,
    /// Newer keyframes needed before a keyframe is queried.
    pub query_delay: usize,
    /// Consecutive passing queries before an attempt.
    pub consecutive_hits: usize,
    /// Suppression radius around accepted loops, keyframes (0: off).
    pub suppression_radius: f64,
    /// Suppression radius around accepted loops, seconds (0: off).
    pub suppression_radius_secs: f64,
    /// Maximum spread of a streak's matches (0: off).
    pub consistency_window: usize,
    /// Undescribed keyframes per session before ingestion waits.
    pub max_backlog: usize,
    /// ORB features for bovw.
    pub bovw_features: usize,
    /// `[pipeline.threshold]`.
    pub threshold: ThresholdConfig,
    /// `[pipeline.disk]`.
    pub disk: DiskParams,
    /// `[pipeline.xfeat]`.
    pub xfeat: XfeatParams,
    /// `[pipeline.verification]`.
    pub verification: VerifyParams,
    /// `[pipeline.optimisation]`.
    pub optimisation: OptimisationConfig,
}

impl PipelineConfig {
    /// The local features for `backend`: as configured, or with `auto` XFeat for xfeat-vlad
    /// and DISK otherwise.
    pub fn local_features(&self, backend: Backend) -> loopd_features::FeatureKind {
        use loopd_features::FeatureKind;
        match self.features {
            Features::Disk => FeatureKind::Disk,
            Features::Xfeat => FeatureKind::Xfeat,
            Features::Auto => backend.vlad_features().unwrap_or(FeatureKind::Disk),
        }
    }

    /// The detector settings of `kind` (`[pipeline.disk]` or `[pipeline.xfeat]`).
    pub fn detector_params(&self, kind: loopd_features::FeatureKind) -> &DetectorParams {
        match kind {
            loopd_features::FeatureKind::Disk => &self.disk.0,
            loopd_features::FeatureKind::Xfeat => &self.xfeat.0,
        }
    }

    /// The error of a backend whose VLAD needs other local features than configured.
    pub fn check_features(&self, backend: Backend) -> Result<(), String> {
        let kind = self.local_features(backend);
        match backend.vlad_features() {
            Some(needs) if needs != kind => Err(format!(
                "pipeline.backend = \"{backend}\" aggregates {needs} descriptors but pipeline.features = \
                 \"{kind}\": set features = \"{needs}\" (or \"auto\"), or backend = \"{}\"",
                loopd_place::disk_vlad::backend_name(kind)
            )),
            _ => Ok(()),
        }
    }
}

/// `pipeline.features`: the local features keyframes are described and verified with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Features {
    /// XFeat with the xfeat-vlad backend, DISK otherwise.
    Auto,
    /// DISK + LightGlue (the paper's; best on a GPU host).
    Disk,
    /// XFeat + LighterGlue (~60× cheaper than DISK on a CPU host).
    Xfeat,
}

crate::domain::named_set!(Features, "features", {
    Auto => "auto",
    Disk => "disk",
    Xfeat => "xfeat",
});

/// `pipeline.index_scan`: which [`loopd_index::Scan`] the place indices use.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum IndexScan {
    /// [`loopd_index::Scan::Full`].
    Full,
    /// [`loopd_index::Scan::Int8Bounded`].
    Int8,
}

impl From<IndexScan> for loopd_index::Scan {
    fn from(s: IndexScan) -> Self {
        match s {
            IndexScan::Full => loopd_index::Scan::Full,
            IndexScan::Int8 => loopd_index::Scan::Int8Bounded,
        }
    }
}

/// `pipeline.index_precision`: the [`loopd_index::Precision`] the place indices store.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum IndexPrecision {
    /// [`loopd_index::Precision::F32`].
    F32,
    /// [`loopd_index::Precision::F16`].
    F16,
    /// [`loopd_index::Precision::Int8`].
    Int8,
}

impl From<IndexPrecision> for loopd_index::Precision {
    fn from(p: IndexPrecision) -> Self {
        match p {
            IndexPrecision::F32 => loopd_index::Precision::F32,
            IndexPrecision::F16 => loopd_index::Precision::F16,
            IndexPrecision::Int8 => loopd_index::Precision::Int8,
        }
    }
}

/// `[pipeline.threshold]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ThresholdConfig {
    /// `rolling`, `paper` or `fixed`.
    pub mode: ThresholdMode,
    /// Scores of the bootstrap median (and of the paper rule's running window).
    pub bootstrap: usize,
    /// Scores of the rolling window.
    pub window: usize,
    /// The rolling mode's quantile of its window.
    pub quantile: f64,
    /// The fixed threshold.
    pub fixed: f64,
}

/// `[pipeline.optimisation]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OptimisationConfig {
    /// Odometry σ: translation (× median step), rotation (rad), log-scale.
    pub odometry_sigma: [f64; 3],
    /// σ of loops whose 3-D points came from the client's depth images, same units.
    pub loop_sigma: [f64; 3],
    /// σ of loops whose 3-D points were triangulated along the odometry, same units.
    pub loop_sigma_triangulated: [f64; 3],
    /// Cauchy scale on loop edges.
    pub cauchy_scale: f64,
    /// χ² rejection gate (≤ 0: off).
    pub rejection_chi2: f64,
    /// Gate on a loop's innovation χ² against the odometry chain between its keyframes, before
    /// the optimisation (≤ 0: off).
    pub odometry_gate_chi2: f64,
    /// LM iterations.
    pub max_iterations: usize,
    /// Retention: trajectory revisions kept per session, newest first (0: every revision).
    /// Older ones are deleted after each optimisation; the latest is always kept.
    pub keep_revisions: u64,
}

/// `pipeline.backend`: which place-recognition backend describes keyframes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// AnyLoc: DINOv2 + VLAD (needs DINOv2 weights and a vocabulary).
    Anyloc,
    /// VLAD over the DISK descriptors (needs a vocabulary).
    DiskVlad,
    /// VLAD over the XFeat descriptors (needs a 64-D vocabulary).
    XfeatVlad,
    /// ORB bag of words (DBoW2's score; needs a vocabulary).
    Bovw,
    /// No loop detection: keyframes are only stored.
    None,
    /// The first of anyloc, disk-vlad (xfeat-vlad with `features = "xfeat"`), bovw whose
    /// files exist, else none.
    Auto,
}

impl Backend {
    /// The local features whose descriptors the backend aggregates (disk-vlad, xfeat-vlad).
    pub fn vlad_features(self) -> Option<loopd_features::FeatureKind> {
        match self {
            Backend::DiskVlad => Some(loopd_features::FeatureKind::Disk),
            Backend::XfeatVlad => Some(loopd_features::FeatureKind::Xfeat),
            Backend::Anyloc | Backend::Bovw | Backend::None | Backend::Auto => None,
        }
    }
}

crate::domain::named_set!(Backend, "backend", {
    Anyloc => "anyloc",
    DiskVlad => "disk-vlad",
    XfeatVlad => "xfeat-vlad",
    Bovw => "bovw",
    None => "none",
    Auto => "auto",
});

/// `pipeline.device`: where the networks run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Device {
    /// burn's flex backend on the CPU.
    #[serde(alias = "flex")]
    Cpu,
    /// burn's wgpu backend (a build with `--features wgpu`).
    #[serde(alias = "gpu")]
    Wgpu,
}

crate::domain::named_set!(Device, "device", {
    Cpu => "cpu",
    Wgpu => "wgpu",
});
