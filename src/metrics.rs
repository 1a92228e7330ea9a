//! Prometheus metrics, served as text at `GET /metrics`.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

/// Label of a rejection: the error kind (`invalid_argument`, `not_found`, ...).
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ReasonLabel {
    /// The error kind.
    pub reason: String,
}

/// Label of a request: protocol and method.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RequestLabel {
    /// `grpc` or `http`.
    pub api: String,
    /// Method or route name.
    pub method: String,
}

/// Label of a pipeline stage.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct StageLabel {
    /// `describe`, `disk` or `xfeat` (the local features), `retrieve`, `lift`, `lightglue`,
    /// `verify`, `optimise`.
    pub stage: String,
}

/// Label of one session's backlog at one stage.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct SessionStageLabel {
    /// The session id.
    pub session: String,
    /// `describe` or `query`.
    pub stage: String,
}

/// Label of a loop outcome.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct StatusLabel {
    /// `accepted` or `rejected`.
    pub status: String,
}

/// The limits that refuse requests (the `reason` of `loopd_requests_limited`).
pub const LIMITS: [&str; 3] = ["keyframes", "place_queries", "streams"];

/// Every metric loopd exports.
pub struct Metrics {
    registry: Registry,
    /// Keyframes received (valid or not).
    pub keyframes_received: Counter,
    /// Keyframes newly stored.
    pub keyframes_stored: Counter,
    /// Identical resends acknowledged again.
    pub keyframes_duplicate: Counter,
    /// Client poses replaced by pose updates (a batch counts its poses).
    pub poses_updated: Counter,
    /// Keyframes refused, by reason.
    pub keyframes_rejected: Family<ReasonLabel, Counter>,
    /// Open keyframe streams.
    pub streams_active: Gauge,
    /// Request latency, seconds.
    pub request_seconds: Family<RequestLabel, Histogram>,
    /// Pipeline stage latency, seconds.
    pub stage_seconds: Family<StageLabel, Histogram>,
    /// Keyframes described by the pipeline.
    pub keyframes_described: Counter,
    /// Keyframes queried for loops.
    pub keyframes_queried: Counter,
    /// Verified loop candidates, by outcome.
    pub loops: Family<StatusLabel, Counter>,
    /// Pose-graph optimisations committed.
    pub optimisations: Counter,
    /// Requests refused for missing, malformed, unknown, revoked or expired tokens.
    pub auth_failures: Counter,
    /// Requests refused by a rate or concurrency limit, by limit.
    pub limited: Family<ReasonLabel, Counter>,
    /// Keyframes waiting for a pipeline stage, all sessions (set when `/metrics` is read).
    pub backlog: Family<StageLabel, Gauge>,
    /// Keyframes waiting for a pipeline stage, by session (set when `/metrics` is read).
    pub session_backlog: Family<SessionStageLabel, Gauge>,
    /// Rows deleted by retention policies, by kind.
    pub retention_pruned: Family<KindLabel, Counter>,
    /// The database file and its free pages, bytes (set when `/metrics` is read).
    pub store_bytes: Family<KindLabel, Gauge>,
}

/// A `kind` label (`revisions`, `poses`; `file`, `free`).
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct KindLabel {
    /// What is counted.
    pub kind: String,
}

