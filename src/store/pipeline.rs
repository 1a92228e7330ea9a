//! What the loop-closure pipeline reads and writes: descriptors and local features per keyframe,
//! one row per place query with its decision, the per-session selection state (threshold and
//! streak, as JSON), loops, trajectory revisions of several sessions at once, and the Sim(3)
//! alignments of the sessions of a map.
//!
//! Each pipeline step commits in one transaction (a query's decision, the threshold state it
//! changed and the loop it produced together), so a killed server resumes exactly after the
//! last committed step.

use std::collections::HashMap;

use rusqlite::{OptionalExtension, params};

use super::db::{Store, unix_now};
use super::rows::pose_at;
use crate::domain::{Depth, ImageFormat, LoopRecord, Pose, Sim3Pose};
use crate::error::{Error, Result};
use crate::loops::QueryDecision;

/// One keyframe's odometry as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct OdometryRow {
    /// Keyframe id.
    pub keyframe_id: u64,
    /// Timestamp, seconds.
    pub timestamp: f64,
    /// Latest client pose.
    pub pose: Pose,
    /// Revision the client had applied.
    pub applied_revision: u64,
    /// Scale the client had applied to the keyframe when it computed `pose` (1: none).
    pub scale: f64,
}

/// A keyframe still to be queried for loops.
#[derive(Debug, Clone, PartialEq)]
pub struct QueuedKeyframe {
    /// Keyframe id.
    pub keyframe_id: u64,
    /// Position in the session (0-based, id order).
    pub ordinal: usize,
}

/// One stored descriptor of a map.
#[derive(Debug, Clone)]
pub struct StoredDescriptor {
    /// Session.
    pub session_id: String,
    /// Keyframe.
    pub keyframe_id: u64,
    /// Ordinal in the session.
    pub ordinal: usize,
    /// `f32` or `bow`.
    pub dtype: String,
    /// Bytes.
    pub data: Vec<u8>,
}

/// The outcome of one place query, as recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryRow {
    /// Query session.
    pub session_id: String,
    /// Query keyframe.
    pub keyframe_id: u64,
    /// Descriptor model.
    pub model_id: String,
    /// Best valid candidate.
    pub candidate: Option<(String, u64)>,
    /// Its score.
    pub score: Option<f64>,
    /// The threshold it was judged against.
    pub threshold: Option<f64>,
    /// What the query decided.
    pub decision: QueryDecision,
}

/// A keyframe's place descriptor and local features, to store together.
#[derive(Debug, Clone, Copy)]
pub struct KeyframeFeatures<'a> {
    /// Descriptor model id.
    pub model_id: &'a str,
    /// `f32` or `bow`.
    pub dtype: &'a str,
    /// Dimension (or number of words).
    pub dim: usize,
    /// Descriptor bytes.
    pub descriptor: &'a [u8],
    /// Local feature model id.
    pub local_model_id: &'a str,
    /// Local feature bytes.
    pub local: &'a [u8],
}

/// Counters of a session's pipeline progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PipelineCounts {
    /// Keyframes stored.
    pub keyframes: u64,
    /// With a descriptor of the model.
    pub described: u64,
    /// Queried.
    pub queried: u64,
    /// Verifications run (loops recorded, accepted or not).
    pub verifications: u64,
    /// Loops accepted (or down-weighted but kept).
    pub accepted: u64,
    /// Latest revision.
    pub revision: u64,
}

/// One session's pipeline backlog: keyframes stored but not yet through a stage.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SessionBacklog {
    /// The session.
    pub session_id: String,
    /// Without a descriptor of the current model.
    pub undescribed: u64,
    /// Not yet queried for loops (the newest `query_delay` keyframes wait by design).
    pub unqueried: u64,
}

fn sim3_cols(p: &Option<Sim3Pose>) -> [Option<f64>; 8] {
    match p {
        Some(s) => {
            let [a, b, c, d, e, f, g] = s.pose.to_array();
            [
                Some(a),
                Some(b),
                Some(c),
                Some(d),
                Some(e),
                Some(f),
                Some(g),
                Some(s.scale),
            ]
        }
        None => [None; 8],
    }
}

impl Store {
    /// Client odometry of a session, in id order.
    pub fn odometry(&self, session_id: &str) -> Result<Vec<OdometryRow>> {
        self.read(|c| {
            let mut stmt = c.prepare(
                "SELECT k.keyframe_id, k.timestamp, p.tx, p.ty, p.tz, p.qx, p.qy, p.qz, p.qw, p.applied_revision, p.scale
                 FROM keyframes k JOIN client_poses p USING (session_id, keyframe_id)
                 WHERE k.session_id = ?1 ORDER BY k.keyframe_id",
            )?;
            let rows = stmt
                .query_map([session_id], |r| {
                    Ok(OdometryRow {
                        keyframe_id: r.get::<_, i64>(0)? as u64,
                        timestamp: r.get(1)?,
                        pose: pose_at(r, 2)?,
                        applied_revision: r.get::<_, i64>(9)? as u64,
                        scale: r.get(10)?,
                    })
                })?
                .collect::<rusqlite::Result<Vec<_>>>()?;
            Ok(rows)
        })
    }

