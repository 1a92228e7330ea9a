//! Map lifecycle: list, create, get, update (rename, labels), delete, and moving a session
//! between maps.
//!
//! Who may do what ([`crate::auth::policy`]): listing and reading need read access to the map
//! (a map outside a token's scope is "not found"); creating one needs write access to its name;
//! renaming, relabelling, deleting and moving need delete access (admins), because they change
//! what other tokens and sessions see.

use std::collections::{HashMap, HashSet};

use super::{Service, blocking};
use crate::auth::{Access, Principal};
use crate::domain::{
    LoopStatus, MapDeleted, MapInfo, MapSession, MapSummary, MapUpdate, NewMap, Pose, SessionMoved,
    Sim3Pose,
};
use crate::error::{Error, Result};
use crate::store::Renamed;
use crate::validate;

fn map_not_found(name: &str) -> Error {
    Error::NotFound {
        kind: "map",
        id: name.to_string(),
    }
}

impl Service {
    /// The maps the caller may see, oldest first, with their sizes.
    pub async fn list_maps(&self, who: &Principal) -> Result<Vec<MapSummary>> {
        let store = self.store.clone();
        let mut maps = blocking(move || store.map_summaries(None)).await?;
        maps.retain(|m| who.sees_map(&m.name));
        Ok(maps)
    }

    /// Creates an empty map with labels; a map of that name is refused as existing.
    pub async fn create_map(&self, who: &Principal, req: NewMap) -> Result<MapSummary> {
        self.check_open()?;
        validate::new_map(&req)?;
        Self::check_create(who, &req.name, "maps")?;
        let store = self.store.clone();
        let name = req.name.clone();
        let summary = blocking(move || {
            if !store.create_map(&req.name, &req.metadata)? {
                return Err(Error::AlreadyExists {
                    kind: "map",
                    id: req.name,
                    reason: "a map has this name; choose another, or join it with \
                             CreateSession's `map`"
                        .into(),
                });
            }
            store
                .map_summary(&req.name)?
                .ok_or_else(|| Error::Internal("the created map is not stored".into()))
        })
        .await?;
        tracing::info!(map = %name, "map created");
        Ok(summary)
    }

    /// A map: its labels and sizes, its sessions and their alignment.
    pub async fn map(&self, who: &Principal, map: &str) -> Result<MapInfo> {
        Self::authorize(who, map, Access::Read, "map", map)?;
        let store = self.store.clone();
        let name = map.to_string();
        blocking(move || {
            let summary = store
                .map_summary(&name)?
                .ok_or_else(|| map_not_found(&name))?;
            let sessions = store.sessions(Some(&name))?;
            let aligns: HashMap<String, crate::domain::Alignment> = store
                .alignments(&name)?
                .into_iter()
                .map(|a| (a.session_id.clone(), a))
                .collect();
            let (mut inter, mut places) = (0u64, 0u64);
            let counted = [
                LoopStatus::Accepted,
                LoopStatus::DownWeighted,
                LoopStatus::Place,
            ];
            for l in store.map_loops(&name, &counted)? {
                if l.session_id != l.match_session_id {
                    match l.status {
                        LoopStatus::Place => places += 1,
                        _ => inter += 1,
                    }
                }
            }
            let references: HashSet<&str> = aligns
                .values()
                .map(|a| a.reference_session_id.as_str())
                .collect();
            let out = sessions
                .iter()
                .map(|s| {
                    let a = aligns.get(&s.id);
                    let is_ref = references.contains(s.id.as_str());
                    MapSession {
                        session_id: s.id.clone(),
                        name: s.name.clone(),
                        aligned: a.is_some() || is_ref,
                        map_from_session: a.map(|a| a.map_from_session).or_else(|| {
                            is_ref.then_some(Sim3Pose {
                                pose: Pose::from_array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
                                scale: 1.0,
                            })
                        }),
                        reference_session_id: a
                            .map(|a| a.reference_session_id.clone())
                            .unwrap_or_else(|| s.id.clone()),
                        keyframes: s.keyframe_count,
                    }
                })
                .collect();
            Ok(MapInfo {
                map: name,
                summary,
                sessions: out,
                inter_session_loops: inter,
                inter_session_places: places,
            })
        })
        .await
    }

