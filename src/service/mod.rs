//! The service layer: the one place where requests are validated, stored and answered. gRPC and
//! HTTP both call these functions with domain types and map the domain [`Error`] once each.
//!
//! A keyframe is acknowledged only after the store's transaction committed, so every
//! acknowledgement survives a killed server. Blocking work (image decoding, SQLite) runs on
//! tokio's blocking pool, never on the async workers that drive the streams.

mod auth;
mod hash;
mod limits;
mod maps;

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::RwLock;
use std::sync::atomic::{AtomicBool, Ordering};

use tokio::sync::broadcast;

use crate::auth::{Access, Principal};
use crate::config::PipelineConfig;
use crate::domain::{
    Ack, ClientPoseUpdate, Event, ImageFormat, Intrinsics, KeyframeInfo, KeyframeInput, LoopRecord,
    NewSession, PipelineStatus, PlaceHit, PlaceQuery, Session, ThresholdReport, Trajectory,
};
use crate::error::{Error, Result};
use crate::events::EventHub;
use crate::loops::SelectionState;
use crate::metrics::Metrics;
use crate::pipeline::Pipeline;
use crate::store::{InsertOutcome, Store, StoredKeyframe, unix_now};
use crate::validate;

pub use auth::{
    AuthState, STREAM_TOKEN_CHECK_SECS, TOKEN_CHECK_EVERY_SECS, denied, import_token, issue_token,
    revoke_token,
};
pub use hash::content_hash;
pub use limits::{Limits, PlaceSlot, StreamSlot};

/// Default and maximum page size of keyframe listings.
pub const MAX_PAGE: u32 = 10_000;

/// The loopd service.
pub struct Service {
    store: Arc<Store>,
    events: Arc<EventHub>,
    metrics: Arc<Metrics>,
    pipeline: Arc<Pipeline>,
    /// Map and intrinsics of known sessions, so a keyframe is authorised and validated without
    /// a query.
    sessions: RwLock<HashMap<String, SessionKey>>,
    auth: AuthState,
    limits: Limits,
    /// Why the store cannot commit, from the last readiness probe; `None`: it can.
    store_fault: RwLock<Option<String>>,
    shutting_down: AtomicBool,
}

/// What the service needs of a session on every keyframe.
#[derive(Debug, Clone)]
struct SessionKey {
    map: String,
    intrinsics: Intrinsics,
}

async fn blocking<T: Send + 'static>(f: impl FnOnce() -> Result<T> + Send + 'static) -> Result<T> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| Error::Internal(format!("worker task failed: {e}")))?
}

impl Service {
    /// A service over an opened store, without loop detection (keyframes are only stored).
    pub fn new(store: Store) -> Self {
        let mut config = crate::config::Config::defaults()
            .expect("the built-in configuration parses")
            .pipeline;
        config.backend = crate::config::Backend::None;
        Self::with_pipeline(store, config).expect("a pipeline with backend none cannot fail")
    }

    /// A service over an opened store with the loop-closure pipeline of `config` (models are
    /// loaded now; missing weights or vocabularies are reported here).
    pub fn with_pipeline(store: Store, config: PipelineConfig) -> Result<Self> {
        let store = Arc::new(store);
        let events = Arc::new(EventHub::default());
        let metrics = Arc::new(Metrics::new());
        let pipeline = Pipeline::start(store.clone(), events.clone(), metrics.clone(), config)?;
        Ok(Service {
            store,
            events,
            metrics,
            pipeline,
            sessions: RwLock::new(HashMap::new()),
            auth: AuthState::default(),
            limits: Limits::unlimited(),
            store_fault: RwLock::new(None),
            shutting_down: AtomicBool::new(false),
        })
    }

    /// The same service with authentication decided by `auth`.
    pub fn with_auth(mut self, auth: AuthState) -> Self {
        self.auth = auth;
        self
    }

    /// The same service with admission `limits`.
    pub fn with_limits(mut self, limits: Limits) -> Self {
        self.limits = limits;
        self
    }

    /// Admits a keyframe stream of `who` (held until the stream ends).
    pub fn open_stream(&self, who: &Principal) -> Result<StreamSlot> {
        self.counted(self.limits.open_stream(who), "streams")
    }

