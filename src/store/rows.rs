//! Row-level reads and writes: conversions between SQLite rows and domain types.

use rusqlite::{Connection, OptionalExtension, Row, Transaction, params};

use crate::domain::{
    Depth, DepthKind, DepthPoint, ImageFormat, Intrinsics, KeyframeInfo, KeyframePose, LoopRecord,
    OdometryNoise, Pose, Session, Sim3Pose, Trajectory,
};
use crate::error::{Error, Result};

/// A validated keyframe ready to be written.
#[derive(Debug, Clone)]
pub struct StoredKeyframe {
    /// Session id.
    pub session_id: String,
    /// The client's id.
    pub keyframe_id: u64,
    /// Capture time, seconds.
    pub timestamp: f64,
    /// Pose as sent, world_from_camera.
    pub world_from_camera: Pose,
    /// Image container format.
    pub image_format: ImageFormat,
    /// Encoded image bytes.
    pub image: Vec<u8>,
    /// Depth as sent.
    pub depth: Depth,
    /// Trajectory revision the client had applied to the pose (0: none).
    pub applied_revision: u64,
    /// SHA-256 of the content (see `service::content_hash`).
    pub content_hash: Vec<u8>,
    /// Storage time, seconds since the Unix epoch.
    pub received_at: f64,
}

pub(super) fn pose_at(r: &Row<'_>, first: usize) -> rusqlite::Result<Pose> {
    let mut v = [0.0; 7];
    for (i, x) in v.iter_mut().enumerate() {
        *x = r.get(first + i)?;
    }
    Ok(Pose::from_array(v))
}

fn storage(e: impl std::fmt::Display) -> Error {
    Error::Storage(e.to_string())
}

const SESSION_COLUMNS: &str =
    "s.id, s.name, s.map, s.fx, s.fy, s.cx, s.cy, s.distortion, s.width, s.height, s.created_at,
    (SELECT COUNT(*) FROM keyframes k WHERE k.session_id = s.id),
    (SELECT COALESCE(MAX(revision), 0) FROM trajectory_revisions t WHERE t.session_id = s.id),
    s.odometry_sigma_t, s.odometry_sigma_r, s.odometry_sigma_s";

fn session_row(r: &Row<'_>) -> rusqlite::Result<(Session, String)> {
    let distortion: String = r.get(7)?;
    Ok((
        Session {
            id: r.get(0)?,
            name: r.get(1)?,
            map: r.get(2)?,
            intrinsics: Intrinsics {
                fx: r.get(3)?,
                fy: r.get(4)?,
                cx: r.get(5)?,
                cy: r.get(6)?,
                distortion: Vec::new(),
                width: r.get(8)?,
                height: r.get(9)?,
            },
            created_at: r.get(10)?,
            keyframe_count: r.get(11)?,
            trajectory_revision: r.get(12)?,
            odometry_noise: match (r.get(13)?, r.get(14)?, r.get(15)?) {
                (Some(translation), Some(rotation_rad), Some(log_scale)) => Some(OdometryNoise {
                    translation,
                    rotation_rad,
                    log_scale,
                }),
                _ => None,
            },
        },
        distortion,
    ))
}

fn finish_session((mut s, distortion): (Session, String)) -> Result<Session> {
    s.intrinsics.distortion = serde_json::from_str(&distortion).map_err(storage)?;
    Ok(s)
}

pub fn session(c: &Connection, id: &str) -> Result<Option<Session>> {
    let row = c
        .query_row(
            &format!("SELECT {SESSION_COLUMNS} FROM sessions s WHERE s.id = ?1"),
            [id],
            session_row,
        )
        .optional()?;
    row.map(finish_session).transpose()
}

pub fn sessions(c: &Connection, map: Option<&str>) -> Result<Vec<Session>> {
    let mut stmt = c.prepare(&format!(
        "SELECT {SESSION_COLUMNS} FROM sessions s WHERE (?1 IS NULL OR s.map = ?1) ORDER BY s.created_at, s.id"
    ))?;
    let rows = stmt.query_map([map], session_row)?;
    rows.map(|r| finish_session(r?)).collect()
}

fn sparse_to_bytes(points: &[DepthPoint]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * 12);
    for p in points {
        for v in [p.u, p.v, p.inverse_depth] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

fn sparse_from_bytes(b: &[u8]) -> Result<Vec<DepthPoint>> {
    if !b.len().is_multiple_of(12) {
        return Err(Error::Storage(format!(
            "sparse depth blob of {} bytes is not a multiple of 12",
            b.len()
        )));
    }
    Ok(b.chunks_exact(12)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
            DepthPoint {
                u: f(0),
                v: f(4),
                inverse_depth: f(8),
            }
        })
        .collect())
}

