//! Server configuration: compiled-in defaults (`deploy/loopd.toml`), an optional TOML file,
//! `LOOPD_*` environment variables and command-line flags, in rising precedence.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// The commented default configuration, as shipped in `deploy/loopd.toml`.
pub const DEFAULT_TOML: &str = include_str!("../deploy/loopd.toml");

/// The whole configuration.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Listening addresses, storage and limits.
    pub server: ServerConfig,
    /// Logging.
    pub log: LogConfig,
    /// The loop-closure pipeline.
    pub pipeline: PipelineConfig,
}

/// `[pipeline]`: loop detection, verification and optimisation (see deploy/loopd.toml).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    /// `anyloc`, `disk-vlad`, `bovw`, `none` or `auto`.
    pub backend: String,
    /// Vocabulary file (empty: the backend's default path).
    pub vocabulary: String,
    /// DINOv2 weights for anyloc.
    pub dinov2_weights: String,
    /// AnyLoc resize rule.
    pub anyloc_resize: String,
    /// PCA-whitening file applied to dense descriptors (empty: raw descriptors).
    pub whitening: String,
    /// DISK/LightGlue weights folder (empty: default).
    pub models_dir: String,
    /// `cpu` or `wgpu`.
    pub device: String,
    /// Candidates per query.
    pub top_k: usize,
    /// How the descriptor index scans a map: `full` (f32 GEMM over every row) or `int8`
    /// (int8 codes with an error bound, f32 rescoring; the same exact answer).
    pub index_scan: IndexScan,
    /// How the descriptor index stores the values it rescores (or scans, with `full`): `f32`,
    /// or `f16` for half the memory.
    pub index_precision: IndexPrecision,
    /// Temporal exclusion, keyframes.
    pub temporal_exclusion: usize,
    /// Newer keyframes needed before a keyframe is queried.
    pub query_delay: usize,
    /// Consecutive passing queries before an attempt.
    pub consecutive_hits: usize,
    /// Suppression radius around accepted loops, keyframes.
    pub suppression_radius: f64,
    /// Maximum spread of a streak's matches (0: off).
    pub consistency_window: usize,
    /// Undescribed keyframes per session before ingestion waits.
    pub max_backlog: usize,
    /// ORB features for bovw.
    pub bovw_features: usize,
    /// `[pipeline.threshold]`.
    pub threshold: ThresholdConfig,
    /// `[pipeline.verification]`.
    pub verification: crate::pipeline::verify::VerifyParams,
    /// `[pipeline.optimisation]`.
    pub optimisation: OptimisationConfig,
}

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
    /// `adaptive` or `fixed`.
    pub mode: crate::pipeline::threshold::ThresholdMode,
    /// Scores of the bootstrap median and of the running window.
    pub bootstrap: usize,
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
}

/// `[server]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ServerConfig {
    /// gRPC listen address (port 0 picks a free port).
    pub grpc_addr: SocketAddr,
    /// HTTP listen address (port 0 picks a free port).
    pub http_addr: SocketAddr,
    /// Directory of the database.
    pub data_dir: PathBuf,
    /// Largest accepted message, bytes.
    pub max_message_bytes: usize,
    /// Grace period for in-flight requests at shutdown, seconds.
    pub shutdown_timeout_secs: u64,
}

/// `[log]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    /// `text` or `json`.
    pub format: LogFormat,
    /// tracing filter directive.
    pub filter: String,
}

/// Log output format.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line.
    Json,
}

/// A configuration error, naming the file or the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The TOML is malformed or has an unknown key.
    #[error("invalid config {origin}: {message}")]
    Parse {
        /// The file, or "built-in defaults".
        origin: String,
        /// What is wrong.
        message: String,
    },
}

