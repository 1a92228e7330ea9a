//! Server configuration: compiled-in defaults (`deploy/loopd.toml`), an optional TOML file,
//! `LOOPD_*` environment variables and command-line flags, in rising precedence.

mod pipeline;
mod server;
mod verification;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

pub use pipeline::{
    Backend, Device, Features, IndexPrecision, IndexScan, OptimisationConfig, PipelineConfig,
    ThresholdConfig,
};
pub use server::{AuthConfig, LimitsConfig, LogConfig, LogFormat, ServerConfig, TlsConfig};
pub use verification::{DetectorParams, DiskParams, SparseDepthUse, VerifyParams, XfeatParams};

/// The commented default configuration, as shipped in `deploy/loopd.toml`.
pub const DEFAULT_TOML: &str = include_str!("../../deploy/loopd.toml");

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
    /// Listen beyond loopback without TLS or tokens (loudly logged; only on a trusted network).
    #[arg(long, env = "LOOPD_INSECURE")]
    pub insecure: bool,
    /// TLS certificate chain (PEM).
    #[arg(long, env = "LOOPD_TLS_CERT")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key (PEM).
    #[arg(long, env = "LOOPD_TLS_KEY")]
    pub tls_key: Option<PathBuf>,
    /// CA (PEM) of client certificates: turns on mutual TLS.
    #[arg(long, env = "LOOPD_TLS_CLIENT_CA")]
    pub tls_client_ca: Option<PathBuf>,
    /// When requests must carry a token: auto, required, off.
    #[arg(long, env = "LOOPD_AUTH")]
    pub auth: Option<crate::auth::AuthMode>,
    /// Largest accepted message, bytes.
    #[arg(long, env = "LOOPD_MAX_MESSAGE_BYTES")]
    pub max_message_bytes: Option<usize>,
    /// Log format.
    #[arg(long, env = "LOOPD_LOG_FORMAT")]
    pub log_format: Option<LogFormat>,
    /// Log filter directive.
    #[arg(long, env = "LOOPD_LOG")]
    pub log: Option<String>,
    /// Loop-detection backend: anyloc, disk-vlad, xfeat-vlad, bovw, none, auto.
    #[arg(long, env = "LOOPD_PIPELINE_BACKEND")]
    pub backend: Option<Backend>,
    /// Local features: auto, disk, xfeat.
    #[arg(long, env = "LOOPD_FEATURES")]
    pub features: Option<Features>,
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
    pub threshold_mode: Option<crate::loops::ThresholdMode>,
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

