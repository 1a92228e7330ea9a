//! The embedded store: one SQLite database (WAL, `synchronous = FULL`) in the data directory.
//!
//! Every write is one transaction; a call returns only after its commit, so whatever the service
//! acknowledges is on disk and survives a killed process. One writer connection is shared behind a
//! mutex (SQLite has a single writer anyway); reads use a small pool of their own connections so
//! they never wait for a write.

mod archive;
mod codec;
mod db;
mod maps;
mod optimisation;
mod pipeline;
mod rows;
mod schema;
mod tokens;

use rusqlite::{OptionalExtension, params};

use crate::domain::{
    ClientPoseUpdate, Depth, ImageFormat, KeyframeInfo, KeyframePose, LoopRecord, Session,
    SessionAnchor, Trajectory,
};
use crate::error::{Error, Result};

pub use crate::domain::Alignment;
pub use archive::{ARCHIVE_FORMAT, ARCHIVE_VERSION, ArchiveInfo};
pub use db::{DATABASE_FILE, Store, unix_now};
pub use maps::Renamed;
pub use pipeline::{
    KeyframeFeatures, OdometryRow, PipelineCounts, QueryRow, QueuedKeyframe, SessionBacklog,
    StoredDescriptor,
};
pub use rows::StoredKeyframe;

/// Result of inserting a keyframe.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum InsertOutcome {
    /// Newly stored.
    Inserted,
    /// The same id with the same content hash is already stored.
    Duplicate,
    /// The same id is stored with different content.
    Conflict,
    /// The session does not exist (it was deleted before the insert committed).
    NoSession,
}

/// A write refused by a `FOREIGN KEY` constraint (the row it references is gone).
fn is_foreign_key_violation(e: &rusqlite::Error) -> bool {
    matches!(
        e,
        rusqlite::Error::SqliteFailure(f, _)
            if f.extended_code == rusqlite::ffi::SQLITE_CONSTRAINT_FOREIGNKEY
    )
}