    /// The admission limits.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Counts a refusal by a limit in the metrics.
    fn counted<T>(&self, r: Result<T>, limit: &str) -> Result<T> {
        if r.is_err() {
            self.metrics
                .limited
                .get_or_create(&crate::metrics::ReasonLabel {
                    reason: limit.to_string(),
                })
                .inc();
        }
        r
    }

    /// The loop-closure pipeline.
    pub fn pipeline(&self) -> &Arc<Pipeline> {
        &self.pipeline
    }

    /// Stops the pipeline threads (after their current committed step).
    pub async fn stop_pipeline(&self) {
        let p = self.pipeline.clone();
        let _ = tokio::task::spawn_blocking(move || p.stop()).await;
    }

    /// The metrics.
    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// The metrics exposition, with the backlog gauges read from the store first (when loop
    /// closure is on: without a backend nothing is ever described).
    pub async fn render_metrics(&self) -> Result<String> {
        let store = self.store.clone();
        let (file, free) = blocking(move || store.file_bytes()).await?;
        self.metrics.set_store_bytes(file, free);
        if self.pipeline.models().is_some() {
            let store = self.store.clone();
            let model = self.pipeline.model_id();
            let backlog = blocking(move || store.backlog(&model)).await?;
            self.metrics.set_backlog(&backlog);
        }
        Ok(self.metrics.render())
    }

    /// The store (for the pipeline and tests).
    pub fn store(&self) -> &Arc<Store> {
        &self.store
    }

    /// Probes whether the store can commit (a one-row write) and records the answer.
    pub async fn probe_store(&self) -> Result<()> {
        let store = self.store.clone();
        let r = blocking(move || store.probe_write(unix_now())).await;
        let fault = r.as_ref().err().map(|e| e.to_string());
        let mut f = crate::sync::write(&self.store_fault);
        if *f != fault {
            match &fault {
                Some(e) => tracing::error!(error = %e, "the store cannot commit: not ready"),
                None => tracing::info!("the store commits again: ready"),
            }
        }
        *f = fault;
        r
    }

    /// Why the server should not get traffic now (shutting down, a store that cannot commit,
    /// the pipeline's models loading or failed); `None` when it is ready.
    pub fn not_ready(&self) -> Option<String> {
        if self.shutting_down.load(Ordering::SeqCst) {
            return Some("shutting down".into());
        }
        crate::sync::read(&self.store_fault)
            .as_ref()
            .map(|e| format!("the store cannot commit: {e}"))
            .or_else(|| self.pipeline.not_ready())
    }

    /// Refuses new writes from now on; writes in flight finish and are acknowledged.
    pub fn begin_shutdown(&self) {
        self.shutting_down.store(true, Ordering::SeqCst);
    }

    fn check_open(&self) -> Result<()> {
        if self.shutting_down.load(Ordering::SeqCst) {
            Err(Error::Unavailable(
                "the server is shutting down; retry against the restarted server".into(),
            ))
        } else {
            Ok(())
        }
    }

    /// Creates a session (and its map if it is new).
    pub async fn create_session(&self, who: &Principal, req: NewSession) -> Result<Session> {
        self.check_open()?;
        validate::new_session(&req)?;
        let id = new_id();
        let map = req.map.clone().unwrap_or_else(|| id.clone());
        Self::check_create(who, &map, "sessions")?;
        let session = Session {
            map,
            id,
            name: req.name,
            intrinsics: req.intrinsics,
            created_at: unix_now(),
            keyframe_count: 0,
            trajectory_revision: 0,
            odometry_noise: req.odometry_noise,
        };
        let store = self.store.clone();
        let s = session.clone();
        let anchor = req.anchor;
        blocking(move || store.create_session(&s, anchor.as_ref())).await?;
        self.cache_session(&session);
        tracing::info!(session = %session.id, name = %session.name, map = %session.map, "session created");
        Ok(session)
    }

    /// May `who` create `what` (sessions, maps) in map `map`? Refused the same way whether the
    /// map exists or not: nothing about other maps leaks.
    fn check_create(who: &Principal, map: &str, what: &str) -> Result<()> {
        who.check(map, Access::Write).map_err(|_| {
            Error::PermissionDenied(match &who {
                Principal::Token(t) if !t.maps.is_empty() => format!(
                    "this {} token may create {what} only in the maps {}; name one in `map`",
                    t.role,
                    t.maps.join(", ")
                ),
                _ => format!("a {} token may not create {what}", who.role()),
            })
        })
    }

