//! The loop-closure pipeline, off the request path: what *runs* the loop logic of
//! [`crate::loops`] over the store.
//!
//! ```text
//! keyframe stored ──notify──▶ worker thread (worker.rs) ─────────────────────▶ optimiser thread
//!                             1. describe.rs: DISK features + place descriptor   (optimise.rs,
//!                             2. query.rs: retrieval in the map's index,          one map at a
//!                                loops::decide (exclusion, suppression,          time): the map's
//!                                threshold, streak)                              pose graph, new
//!                             3. verification.rs: lifting.rs + loops::verify     revisions,
//!                                                         ──accepted loop──▶      TrajectoryUpdate
//! ```
//!
//! The store is the queue: a keyframe without a descriptor is waiting to be described, one
//! without a place-query row is waiting to be queried. Every step commits in one transaction,
//! so after a crash the workers resume from the store with nothing lost and nothing done twice.
//! Sessions and maps wait in one [`queue::WorkQueue`] each. Ingestion is slowed (backpressure)
//! when a session has more than `max_backlog` keyframes waiting for description;
//! acknowledgements still mean "durable", never "processed".

mod caches;
mod context;
mod describe;
mod glue;
mod indices;
mod lifting;
pub mod models;
mod optimise;
pub mod place;
mod place_query;
mod query;
pub mod queue;
mod trajectory;
mod verification;
mod worker;

pub(crate) use optimise::map_graphs;

use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use image::DynamicImage;

use crate::config::{Backend, PipelineConfig};
use crate::domain::{PlaceHit, PlaceQuery};
use crate::error::{Error, Result};
use crate::events::EventHub;
use crate::loops::SelectionState;
use crate::metrics::Metrics;
use crate::store::Store;
use crate::sync::lock;
use context::Context;

pub use models::Models;
pub use trajectory::trajectory;

/// Where the pipeline's models stand.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelState {
    /// Loop detection is off (backend `none`).
    Off,
    /// The loader thread is reading the weights; keyframes are stored and wait.
    Loading,
    /// Loaded; the worker and optimiser threads run.
    Ready,
    /// Loading failed, for this reason; nothing is described.
    Failed(String),
}

/// Handle of the running pipeline.
pub struct Pipeline {
    ctx: Arc<Context>,
    threads: Mutex<Vec<JoinHandle<()>>>,
    state: tokio::sync::watch::Sender<ModelState>,
}

fn spawn(name: &str, ctx: &Arc<Context>, f: fn(&Context)) -> Result<JoinHandle<()>> {
    let ctx = ctx.clone();
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || f(&ctx))
        .map_err(|e| Error::Internal(format!("cannot start the {name} thread: {e}")))
}

/// Fault injection for the tests: sleeps the milliseconds that environment variable `var`
/// holds (unset in production: no delay).
pub(crate) fn fault_delay(var: &str) {
    if let Some(ms) = std::env::var(var).ok().and_then(|v| v.parse::<u64>().ok()) {
        std::thread::sleep(Duration::from_millis(ms));
    }
}

/// Says which backend `auto` chose, or that loop detection is off.
fn log_backend(config: &PipelineConfig, backend: Backend) {
    if config.backend != Backend::Auto {
        return;
    }
    if backend == Backend::None {
        tracing::warn!(
            "loop detection is off: [pipeline] backend = \"auto\" found no weights and vocabulary \
             (run tools/fetch-models.sh and `loopd vocab build`, then set [pipeline] vocabulary)"
        );
    } else {
        tracing::info!(backend = %backend, "loop detection backend chosen by auto");
    }
}

