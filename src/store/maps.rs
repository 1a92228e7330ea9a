//! Maps as stored objects: their rows (name, creation time, labels), sizes, renaming, deleting
//! with every row of their sessions, moving a session from one map to another, and merging two
//! maps (every session of one moved into the other).
//!
//! Deleted rows do not linger in the file: the writer runs with `secure_delete` (freed pages are
//! overwritten with zeros) and a deletion ends with a `TRUNCATE` checkpoint, so neither the
//! database file nor its write-ahead log keeps a deleted image's bytes.

use rusqlite::{OptionalExtension, Transaction, params};

use super::db::{Store, unix_now};
use super::rows::session_map;
use crate::domain::{MapDeleted, MapMetadata, MapSummary, Session, SessionAnchor, SessionMoved};
use crate::error::{Error, Result};

/// How long a checkpoint after a deletion waits for readers of an older snapshot.
pub const CHECKPOINT_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// Per-map counts and sizes, one row per map (`?1` NULL: every map).
const SUMMARY_SQL: &str = "
    SELECT m.name, m.created_at, m.metadata,
      (SELECT COUNT(*) FROM sessions s WHERE s.map = m.name),
      (SELECT COUNT(*) FROM keyframes k JOIN sessions s ON s.id = k.session_id WHERE s.map = m.name),
      (SELECT COUNT(*) FROM loops l JOIN sessions s ON s.id = l.session_id WHERE s.map = m.name),
      (SELECT COALESCE(SUM(LENGTH(k.image) + COALESCE(LENGTH(k.depth), 0)), 0)
         FROM keyframes k JOIN sessions s ON s.id = k.session_id WHERE s.map = m.name)
      + (SELECT COALESCE(SUM(LENGTH(d.data)), 0)
         FROM descriptors d JOIN sessions s ON s.id = d.session_id WHERE s.map = m.name)
      + (SELECT COALESCE(SUM(LENGTH(f.data)), 0)
         FROM local_features f JOIN sessions s ON s.id = f.session_id WHERE s.map = m.name)
    FROM maps m WHERE (?1 IS NULL OR m.name = ?1) ORDER BY m.created_at, m.name";

fn metadata_json(m: &MapMetadata) -> Result<String> {
    serde_json::to_string(m).map_err(|e| Error::Internal(e.to_string()))
}

/// Outcome of a rename.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Renamed {
    /// Done.
    Renamed,
    /// No map has the old name.
    NoMap,
    /// A map has the new name already.
    NameTaken,
}

/// Deletes every row of session `id` (the caller commits); returns its keyframe count.
pub(super) fn delete_session_rows(tx: &Transaction<'_>, id: &str) -> rusqlite::Result<u64> {
    let n: u64 = tx.query_row(
        "SELECT COUNT(*) FROM keyframes WHERE session_id = ?1",
        [id],
        |r| r.get(0),
    )?;
    // Sessions aligned to this one lose their alignment (their component is rebuilt).
    tx.execute(
        "DELETE FROM session_alignments WHERE session_id = ?1 OR reference_session_id = ?1",
        [id],
    )?;
    for table in [
        "optimised_poses",
        "descriptors",
        "local_features",
        "place_queries",
        "pipeline_state",
        "client_poses",
        "trajectory_revisions",
        "loops",
        "keyframes",
    ] {
        tx.execute(&format!("DELETE FROM {table} WHERE session_id = ?1"), [id])?;
    }
    tx.execute("DELETE FROM loops WHERE match_session_id = ?1", [id])?;
    tx.execute("DELETE FROM sessions WHERE id = ?1", [id])?;
    Ok(n)
}

/// Whether map `name` exists.
fn map_exists(c: &rusqlite::Connection, name: &str) -> rusqlite::Result<bool> {
    Ok(
        c.query_row("SELECT 1 FROM maps WHERE name = ?1", [name], |_| Ok(()))
            .optional()?
            .is_some(),
    )
}

/// The sessions of map `name`, oldest first.
fn session_ids(c: &rusqlite::Connection, name: &str) -> rusqlite::Result<Vec<String>> {
    let mut stmt = c.prepare("SELECT id FROM sessions WHERE map = ?1 ORDER BY created_at, id")?;
    stmt.query_map([name], |r| r.get(0))?.collect()
}

/// Writes the initial alignment of new session `s` (inside the caller's transaction).
pub(super) fn anchor_session(tx: &Transaction<'_>, s: &Session, a: &SessionAnchor) -> Result<()> {
    let map = session_map(tx, &a.reference_session_id)?;
    if map.as_deref() != Some(s.map.as_str()) {
        return Err(Error::invalid(
            "reference_session_id",
            format!(
                "`{}` is not a session of map `{}`: name one of its sessions (a QueryPlace hit's map_frame_session_id)",
                a.reference_session_id, s.map
            ),
        ));
    }
    // Anchored to a session aligned to another: compose into that one's frame.
    let (reference, map_from) = match super::rows::alignment(tx, &a.reference_session_id)? {
        Some(r) => (
            r.reference_session_id,
            crate::loops::convert::sim3_pose(
                &crate::loops::convert::sim3(&r.map_from_session)
                    .compose(&crate::loops::convert::sim3(&a.map_from_session)),
            ),
        ),
        None => (a.reference_session_id.clone(), a.map_from_session),
    };
    let [x, y, z, qx, qy, qz, qw] = map_from.pose.to_array();
    tx.execute(
        "INSERT INTO session_alignments(session_id, reference_session_id, tx, ty, tz, qx, qy, qz, qw, scale, updated_at)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
        params![s.id, reference, x, y, z, qx, qy, qz, qw, map_from.scale, unix_now()],
    )?;
    Ok(())
}

