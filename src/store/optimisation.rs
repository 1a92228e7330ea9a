//! What the optimiser reads and commits: a map's loops by status, their new statuses, the new
//! trajectory revisions of several sessions and the sessions' alignments, in one transaction.

use rusqlite::params;

use super::db::{Store, unix_now};
use super::rows::pose_at;
use crate::domain::{Alignment, KeyframePose, LoopRecord, LoopStatus, Sim3Pose};
use crate::error::{Error, Result};

/// Whether session `id` is (still) in `map`.
pub(super) fn in_map(c: &rusqlite::Connection, id: &str, map: &str) -> rusqlite::Result<bool> {
    use rusqlite::OptionalExtension;
    Ok(
        c.query_row("SELECT map FROM sessions WHERE id = ?1", [id], |r| {
            r.get::<_, String>(0)
        })
        .optional()?
        .is_some_and(|m| m == map),
    )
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
            let mut stmt = c.prepare(
                "SELECT a.session_id, a.reference_session_id, a.tx, a.ty, a.tz, a.qx, a.qy, a.qz, a.qw, a.scale
                 FROM session_alignments a JOIN sessions s ON s.id = a.session_id WHERE s.map = ?1",
            )?;
            let rows = stmt
                .query_map([map], |r| {
                    Ok(Alignment {
                        session_id: r.get(0)?,
                        reference_session_id: r.get(1)?,
                        map_from_session: Sim3Pose {
                            pose: pose_at(r, 2)?,
                            scale: r.get(9)?,
                        },
                    })
                })?
                .collect::<rusqlite::Result<Vec<_>>>()?;
            Ok(rows)
        })
    }
}
