//! The loop-closure pipeline, off the request path.
//!
//! ```text
//! keyframe stored ──notify──▶ worker thread ─────────────────────────────────▶ optimiser thread
//!                             1. describe: place descriptor + DISK features     (one map at a time)
//!                             2. query: top-k in the map, temporal exclusion,   pose graph over the
//!                                suppression, adaptive threshold, streak        map's sessions,
//!                             3. verify: triplets, LightGlue, triangulation,    new revisions,
//!                                RANSAC Sim(3)          ──accepted loop──▶      TrajectoryUpdate
//! ```
//!
//! The store is the queue: a keyframe without a descriptor is waiting to be described, one
//! without a place-query row is waiting to be queried. Every step commits in one transaction,
//! so after a crash the workers resume from the store with nothing lost and nothing done twice.
//! Ingestion is slowed (backpressure) when a session has more than `max_backlog` keyframes
//! waiting for description; acknowledgements still mean "durable", never "processed".

pub mod candidates;
pub mod convert;
pub mod graph;
pub mod models;
pub mod place;
pub mod threshold;
pub mod verify;

mod optimiser;
mod worker;

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::config::PipelineConfig;
use crate::domain::{KeyframePose, Trajectory};
use crate::error::{Error, Result};
use crate::events::EventHub;
use crate::metrics::Metrics;
use crate::store::Store;

pub use models::Models;

/// The per-session selection state persisted with each query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionState {
    /// The similarity threshold.
    pub threshold: threshold::ThresholdState,
    /// The streak of passing queries.
    pub streak: candidates::Streak,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

#[derive(Default)]
struct Queues {
    sessions: VecDeque<String>,
    queued: HashSet<String>,
    maps: VecDeque<String>,
    maps_queued: HashSet<String>,
    /// Sessions whose worker step is running.
    busy: HashSet<String>,
    /// Maps whose optimisation is running.
    optimising: HashSet<String>,
}

pub(crate) struct Shared {
    store: Arc<Store>,
    events: Arc<EventHub>,
    metrics: Arc<Metrics>,
    config: PipelineConfig,
    backend: String,
    models: Option<Models>,
    queues: Mutex<Queues>,
    wake: Condvar,
    wake_optimiser: Condvar,
    stop: AtomicBool,
    backlog: Mutex<HashMap<String, usize>>,
    room: tokio::sync::Notify,
    worker_state: Mutex<worker::WorkerState>,
}

/// Handle of the running pipeline.
pub struct Pipeline {
    shared: Arc<Shared>,
    threads: Mutex<Vec<JoinHandle<()>>>,
}

impl Pipeline {
    /// Loads the models of the configured backend and starts the worker and optimiser threads;
    /// sessions with unfinished work are picked up from the store. With backend `none` (or
    /// `auto` finding no files) nothing runs and keyframes are only stored.
    pub fn start(
        store: Arc<Store>,
        events: Arc<EventHub>,
        metrics: Arc<Metrics>,
        config: PipelineConfig,
    ) -> Result<Arc<Self>> {
        let backend = models::resolve_backend(&config);
        if config.backend == "auto" {
            if backend == "none" {
                tracing::warn!(
                    "loop detection is off: [pipeline] backend = \"auto\" found no weights and vocabulary \
                     (run tools/fetch-models.sh and `loopd vocab build`, then set [pipeline] vocabulary)"
                );
            } else {
                tracing::info!(backend = %backend, "loop detection backend chosen by auto");
            }
        }
        let models = if backend == "none" {
            None
        } else {
            let t = std::time::Instant::now();
            let m = models::load(&config, &backend)?;
            tracing::info!(
                backend = %backend,
                model = %m.place.model_id(),
                local = %m.local_model_id,
                seconds = t.elapsed().as_secs_f64(),
                "pipeline models loaded"
            );
            Some(m)
        };
        let shared = Arc::new(Shared {
            store,
            events,
            metrics,
            config,
            backend,
            models,
            queues: Mutex::new(Queues::default()),
            wake: Condvar::new(),
            wake_optimiser: Condvar::new(),
            stop: AtomicBool::new(false),
            backlog: Mutex::new(HashMap::new()),
            room: tokio::sync::Notify::new(),
            worker_state: Mutex::new(worker::WorkerState::default()),
        });
        let pipeline = Arc::new(Pipeline {
            shared: shared.clone(),
            threads: Mutex::new(Vec::new()),
        });
        if shared.models.is_some() {
            let s1 = shared.clone();
            let s2 = shared.clone();
            let mut threads = lock(&pipeline.threads);
            threads.push(
                std::thread::Builder::new()
                    .name("loopd-pipeline".into())
                    .spawn(move || worker::run(&s1))
                    .map_err(|e| Error::Internal(format!("cannot start the pipeline: {e}")))?,
            );
            threads.push(
                std::thread::Builder::new()
                    .name("loopd-optimiser".into())
                    .spawn(move || optimiser::run(&s2))
                    .map_err(|e| Error::Internal(format!("cannot start the optimiser: {e}")))?,
            );
            drop(threads);
            // Resume whatever a previous run left: undescribed and unqueried keyframes, and an
            // optimisation per map with loops (one killed before its commit is redone).
            let mut maps = HashSet::new();
            for s in shared.store.sessions(None)? {
                let model = shared.model_id();
                let pending = shared.store.undescribed(&s.id, &model, u32::MAX)?.len();
                lock(&shared.backlog).insert(s.id.clone(), pending);
                pipeline.notify(&s.id);
                maps.insert(s.map.clone());
            }
            for m in maps {
                if !shared
                    .store
                    .map_loops(&m, &["accepted", "downweighted", "outlier"])?
                    .is_empty()
                {
                    shared.request_optimisation(&m);
                }
            }
        }
        Ok(pipeline)
    }