    /// The newest revision number of a session (0: none).
    pub fn latest_revision(&self, session_id: &str) -> Result<u64> {
        self.read(|c| {
            let r: i64 = c.query_row(
                "SELECT COALESCE(MAX(revision), 0) FROM trajectory_revisions WHERE session_id = ?1",
                [session_id],
                |r| r.get(0),
            )?;
            Ok(r as u64)
        })
    }

    /// The poses of one revision, by keyframe id.
    pub fn revision_poses(
        &self,
        session_id: &str,
        revision: u64,
    ) -> Result<HashMap<u64, Sim3Pose>> {
        self.read(|c| {
            let mut stmt = c.prepare(
                "SELECT keyframe_id, tx, ty, tz, qx, qy, qz, qw, scale FROM optimised_poses
                 WHERE session_id = ?1 AND revision = ?2",
            )?;
            let rows = stmt
                .query_map(params![session_id, revision as i64], |r| {
                    Ok((
                        r.get::<_, i64>(0)? as u64,
                        Sim3Pose {
                            pose: pose_at(r, 1)?,
                            scale: r.get(8)?,
                        },
                    ))
                })?
                .collect::<rusqlite::Result<HashMap<_, _>>>()?;
            Ok(rows)
        })
    }

    /// Keyframes of a session without a descriptor of `model_id` (id order, at most `limit`).
    pub fn undescribed(&self, session_id: &str, model_id: &str, limit: u32) -> Result<Vec<u64>> {
        self.read(|c| {
            let mut stmt = c.prepare(
                "SELECT k.keyframe_id FROM keyframes k
                 WHERE k.session_id = ?1 AND NOT EXISTS (SELECT 1 FROM descriptors d
                     WHERE d.session_id = k.session_id AND d.keyframe_id = k.keyframe_id AND d.model_id = ?2)
                 ORDER BY k.keyframe_id LIMIT ?3",
            )?;
            let rows = stmt
                .query_map(params![session_id, model_id, limit], |r| {
                    Ok(r.get::<_, i64>(0)? as u64)
                })?
                .collect::<rusqlite::Result<Vec<_>>>()?;
            Ok(rows)
        })
    }

    /// A keyframe's image and depth.
    pub fn keyframe_payload(
        &self,
        session_id: &str,
        keyframe_id: u64,
    ) -> Result<Option<(ImageFormat, Vec<u8>, Depth)>> {
        let image = self.keyframe_image(session_id, keyframe_id)?;
        let depth = self.keyframe_depth(session_id, keyframe_id)?;
        Ok(match (image, depth) {
            (Some((f, b)), Some(d)) => Some((f, b, d)),
            _ => None,
        })
    }

    /// Stores a keyframe's place descriptor and local features in one transaction.
    pub fn put_features(
        &self,
        session_id: &str,
        keyframe_id: u64,
        f: &KeyframeFeatures<'_>,
    ) -> Result<()> {
        let KeyframeFeatures {
            model_id,
            dtype,
            dim,
            descriptor,
            local_model_id,
            local,
        } = *f;
        self.write(|c| {
            let tx = c.transaction()?;
            tx.execute(
                "INSERT OR REPLACE INTO descriptors(session_id, keyframe_id, model_id, dim, dtype, data)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![session_id, keyframe_id as i64, model_id, dim as i64, dtype, descriptor],
            )?;
            tx.execute(
                "INSERT OR REPLACE INTO local_features(session_id, keyframe_id, model_id, data)
                 VALUES (?1, ?2, ?3, ?4)",
                params![session_id, keyframe_id as i64, local_model_id, local],
            )?;
            tx.commit()?;
            Ok(())
        })
    }

    /// A keyframe's local features.
    pub fn local_features(
        &self,
        session_id: &str,
        keyframe_id: u64,
        model_id: &str,
    ) -> Result<Option<Vec<u8>>> {
        self.read(|c| {
            Ok(c.query_row(
                "SELECT data FROM local_features WHERE session_id = ?1 AND keyframe_id = ?2 AND model_id = ?3",
                params![session_id, keyframe_id as i64, model_id],
                |r| r.get(0),
            )
            .optional()?)
        })
    }