    /// Remembers the session's map and intrinsics; returns them.
    fn cache_session(&self, s: &Session) -> SessionKey {
        let key = SessionKey {
            map: s.map.clone(),
            intrinsics: s.intrinsics.clone(),
        };
        crate::sync::write(&self.sessions).insert(s.id.clone(), key.clone());
        key
    }

    async fn stored_session(&self, id: &str) -> Result<Session> {
        let store = self.store.clone();
        let key = id.to_string();
        blocking(move || store.session(&key))
            .await?
            .ok_or_else(|| Error::NotFound {
                kind: "session",
                id: id.to_string(),
            })
    }

    /// One session.
    pub async fn get_session(&self, who: &Principal, id: &str) -> Result<Session> {
        let s = self.stored_session(id).await?;
        Self::authorize(who, &s.map, Access::Read, "session", id)?;
        Ok(s)
    }

    /// All sessions the caller may see, or those of one map.
    pub async fn list_sessions(
        &self,
        who: &Principal,
        map: Option<String>,
    ) -> Result<Vec<Session>> {
        if let Some(m) = &map
            && !who.sees_map(m)
        {
            // As for a map that does not exist.
            return Ok(Vec::new());
        }
        let store = self.store.clone();
        let mut sessions = blocking(move || store.sessions(map.as_deref())).await?;
        sessions.retain(|s| who.sees_map(&s.map));
        Ok(sessions)
    }

    /// Deletes a session with everything stored for it; returns the number of keyframes deleted.
    pub async fn delete_session(&self, who: &Principal, id: &str) -> Result<u64> {
        self.check_open()?;
        self.authorize_session(who, id, Access::Delete).await?;
        let store = self.store.clone();
        let key = id.to_string();
        let n = blocking(move || store.delete_session(&key))
            .await?
            .ok_or_else(|| Error::NotFound {
                kind: "session",
                id: id.to_string(),
            })?;
        crate::sync::write(&self.sessions).remove(id);
        self.events.remove(id);
        self.pipeline.forget_session(id);
        tracing::info!(session = %id, keyframes = n, "session deleted");
        Ok(n)
    }

    /// Checks `access` on session `id` for `who` and returns its map and intrinsics; a session of a map
    /// the caller may not see is "not found", exactly as one that does not exist.
    async fn authorize_session(
        &self,
        who: &Principal,
        id: &str,
        access: Access,
    ) -> Result<SessionKey> {
        let cached = crate::sync::read(&self.sessions).get(id).cloned();
        let key = match cached {
            Some(k) => k,
            None => self.cache_session(&self.stored_session(id).await?),
        };
        Self::authorize(who, &key.map, access, "session", id)?;
        Ok(key)
    }

    /// Validates and stores a keyframe; returns once it is durable. An identical resend is
    /// acknowledged again with `duplicate`; the same id with other content is refused.
    pub async fn add_keyframe(&self, who: &Principal, kf: KeyframeInput) -> Result<Ack> {
        self.metrics.keyframes_received.inc();
        let result = self.add_keyframe_inner(who, kf).await;
        match &result {
            Ok(ack) if ack.duplicate => {
                self.metrics.keyframes_duplicate.inc();
            }
            Ok(_) => {
                self.metrics.keyframes_stored.inc();
            }
            Err(e) => self.metrics.reject(e.kind_label()),
        }
        result
    }