/// Registers `metric` under `name` and returns the handle kept to update it.
fn register<M: prometheus_client::registry::Metric + Clone>(
    registry: &mut Registry,
    name: &str,
    help: &str,
    metric: M,
) -> M {
    registry.register(name, help, metric.clone());
    metric
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// Creates and registers the metrics.
    pub fn new() -> Self {
        let mut r = Registry::with_prefix("loopd");
        let keyframes_received = register(
            &mut r,
            "keyframes_received",
            "Keyframes received, valid or not",
            Counter::default(),
        );
        let keyframes_stored = register(
            &mut r,
            "keyframes_stored",
            "Keyframes newly stored",
            Counter::default(),
        );
        let keyframes_duplicate = register(
            &mut r,
            "keyframes_duplicate",
            "Identical keyframe resends acknowledged again",
            Counter::default(),
        );
        let poses_updated = register(
            &mut r,
            "poses_updated",
            "Client poses of stored keyframes replaced by pose updates",
            Counter::default(),
        );
        let keyframes_rejected = register(
            &mut r,
            "keyframes_rejected",
            "Keyframes refused, by reason",
            Family::<ReasonLabel, Counter>::default(),
        );
        let streams_active = register(
            &mut r,
            "streams_active",
            "Open StreamKeyframes streams",
            Gauge::default(),
        );
        let request_seconds = register(
            &mut r,
            "request_duration_seconds",
            "Request latency in seconds",
            Family::<RequestLabel, Histogram>::new_with_constructor(|| {
                Histogram::new(exponential_buckets(0.0001, 2.0, 18))
            }),
        );
        let stage_seconds = register(
            &mut r,
            "pipeline_stage_duration_seconds",
            "Loop-closure pipeline stage latency in seconds",
            Family::<StageLabel, Histogram>::new_with_constructor(|| {
                Histogram::new(exponential_buckets(0.0001, 2.0, 20))
            }),
        );
        let keyframes_described = register(
            &mut r,
            "keyframes_described",
            "Keyframes described (place descriptor and DISK features)",
            Counter::default(),
        );
        let keyframes_queried = register(
            &mut r,
            "keyframes_queried",
            "Keyframes queried for loop candidates",
            Counter::default(),
        );
        let loops = register(
            &mut r,
            "loops",
            "Verified loop candidates by outcome",
            Family::<StatusLabel, Counter>::default(),
        );
        let optimisations = register(
            &mut r,
            "optimisations",
            "Pose-graph optimisations committed",
            Counter::default(),
        );
        let auth_failures = register(
            &mut r,
            "auth_failures",
            "Requests refused for a missing, malformed, unknown, revoked or expired token",
            Counter::default(),
        );
        let limited = register(
            &mut r,
            "requests_limited",
            "Requests refused by a rate or concurrency limit, by limit",
            Family::<ReasonLabel, Counter>::default(),
        );
        let backlog = register(
            &mut r,
            "pipeline_backlog_keyframes",
            "Keyframes stored but not yet through a pipeline stage (describe, query), all sessions",
            Family::<StageLabel, Gauge>::default(),
        );
        let session_backlog = register(
            &mut r,
            "session_backlog_keyframes",
            "Keyframes of a session stored but not yet through a pipeline stage (describe, query)",
            Family::<SessionStageLabel, Gauge>::default(),
        );
        let retention_pruned = register(
            &mut r,
            "retention_pruned",
            "Rows deleted by retention policies: trajectory revisions and their poses",
            Family::<KindLabel, Counter>::default(),
        );
        let store_bytes = register(
            &mut r,
            "store_bytes",
            "The database file (kind=file) and its free pages, reusable space left by deletions \
             and retention (kind=free), bytes",
            Family::<KindLabel, Gauge>::default(),
        );
        for kind in ["revisions", "poses"] {
            retention_pruned
                .get_or_create(&KindLabel {
                    kind: kind.to_string(),
                })
                .inc_by(0);
        }
        // Series of closed label sets start at zero, so that a dashboard's rate() sees the first
        // event and "none yet" reads 0 instead of no data.
        for status in crate::domain::LoopStatus::ALL {
            loops
                .get_or_create(&StatusLabel {
                    status: status.as_str().to_string(),
                })
                .inc_by(0);
        }
        for limit in LIMITS {
            limited
                .get_or_create(&ReasonLabel {
                    reason: limit.to_string(),
                })
                .inc_by(0);
        }
        for stage in ["describe", "query"] {
            backlog
                .get_or_create(&StageLabel {
                    stage: stage.to_string(),
                })
                .set(0);
        }
        let registry = r;
        Metrics {
            registry,
            keyframes_received,
            keyframes_stored,
            keyframes_duplicate,
            poses_updated,
            keyframes_rejected,
            streams_active,
            request_seconds,
            stage_seconds,
            keyframes_described,
            keyframes_queried,
            loops,
            optimisations,
            auth_failures,
            limited,
            backlog,
            session_backlog,
            retention_pruned,
            store_bytes,
        }
    }

    /// Counts `n` rows of `kind` deleted by a retention policy.
    pub fn pruned(&self, kind: &str, n: u64) {
        self.retention_pruned
            .get_or_create(&KindLabel {
                kind: kind.to_string(),
            })
            .inc_by(n);
    }

    /// Sets the store size gauges: the file and its free pages, bytes.
    pub fn set_store_bytes(&self, file: u64, free: u64) {
        for (kind, v) in [("file", file), ("free", free)] {
            self.store_bytes
                .get_or_create(&KindLabel {
                    kind: kind.to_string(),
                })
                .set(v as i64);
        }
    }

    /// Replaces the backlog gauges with `sessions`' (sessions gone since the last call vanish).
    pub fn set_backlog(&self, sessions: &[crate::store::SessionBacklog]) {
        self.session_backlog.clear();
        let (mut describe, mut query) = (0u64, 0u64);
        for s in sessions {
            describe += s.undescribed;
            query += s.unqueried;
            for (stage, n) in [("describe", s.undescribed), ("query", s.unqueried)] {
                self.session_backlog
                    .get_or_create(&SessionStageLabel {
                        session: s.session_id.clone(),
                        stage: stage.to_string(),
                    })
                    .set(n as i64);
            }
        }
        for (stage, n) in [("describe", describe), ("query", query)] {
            self.backlog
                .get_or_create(&StageLabel {
                    stage: stage.to_string(),
                })
                .set(n as i64);
        }
    }

    /// Records one pipeline stage's latency.
    pub fn observe_stage(&self, stage: &str, seconds: f64) {
        self.stage_seconds
            .get_or_create(&StageLabel {
                stage: stage.to_string(),
            })
            .observe(seconds);
    }

    /// Counts a verified loop candidate.
    pub fn count_loop(&self, status: crate::domain::LoopStatus) {
        self.loops
            .get_or_create(&StatusLabel {
                status: status.as_str().to_string(),
            })
            .inc();
    }

    /// Counts a rejected keyframe.
    pub fn reject(&self, reason: &str) {
        self.keyframes_rejected
            .get_or_create(&ReasonLabel {
                reason: reason.to_string(),
            })
            .inc();
    }

    /// Records one request's latency.
    pub fn observe(&self, api: &str, method: &str, seconds: f64) {
        self.request_seconds
            .get_or_create(&RequestLabel {
                api: api.to_string(),
                method: method.to_string(),
            })
            .observe(seconds);
    }

    /// The Prometheus text exposition.
    pub fn render(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}
