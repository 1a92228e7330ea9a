//! What every pipeline step shares: the store, the event hub, the metrics, the models, the work
//! queues, the per-session backlog and the maps' place indices.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use image::DynamicImage;

use super::models::Models;
use super::place::PlaceIndex;
use super::queue::WorkQueue;
use crate::config::{Backend, PipelineConfig};
use crate::error::{Error, Result};
use crate::events::EventHub;
use crate::loops::SelectionState;
use crate::metrics::Metrics;
use crate::store::Store;
use crate::sync::lock;

/// The pipeline's shared state.
pub(crate) struct Context {
    pub store: Arc<Store>,
    pub events: Arc<EventHub>,
    pub metrics: Arc<Metrics>,
    pub config: PipelineConfig,
    /// The resolved backend (never `auto`).
    pub backend: Backend,
    /// The models, once the loader thread has loaded them (never with backend `none`).
    pub models: std::sync::OnceLock<Models>,
    /// Sessions with keyframes to describe or query.
    pub sessions: WorkQueue<String>,
    /// Maps to optimise.
    pub maps: WorkQueue<String>,
    stop: AtomicBool,
    /// Keyframes per session waiting for description (backpressure).
    backlog: Mutex<HashMap<String, usize>>,
    /// Signalled when a backlog shrinks.
    pub room: tokio::sync::Notify,
    /// The place index of each map loaded so far (shared with request threads).
    pub indices: Mutex<HashMap<String, PlaceIndex>>,
    /// Images decoded at ingestion, until the worker describes them (each keyframe image is
    /// decoded once; after a restart the worker decodes the stored bytes).
    decoded: Mutex<HashMap<(String, u64), Arc<DynamicImage>>>,
    /// Bumped whenever a session leaves a map (deleted, moved, its map renamed or deleted): the
    /// workers drop their caches of sessions and maps when they see a new value.
    generation: std::sync::atomic::AtomicU64,
}

impl Context {
    pub fn new(
        store: Arc<Store>,
        events: Arc<EventHub>,
        metrics: Arc<Metrics>,
        config: PipelineConfig,
        backend: Backend,
    ) -> Self {
        Self {
            store,
            events,
            metrics,
            config,
            backend,
            models: std::sync::OnceLock::new(),
            sessions: WorkQueue::default(),
            maps: WorkQueue::default(),
            stop: AtomicBool::new(false),
            backlog: Mutex::new(HashMap::new()),
            room: tokio::sync::Notify::new(),
            indices: Mutex::new(HashMap::new()),
            decoded: Mutex::new(HashMap::new()),
            generation: std::sync::atomic::AtomicU64::new(0),
        }
    }

    /// The descriptor model id (empty when loop detection is off).
    pub fn model_id(&self) -> String {
        self.models
            .get()
            .map(Models::described_id)
            .unwrap_or_default()
    }

    /// The models, or why there are none (off, or still loading).
    pub fn models(&self) -> Result<&Models> {
        if let Some(m) = self.models.get() {
            return Ok(m);
        }
        Err(if self.backend == Backend::None {
            Error::FailedPrecondition(
                "loop detection is off ([pipeline] backend = none): configure a backend".into(),
            )
        } else {
            Error::Unavailable(format!(
                "the {} models are still loading (or failed to: see /readyz); retry in a few seconds",
                self.backend
            ))
        })
    }

    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// Asks every thread to stop after its current step.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
        self.sessions.wake_all();
        self.maps.wake_all();
        self.room.notify_waiters();
    }

    /// The stop flag, for [`WorkQueue::take`].
    pub fn stop_flag(&self) -> &AtomicBool {
        &self.stop
    }

    /// Whether the models of a configured backend are not loaded (yet).
    fn loading(&self) -> bool {
        self.backend != Backend::None && self.models.get().is_none()
    }

    /// The selection state of a session: the stored one of the current model (of any model
    /// while the models load), else fresh.
    pub fn selection_state(&self, session_id: &str) -> Result<SelectionState> {
        match self.store.pipeline_state(session_id)? {
            // While the models load their id is not known yet: the stored state is served as it is
            // (the worker, which runs only once they are loaded, starts afresh on another model's).
            Some((model, json)) if self.loading() || model == self.model_id() => {
                Ok(serde_json::from_str(&json)?)
            }
            _ => {
                let t = &self.config.threshold;
                Ok(SelectionState::fresh(
                    t.mode,
                    t.bootstrap,
                    t.window,
                    t.quantile,
                    t.fixed,
                ))
            }
        }
    }

    pub fn request_optimisation(&self, map: &str) {
        self.maps.push(&map.to_string());
    }

    pub fn observe(&self, stage: &str, seconds: f64) {
        self.metrics.observe_stage(stage, seconds);
    }

    /// Sets a session's backlog (after a restart).
    pub fn set_backlog(&self, session_id: &str, n: usize) {
        lock(&self.backlog).insert(session_id.to_string(), n);
    }

    /// Counts a newly stored keyframe into its session's backlog.
    pub fn grow_backlog(&self, session_id: &str) {
        *lock(&self.backlog)
            .entry(session_id.to_string())
            .or_insert(0) += 1;
    }

    /// A keyframe of the session was described: its backlog shrinks and waiters are woken.
    pub fn shrink_backlog(&self, session_id: &str) {
        if let Some(n) = lock(&self.backlog).get_mut(session_id) {
            *n = n.saturating_sub(1);
        }
        self.room.notify_waiters();
    }

    /// Hands a stored keyframe's decoded image to the worker.
    pub fn put_decoded(&self, session_id: &str, keyframe_id: u64, image: Arc<DynamicImage>) {
        lock(&self.decoded).insert((session_id.to_string(), keyframe_id), image);
    }

    /// The decoded image of a keyframe, if ingestion handed it over.
    pub fn take_decoded(&self, session_id: &str, keyframe_id: u64) -> Option<Arc<DynamicImage>> {
        lock(&self.decoded).remove(&(session_id.to_string(), keyframe_id))
    }

    /// Keyframes of the session waiting for description.
    pub fn backlog(&self, session_id: &str) -> usize {
        lock(&self.backlog).get(session_id).copied().unwrap_or(0)
    }

    /// Forgets a deleted session: its backlog, and every map index (rebuilt on next use, without
    /// the session's descriptors).
    pub fn forget_session(&self, session_id: &str) {
        lock(&self.backlog).remove(session_id);
        lock(&self.decoded).retain(|(s, _), _| s != session_id);
        self.maps_changed();
    }

    /// Sessions changed maps: every map index is rebuilt on next use and the workers' caches
    /// are dropped.
    pub fn maps_changed(&self) {
        lock(&self.indices).clear();
        self.generation.fetch_add(1, Ordering::SeqCst);
    }

    /// The value of the map generation ([`Self::maps_changed`]).
    pub fn generation(&self) -> u64 {
        self.generation.load(Ordering::SeqCst)
    }
}
