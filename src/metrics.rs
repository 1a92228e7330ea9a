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

/// Every metric loopd exports.
pub struct Metrics {
    registry: Registry,
    /// Keyframes received (valid or not).
    pub keyframes_received: Counter,
    /// Keyframes newly stored.
    pub keyframes_stored: Counter,
    /// Identical resends acknowledged again.
    pub keyframes_duplicate: Counter,
    /// Keyframes refused, by reason.
    pub keyframes_rejected: Family<ReasonLabel, Counter>,
    /// Open keyframe streams.
    pub streams_active: Gauge,
    /// Request latency, seconds.
    pub request_seconds: Family<RequestLabel, Histogram>,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// Creates and registers the metrics.
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("loopd");
        let keyframes_received = Counter::default();
        let keyframes_stored = Counter::default();
        let keyframes_duplicate = Counter::default();
        let keyframes_rejected = Family::<ReasonLabel, Counter>::default();
        let streams_active = Gauge::default();
        let request_seconds = Family::<RequestLabel, Histogram>::new_with_constructor(|| {
            Histogram::new(exponential_buckets(0.0001, 2.0, 18))
        });
        registry.register(
            "keyframes_received",
            "Keyframes received, valid or not",
            keyframes_received.clone(),
        );
        registry.register(
            "keyframes_stored",
            "Keyframes newly stored",
            keyframes_stored.clone(),
        );
        registry.register(
            "keyframes_duplicate",
            "Identical keyframe resends acknowledged again",
            keyframes_duplicate.clone(),
        );
        registry.register(
            "keyframes_rejected",
            "Keyframes refused, by reason",
            keyframes_rejected.clone(),
        );
        registry.register(
            "streams_active",
            "Open StreamKeyframes streams",
            streams_active.clone(),
        );
        registry.register(
            "request_duration_seconds",
            "Request latency in seconds",
            request_seconds.clone(),
        );
        Metrics {
            registry,
            keyframes_received,
            keyframes_stored,
            keyframes_duplicate,
            keyframes_rejected,
            streams_active,
            request_seconds,
        }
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
