//! What one worker (or one place query) keeps between steps so the store is not read again for
//! every keyframe: sessions' cameras and maps, keyframe ids, odometry relatives, selection
//! states, accepted loops, and bounded caches of local features and lifted keyframes.

use std::collections::{HashMap, VecDeque};
use std::hash::Hash;
use std::sync::Arc;

use loopd_features::FeatureSet;
use loopd_geometry::Sim3;

use super::context::Context;
use super::lifting::Lifted;
use crate::domain::{Intrinsics, LoopStatus};
use crate::error::{Error, Result};
use crate::loops::{AcceptedLoop, SelectionState, Stamp};

/// Entries kept by each bounded cache: a few keyframes' triplets for each of the last
/// verifications.
const BOUNDED: usize = 48;

/// A map that keeps the last `capacity` keys inserted (first in, first out).
pub(crate) struct Bounded<K, V> {
    values: HashMap<K, V>,
    order: VecDeque<K>,
    capacity: usize,
}

impl<K: Eq + Hash + Clone, V: Clone> Bounded<K, V> {
    pub fn new(capacity: usize) -> Self {
        Self {
            values: HashMap::new(),
            order: VecDeque::new(),
            capacity,
        }
    }

    pub fn get(&self, key: &K) -> Option<V> {
        self.values.get(key).cloned()
    }

    /// Inserts (or replaces) `key`; the oldest keys go once there are more than `capacity`.
    pub fn insert(&mut self, key: K, value: V) {
        if self.values.insert(key.clone(), value).is_none() {
            self.order.push_back(key);
        }
        while self.order.len() > self.capacity {
            if let Some(k) = self.order.pop_front() {
                self.values.remove(&k);
            }
        }
    }
}

/// A session's map and camera.
#[derive(Clone)]
pub(crate) struct SessionInfo {
    pub map: String,
    pub intrinsics: Intrinsics,
}

/// Keyframe of a session: `(session id, keyframe id)`.
pub(crate) type KeyframeKey = (String, u64);

/// The caches of one worker.
pub(crate) struct Caches {
    sessions: HashMap<String, SessionInfo>,
    ids: HashMap<String, Vec<u64>>,
    /// Timestamps (seconds) of `ids`, in the same order.
    stamps: HashMap<String, Vec<f64>>,
    features: Bounded<KeyframeKey, Arc<FeatureSet>>,
    pub lifted: Bounded<KeyframeKey, Arc<Lifted>>,
    /// Odometry relatives `(k−1)_from_k` of each session.
    pub odometry: HashMap<String, Vec<Sim3>>,
    /// Selection state of each session, as last committed.
    pub selection: HashMap<String, SelectionState>,
    /// Accepted loops of each map (cleared when one is accepted).
    pub accepted: HashMap<String, Vec<AcceptedLoop>>,
    /// The context's map generation these caches were filled in.
    pub generation: u64,
}

impl Default for Caches {
    fn default() -> Self {
        Self {
            sessions: HashMap::new(),
            ids: HashMap::new(),
            stamps: HashMap::new(),
            features: Bounded::new(BOUNDED),
            lifted: Bounded::new(BOUNDED),
            odometry: HashMap::new(),
            selection: HashMap::new(),
            accepted: HashMap::new(),
            generation: 0,
        }
    }
}

impl Caches {
    /// A session's map and camera.
    pub fn session(&mut self, ctx: &Context, sid: &str) -> Result<SessionInfo> {
        if let Some(i) = self.sessions.get(sid) {
            return Ok(i.clone());
        }
        let s = ctx.store.session(sid)?.ok_or_else(|| Error::NotFound {
            kind: "session",
            id: sid.to_string(),
        })?;
        let info = SessionInfo {
            map: s.map,
            intrinsics: s.intrinsics,
        };
        self.sessions.insert(sid.to_string(), info.clone());
        Ok(info)
    }

    /// The session's keyframe ids in order, re-read when `need` is not among them.
    pub fn ids(&mut self, ctx: &Context, sid: &str, need: u64) -> Result<&[u64]> {
        let stale = self
            .ids
            .get(sid)
            .is_none_or(|v| v.binary_search(&need).is_err());
        if stale {
            self.reload_ids(ctx, sid)?;
        }
        Ok(self.ids.get(sid).map(|v| v.as_slice()).unwrap_or(&[]))
    }