    async fn add_keyframe_inner(&self, who: &Principal, kf: KeyframeInput) -> Result<Ack> {
        self.check_open()?;
        let intrinsics = self
            .authorize_session(who, &kf.session_id, Access::Write)
            .await?
            .intrinsics;
        self.counted(self.limits.keyframe(who), "keyframes")?;
        self.pipeline.wait_for_room(&kf.session_id).await;
        let store = self.store.clone();
        let pipeline = self.pipeline.clone();
        blocking(move || {
            let valid = validate::keyframe(&kf, &intrinsics)?;
            let stored = StoredKeyframe {
                content_hash: content_hash(&kf),
                session_id: kf.session_id,
                keyframe_id: kf.keyframe_id,
                timestamp: kf.timestamp,
                world_from_camera: kf.world_from_camera,
                image_format: valid.format,
                image: kf.image,
                depth: kf.depth,
                applied_revision: kf.applied_revision,
                received_at: unix_now(),
            };
            match store.insert_keyframe(&stored)? {
                InsertOutcome::Inserted => {
                    pipeline.keyframe_stored(&stored.session_id, stored.keyframe_id, valid.image);
                    Ok(Ack {
                        keyframe_id: stored.keyframe_id,
                        duplicate: false,
                    })
                }
                InsertOutcome::Duplicate => Ok(Ack {
                    keyframe_id: stored.keyframe_id,
                    duplicate: true,
                }),
                // The session was deleted between the lookup and the insert.
                InsertOutcome::NoSession => Err(Error::NotFound {
                    kind: "session",
                    id: stored.session_id.clone(),
                }),
                InsertOutcome::Conflict => Err(Error::AlreadyExists {
                    kind: "keyframe",
                    id: format!("{}/{}", stored.session_id, stored.keyframe_id),
                    reason: "stored with different content (timestamp, pose, image or depth); \
                             use a new keyframe id, or a PoseUpdate to change its pose"
                        .into(),
                }),
            }
        })
        .await
    }

    /// Replaces the client pose of a stored keyframe (a batch of one: [`Self::update_poses`]).
    pub async fn update_pose(
        &self,
        who: &Principal,
        session_id: &str,
        update: ClientPoseUpdate,
    ) -> Result<Ack> {
        self.update_poses(who, session_id, vec![update], "pose_update")
            .await?;
        Ok(Ack {
            keyframe_id: update.keyframe_id,
            duplicate: false,
        })
    }

    /// Replaces the client poses of stored keyframes of one session in one transaction (all or
    /// none; `field` names the request in errors), then has the session's map re-optimised if it
    /// was optimised before: its odometry edges changed ([`crate::loops::graph`]). One message
    /// against the keyframe rate limit.
    pub async fn update_poses(
        &self,
        who: &Principal,
        session_id: &str,
        updates: Vec<ClientPoseUpdate>,
        field: &str,
    ) -> Result<()> {
        self.check_open()?;
        let map = self
            .authorize_session(who, session_id, Access::Write)
            .await?
            .map;
        self.counted(self.limits.keyframe(who), "keyframes")?;
        validate::pose_updates(field, &updates)?;
        let n = updates.len() as u64;
        let store = self.store.clone();
        let sid = session_id.to_string();
        let (stored, optimised) = blocking(move || {
            let stored = store.update_client_poses(&sid, &updates)?;
            Ok((stored, store.latest_revision(&sid)? > 0))
        })
        .await?;
        if let Err(missing) = stored {
            return Err(Error::NotFound {
                kind: "keyframe",
                id: format!("{session_id}/{missing}"),
            });
        }
        self.metrics.poses_updated.inc_by(n);
        tracing::debug!(session = %session_id, poses = n, re_optimise = optimised, "client poses updated");
        if optimised {
            self.pipeline.request_optimisation(&map);
        }
        Ok(())
    }

    /// The latest trajectory of a session.
    pub async fn trajectory(&self, who: &Principal, session_id: &str) -> Result<Trajectory> {
        self.authorize_session(who, session_id, Access::Read)
            .await?;
        let store = self.store.clone();
        let sid = session_id.to_string();
        blocking(move || crate::pipeline::trajectory(&store, &sid)).await
    }

    /// A page of keyframes in id order, after `after` (from the first with `None`).
    pub async fn keyframes(
        &self,
        who: &Principal,
        session_id: &str,
        after: Option<u64>,
        limit: u32,
    ) -> Result<Vec<KeyframeInfo>> {
        self.authorize_session(who, session_id, Access::Read)
            .await?;
        let limit = if limit == 0 {
            MAX_PAGE
        } else {
            limit.min(MAX_PAGE)
        };
        let store = self.store.clone();
        let sid = session_id.to_string();
        blocking(move || store.keyframes(&sid, after, limit)).await
    }