impl Pipeline {
    /// Starts the pipeline: with a backend, a loader thread loads its models and then starts the
    /// worker and optimiser threads, which pick up unfinished work from the store; until then
    /// [`Self::not_ready`] says so and keyframes are stored and wait (the store is the queue).
    /// With backend `none` (or `auto` finding no files) nothing runs and keyframes are only
    /// stored.
    pub fn start(
        store: Arc<Store>,
        events: Arc<EventHub>,
        metrics: Arc<Metrics>,
        config: PipelineConfig,
    ) -> Result<Arc<Self>> {
        let backend = models::resolve_backend(&config);
        log_backend(&config, backend);
        let ctx = Arc::new(Context::new(store, events, metrics, config, backend));
        let initial = if backend == Backend::None {
            ModelState::Off
        } else {
            ModelState::Loading
        };
        let pipeline = Arc::new(Pipeline {
            ctx,
            threads: Mutex::new(Vec::new()),
            state: tokio::sync::watch::Sender::new(initial),
        });
        if backend != Backend::None {
            let p = pipeline.clone();
            let loader = std::thread::Builder::new()
                .name("loopd-models".into())
                .spawn(move || p.load_and_run())
                .map_err(|e| Error::Internal(format!("cannot start the model loader: {e}")))?;
            lock(&pipeline.threads).push(loader);
        }
        Ok(pipeline)
    }

    /// The loader thread: loads the models, then starts the worker and optimiser and resumes.
    fn load_and_run(&self) {
        let ctx = &self.ctx;
        let t = std::time::Instant::now();
        // Fault injection for the readiness test: a slow load.
        fault_delay("LOOPD_FAULT_MODEL_LOAD_DELAY_MS");
        match models::load(&ctx.config, ctx.backend) {
            Ok(m) => {
                tracing::info!(
                    backend = %ctx.backend,
                    model = %m.place.model_id(),
                    local = %m.local_model_id,
                    seconds = t.elapsed().as_secs_f64(),
                    "pipeline models loaded"
                );
                let _ = ctx.models.set(m);
            }
            Err(e) => {
                tracing::error!(backend = %ctx.backend, error = %e, "the pipeline's models failed to load");
                self.state.send_replace(ModelState::Failed(e.to_string()));
                return;
            }
        }
        if ctx.stopping() {
            return;
        }
        let started = spawn("loopd-pipeline", &self.ctx, worker::run).and_then(|w| {
            let o = spawn("loopd-optimiser", &self.ctx, optimise::run)?;
            Ok([w, o])
        });
        match started {
            Ok(handles) => lock(&self.threads).extend(handles),
            Err(e) => {
                tracing::error!(error = %e, "the pipeline threads did not start");
                self.state.send_replace(ModelState::Failed(e.to_string()));
                return;
            }
        }
        if let Err(e) = self.resume() {
            tracing::error!(error = %e, "resuming unfinished pipeline work failed");
        }
        self.state.send_replace(ModelState::Ready);
    }

    /// Where the models stand, and its changes.
    pub fn model_state(&self) -> tokio::sync::watch::Receiver<ModelState> {
        self.state.subscribe()
    }

    /// Why the pipeline cannot take work yet (its models are loading, or failed to load);
    /// `None` when it can (or loop detection is off).
    pub fn not_ready(&self) -> Option<String> {
        match &*self.state.borrow() {
            ModelState::Off | ModelState::Ready => None,
            ModelState::Loading => Some(format!("loading the {} models", self.ctx.backend)),
            ModelState::Failed(e) => Some(format!(
                "the {} models failed to load: {e}",
                self.ctx.backend
            )),
        }
    }

    /// Resumes whatever a previous run left: undescribed and unqueried keyframes, and the
    /// optimisation of a map with a loop that no committed revision has seen (one killed before
    /// its commit is redone; an up-to-date map is left as it is, so a restart adds no revision).
    fn resume(&self) -> Result<()> {
        let ctx = &self.ctx;
        let mut maps = HashSet::new();
        for s in ctx.store.sessions(None)? {
            let pending = ctx
                .store
                .undescribed(&s.id, &ctx.model_id(), u32::MAX)?
                .len();
            ctx.set_backlog(&s.id, pending);
            self.notify(&s.id);
            maps.insert(s.map.clone());
        }
        for m in maps {
            if ctx.store.map_needs_optimisation(&m)? {
                ctx.request_optimisation(&m);
            }
        }
        Ok(())
    }