pub fn insert_keyframe(tx: &Transaction<'_>, kf: &StoredKeyframe) -> rusqlite::Result<()> {
    let [x, y, z, qx, qy, qz, qw] = kf.world_from_camera.to_array();
    let (depth_blob, depth_points, depth_scale): (Option<Vec<u8>>, u32, Option<f64>) =
        match &kf.depth {
            Depth::None => (None, 0, None),
            Depth::Sparse(p) => (Some(sparse_to_bytes(p)), p.len() as u32, None),
            Depth::Image { png, scale } => (Some(png.clone()), 0, Some(*scale)),
        };
    tx.execute(
        "INSERT INTO keyframes(session_id, keyframe_id, timestamp, tx, ty, tz, qx, qy, qz, qw, image_format, image,
                               depth_kind, depth, depth_points, depth_scale, content_hash, received_at)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18)",
        params![
            kf.session_id,
            kf.keyframe_id as i64,
            kf.timestamp,
            x,
            y,
            z,
            qx,
            qy,
            qz,
            qw,
            kf.image_format.as_str(),
            kf.image,
            kf.depth.kind(),
            depth_blob,
            depth_points,
            depth_scale,
            kf.content_hash,
            kf.received_at
        ],
    )?;
    tx.execute(
        "INSERT INTO client_poses(session_id, keyframe_id, tx, ty, tz, qx, qy, qz, qw, updated_at, applied_revision)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
        params![
            kf.session_id,
            kf.keyframe_id as i64,
            x,
            y,
            z,
            qx,
            qy,
            qz,
            qw,
            kf.received_at,
            kf.applied_revision as i64
        ],
    )?;
    Ok(())
}

pub fn keyframes(
    c: &Connection,
    session_id: &str,
    after: Option<u64>,
    limit: u32,
) -> Result<Vec<KeyframeInfo>> {
    let mut stmt = c.prepare(
        "SELECT k.keyframe_id, k.timestamp, p.tx, p.ty, p.tz, p.qx, p.qy, p.qz, p.qw,
                k.tx, k.ty, k.tz, k.qx, k.qy, k.qz, k.qw,
                k.image_format, LENGTH(k.image), k.depth_kind, k.depth_points, k.received_at
         FROM keyframes k JOIN client_poses p USING (session_id, keyframe_id)
         WHERE k.session_id = ?1 AND (?2 IS NULL OR k.keyframe_id > ?2)
         ORDER BY k.keyframe_id LIMIT ?3",
    )?;
    let rows = stmt.query_map(params![session_id, after.map(|a| a as i64), limit], |r| {
        let format: String = r.get(16)?;
        Ok((
            KeyframeInfo {
                keyframe_id: r.get::<_, i64>(0)? as u64,
                timestamp: r.get(1)?,
                world_from_camera: pose_at(r, 2)?,
                original_world_from_camera: pose_at(r, 9)?,
                image_format: ImageFormat::Jpeg,
                image_bytes: r.get(17)?,
                depth_kind: r.get(18)?,
                depth_points: r.get(19)?,
                received_at: r.get(20)?,
            },
            format,
        ))
    })?;
    rows.map(|r| {
        let (mut info, format) = r?;
        info.image_format = ImageFormat::parse(&format).ok_or_else(|| {
            Error::Storage(format!("unknown image format `{format}` in the store"))
        })?;
        Ok(info)
    })
    .collect()
}