/// Command-line and environment overrides of `loopd serve`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct Overrides {
    /// TOML config file (see deploy/loopd.toml for every key).
    #[arg(long, env = "LOOPD_CONFIG")]
    pub config: Option<PathBuf>,
    /// gRPC listen address.
    #[arg(long, env = "LOOPD_GRPC_ADDR")]
    pub grpc_addr: Option<SocketAddr>,
    /// HTTP listen address.
    #[arg(long, env = "LOOPD_HTTP_ADDR")]
    pub http_addr: Option<SocketAddr>,
    /// Data directory.
    #[arg(long, env = "LOOPD_DATA_DIR")]
    pub data_dir: Option<PathBuf>,
    /// Largest accepted message, bytes.
    #[arg(long, env = "LOOPD_MAX_MESSAGE_BYTES")]
    pub max_message_bytes: Option<usize>,
    /// Log format.
    #[arg(long, env = "LOOPD_LOG_FORMAT")]
    pub log_format: Option<LogFormat>,
    /// Log filter directive.
    #[arg(long, env = "LOOPD_LOG")]
    pub log: Option<String>,
    /// Loop-detection backend: anyloc, disk-vlad, bovw, none, auto.
    #[arg(long, env = "LOOPD_PIPELINE_BACKEND")]
    pub backend: Option<String>,
    /// Vocabulary file of the backend.
    #[arg(long, env = "LOOPD_VOCABULARY")]
    pub vocabulary: Option<String>,
    /// DINOv2 weights (anyloc).
    #[arg(long, env = "LOOPD_DINOV2_WEIGHTS")]
    pub dinov2_weights: Option<String>,
    /// PCA-whitening file of dense descriptors (`loopd vocab whiten`; "" for raw).
    #[arg(long, env = "LOOPD_WHITENING")]
    pub whitening: Option<String>,
    /// Threshold mode: adaptive or fixed.
    #[arg(long, env = "LOOPD_THRESHOLD_MODE")]
    pub threshold_mode: Option<String>,
    /// Fixed threshold value.
    #[arg(long, env = "LOOPD_THRESHOLD")]
    pub threshold: Option<f64>,
}

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

fn parse_table(text: &str, origin: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>().map_err(|e| ConfigError::Parse {
        origin: origin.to_string(),
        message: e.to_string(),
    })
}

impl Config {
    /// The built-in defaults.
    pub fn defaults() -> Result<Self, ConfigError> {
        Self::from_tables(
            parse_table(DEFAULT_TOML, "built-in defaults")?,
            "built-in defaults",
        )
    }