    fn reload_ids(&mut self, ctx: &Context, sid: &str) -> Result<Vec<u64>> {
        let (ids, stamps): (Vec<u64>, Vec<f64>) =
            ctx.store.keyframe_stamps(sid)?.into_iter().unzip();
        self.ids.insert(sid.to_string(), ids.clone());
        self.stamps.insert(sid.to_string(), stamps);
        Ok(ids)
    }

    /// Keyframe `id`'s ordinal and timestamp (seconds) in its session.
    pub fn stamp(&mut self, ctx: &Context, sid: &str, id: u64) -> Result<Stamp> {
        let ordinal = self.ordinal(ctx, sid, id)?;
        Ok((ordinal, self.timestamp_at(sid, ordinal)))
    }

    /// The timestamp of the keyframe at `ordinal` of a session whose ids are loaded (0 when not).
    pub fn timestamp_at(&self, sid: &str, ordinal: usize) -> f64 {
        self.stamps
            .get(sid)
            .and_then(|v| v.get(ordinal))
            .copied()
            .unwrap_or(0.0)
    }

    /// The session's keyframe ids, re-read unless they reach past `ordinal + 1`.
    pub fn ids_past(&mut self, ctx: &Context, sid: &str, ordinal: usize) -> Result<Vec<u64>> {
        match self.ids.get(sid) {
            Some(v) if v.len() > ordinal + 1 => Ok(v.clone()),
            _ => self.reload_ids(ctx, sid),
        }
    }

    /// The position of keyframe `id` in its session.
    pub fn ordinal(&mut self, ctx: &Context, sid: &str, id: u64) -> Result<usize> {
        self.ids(ctx, sid, id)?
            .binary_search(&id)
            .map_err(|_| Error::NotFound {
                kind: "keyframe",
                id: format!("{sid}/{id}"),
            })
    }

    pub fn cache_features(&mut self, sid: &str, id: u64, f: Arc<FeatureSet>) {
        self.features.insert((sid.to_string(), id), f);
    }

    /// A keyframe's local features (`None` before it is described).
    pub fn features(
        &mut self,
        ctx: &Context,
        sid: &str,
        id: u64,
    ) -> Result<Option<Arc<FeatureSet>>> {
        if let Some(f) = self.features.get(&(sid.to_string(), id)) {
            return Ok(Some(f));
        }
        let m = ctx.models()?;
        let Some(bytes) = ctx.store.local_features(sid, id, &m.local_model_id)? else {
            return Ok(None);
        };
        let f =
            Arc::new(FeatureSet::from_bytes(&bytes).map_err(|e| {
                Error::Storage(format!("stored local features of {sid}/{id}: {e}"))
            })?);
        self.cache_features(sid, id, f.clone());
        Ok(Some(f))
    }

    /// The session's selection state as last committed.
    pub fn selection(&mut self, ctx: &Context, sid: &str) -> Result<SelectionState> {
        if let Some(s) = self.selection.get(sid) {
            return Ok(s.clone());
        }
        let s = ctx.selection_state(sid)?;
        self.selection.insert(sid.to_string(), s.clone());
        Ok(s)
    }

    /// The map's accepted (and down-weighted) loops, as ordinals and timestamps, for suppression.
    pub fn accepted_loops(&mut self, ctx: &Context, map: &str) -> Result<Vec<AcceptedLoop>> {
        if let Some(a) = self.accepted.get(map) {
            return Ok(a.clone());
        }
        let mut out = Vec::new();
        for l in ctx.store.map_loops(map, &LoopStatus::HOLDING)? {
            let q = self.stamp(ctx, &l.session_id, l.query_keyframe_id);
            let m = self.stamp(ctx, &l.match_session_id, l.match_keyframe_id);
            if let (Ok(query), Ok(matched)) = (q, m) {
                out.push(AcceptedLoop {
                    query_session: l.session_id.clone(),
                    query,
                    match_session: l.match_session_id.clone(),
                    matched,
                });
            }
        }
        self.accepted.insert(map.to_string(), out.clone());
        Ok(out)
    }
}