pub fn keyframe_image(
    c: &Connection,
    session_id: &str,
    keyframe_id: u64,
) -> Result<Option<(ImageFormat, Vec<u8>)>> {
    let row: Option<(String, Vec<u8>)> = c
        .query_row(
            "SELECT image_format, image FROM keyframes WHERE session_id = ?1 AND keyframe_id = ?2",
            params![session_id, keyframe_id as i64],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .optional()?;
    row.map(|(f, data)| {
        let format = ImageFormat::parse(&f)
            .ok_or_else(|| Error::Storage(format!("unknown image format `{f}`")))?;
        Ok((format, data))
    })
    .transpose()
}

pub fn keyframe_depth(c: &Connection, session_id: &str, keyframe_id: u64) -> Result<Option<Depth>> {
    let row: Option<(DepthKind, Option<Vec<u8>>, Option<f64>)> = c
        .query_row(
            "SELECT depth_kind, depth, depth_scale FROM keyframes WHERE session_id = ?1 AND keyframe_id = ?2",
            params![session_id, keyframe_id as i64],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
        )
        .optional()?;
    row.map(|(kind, blob, scale)| match (kind, blob, scale) {
        (DepthKind::None, _, _) => Ok(Depth::None),
        (DepthKind::Sparse, Some(b), _) => Ok(Depth::Sparse(sparse_from_bytes(&b)?)),
        (DepthKind::Image, Some(png), Some(scale)) => Ok(Depth::Image { png, scale }),
        (k, _, _) => Err(Error::Storage(format!(
            "inconsistent depth of kind `{k}` in the store"
        ))),
    })
    .transpose()
}

pub fn trajectory(c: &Connection, session_id: &str) -> Result<Trajectory> {
    let revision: i64 = c.query_row(
        "SELECT COALESCE(MAX(revision), 0) FROM trajectory_revisions WHERE session_id = ?1",
        [session_id],
        |r| r.get(0),
    )?;
    // For each keyframe: the optimised pose of the newest revision that holds it, else the client pose.
    let mut stmt = c.prepare(
        "SELECT k.keyframe_id, k.timestamp,
                COALESCE(o.tx, p.tx), COALESCE(o.ty, p.ty), COALESCE(o.tz, p.tz),
                COALESCE(o.qx, p.qx), COALESCE(o.qy, p.qy), COALESCE(o.qz, p.qz), COALESCE(o.qw, p.qw),
                COALESCE(o.scale, 1.0)
         FROM keyframes k
         JOIN client_poses p USING (session_id, keyframe_id)
         LEFT JOIN optimised_poses o ON o.session_id = k.session_id AND o.keyframe_id = k.keyframe_id
              AND o.revision = (SELECT MAX(o2.revision) FROM optimised_poses o2
                                WHERE o2.session_id = k.session_id AND o2.keyframe_id = k.keyframe_id)
         WHERE k.session_id = ?1 ORDER BY k.keyframe_id",
    )?;
    let poses = stmt
        .query_map([session_id], |r| {
            Ok(KeyframePose {
                keyframe_id: r.get::<_, i64>(0)? as u64,
                timestamp: r.get(1)?,
                world_from_camera: pose_at(r, 2)?,
                scale: r.get(9)?,
            })
        })?
        .collect::<rusqlite::Result<Vec<_>>>()?;
    Ok(Trajectory {
        session_id: session_id.to_string(),
        revision: revision as u64,
        poses,
    })
}

pub fn loops(c: &Connection, session_id: &str) -> Result<Vec<LoopRecord>> {
    let mut stmt = c.prepare(
        "SELECT id, session_id, query_keyframe_id, match_session_id, match_keyframe_id,
                tx, ty, tz, qx, qy, qz, qw, scale, inliers, similarity, status, reason,
                depth_lifted
         FROM loops WHERE session_id = ?1 OR match_session_id = ?1 ORDER BY id",
    )?;
    let rows = stmt.query_map([session_id], |r| {
        let scale: Option<f64> = r.get(12)?;
        let match_from_query = match scale {
            Some(scale) => Some(Sim3Pose {
                pose: pose_at(r, 5)?,
                scale,
            }),
            None => None,
        };
        Ok(LoopRecord {
            id: r.get::<_, i64>(0)? as u64,
            session_id: r.get(1)?,
            query_keyframe_id: r.get::<_, i64>(2)? as u64,
            match_session_id: r.get(3)?,
            match_keyframe_id: r.get::<_, i64>(4)? as u64,
            match_from_query,
            inliers: r.get(13)?,
            similarity: r.get(14)?,
            status: r.get(15)?,
            reason: r.get(16)?,
            depth_lifted: r.get(17)?,
        })
    })?;
    Ok(rows.collect::<rusqlite::Result<Vec<_>>>()?)
}

/// Columns of `session_alignments` (aliased `a`) that [`alignment_row`] reads.
pub(super) const ALIGNMENT_COLUMNS: &str =
    "a.session_id, a.reference_session_id, a.tx, a.ty, a.tz, a.qx, a.qy, a.qz, a.qw, a.scale";

/// An alignment from a row of [`ALIGNMENT_COLUMNS`].
pub(super) fn alignment_row(r: &Row<'_>) -> rusqlite::Result<crate::domain::Alignment> {
    Ok(crate::domain::Alignment {
        session_id: r.get(0)?,
        reference_session_id: r.get(1)?,
        map_from_session: crate::domain::Sim3Pose {
            pose: pose_at(r, 2)?,
            scale: r.get(9)?,
        },
    })
}

/// The stored alignment of session `id`, if any.
pub fn alignment(c: &Connection, id: &str) -> Result<Option<crate::domain::Alignment>> {
    Ok(c.query_row(
        &format!("SELECT {ALIGNMENT_COLUMNS} FROM session_alignments a WHERE a.session_id = ?1"),
        [id],
        alignment_row,
    )
    .optional()?)
}

/// The map of session `id`, or `None` when there is no such session.
pub(super) fn session_map(c: &Connection, id: &str) -> rusqlite::Result<Option<String>> {
    c.query_row("SELECT map FROM sessions WHERE id = ?1", [id], |r| r.get(0))
        .optional()
}
