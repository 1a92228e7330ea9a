//! What the optimiser reads and commits: a map's loops by status, their new statuses, the new
//! trajectory revisions of several sessions and the sessions' alignments, in one transaction.

use rusqlite::params;

use super::db::{Store, unix_now};
use super::rows::{ALIGNMENT_COLUMNS, alignment_row, session_map};
use crate::domain::{Alignment, KeyframePose, LoopRecord, LoopStatus};
use crate::error::{Error, Result};

/// Whether session `id` is (still) in `map`.
pub(super) fn in_map(c: &rusqlite::Connection, id: &str, map: &str) -> rusqlite::Result<bool> {
    Ok(session_map(c, id)?.is_some_and(|m| m == map))
}

impl Store {
    /// Loops of every session of a map with the given status, oldest first.
    pub fn map_loops(&self, map: &str, statuses: &[LoopStatus]) -> Result<Vec<LoopRecord>> {
        let sessions = self.sessions(Some(map))?;
        let mut seen = std::collections::HashSet::new();
        let mut out = Vec::new();
        for s in sessions {
            for l in self.loops(&s.id)? {
                if statuses.contains(&l.status) && seen.insert(l.id) {
                    out.push(l);
                }
            }
        }
        out.sort_by_key(|l| l.id);
        Ok(out)
    }

    /// Whether `map` has a loop in the graph that no committed optimisation has seen yet: one
    /// whose id is above the `through_loop_id` of its query session's latest revision (a loop
    /// accepted just before a crash, or while an optimisation that did not include it ran), or
    /// an optimised session with a client pose updated (`PoseUpdate`) after its latest revision.
    pub fn map_needs_optimisation(&self, map: &str) -> Result<bool> {
        let statuses = LoopStatus::IN_GRAPH
            .map(|s| format!("'{}'", s.as_str()))
            .join(", ");
        self.read(|c| {
            Ok(c.query_row(
                &format!(
                    "SELECT EXISTS (SELECT 1 FROM loops l JOIN sessions s ON s.id = l.session_id \
                     WHERE s.map = ?1 AND l.status IN ({statuses}) AND l.id > COALESCE( \
                       (SELECT r.through_loop_id FROM trajectory_revisions r \
                        WHERE r.session_id = l.session_id ORDER BY r.revision DESC LIMIT 1), 0)) \
                     OR EXISTS (SELECT 1 FROM sessions s JOIN client_poses p ON p.session_id = s.id \
                     WHERE s.map = ?1 AND p.pose_updated_at > \
                       (SELECT r.created_at FROM trajectory_revisions r \
                        WHERE r.session_id = s.id ORDER BY r.revision DESC LIMIT 1))"
                ),
                [map],
                |r| r.get::<_, bool>(0),
            )?)
        })
    }

    /// Sets the status (and reason) of loops after an optimisation.
    pub fn set_loop_status(&self, updates: &[(u64, LoopStatus, String)]) -> Result<()> {
        self.write(|c| {
            let tx = c.transaction()?;
            for (id, status, reason) in updates {
                tx.execute(
                    "UPDATE loops SET status = ?2, reason = ?3 WHERE id = ?1",
                    params![*id as i64, status, reason],
                )?;
            }
            tx.commit()?;
            Ok(())
        })
    }

    /// Stores new revisions of several sessions (a joint optimisation) atomically, with the
    /// loop statuses it decided and the alignments it set; returns the revision numbers.
    /// With `map`, every session written must still be in it: a session moved to another map
    /// while its old map was being optimised is refused as [`Error::NotFound`] (nothing is
    /// written; the move queued both maps again).
    pub fn commit_optimisation(
        &self,
        map: Option<&str>,
        revisions: &[(String, Vec<KeyframePose>)],
        reason: &str,
        through_loop_id: u64,
        loop_status: &[(u64, LoopStatus, String)],
        alignments: &[Alignment],
    ) -> Result<Vec<u64>> {
        self.write(|c| {
            let tx = c.transaction()?;
            if let Some(map) = map {
                let ids = revisions
                    .iter()
                    .map(|(s, _)| s.as_str())
                    .chain(alignments.iter().flat_map(|a| [a.session_id.as_str(), a.reference_session_id.as_str()]));
                for id in ids {
                    if !in_map(&tx, id, map)? {
                        return Err(Error::NotFound { kind: "session in map", id: format!("{id} in {map}") });
                    }
                }
            }
            let now = unix_now();
            let mut out = Vec::new();
            for (session_id, poses) in revisions {
                let last: Option<i64> = tx.query_row(
                    "SELECT MAX(revision) FROM trajectory_revisions WHERE session_id = ?1",
                    [session_id],
                    |r| r.get(0),
                )?;
                let revision = last.unwrap_or(0) + 1;
                tx.execute(
                    "INSERT INTO trajectory_revisions(session_id, revision, created_at, reason, through_loop_id) VALUES (?1, ?2, ?3, ?4, ?5)",
                    params![session_id, revision, now, reason, through_loop_id as i64],
                )?;
                let mut stmt = tx.prepare(
                    "INSERT INTO optimised_poses(session_id, revision, keyframe_id, tx, ty, tz, qx, qy, qz, qw, scale)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
                )?;
                for p in poses {
                    let [x, y, z, qx, qy, qz, qw] = p.world_from_camera.to_array();
                    stmt.execute(params![session_id, revision, p.keyframe_id as i64, x, y, z, qx, qy, qz, qw, p.scale])?;
                }
                out.push(revision as u64);
            }
            for (id, status, why) in loop_status {
                tx.execute(
                    "UPDATE loops SET status = ?2, reason = ?3 WHERE id = ?1",
                    params![*id as i64, status, why],
                )?;
            }
            for a in alignments {
                let [x, y, z, qx, qy, qz, qw] = a.map_from_session.pose.to_array();
                tx.execute(
                    "INSERT OR REPLACE INTO session_alignments(session_id, reference_session_id, tx, ty, tz, qx, qy, qz, qw, scale, updated_at)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
                    params![a.session_id, a.reference_session_id, x, y, z, qx, qy, qz, qw, a.map_from_session.scale, now],
                )?;
            }
            tx.commit()?;
            Ok(out)
        })
    }