    /// The backend in use (`none` when loop detection is off).
    pub fn backend(&self) -> Backend {
        self.ctx.backend
    }

    /// Whether loop detection runs (or will, once its models are loaded).
    pub fn enabled(&self) -> bool {
        self.ctx.backend != Backend::None && !matches!(*self.state.borrow(), ModelState::Failed(_))
    }

    /// The descriptor model id (empty when off).
    pub fn model_id(&self) -> String {
        self.ctx.model_id()
    }

    /// The models, once loaded (for place queries).
    pub fn models(&self) -> Option<&Models> {
        self.ctx.models.get()
    }

    /// The configuration.
    pub fn config(&self) -> &PipelineConfig {
        &self.ctx.config
    }

    /// A keyframe of `session_id` was stored (or the session needs a look).
    pub fn notify(&self, session_id: &str) {
        if self.enabled() {
            self.ctx.sessions.push(&session_id.to_string());
        }
    }

    /// Queues an optimisation of `map` (its sessions' odometry changed).
    pub fn request_optimisation(&self, map: &str) {
        if self.enabled() {
            self.ctx.request_optimisation(map);
        }
    }

    /// Counts a newly stored keyframe of `session_id` into its backlog, hands its decoded image
    /// to the worker (so it is not decoded again) and wakes the worker.
    pub fn keyframe_stored(&self, session_id: &str, keyframe_id: u64, image: DynamicImage) {
        if !self.enabled() {
            return;
        }
        self.ctx.grow_backlog(session_id);
        self.ctx
            .put_decoded(session_id, keyframe_id, Arc::new(image));
        self.notify(session_id);
    }

    /// Waits while `session_id` has `max_backlog` or more keyframes waiting (backpressure).
    pub async fn wait_for_room(&self, session_id: &str) {
        if !self.enabled() {
            return;
        }
        let max = self.ctx.config.max_backlog.max(1);
        loop {
            if self.ctx.backlog(session_id) < max || self.ctx.stopping() {
                return;
            }
            let notified = self.ctx.room.notified();
            let _ = tokio::time::timeout(Duration::from_millis(200), notified).await;
        }
    }

    /// True when nothing is queued or running for the session (and its map's optimisation).
    pub fn idle(&self, session_id: &str, map: &str) -> bool {
        !self.enabled()
            || !(self.ctx.sessions.is_pending(&session_id.to_string())
                || self.ctx.maps.is_pending(&map.to_string()))
    }

    /// Forgets a deleted session's in-memory state.
    pub fn forget_session(&self, session_id: &str) {
        self.ctx.forget_session(session_id);
    }

    /// Sessions changed maps (moved, or their map renamed): the map indices and the workers'
    /// caches are rebuilt, `maps` are optimised again and `sessions` queried again.
    pub fn maps_changed(&self, sessions: &[String], maps: &[String]) {
        self.ctx.maps_changed();
        for m in maps {
            self.request_optimisation(m);
        }
        for s in sessions {
            self.notify(s);
        }
    }

    /// Stops the threads after their current step (each step is one committed transaction).
    pub fn stop(&self) {
        self.ctx.request_stop();
        // The loader may add the worker threads while it is being joined: drain until empty.
        loop {
            let threads: Vec<_> = lock(&self.threads).drain(..).collect();
            if threads.is_empty() {
                break;
            }
            for t in threads {
                let _ = t.join();
            }
        }
    }

    /// The selection state of a session (a fresh one if it was never queried).
    pub fn selection_state(&self, session_id: &str) -> Result<SelectionState> {
        self.ctx.selection_state(session_id)
    }

    /// Runs a place query against a map.
    pub fn query_place(&self, req: &PlaceQuery) -> Result<Vec<PlaceHit>> {
        place_query::query_place(&self.ctx, req)
    }
}