/// The built-in defaults as a TOML table, parsed once: every configuration starts from a copy.
fn default_table() -> Result<toml::Table, ConfigError> {
    static TABLE: std::sync::OnceLock<Result<toml::Table, String>> = std::sync::OnceLock::new();
    TABLE
        .get_or_init(|| {
            DEFAULT_TOML
                .parse::<toml::Table>()
                .map_err(|e| e.to_string())
        })
        .clone()
        .map_err(|message| ConfigError::Parse {
            origin: "built-in defaults".into(),
            message,
        })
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
        Self::from_tables(default_table()?, "built-in defaults")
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
        if let Err(e) = loopd_place::cli::parse_resize(&self.pipeline.anyloc_resize) {
            return Err(format!("pipeline.anyloc_resize: {e}"));
        }
        self.pipeline.check_features(self.pipeline.backend)?;
        let v = &self.pipeline.verification;
        if v.two_view_min_inliers > 0 && !(v.two_view_px.is_finite() && v.two_view_px > 0.0) {
            return Err(format!(
                "pipeline.verification.two_view_px = {} must be a positive number of pixels \
                 (or set two_view_min_inliers = 0 to turn the two-view check off)",
                v.two_view_px
            ));
        }
        if v.joint_ba && v.sparse_depth == SparseDepthUse::Scale {
            return Err(
                "pipeline.verification.joint_ba = true re-estimates the depths that \
                 sparse_depth = \"scale\" sizes from the client's map: choose one of them"
                    .to_string(),
            );
        }
        if v.sparse_depth == SparseDepthUse::Points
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

    /// Defaults, overlaid by the TOML `text` (a file's contents; `origin` names it in errors).
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let mut table = default_table()?;
        merge(&mut table, parse_table(text, origin)?);
        Self::from_tables(table, origin)
    }

    /// Defaults, overlaid by `file` if given.
    pub fn load(file: Option<&Path>) -> Result<Self, ConfigError> {
        let mut table = default_table()?;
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
        if o.insecure {
            c.server.insecure = true;
        }
        if let Some(v) = &o.tls_cert {
            c.server.tls.cert = v.clone();
        }
        if let Some(v) = &o.tls_key {
            c.server.tls.key = v.clone();
        }
        if let Some(v) = &o.tls_client_ca {
            c.server.tls.client_ca = v.clone();
        }
        if let Some(v) = o.auth {
            c.server.auth.mode = v;
        }
        if let Some(v) = o.log_format {
            c.log.format = v;
        }
        if let Some(v) = &o.log {
            c.log.filter = v.clone();
        }
        if let Some(v) = o.backend {
            c.pipeline.backend = v;
        }
        if let Some(v) = o.features {
            c.pipeline.features = v;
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
        if let Some(v) = o.threshold_mode {
            c.pipeline.threshold.mode = v;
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

    /// `deploy/loopd.toml`'s section at `path` (`["pipeline", "disk"]`).
    fn shipped_section(path: &[&str]) -> toml::Table {
        let mut t = parse_table(DEFAULT_TOML, "built-in defaults").unwrap();
        for key in path {
            t = match t.remove(*key) {
                Some(toml::Value::Table(t)) => t,
                other => panic!("deploy/loopd.toml has no table {key}: {other:?}"),
            };
        }
        t
    }

    /// Every key of the sections whose structs have a `Default` is in deploy/loopd.toml with the
    /// struct's default value, and the file has no key the struct lacks.
    fn assert_section_matches<T: serde::Serialize + Default>(path: &[&str]) {
        let shipped = shipped_section(path);
        let defaults: toml::Table =
            toml::Table::try_from(T::default()).expect("a section serialises to a TOML table");
        let mut shipped_keys: Vec<&String> = shipped.keys().collect();
        let mut default_keys: Vec<&String> = defaults.keys().collect();
        shipped_keys.sort();
        default_keys.sort();
        assert_eq!(shipped_keys, default_keys, "keys of [{}]", path.join("."));
        for (k, v) in &defaults {
            let file = &shipped[k];
            let same = match (file, v) {
                (toml::Value::Float(a), toml::Value::Float(b)) => (a - b).abs() <= 1e-6 * b.abs(),
                (toml::Value::Integer(a), toml::Value::Float(b)) => (*a as f64 - b).abs() < 1e-12,
                (a, b) => a == b,
            };
            assert!(
                same,
                "[{}] {k}: file {file}, struct default {v}",
                path.join(".")
            );
        }
    }

    #[test]
    fn every_key_of_the_shipped_file_is_the_structs_default() {
        assert_section_matches::<VerifyParams>(&["pipeline", "verification"]);
        assert_section_matches::<DiskParams>(&["pipeline", "disk"]);
        assert_section_matches::<XfeatParams>(&["pipeline", "xfeat"]);
        let c = Config::defaults().unwrap();
        assert_eq!(c.pipeline.verification, VerifyParams::default());
        assert_eq!(c.pipeline.disk, DiskParams::default());
        assert_eq!(c.pipeline.backend, Backend::Auto);
        assert_eq!(c.pipeline.device, Device::Cpu);
    }

    /// `features = "auto"` follows the backend; a VLAD backend over the other network's
    /// descriptors is refused at load with the fix named; the environment form parses.
    #[test]
    fn local_features_follow_the_backend_or_refuse_a_mismatch() {
        use loopd_features::FeatureKind;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        let load = |body: &str| {
            std::fs::write(&path, format!("[pipeline]\n{body}\n")).unwrap();
            Config::load(Some(&path))
        };
        let c = load("backend = \"xfeat-vlad\"").unwrap().pipeline;
        assert_eq!(c.local_features(c.backend), FeatureKind::Xfeat);
        assert_eq!(c.local_features(Backend::Anyloc), FeatureKind::Disk);
        let c = load("backend = \"anyloc\"\nfeatures = \"xfeat\"")
            .unwrap()
            .pipeline;
        assert_eq!(c.local_features(c.backend), FeatureKind::Xfeat);
        assert_eq!(c.detector_params(FeatureKind::Xfeat).score_threshold, 0.05);
        assert_eq!(c.detector_params(FeatureKind::Disk).score_threshold, 40.0);
        for (body, fix) in [
            (
                "backend = \"disk-vlad\"\nfeatures = \"xfeat\"",
                "backend = \"xfeat-vlad\"",
            ),
            (
                "backend = \"xfeat-vlad\"\nfeatures = \"disk\"",
                "features = \"xfeat\"",
            ),
        ] {
            let err = load(body).unwrap_err().to_string();
            assert!(err.contains(fix) && err.contains("c.toml"), "{err}");
        }
        assert_eq!("xfeat".parse::<Features>(), Ok(Features::Xfeat));
        assert!(
            "sift"
                .parse::<Features>()
                .unwrap_err()
                .to_string()
                .contains("xfeat")
        );
    }

    #[test]
    fn a_bad_backend_device_or_resize_rule_names_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        for (body, needle) in [
            ("backend = \"dbow\"", "dbow"),
            ("device = \"tpu\"", "tpu"),
            ("anyloc_resize = \"huge\"", "anyloc_resize"),
        ] {
            std::fs::write(&path, format!("[pipeline]\n{body}\n")).unwrap();
            let err = Config::load(Some(&path)).unwrap_err().to_string();
            assert!(err.contains(needle) && err.contains("c.toml"), "{err}");
        }
        std::fs::write(
            &path,
            "[pipeline]\nbackend = \"disk-vlad\"\ndevice = \"gpu\"\n",
        )
        .unwrap();
        let c = Config::load(Some(&path)).unwrap().pipeline;
        assert_eq!((c.backend, c.device), (Backend::DiskVlad, Device::Wgpu));
        assert_eq!("bovw".parse::<Backend>(), Ok(Backend::Bovw));
        assert!(
            "bow"
                .parse::<Backend>()
                .unwrap_err()
                .to_string()
                .contains("disk-vlad")
        );
    }
}