    /// The backend in use (`none` when loop detection is off).
    pub fn backend(&self) -> &str {
        &self.shared.backend
    }

    /// Whether loop detection runs.
    pub fn enabled(&self) -> bool {
        self.shared.models.is_some()
    }

    /// The descriptor model id (empty when off).
    pub fn model_id(&self) -> String {
        self.shared.model_id()
    }

    /// The models (for place queries).
    pub fn models(&self) -> Option<&Models> {
        self.shared.models.as_ref()
    }

    /// The configuration.
    pub fn config(&self) -> &PipelineConfig {
        &self.shared.config
    }

    /// A keyframe of `session_id` was stored (or the session needs a look).
    pub fn notify(&self, session_id: &str) {
        if !self.enabled() {
            return;
        }
        let mut q = lock(&self.shared.queues);
        if q.queued.insert(session_id.to_string()) {
            q.sessions.push_back(session_id.to_string());
        }
        drop(q);
        self.shared.wake.notify_all();
    }

    /// Counts a newly stored keyframe of `session_id` into its backlog and wakes the worker.
    pub fn keyframe_stored(&self, session_id: &str) {
        if !self.enabled() {
            return;
        }
        *lock(&self.shared.backlog)
            .entry(session_id.to_string())
            .or_insert(0) += 1;
        self.notify(session_id);
    }

    /// Waits while `session_id` has `max_backlog` or more keyframes waiting (backpressure).
    pub async fn wait_for_room(&self, session_id: &str) {
        if !self.enabled() {
            return;
        }
        let max = self.shared.config.max_backlog.max(1);
        loop {
            let n = lock(&self.shared.backlog)
                .get(session_id)
                .copied()
                .unwrap_or(0);
            if n < max || self.shared.stop.load(Ordering::SeqCst) {
                return;
            }
            let notified = self.shared.room.notified();
            let _ = tokio::time::timeout(Duration::from_millis(200), notified).await;
        }
    }

    /// True when nothing is queued or running for the session (and its map's optimisation).
    pub fn idle(&self, session_id: &str, map: &str) -> bool {
        if !self.enabled() {
            return true;
        }
        let q = lock(&self.shared.queues);
        !(q.queued.contains(session_id)
            || q.busy.contains(session_id)
            || q.maps_queued.contains(map)
            || q.optimising.contains(map))
    }

    /// Forgets a deleted session's in-memory state.
    pub fn forget_session(&self, session_id: &str) {
        lock(&self.shared.backlog).remove(session_id);
        lock(&self.shared.worker_state).forget(session_id);
    }

    /// Stops the threads after their current step (each step is one committed transaction).
    pub fn stop(&self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.wake.notify_all();
        self.shared.wake_optimiser.notify_all();
        self.shared.room.notify_waiters();
        let threads: Vec<_> = lock(&self.threads).drain(..).collect();
        for t in threads {
            let _ = t.join();
        }
    }

    /// The selection state of a session (a fresh one if it was never queried).
    pub fn selection_state(&self, session_id: &str) -> Result<SelectionState> {
        self.shared.selection_state(session_id)
    }

    /// Runs a place query against a map (see [`worker::query_place`]).
    pub fn query_place(
        &self,
        req: &crate::domain::PlaceQuery,
    ) -> Result<Vec<crate::domain::PlaceHit>> {
        worker::query_place(&self.shared, req)
    }
}