    /// Alignments of the sessions of a map.
    pub fn alignments(&self, map: &str) -> Result<Vec<Alignment>> {
        self.read(|c| {
            let mut stmt = c.prepare(&format!(
                "SELECT {ALIGNMENT_COLUMNS}
                 FROM session_alignments a JOIN sessions s ON s.id = a.session_id WHERE s.map = ?1"
            ))?;
            let rows = stmt
                .query_map([map], alignment_row)?
                .collect::<rusqlite::Result<Vec<_>>>()?;
            Ok(rows)
        })
    }

    /// Retention: deletes the poses of trajectory revisions of `sessions` older than their
    /// newest `keep`, in one transaction, and the revisions left without poses; returns the
    /// revisions and poses deleted. The latest revision always stays, and so does what the
    /// odometry edges read from older ones ([`crate::loops::graph::odometry_relatives`]): where
    /// keyframe `b` was sent with `applied_revision = r` and the keyframe before it, `a`, with
    /// another, `a`'s pose in `r`. A client that applies corrections only moves to newer
    /// revisions, so nothing at or above the newest one it applied is pruned either.
    pub fn prune_revisions(&self, sessions: &[String], keep: u64) -> Result<(u64, u64)> {
        let keep = keep.max(1) as i64;
        self.write(|c| {
            let tx = c.transaction()?;
            let (mut revisions, mut poses) = (0u64, 0u64);
            for sid in sessions {
                let (latest, applied): (Option<i64>, i64) = tx.query_row(
                    "SELECT (SELECT MAX(revision) FROM trajectory_revisions WHERE session_id = ?1),
                            (SELECT COALESCE(MAX(applied_revision), 0) FROM client_poses WHERE session_id = ?1)",
                    [sid],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )?;
                let Some(latest) = latest else { continue };
                let mut below = latest - keep + 1;
                if applied > 0 {
                    below = below.min(applied);
                }
                tx.execute_batch(
                    "CREATE TEMP TABLE IF NOT EXISTS needed_poses (revision INTEGER, keyframe_id INTEGER,
                         PRIMARY KEY (revision, keyframe_id));
                     DELETE FROM temp.needed_poses;",
                )?;
                tx.execute(
                    "INSERT OR IGNORE INTO temp.needed_poses
                     SELECT applied_revision, prev_id FROM (
                         SELECT applied_revision,
                                LAG(keyframe_id) OVER (ORDER BY keyframe_id) AS prev_id,
                                LAG(applied_revision) OVER (ORDER BY keyframe_id) AS prev_rev
                         FROM client_poses WHERE session_id = ?1)
                     WHERE prev_id IS NOT NULL AND applied_revision > 0 AND applied_revision != prev_rev",
                    [sid],
                )?;
                poses += tx.execute(
                    "DELETE FROM optimised_poses WHERE session_id = ?1 AND revision < ?2
                       AND (revision, keyframe_id) NOT IN (SELECT revision, keyframe_id FROM temp.needed_poses)",
                    params![sid, below],
                )? as u64;
                revisions += tx.execute(
                    "DELETE FROM trajectory_revisions WHERE session_id = ?1 AND revision < ?2
                       AND revision NOT IN (SELECT revision FROM optimised_poses WHERE session_id = ?1)",
                    params![sid, below],
                )? as u64;
            }
            tx.execute_batch("DROP TABLE IF EXISTS temp.needed_poses")?;
            tx.commit()?;
            Ok((revisions, poses))
        })
    }

    /// Size of the database file and of its free pages (space deleted rows left for reuse),
    /// bytes.
    pub fn file_bytes(&self) -> Result<(u64, u64)> {
        self.read(|c| {
            let page: i64 = c.query_row("PRAGMA page_size", [], |r| r.get(0))?;
            let pages: i64 = c.query_row("PRAGMA page_count", [], |r| r.get(0))?;
            let free: i64 = c.query_row("PRAGMA freelist_count", [], |r| r.get(0))?;
            Ok(((page * pages) as u64, (page * free) as u64))
        })
    }

    /// Pages of one table (or index) in bytes and its rows (SQLite's `dbstat`; reads every page
    /// of the table, for benches and tools, not for every request).
    pub fn table_bytes(&self, table: &str) -> Result<(u64, u64)> {
        self.read(|c| {
            let bytes: i64 = c.query_row(
                "SELECT COALESCE(SUM(pgsize), 0) FROM dbstat WHERE name = ?1",
                [table],
                |r| r.get(0),
            )?;
            let rows: i64 = c.query_row(&format!("SELECT COUNT(*) FROM \"{table}\""), [], |r| {
                r.get(0)
            })?;
            Ok((bytes as u64, rows as u64))
        })
    }
}