    /// Renames a map and/or replaces its labels; returns the map as it is now.
    pub async fn update_map(
        &self,
        who: &Principal,
        map: &str,
        update: MapUpdate,
    ) -> Result<MapSummary> {
        self.check_open()?;
        validate::map_update(&update)?;
        Self::authorize(who, map, Access::Delete, "map", map)?;
        if let Some(to) = &update.name {
            Self::authorize(who, to, Access::Delete, "map", to)?;
        }
        let store = self.store.clone();
        let (from, upd) = (map.to_string(), update.clone());
        let (summary, moved) = blocking(move || {
            let mut name = from.clone();
            let mut moved = Vec::new();
            if let Some(to) = upd.name.as_deref().filter(|to| *to != from) {
                moved = store
                    .sessions(Some(&from))?
                    .into_iter()
                    .map(|s| s.id)
                    .collect();
                match store.rename_map(&from, to)? {
                    Renamed::Renamed => name = to.to_string(),
                    Renamed::NoMap => return Err(map_not_found(&from)),
                    Renamed::NameTaken => {
                        return Err(Error::AlreadyExists {
                            kind: "map",
                            id: to.to_string(),
                            reason: "a map has this name; delete it or choose another".into(),
                        });
                    }
                }
            }
            if let Some(m) = &upd.metadata
                && !store.set_map_metadata(&name, m)?
            {
                return Err(map_not_found(&name));
            }
            let summary = store
                .map_summary(&name)?
                .ok_or_else(|| map_not_found(&name))?;
            Ok((summary, moved))
        })
        .await?;
        if !moved.is_empty() {
            self.forget_cached_sessions(&moved);
            self.pipeline
                .maps_changed(&moved, std::slice::from_ref(&summary.name));
        }
        tracing::info!(map = %map, name = %summary.name, "map updated");
        Ok(summary)
    }

    /// Deletes a map with its sessions and everything stored for them; with `vacuum` the
    /// database file is then rewritten without the freed pages (the pages are zeroed in any
    /// case). Open streams of its sessions end.
    pub async fn delete_map(&self, who: &Principal, map: &str, vacuum: bool) -> Result<MapDeleted> {
        self.check_open()?;
        Self::authorize(who, map, Access::Delete, "map", map)?;
        let store = self.store.clone();
        let name = map.to_string();
        let (deleted, ids) = blocking(move || {
            let out = store
                .delete_map(&name)?
                .ok_or_else(|| map_not_found(&name))?;
            if vacuum {
                store.vacuum()?;
            }
            Ok(out)
        })
        .await?;
        self.forget_cached_sessions(&ids);
        for id in &ids {
            self.events.remove(id);
            self.pipeline.forget_session(id);
        }
        tracing::info!(map = %map, sessions = deleted.sessions, keyframes = deleted.keyframes, vacuum, "map deleted");
        Ok(deleted)
    }

    /// Moves a session into map `to` (created if new): its loops and place queries go, and its
    /// keyframes are queried again against the new map; both maps are optimised again.
    pub async fn move_session(
        &self,
        who: &Principal,
        session_id: &str,
        to: &str,
    ) -> Result<SessionMoved> {
        self.check_open()?;
        if !validate::is_name(to) {
            return Err(Error::invalid("map", "must be 1 to 200 characters"));
        }
        let from = self
            .authorize_session(who, session_id, Access::Delete)
            .await?
            .map;
        Self::authorize(who, to, Access::Delete, "map", to)?;
        let store = self.store.clone();
        let (sid, target) = (session_id.to_string(), to.to_string());
        let moved = blocking(move || store.move_session(&sid, &target))
            .await?
            .ok_or_else(|| Error::NotFound {
                kind: "session",
                id: session_id.to_string(),
            })?;
        if moved.from_map != moved.to_map {
            let sid = session_id.to_string();
            self.forget_cached_sessions(std::slice::from_ref(&sid));
            self.pipeline.maps_changed(
                std::slice::from_ref(&sid),
                &[moved.from_map.clone(), moved.to_map.clone()],
            );
        }
        tracing::info!(session = %session_id, from = %from, to = %moved.to_map, loops_removed = moved.loops_removed, "session moved");
        Ok(moved)
    }

    /// Merges map `from` into `into`: every session of `from` moves ([`Self::move_session`]),
    /// is queried again against `into`, and is aligned to it by the inter-session loops found;
    /// `from` is deleted. Returns `into` as it is now.
    pub async fn merge_maps(&self, who: &Principal, into: &str, from: &str) -> Result<MapSummary> {
        self.check_open()?;
        Self::authorize(who, into, Access::Delete, "map", into)?;
        Self::authorize(who, from, Access::Delete, "map", from)?;
        if into == from {
            return Err(Error::invalid(
                "from",
                "is the map itself; name another map",
            ));
        }
        let store = self.store.clone();
        let (a, b) = (into.to_string(), from.to_string());
        let (moved, summary) = blocking(move || {
            let moved = store.merge_maps(&a, &b)?;
            let summary = store.map_summary(&a)?.ok_or_else(|| map_not_found(&a))?;
            Ok((moved, summary))
        })
        .await?;
        // The moved sessions are queried again against `into`.
        self.forget_cached_sessions(&moved);
        self.pipeline
            .maps_changed(&moved, &[into.to_string(), from.to_string()]);
        tracing::info!(into = %into, from = %from, sessions = moved.len(), "maps merged");
        Ok(summary)
    }

    /// Drops sessions from the map-and-intrinsics cache (their map changed or they are gone).
    fn forget_cached_sessions(&self, ids: &[String]) {
        let mut cache = crate::sync::write(&self.sessions);
        for id in ids {
            cache.remove(id);
        }
    }
}