    /// A keyframe's image as sent.
    pub async fn keyframe_image(
        &self,
        who: &Principal,
        session_id: &str,
        keyframe_id: u64,
    ) -> Result<(ImageFormat, Vec<u8>)> {
        self.authorize_session(who, session_id, Access::Read)
            .await?;
        let store = self.store.clone();
        let sid = session_id.to_string();
        blocking(move || store.keyframe_image(&sid, keyframe_id))
            .await?
            .ok_or_else(|| Error::NotFound {
                kind: "keyframe",
                id: format!("{session_id}/{keyframe_id}"),
            })
    }

    /// The loops of a session.
    pub async fn loops(&self, who: &Principal, session_id: &str) -> Result<Vec<LoopRecord>> {
        self.authorize_session(who, session_id, Access::Read)
            .await?;
        let store = self.store.clone();
        let sid = session_id.to_string();
        blocking(move || store.loops(&sid)).await
    }

    /// Subscribes to a session's loop and trajectory events.
    pub async fn subscribe(
        &self,
        who: &Principal,
        session_id: &str,
    ) -> Result<broadcast::Receiver<Event>> {
        self.authorize_session(who, session_id, Access::Read)
            .await?;
        Ok(self.events.subscribe(session_id))
    }

    /// The loop threshold of a session, with the backend whose similarities it holds.
    pub async fn threshold(&self, who: &Principal, session_id: &str) -> Result<ThresholdReport> {
        self.authorize_session(who, session_id, Access::Read)
            .await?;
        let p = self.pipeline.clone();
        let sid = session_id.to_string();
        let backend = p.backend().as_str().to_string();
        let state: SelectionState = blocking(move || p.selection_state(&sid)).await?;
        let t = state.threshold;
        Ok(ThresholdReport {
            backend,
            mode: t.mode,
            value: t.value,
            bootstrap_count: t.bootstrap_count,
            collected: t.collected,
            recent: t.recent,
            history: t.history,
        })
    }

    /// Pipeline progress of a session.
    pub async fn pipeline_status(
        &self,
        who: &Principal,
        session_id: &str,
    ) -> Result<PipelineStatus> {
        let session = self.get_session(who, session_id).await?;
        let p = self.pipeline.clone();
        let store = self.store.clone();
        let sid = session_id.to_string();
        blocking(move || {
            let c = store.pipeline_counts(&sid, &p.model_id())?;
            Ok(PipelineStatus {
                session_id: sid.clone(),
                keyframes: c.keyframes,
                described: c.described,
                queried: c.queried,
                verifications: c.verifications,
                loops_accepted: c.accepted,
                revision: c.revision,
                idle: p.idle(&sid, &session.map),
                backend: p.backend().as_str().to_string(),
                descriptor_model: p.model_id(),
                descriptor_dim: p.models().and_then(|m| m.place.dense_dim()).unwrap_or(0) as u32,
            })
        })
        .await
    }

    /// Relocalisation: the keyframes of a map most similar to an image.
    pub async fn query_place(&self, who: &Principal, req: PlaceQuery) -> Result<Vec<PlaceHit>> {
        Self::authorize(who, &req.map, Access::Query, "map", &req.map)?;
        if req.image.is_empty() {
            return Err(Error::invalid(
                "image",
                "is empty; send an encoded JPEG or PNG",
            ));
        }
        if let Some(k) = &req.intrinsics {
            validate::intrinsics("intrinsics", k)?;
        }
        for (i, p) in req.depth.iter().enumerate() {
            if !(p.u.is_finite()
                && p.v.is_finite()
                && p.inverse_depth.is_finite()
                && p.inverse_depth > 0.0)
            {
                return Err(Error::invalid(
                    format!("depth[{i}]"),
                    "u, v must be finite and the inverse depth finite and > 0",
                ));
            }
        }
        let slot = self.counted(self.limits.place_query(who).await, "place_queries")?;
        let p = self.pipeline.clone();
        blocking(move || {
            let _slot = slot;
            p.query_place(&req)
        })
        .await
    }

    /// Sends an event to every stream attached to the session.
    pub fn publish(&self, session_id: &str, event: Event) -> usize {
        self.events.publish(session_id, event)
    }
}

/// A new random session id: 128 bits as 32 hex digits.
fn new_id() -> String {
    use rand::RngCore;
    let mut b = [0u8; 16];
    rand::rng().fill_bytes(&mut b);
    hex::encode(b)
}