/// Moves session `id` into map `to` inside the caller's transaction ([`Store::move_session`]).
fn move_session_rows(
    tx: &Transaction<'_>,
    id: &str,
    to: &str,
) -> rusqlite::Result<Option<SessionMoved>> {
    let Some(from) = session_map(tx, id)? else {
        return Ok(None);
    };
    if from == to {
        return Ok(Some(SessionMoved {
            from_map: from,
            to_map: to.to_string(),
            loops_removed: 0,
        }));
    }
    tx.execute(
        "INSERT OR IGNORE INTO maps(name, created_at, metadata) VALUES (?1, ?2, '{}')",
        params![to, unix_now()],
    )?;
    let loops = tx.execute(
        "DELETE FROM loops WHERE session_id = ?1 OR match_session_id = ?1",
        [id],
    )? as u64;
    tx.execute(
        "DELETE FROM session_alignments WHERE session_id = ?1 OR reference_session_id = ?1",
        [id],
    )?;
    tx.execute("DELETE FROM place_queries WHERE session_id = ?1", [id])?;
    tx.execute("DELETE FROM pipeline_state WHERE session_id = ?1", [id])?;
    tx.execute(
        "UPDATE sessions SET map = ?2 WHERE id = ?1",
        params![id, to],
    )?;
    Ok(Some(SessionMoved {
        from_map: from,
        to_map: to.to_string(),
        loops_removed: loops,
    }))
}

impl Store {
    /// Creates an empty map; `false` when one has the name already (nothing is changed).
    pub fn create_map(&self, name: &str, metadata: &MapMetadata) -> Result<bool> {
        let json = metadata_json(metadata)?;
        self.write(|c| {
            let n = c.execute(
                "INSERT OR IGNORE INTO maps(name, created_at, metadata) VALUES (?1, ?2, ?3)",
                params![name, unix_now(), json],
            )?;
            Ok(n == 1)
        })
    }

    /// Every map (or the one named), oldest first, with its counts and stored bytes.
    pub fn map_summaries(&self, name: Option<&str>) -> Result<Vec<MapSummary>> {
        self.read(|c| {
            let mut stmt = c.prepare_cached(SUMMARY_SQL)?;
            let rows = stmt
                .query_map([name], |r| {
                    Ok((
                        MapSummary {
                            name: r.get(0)?,
                            created_at: r.get(1)?,
                            metadata: MapMetadata::new(),
                            sessions: r.get::<_, i64>(3)? as u64,
                            keyframes: r.get::<_, i64>(4)? as u64,
                            loops: r.get::<_, i64>(5)? as u64,
                            stored_bytes: r.get::<_, i64>(6)? as u64,
                        },
                        r.get::<_, String>(2)?,
                    ))
                })?
                .collect::<rusqlite::Result<Vec<_>>>()?;
            rows.into_iter()
                .map(|(mut m, json)| {
                    m.metadata = serde_json::from_str(&json).map_err(|e| {
                        Error::Storage(format!("map `{}` has unreadable metadata: {e}", m.name))
                    })?;
                    Ok(m)
                })
                .collect()
        })
    }

    /// One map's summary, or `None`.
    pub fn map_summary(&self, name: &str) -> Result<Option<MapSummary>> {
        Ok(self.map_summaries(Some(name))?.into_iter().next())
    }

    /// Replaces a map's labels; `false` when there is no such map.
    pub fn set_map_metadata(&self, name: &str, metadata: &MapMetadata) -> Result<bool> {
        let json = metadata_json(metadata)?;
        self.write(|c| {
            Ok(c.execute(
                "UPDATE maps SET metadata = ?2 WHERE name = ?1",
                params![name, json],
            )? == 1)
        })
    }