    fn from_tables(table: toml::Table, origin: &str) -> Result<Self, ConfigError> {
        let c: Self = toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Parse {
                origin: origin.to_string(),
                message: e.to_string(),
            })?;
        c.check().map_err(|message| ConfigError::Parse {
            origin: origin.to_string(),
            message,
        })?;
        Ok(c)
    }

    /// Values that parse but would make every verification fail later.
    fn check(&self) -> Result<(), String> {
        let v = &self.pipeline.verification;
        if v.two_view_min_inliers > 0 && !(v.two_view_px.is_finite() && v.two_view_px > 0.0) {
            return Err(format!(
                "pipeline.verification.two_view_px = {} must be a positive number of pixels \
                 (or set two_view_min_inliers = 0 to turn the two-view check off)",
                v.two_view_px
            ));
        }
        if v.joint_ba && v.sparse_depth == crate::pipeline::verify::SparseDepthUse::Scale {
            return Err(
                "pipeline.verification.joint_ba = true re-estimates the depths that \
                 sparse_depth = \"scale\" sizes from the client's map: choose one of them"
                    .to_string(),
            );
        }
        if v.sparse_depth == crate::pipeline::verify::SparseDepthUse::Points
            && !(v.sparse_radius_px.is_finite() && v.sparse_radius_px > 0.0)
        {
            return Err(format!(
                "pipeline.verification.sparse_radius_px = {} must be a positive number of pixels \
                 with sparse_depth = \"points\"",
                v.sparse_radius_px
            ));
        }
        Ok(())
    }

    /// Defaults, overlaid by `file` if given.
    pub fn load(file: Option<&Path>) -> Result<Self, ConfigError> {
        let mut table = parse_table(DEFAULT_TOML, "built-in defaults")?;
        let origin = match file {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
                    path: path.to_path_buf(),
                    source,
                })?;
                let origin = format!("file {}", path.display());
                merge(&mut table, parse_table(&text, &origin)?);
                origin
            }
            None => "built-in defaults".to_string(),
        };
        Self::from_tables(table, &origin)
    }

    /// Loads the file named by `o.config` and applies the flag/environment overrides.
    pub fn resolve(o: &Overrides) -> Result<Self, ConfigError> {
        let mut c = Self::load(o.config.as_deref())?;
        if let Some(v) = o.grpc_addr {
            c.server.grpc_addr = v;
        }
        if let Some(v) = o.http_addr {
            c.server.http_addr = v;
        }
        if let Some(v) = &o.data_dir {
            c.server.data_dir = v.clone();
        }
        if let Some(v) = o.max_message_bytes {
            c.server.max_message_bytes = v;
        }
        if let Some(v) = o.log_format {
            c.log.format = v;
        }
        if let Some(v) = &o.log {
            c.log.filter = v.clone();
        }
        if let Some(v) = &o.backend {
            c.pipeline.backend = v.clone();
        }
        if let Some(v) = &o.vocabulary {
            c.pipeline.vocabulary = v.clone();
        }
        if let Some(v) = &o.dinov2_weights {
            c.pipeline.dinov2_weights = v.clone();
        }
        if let Some(v) = &o.whitening {
            c.pipeline.whitening = v.clone();
        }
        if let Some(v) = &o.threshold_mode {
            c.pipeline.threshold.mode = match v.as_str() {
                "adaptive" => crate::pipeline::threshold::ThresholdMode::Adaptive,
                "fixed" => crate::pipeline::threshold::ThresholdMode::Fixed,
                other => {
                    return Err(ConfigError::Parse {
                        origin: "--threshold-mode".into(),
                        message: format!("`{other}` is not `adaptive` or `fixed`"),
                    });
                }
            };
        }
        if let Some(v) = o.threshold {
            c.pipeline.threshold.fixed = v;
        }
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_default_file_parses_to_the_documented_defaults() {
        let c = Config::defaults().expect("deploy/loopd.toml parses");
        assert_eq!(c.server.grpc_addr, "127.0.0.1:50051".parse().unwrap());
        assert_eq!(c.server.http_addr, "127.0.0.1:8080".parse().unwrap());
        assert_eq!(c.server.data_dir, PathBuf::from("./loopd-data"));
        assert_eq!(c.server.max_message_bytes, 16 * 1024 * 1024);
    }

    #[test]
    fn file_overrides_only_its_keys_and_flags_override_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, "[server]\nhttp_addr = \"0.0.0.0:9000\"\n").unwrap();
        let o = Overrides {
            config: Some(path.clone()),
            ..Default::default()
        };
        let c = Config::resolve(&o).unwrap();
        assert_eq!(c.server.http_addr, "0.0.0.0:9000".parse().unwrap());
        assert_eq!(c.server.grpc_addr, "127.0.0.1:50051".parse().unwrap());
        let o = Overrides {
            config: Some(path.clone()),
            http_addr: Some("127.0.0.1:1".parse().unwrap()),
            ..Default::default()
        };
        assert_eq!(
            Config::resolve(&o).unwrap().server.http_addr,
            "127.0.0.1:1".parse().unwrap()
        );
        // The pipeline's file paths too (whitening: "" in the defaults, the file's, the flag's).
        assert_eq!(Config::defaults().unwrap().pipeline.whitening, "");
        std::fs::write(&path, "[pipeline]\nwhitening = \"a.bin\"\n").unwrap();
        let mut o = Overrides {
            config: Some(path),
            ..Default::default()
        };
        assert_eq!(Config::resolve(&o).unwrap().pipeline.whitening, "a.bin");
        o.whitening = Some("b.bin".into());
        assert_eq!(Config::resolve(&o).unwrap().pipeline.whitening, "b.bin");
    }

    #[test]
    fn a_two_view_distance_that_cannot_work_is_an_error_naming_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, "[pipeline.verification]\ntwo_view_px = 0.0\n").unwrap();
        let err = Config::load(Some(&path)).unwrap_err().to_string();
        assert!(err.contains("two_view_px"), "{err}");
        assert!(err.contains("c.toml"), "{err}");
        // Off, the distance is not used.
        std::fs::write(
            &path,
            "[pipeline.verification]\ntwo_view_px = 0.0\ntwo_view_min_inliers = 0\n",
        )
        .unwrap();
        assert!(Config::load(Some(&path)).is_ok());
    }

    #[test]
    fn sparse_depth_settings_that_cannot_work_are_errors_naming_the_keys() {
        use crate::pipeline::verify::SparseDepthUse;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        let load = |body: &str| {
            std::fs::write(&path, format!("[pipeline.verification]\n{body}")).unwrap();
            Config::load(Some(&path))
        };
        assert_eq!(
            Config::defaults()
                .unwrap()
                .pipeline
                .verification
                .sparse_depth,
            SparseDepthUse::Seed
        );
        let err = load("sparse_depth = \"scale\"\njoint_ba = true\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("joint_ba") && err.contains("sparse_depth"),
            "{err}"
        );
        let err = load("sparse_depth = \"points\"\nsparse_radius_px = 0.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("sparse_radius_px"), "{err}");
        let err = load("sparse_depth = \"nearest\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("nearest"), "{err}");
        let ok = load("sparse_depth = \"points\"\nsparse_radius_px = 6.0\n").unwrap();
        assert_eq!(
            ok.pipeline.verification.sparse_depth,
            SparseDepthUse::Points
        );
        // The radius is not used by the other modes.
        assert!(load("sparse_depth = \"scale\"\nsparse_radius_px = 0.0\n").is_ok());
    }

    #[test]
    fn unknown_key_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, "[server]\ngrpc_adr = \"x\"\n").unwrap();
        let err = Config::load(Some(&path)).unwrap_err().to_string();
        assert!(err.contains("grpc_adr"), "{err}");
        assert!(err.contains("c.toml"), "{err}");
    }

    /// Loads `[pipeline] key = "value"` for `good` (returns its config) and for `bad` (the
    /// error must name the key and the value).
    fn pipeline_key(key: &str, good: &str, bad: &str) -> PipelineConfig {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, format!("[pipeline]\n{key} = \"{bad}\"\n")).unwrap();
        let err = Config::load(Some(&path)).unwrap_err().to_string();
        assert!(
            err.contains(&format!("pipeline.{key}")) && err.contains(bad),
            "{err}"
        );
        std::fs::write(&path, format!("[pipeline]\n{key} = \"{good}\"\n")).unwrap();
        Config::load(Some(&path)).unwrap().pipeline
    }

    #[test]
    fn index_scan_is_int8_by_default_and_a_bad_value_names_the_key() {
        let defaults = Config::defaults().unwrap().pipeline;
        assert_eq!(defaults.index_scan, IndexScan::Int8);
        let c = pipeline_key("index_scan", "full", "fast");
        assert_eq!(
            loopd_index::Scan::from(c.index_scan),
            loopd_index::Scan::Full
        );
    }

    #[test]
    fn index_precision_is_f32_by_default_and_a_bad_value_names_the_key() {
        let defaults = Config::defaults().unwrap().pipeline;
        assert_eq!(defaults.index_precision, IndexPrecision::F32);
        let c = pipeline_key("index_precision", "f16", "f8");
        assert_eq!(
            loopd_index::Precision::from(c.index_precision),
            loopd_index::Precision::F16
        );
        let c = pipeline_key("index_precision", "int8", "i4");
        assert_eq!(
            loopd_index::Precision::from(c.index_precision),
            loopd_index::Precision::Int8
        );
    }
}