    /// Every descriptor of `model_id` in a map, with the keyframes' ordinals.
    pub fn map_descriptors(&self, map: &str, model_id: &str) -> Result<Vec<StoredDescriptor>> {
        self.read(|c| {
            let mut stmt = c.prepare(
                "WITH o AS (SELECT k.session_id, k.keyframe_id,
                                   ROW_NUMBER() OVER (PARTITION BY k.session_id ORDER BY k.keyframe_id) - 1 AS ordinal
                            FROM keyframes k JOIN sessions s ON s.id = k.session_id WHERE s.map = ?1)
                 SELECT d.session_id, d.keyframe_id, o.ordinal, d.dtype, d.data
                 FROM descriptors d JOIN o USING (session_id, keyframe_id)
                 WHERE d.model_id = ?2 ORDER BY d.session_id, d.keyframe_id",
            )?;
            let rows = stmt
                .query_map(params![map, model_id], |r| {
                    Ok(StoredDescriptor {
                        session_id: r.get(0)?,
                        keyframe_id: r.get::<_, i64>(1)? as u64,
                        ordinal: r.get::<_, i64>(2)? as usize,
                        dtype: r.get(3)?,
                        data: r.get(4)?,
                    })
                })?
                .collect::<rusqlite::Result<Vec<_>>>()?;
            Ok(rows)
        })
    }

    /// Keyframes with a descriptor of `model_id` and no place query yet, with ordinals, plus the
    /// number of keyframes of the session.
    pub fn unqueried(
        &self,
        session_id: &str,
        model_id: &str,
    ) -> Result<(Vec<QueuedKeyframe>, usize)> {
        self.read(|c| {
            let mut stmt = c.prepare(
                "WITH o AS (SELECT keyframe_id,
                                   ROW_NUMBER() OVER (ORDER BY keyframe_id) - 1 AS ordinal
                            FROM keyframes WHERE session_id = ?1)
                 SELECT o.keyframe_id, o.ordinal FROM o
                 WHERE EXISTS (SELECT 1 FROM descriptors d WHERE d.session_id = ?1
                               AND d.keyframe_id = o.keyframe_id AND d.model_id = ?2)
                   AND NOT EXISTS (SELECT 1 FROM place_queries q WHERE q.session_id = ?1
                               AND q.keyframe_id = o.keyframe_id)
                 ORDER BY o.keyframe_id",
            )?;
            let rows = stmt
                .query_map(params![session_id, model_id], |r| {
                    Ok(QueuedKeyframe {
                        keyframe_id: r.get::<_, i64>(0)? as u64,
                        ordinal: r.get::<_, i64>(1)? as usize,
                    })
                })?
                .collect::<rusqlite::Result<Vec<_>>>()?;
            let n: i64 = c.query_row(
                "SELECT COUNT(*) FROM keyframes WHERE session_id = ?1",
                [session_id],
                |r| r.get(0),
            )?;
            Ok((rows, n as usize))
        })
    }

    /// The keyframe ids of a session in order (index = ordinal), with their timestamps (seconds).
    pub fn keyframe_stamps(&self, session_id: &str) -> Result<Vec<(u64, f64)>> {
        self.read(|c| {
            let mut stmt = c.prepare(
                "SELECT keyframe_id, timestamp FROM keyframes WHERE session_id = ?1
                 ORDER BY keyframe_id",
            )?;
            let rows = stmt
                .query_map([session_id], |r| {
                    Ok((r.get::<_, i64>(0)? as u64, r.get::<_, f64>(1)?))
                })?
                .collect::<rusqlite::Result<Vec<_>>>()?;
            Ok(rows)
        })
    }

    /// Records a place query with the selection state it left, and the loop it produced, in one
    /// transaction; returns the loop's id (the store assigns it: `new_loop.id` is ignored).
    /// The query was made against `map`: if its session (or the loop's match) is no longer in
    /// it (moved or deleted meanwhile), nothing is written and [`Error::NotFound`] says so.
    pub fn record_query(
        &self,
        map: &str,
        q: &QueryRow,
        state_json: &str,
        new_loop: Option<&LoopRecord>,
    ) -> Result<Option<u64>> {
        self.write(|c| {
            let tx = c.transaction()?;
            let ids = std::iter::once(q.session_id.as_str())
                .chain(new_loop.map(|l| l.match_session_id.as_str()));
            for id in ids {
                if !super::optimisation::in_map(&tx, id, map)? {
                    return Err(Error::NotFound {
                        kind: "session in map",
                        id: format!("{id} in {map}"),
                    });
                }
            }
            let now = unix_now();
            tx.execute(
                "INSERT OR REPLACE INTO place_queries(session_id, keyframe_id, model_id, match_session_id,
                     match_keyframe_id, score, threshold, decision, created_at)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
                params![
                    q.session_id,
                    q.keyframe_id as i64,
                    q.model_id,
                    q.candidate.as_ref().map(|c| c.0.clone()),
                    q.candidate.as_ref().map(|c| c.1 as i64),
                    q.score,
                    q.threshold,
                    q.decision,
                    now
                ],
            )?;
            tx.execute(
                "INSERT OR REPLACE INTO pipeline_state(session_id, model_id, state, updated_at)
                 VALUES (?1, ?2, ?3, ?4)",
                params![q.session_id, q.model_id, state_json, now],
            )?;
            let id = match new_loop {
                Some(l) => {
                    let s = sim3_cols(&l.match_from_query);
                    tx.execute(
                        "INSERT INTO loops(session_id, query_keyframe_id, match_session_id, match_keyframe_id,
                             tx, ty, tz, qx, qy, qz, qw, scale, inliers, similarity, status, reason, created_at,
                             depth_lifted)
                         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18)",
                        params![
                            l.session_id,
                            l.query_keyframe_id as i64,
                            l.match_session_id,
                            l.match_keyframe_id as i64,
                            s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7],
                            l.inliers,
                            l.similarity,
                            l.status,
                            l.reason,
                            now,
                            l.depth_lifted
                        ],
                    )?;
                    Some(tx.last_insert_rowid() as u64)
                }
                None => None,
            };
            tx.commit()?;
            Ok(id)
        })
    }

    /// The selection state of a session (model id, JSON), if any.
    pub fn pipeline_state(&self, session_id: &str) -> Result<Option<(String, String)>> {
        self.read(|c| {
            Ok(c.query_row(
                "SELECT model_id, state FROM pipeline_state WHERE session_id = ?1",
                [session_id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()?)
        })
    }

    /// Every session's backlog against descriptor model `model_id` (one grouped scan per table).
    pub fn backlog(&self, model_id: &str) -> Result<Vec<SessionBacklog>> {
        self.read(|c| {
            let mut st = c.prepare(
                "SELECT k.session_id, COUNT(*), \
                   (SELECT COUNT(*) FROM descriptors d WHERE d.session_id = k.session_id AND d.model_id = ?1), \
                   (SELECT COUNT(*) FROM place_queries q WHERE q.session_id = k.session_id) \
                 FROM keyframes k GROUP BY k.session_id ORDER BY k.session_id",
            )?;
            let rows = st.query_map(params![model_id], |r| {
                let (n, d, q): (i64, i64, i64) = (r.get(1)?, r.get(2)?, r.get(3)?);
                Ok(SessionBacklog {
                    session_id: r.get(0)?,
                    undescribed: (n - d).max(0) as u64,
                    unqueried: (n - q).max(0) as u64,
                })
            })?;
            Ok(rows.collect::<rusqlite::Result<Vec<_>>>()?)
        })
    }

    /// Progress counters of one session's pipeline.
    pub fn pipeline_counts(&self, session_id: &str, model_id: &str) -> Result<PipelineCounts> {
        self.read(|c| {
            let one = |sql: &str, with_model: bool| -> rusqlite::Result<u64> {
                let n: i64 = if with_model {
                    c.query_row(sql, params![session_id, model_id], |r| r.get(0))?
                } else {
                    c.query_row(sql, params![session_id], |r| r.get(0))?
                };
                Ok(n as u64)
            };
            Ok(PipelineCounts {
                keyframes: one("SELECT COUNT(*) FROM keyframes WHERE session_id = ?1", false)?,
                described: one(
                    "SELECT COUNT(*) FROM descriptors WHERE session_id = ?1 AND model_id = ?2",
                    true,
                )?,
                queried: one("SELECT COUNT(*) FROM place_queries WHERE session_id = ?1", false)?,
                verifications: one("SELECT COUNT(*) FROM loops WHERE session_id = ?1", false)?,
                accepted: one(
                    "SELECT COUNT(*) FROM loops WHERE session_id = ?1 AND status IN ('accepted', 'downweighted')",
                    false,
                )?,
                revision: one(
                    "SELECT COALESCE(MAX(revision), 0) FROM trajectory_revisions WHERE session_id = ?1",
                    false,
                )?,
            })
        })
    }
}

impl Store {
    /// One keyframe's stored descriptor of `model_id`: (dtype, bytes).
    pub fn descriptor(
        &self,
        session_id: &str,
        keyframe_id: u64,
        model_id: &str,
    ) -> Result<Option<(String, Vec<u8>)>> {
        self.read(|c| {
            Ok(c.query_row(
                "SELECT dtype, data FROM descriptors WHERE session_id = ?1 AND keyframe_id = ?2 AND model_id = ?3",
                params![session_id, keyframe_id as i64, model_id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()?)
        })
    }
}