impl Store {
    /// Stores a new session, creating its map if needed, with its initial alignment when
    /// `anchor` is given (the reference must be a session of the same map; an anchor to a
    /// session that is itself aligned is composed into that session's reference frame).
    pub fn create_session(&self, s: &Session, anchor: Option<&SessionAnchor>) -> Result<()> {
        self.write(|c| {
            let tx = c.transaction()?;
            tx.execute("INSERT OR IGNORE INTO maps(name, created_at) VALUES (?1, ?2)", params![s.map, s.created_at])?;
            let k = &s.intrinsics;
            let distortion = serde_json::to_string(&k.distortion).map_err(|e| Error::Internal(e.to_string()))?;
            tx.execute(
                "INSERT INTO sessions(id, name, map, fx, fy, cx, cy, distortion, width, height, created_at,
                                      odometry_sigma_t, odometry_sigma_r, odometry_sigma_s)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
                params![
                    s.id, s.name, s.map, k.fx, k.fy, k.cx, k.cy, distortion, k.width, k.height, s.created_at,
                    s.odometry_noise.map(|n| n.translation),
                    s.odometry_noise.map(|n| n.rotation_rad),
                    s.odometry_noise.map(|n| n.log_scale)
                ],
            )?;
            if let Some(a) = anchor {
                maps::anchor_session(&tx, s, a)?;
            }
            tx.commit()?;
            Ok(())
        })
    }

    /// One session, or `None`.
    pub fn session(&self, id: &str) -> Result<Option<Session>> {
        self.read(|c| rows::session(c, id))
    }

    /// All sessions (of one map if given), oldest first.
    pub fn sessions(&self, map: Option<&str>) -> Result<Vec<Session>> {
        self.read(|c| rows::sessions(c, map))
    }

    /// Deletes a session and everything stored for it; returns the number of keyframes deleted,
    /// or `None` if there was no such session. A map created for the session alone (named after
    /// it) goes with it once empty. The freed pages are zeroed ([`Self::checkpoint`]).
    pub fn delete_session(&self, id: &str) -> Result<Option<u64>> {
        let n = self.write(|c| {
            let tx = c.transaction()?;
            let Some(map) = rows::session_map(&tx, id)? else {
                return Ok(None);
            };
            let n = maps::delete_session_rows(&tx, id)?;
            if map == id {
                tx.execute(
                    "DELETE FROM maps WHERE name = ?1 AND NOT EXISTS (SELECT 1 FROM sessions WHERE map = ?1)",
                    [id],
                )?;
            }
            tx.commit()?;
            Ok(Some(n))
        })?;
        if n.is_some() {
            self.checkpoint();
        }
        Ok(n)
    }

    /// Inserts a keyframe in one transaction, unless one with its id exists already, in which case
    /// the stored content hash decides between [`InsertOutcome::Duplicate`] and
    /// [`InsertOutcome::Conflict`] and nothing is written.
    pub fn insert_keyframe(&self, kf: &StoredKeyframe) -> Result<InsertOutcome> {
        self.write(|c| {
            let tx = c.transaction()?;
            let existing: Option<Vec<u8>> = tx
                .query_row(
                    "SELECT content_hash FROM keyframes WHERE session_id = ?1 AND keyframe_id = ?2",
                    params![kf.session_id, kf.keyframe_id as i64],
                    |r| r.get(0),
                )
                .optional()?;
            if let Some(hash) = existing {
                return Ok(if hash == kf.content_hash {
                    InsertOutcome::Duplicate
                } else {
                    InsertOutcome::Conflict
                });
            }
            match rows::insert_keyframe(&tx, kf) {
                Err(e) if is_foreign_key_violation(&e) => {
                    return Ok(InsertOutcome::NoSession);
                }
                r => r?,
            }
            tx.commit()?;
            Ok(InsertOutcome::Inserted)
        })
    }

    /// Replaces the client poses of stored keyframes of a session, all in one transaction: either
    /// every update is stored, or (a keyframe not stored: its id is returned) none.
    pub fn update_client_poses(
        &self,
        session_id: &str,
        updates: &[ClientPoseUpdate],
    ) -> Result<std::result::Result<(), u64>> {
        self.write(|c| {
            let tx = c.transaction()?;
            let now = unix_now();
            {
                let mut stmt = tx.prepare(
                    "UPDATE client_poses SET tx=?3, ty=?4, tz=?5, qx=?6, qy=?7, qz=?8, qw=?9,
                            updated_at=?10, pose_updated_at=?10, applied_revision=?11, scale=?12
                     WHERE session_id = ?1 AND keyframe_id = ?2",
                )?;
                for u in updates {
                    let [x, y, z, qx, qy, qz, qw] = u.world_from_camera.to_array();
                    let n = stmt.execute(params![
                        session_id,
                        u.keyframe_id as i64,
                        x,
                        y,
                        z,
                        qx,
                        qy,
                        qz,
                        qw,
                        now,
                        u.applied_revision as i64,
                        u.scale
                    ])?;
                    if n != 1 {
                        // Dropping the transaction rolls back the updates made so far.
                        return Ok(Err(u.keyframe_id));
                    }
                }
            }
            tx.commit()?;
            Ok(Ok(()))
        })
    }

    /// Keyframes of a session in id order, starting after `after` (or from the first with `None`).
    pub fn keyframes(
        &self,
        session_id: &str,
        after: Option<u64>,
        limit: u32,
    ) -> Result<Vec<KeyframeInfo>> {
        self.read(|c| rows::keyframes(c, session_id, after, limit))
    }

    /// The encoded image of a keyframe exactly as received.
    pub fn keyframe_image(
        &self,
        session_id: &str,
        keyframe_id: u64,
    ) -> Result<Option<(ImageFormat, Vec<u8>)>> {
        self.read(|c| rows::keyframe_image(c, session_id, keyframe_id))
    }

    /// The depth of a keyframe as received.
    pub fn keyframe_depth(&self, session_id: &str, keyframe_id: u64) -> Result<Option<Depth>> {
        self.read(|c| rows::keyframe_depth(c, session_id, keyframe_id))
    }

    /// The latest trajectory: each keyframe's pose in the newest revision that holds it, else its
    /// client pose.
    pub fn trajectory(&self, session_id: &str) -> Result<Trajectory> {
        self.read(|c| rows::trajectory(c, session_id))
    }

    /// Stores a new trajectory revision (optimised Sim(3) poses) atomically; returns its number.
    pub fn add_revision(
        &self,
        session_id: &str,
        reason: &str,
        poses: &[KeyframePose],
    ) -> Result<u64> {
        let revs = self.commit_optimisation(
            None,
            &[(session_id.to_string(), poses.to_vec())],
            reason,
            0,
            &[],
            &[],
        )?;
        revs.first()
            .copied()
            .ok_or_else(|| Error::Internal("no revision written".into()))
    }

    /// Loops of a session, oldest first.
    pub fn loops(&self, session_id: &str) -> Result<Vec<LoopRecord>> {
        self.read(|c| rows::loops(c, session_id))
    }

    /// Checks the database file's integrity (`PRAGMA integrity_check`).
    pub fn integrity_check(&self) -> Result<()> {
        self.read(|c| {
            let s: String = c.query_row("PRAGMA integrity_check", [], |r| r.get(0))?;
            if s == "ok" {
                Ok(())
            } else {
                Err(Error::Storage(format!("integrity check failed: {s}")))
            }
        })
    }
}