impl Shared {
    fn model_id(&self) -> String {
        self.models
            .as_ref()
            .map(|m| m.place.model_id())
            .unwrap_or_default()
    }

    fn stopping(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    fn fresh_selection(&self) -> SelectionState {
        let t = &self.config.threshold;
        SelectionState {
            threshold: match t.mode {
                threshold::ThresholdMode::Adaptive => {
                    threshold::ThresholdState::adaptive(t.bootstrap)
                }
                threshold::ThresholdMode::Fixed => threshold::ThresholdState::fixed(t.fixed),
            },
            streak: candidates::Streak::default(),
        }
    }

    fn selection_state(&self, session_id: &str) -> Result<SelectionState> {
        match self.store.pipeline_state(session_id)? {
            Some((model, json)) if model == self.model_id() => serde_json::from_str(&json)
                .map_err(|e| Error::Storage(format!("pipeline state of {session_id}: {e}"))),
            _ => Ok(self.fresh_selection()),
        }
    }

    fn request_optimisation(&self, map: &str) {
        let mut q = lock(&self.queues);
        if q.maps_queued.insert(map.to_string()) {
            q.maps.push_back(map.to_string());
        }
        drop(q);
        self.wake_optimiser.notify_all();
    }

    fn observe(&self, stage: &str, seconds: f64) {
        self.metrics.observe_stage(stage, seconds);
    }
}

/// The latest trajectory of a session: the newest revision's poses, and keyframes stored after
/// it chained to their predecessor by odometry (see [`graph`]).
pub fn trajectory(store: &Store, session_id: &str) -> Result<Trajectory> {
    if store.latest_revision(session_id)? == 0 {
        // Never optimised: the client's poses exactly as stored.
        return Ok(Trajectory {
            session_id: session_id.to_string(),
            revision: 0,
            poses: store
                .odometry(session_id)?
                .into_iter()
                .map(|r| KeyframePose {
                    keyframe_id: r.keyframe_id,
                    timestamp: r.timestamp,
                    world_from_camera: r.pose,
                    scale: 1.0,
                })
                .collect(),
        });
    }
    let (kfs, rel, revision, latest) = session_graph_inputs(store, session_id)?;
    let optimised: Vec<Option<loopd_geometry::Sim3>> = kfs
        .iter()
        .map(|k| latest.get(&k.keyframe_id).copied())
        .collect();
    let poses = graph::chain(&kfs, &rel, &optimised);
    Ok(Trajectory {
        session_id: session_id.to_string(),
        revision,
        poses: kfs
            .iter()
            .zip(poses)
            .map(|(k, p)| KeyframePose {
                keyframe_id: k.keyframe_id,
                timestamp: k.timestamp,
                world_from_camera: convert::pose(&p.to_se3()),
                scale: p.scale,
            })
            .collect(),
    })
}

/// Odometry, relatives, latest revision number and its poses of a session.
#[allow(clippy::type_complexity)]
pub(crate) fn session_graph_inputs(
    store: &Store,
    session_id: &str,
) -> Result<(
    Vec<graph::KeyframeOdometry>,
    Vec<loopd_geometry::Sim3>,
    u64,
    HashMap<u64, loopd_geometry::Sim3>,
)> {
    let rows = store.odometry(session_id)?;
    let kfs: Vec<graph::KeyframeOdometry> = rows
        .iter()
        .map(|r| graph::KeyframeOdometry {
            keyframe_id: r.keyframe_id,
            timestamp: r.timestamp,
            client: convert::se3(&r.pose),
            applied_revision: r.applied_revision,
        })
        .collect();
    let mut revs: HashMap<u64, HashMap<u64, loopd_geometry::Sim3>> = HashMap::new();
    for r in rows.iter().map(|r| r.applied_revision).filter(|r| *r > 0) {
        if let std::collections::hash_map::Entry::Vacant(e) = revs.entry(r) {
            e.insert(
                store
                    .revision_poses(session_id, r)?
                    .iter()
                    .map(|(k, p)| (*k, convert::sim3(p)))
                    .collect(),
            );
        }
    }
    let rel = graph::odometry_relatives(&kfs, &|r, id| {
        revs.get(&r).and_then(|m| m.get(&id)).copied()
    });
    let revision = store.latest_revision(session_id)?;
    let latest = if revision > 0 {
        store
            .revision_poses(session_id, revision)?
            .iter()
            .map(|(k, p)| (*k, convert::sim3(p)))
            .collect()
    } else {
        HashMap::new()
    };
    Ok((kfs, rel, revision, latest))
}