    /// Renames a map in one transaction: its row, its sessions, and the scope of every token
    /// limited to it (a token for the map keeps its access under the new name).
    pub fn rename_map(&self, from: &str, to: &str) -> Result<Renamed> {
        self.write(|c| {
            let tx = c.transaction()?;
            if !map_exists(&tx, from)? {
                return Ok(Renamed::NoMap);
            }
            if map_exists(&tx, to)? {
                return Ok(Renamed::NameTaken);
            }
            // sessions.map references maps(name): the new row first, then the sessions, then the
            // old row.
            tx.execute(
                "INSERT INTO maps(name, created_at, metadata)
                 SELECT ?2, created_at, metadata FROM maps WHERE name = ?1",
                params![from, to],
            )?;
            tx.execute(
                "UPDATE sessions SET map = ?2 WHERE map = ?1",
                params![from, to],
            )?;
            tx.execute("DELETE FROM maps WHERE name = ?1", [from])?;
            let scoped: Vec<(String, String)> = {
                let mut stmt = tx.prepare("SELECT id, maps FROM tokens")?;
                stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?
                    .collect::<rusqlite::Result<_>>()?
            };
            for (id, json) in scoped {
                let mut maps: Vec<String> = serde_json::from_str(&json).map_err(|e| {
                    Error::Storage(format!("token {id} has an unreadable map list: {e}"))
                })?;
                if maps.iter().any(|m| m == from) {
                    for m in maps.iter_mut().filter(|m| *m == from) {
                        *m = to.to_string();
                    }
                    maps.dedup();
                    tx.execute(
                        "UPDATE tokens SET maps = ?2 WHERE id = ?1",
                        params![
                            id,
                            serde_json::to_string(&maps)
                                .map_err(|e| Error::Internal(e.to_string()))?
                        ],
                    )?;
                }
            }
            tx.commit()?;
            Ok(Renamed::Renamed)
        })
    }

    /// Deletes a map, its sessions and every row they hold, in one transaction; then zeroes
    /// the freed pages out of the write-ahead log ([`Self::checkpoint`]). `None`: no such map.
    pub fn delete_map(&self, name: &str) -> Result<Option<(MapDeleted, Vec<String>)>> {
        let out = self.write(|c| {
            let tx = c.transaction()?;
            if !map_exists(&tx, name)? {
                return Ok(None);
            }
            let ids = session_ids(&tx, name)?;
            let mut deleted = MapDeleted::default();
            for id in &ids {
                deleted.keyframes += delete_session_rows(&tx, id)?;
                deleted.sessions += 1;
            }
            tx.execute("DELETE FROM maps WHERE name = ?1", [name])?;
            tx.commit()?;
            Ok(Some((deleted, ids)))
        })?;
        if out.is_some() {
            self.checkpoint();
        }
        Ok(out)
    }

    /// Moves session `id` into map `to` (created if it does not exist), in one transaction.
    /// What tied it to its old map goes: its loops (as query and as match: a moved session
    /// is queried again from its first keyframe against the new map, which finds its own loops
    /// again), its place queries and selection state, and alignments that involve it. Its
    /// keyframes, descriptors, local features and trajectory revisions stay. `None`: no such
    /// session.
    pub fn move_session(&self, id: &str, to: &str) -> Result<Option<SessionMoved>> {
        self.write(|c| {
            let tx = c.transaction()?;
            let moved = move_session_rows(&tx, id, to)?;
            tx.commit()?;
            Ok(moved)
        })
    }

    /// Merges map `from` into map `into` in one transaction: every session of `from` is moved
    /// ([`Self::move_session`]) and `from` deleted. Returns the ids of the sessions moved;
    /// [`Error::NotFound`] names a map that does not exist.
    pub fn merge_maps(&self, into: &str, from: &str) -> Result<Vec<String>> {
        self.write(|c| {
            let tx = c.transaction()?;
            for name in [into, from] {
                if !map_exists(&tx, name)? {
                    return Err(Error::NotFound {
                        kind: "map",
                        id: name.to_string(),
                    });
                }
            }
            let ids = session_ids(&tx, from)?;
            for id in &ids {
                move_session_rows(&tx, id, into)?;
            }
            tx.execute("DELETE FROM maps WHERE name = ?1", [from])?;
            tx.commit()?;
            Ok(ids)
        })
    }

    /// Copies every page of the write-ahead log into the database file and truncates the log
    /// (`wal_checkpoint(TRUNCATE)`), so that content overwritten by `secure_delete` leaves no
    /// older copy in the log. It runs on a connection of its own that waits at most
    /// [`CHECKPOINT_WAIT`] for readers of an older snapshot (a backup, an export), so writers are
    /// held up no longer than that; if they are still reading it gives up (logged) and the
    /// deleted pages leave the log at a later checkpoint.
    pub fn checkpoint(&self) {
        let r = (|| -> Result<i64> {
            let c = rusqlite::Connection::open(self.path())?;
            c.busy_timeout(CHECKPOINT_WAIT)?;
            Ok(c.query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |r| {
                r.get::<_, i64>(0)
            })?)
        })();
        match r {
            Ok(0) => {}
            Ok(_) => tracing::warn!(
                "the write-ahead log could not be truncated (a reader holds an old snapshot); \
                 deleted pages leave the log at a later checkpoint"
            ),
            Err(e) => tracing::warn!(error = %e, "checkpoint failed"),
        }
    }

    /// Rewrites the database file without free pages (`VACUUM`): the file shrinks to what it
    /// holds. Writers wait meanwhile (seconds per GiB).
    pub fn vacuum(&self) -> Result<()> {
        self.write(|c| Ok(c.execute_batch("VACUUM")?))?;
        self.checkpoint();
        Ok(())
    }
}
