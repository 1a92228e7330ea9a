//! Conversions between `loopd.v1` wire types and domain types. Incoming messages are converted
//! with `TryFrom`-style functions that fail with an error naming the missing or bad field.

use loopd_proto::v1 as pb;

use crate::domain::{self, Depth, DepthPoint, KeyframeInput};
use crate::error::{Error, Result};

fn required<T>(v: Option<T>, field: &str) -> Result<T> {
    v.ok_or_else(|| Error::invalid(field, "is required"))
}

/// A wire pose (field path given for errors; validated later by the service).
pub fn pose(p: Option<pb::Pose>, field: &str) -> Result<domain::Pose> {
    let p = required(p, field)?;
    Ok(domain::Pose::from_array([
        p.tx, p.ty, p.tz, p.qx, p.qy, p.qz, p.qw,
    ]))
}

/// To wire.
pub fn pose_out(p: &domain::Pose) -> pb::Pose {
    let [tx, ty, tz, qx, qy, qz, qw] = p.to_array();
    pb::Pose {
        tx,
        ty,
        tz,
        qx,
        qy,
        qz,
        qw,
    }
}

/// Wire intrinsics to domain.
pub fn intrinsics(k: Option<pb::CameraIntrinsics>) -> Result<domain::Intrinsics> {
    let k = required(k, "intrinsics")?;
    Ok(domain::Intrinsics {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        distortion: k.distortion,
        width: k.width,
        height: k.height,
    })
}

fn intrinsics_out(k: &domain::Intrinsics) -> pb::CameraIntrinsics {
    pb::CameraIntrinsics {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        distortion: k.distortion.clone(),
        width: k.width,
        height: k.height,
    }
}

/// `CreateSessionRequest` to domain.
pub fn new_session(r: pb::CreateSessionRequest) -> Result<domain::NewSession> {
    Ok(domain::NewSession {
        name: r.name,
        intrinsics: intrinsics(r.intrinsics)?,
        map: if r.map.is_empty() { None } else { Some(r.map) },
        odometry_noise: r.odometry_noise.map(|n| domain::OdometryNoise {
            translation: n.translation,
            rotation_rad: n.rotation_rad,
            log_scale: n.log_scale,
        }),
        anchor: crate::validate::session_anchor(
            match r.map_from_session {
                Some(s) => Some(domain::Sim3Pose {
                    pose: pose(s.pose, "map_from_session.pose")?,
                    scale: s.scale,
                }),
                None => None,
            },
            Some(r.reference_session_id).filter(|id| !id.is_empty()),
        )?,
    })
}

/// Session to wire.
pub fn session_out(s: &domain::Session) -> pb::Session {
    pb::Session {
        id: s.id.clone(),
        name: s.name.clone(),
        map: s.map.clone(),
        intrinsics: Some(intrinsics_out(&s.intrinsics)),
        created_at: s.created_at,
        keyframe_count: s.keyframe_count,
        trajectory_revision: s.trajectory_revision,
        odometry_noise: s.odometry_noise.map(|n| pb::OdometryNoise {
            translation: n.translation,
            rotation_rad: n.rotation_rad,
            log_scale: n.log_scale,
        }),
    }
}

/// Keyframe to domain.
pub fn keyframe(k: pb::Keyframe) -> Result<KeyframeInput> {
    if k.session_id.is_empty() {
        return Err(Error::invalid("keyframe.session_id", "is required"));
    }
    let depth = match k.depth {
        None => Depth::None,
        Some(pb::keyframe::Depth::SparseDepth(s)) => Depth::Sparse(
            s.points
                .into_iter()
                .map(|p| DepthPoint {
                    u: p.u,
                    v: p.v,
                    inverse_depth: p.inverse_depth,
                })
                .collect(),
        ),
        Some(pb::keyframe::Depth::DepthImage(d)) => Depth::Image {
            png: d.png,
            scale: d.scale,
        },
    };
    Ok(KeyframeInput {
        world_from_camera: pose(k.world_from_camera, "keyframe.world_from_camera")?,
        session_id: k.session_id,
        keyframe_id: k.keyframe_id,
        timestamp: k.timestamp,
        image: k.image,
        depth,
        applied_revision: k.applied_revision,
    })
}

/// A pose update from wire (`field` names it in errors); a scale of 0 (unset) reads as 1.
pub fn pose_update(u: pb::PoseUpdate, field: &str) -> Result<domain::ClientPoseUpdate> {
    Ok(domain::ClientPoseUpdate {
        keyframe_id: u.keyframe_id,
        world_from_camera: pose(u.world_from_camera, &format!("{field}.world_from_camera"))?,
        applied_revision: u.applied_revision,
        scale: if u.scale == 0.0 { 1.0 } else { u.scale },
    })
}

/// The poses of a batch from wire; each one's session id must be empty or the batch's.
pub fn pose_batch(b: pb::PoseBatch) -> Result<Vec<domain::ClientPoseUpdate>> {
    b.poses
        .into_iter()
        .map(|u| {
            if !u.session_id.is_empty() && u.session_id != b.session_id {
                return Err(Error::invalid(
                    "pose_batch.poses.session_id",
                    format!(
                        "is `{}` for keyframe {}, the batch's is `{}`: leave it empty",
                        u.session_id, u.keyframe_id, b.session_id
                    ),
                ));
            }
            pose_update(u, "pose_batch.poses")
        })
        .collect()
}

/// Ack to wire.
pub fn ack_out(session_id: &str, a: &domain::Ack, pose_update: bool) -> pb::Ack {
    pb::Ack {
        session_id: session_id.to_string(),
        keyframe_id: a.keyframe_id,
        duplicate: a.duplicate,
        pose_update,
        pose_batch_id: 0,
    }
}

/// Trajectory to wire.
pub fn trajectory_out(t: &domain::Trajectory) -> pb::Trajectory {
    pb::Trajectory {
        session_id: t.session_id.clone(),
        revision: t.revision,
        poses: t
            .poses
            .iter()
            .map(|p| pb::KeyframePose {
                keyframe_id: p.keyframe_id,
                timestamp: p.timestamp,
                world_from_camera: Some(pose_out(&p.world_from_camera)),
                scale: p.scale,
            })
            .collect(),
    }
}

/// Keyframe info to wire.
pub fn keyframe_info_out(k: &domain::KeyframeInfo) -> pb::KeyframeInfo {
    pb::KeyframeInfo {
        keyframe_id: k.keyframe_id,
        timestamp: k.timestamp,
        world_from_camera: Some(pose_out(&k.world_from_camera)),
        image_format: k.image_format.as_str().to_string(),
        image_bytes: k.image_bytes,
        depth_kind: k.depth_kind.as_str().to_string(),
        depth_points: k.depth_points,
        received_at: k.received_at,
    }
}

fn sim3_out(s: &domain::Sim3Pose) -> pb::Sim3 {
    pb::Sim3 {
        pose: Some(pose_out(&s.pose)),
        scale: s.scale,
    }
}

/// Loop to wire.
pub fn loop_out(l: &domain::LoopRecord) -> pb::Loop {
    pb::Loop {
        id: l.id,
        session_id: l.session_id.clone(),
        query_keyframe_id: l.query_keyframe_id,
        match_session_id: l.match_session_id.clone(),
        match_keyframe_id: l.match_keyframe_id,
        match_from_query: l.match_from_query.as_ref().map(sim3_out),
        inliers: l.inliers,
        similarity: l.similarity,
        status: l.status.as_str().to_string(),
        reason: l.reason.clone(),
        depth_lifted: l.depth_lifted,
    }
}

/// A loop event to wire.
pub fn loop_closed_out(l: &domain::LoopRecord) -> pb::LoopClosed {
    pb::LoopClosed {
        session_id: l.session_id.clone(),
        query_keyframe_id: l.query_keyframe_id,
        match_session_id: l.match_session_id.clone(),
        match_keyframe_id: l.match_keyframe_id,
        match_from_query: l.match_from_query.as_ref().map(sim3_out),
        inliers: l.inliers,
        similarity: l.similarity,
    }
}

/// Threshold state to wire.
pub fn threshold_out(session_id: &str, t: &domain::ThresholdReport) -> pb::ThresholdState {
    pb::ThresholdState {
        session_id: session_id.to_string(),
        mode: t.mode.as_str().to_string(),
        ready: t.value.is_some(),
        value: t.value.unwrap_or(0.0),
        bootstrap_count: t.bootstrap_count as u32,
        collected: t.collected.clone(),
        recent: t.recent.clone(),
        history: t
            .history
            .iter()
            .map(|c| pb::ThresholdChange {
                keyframe_id: c.keyframe_id,
                value: c.value,
                reason: c.reason.as_str().to_string(),
            })
            .collect(),
        backend: t.backend.clone(),
    }
}

/// Pipeline status to wire.
pub fn pipeline_status_out(s: &domain::PipelineStatus) -> pb::PipelineStatus {
    pb::PipelineStatus {
        session_id: s.session_id.clone(),
        keyframes: s.keyframes,
        described: s.described,
        queried: s.queried,
        verifications: s.verifications,
        loops_accepted: s.loops_accepted,
        revision: s.revision,
        idle: s.idle,
        backend: s.backend.clone(),
        descriptor_model: s.descriptor_model.clone(),
        descriptor_dim: s.descriptor_dim,
    }
}

/// Map to wire.
pub fn map_out(m: &domain::MapInfo) -> pb::Map {
    pb::Map {
        map: m.map.clone(),
        sessions: m
            .sessions
            .iter()
            .map(|s| pb::MapSession {
                session_id: s.session_id.clone(),
                name: s.name.clone(),
                aligned: s.aligned,
                map_from_session: s.map_from_session.as_ref().map(sim3_out),
                reference_session_id: s.reference_session_id.clone(),
                keyframes: s.keyframes,
            })
            .collect(),
        inter_session_loops: m.inter_session_loops,
        inter_session_places: m.inter_session_places,
        summary: Some(map_summary_out(&m.summary)),
    }
}

/// Map summary to wire.
pub fn map_summary_out(m: &domain::MapSummary) -> pb::MapSummary {
    pb::MapSummary {
        name: m.name.clone(),
        created_at: m.created_at,
        metadata: m.metadata.clone().into_iter().collect(),
        sessions: m.sessions,
        keyframes: m.keyframes,
        loops: m.loops,
        stored_bytes: m.stored_bytes,
    }
}

/// Place query from wire.
pub fn place_query(q: pb::QueryPlaceRequest) -> Result<domain::PlaceQuery> {
    if q.depth_u.len() != q.depth_v.len() || q.depth_u.len() != q.depth_inverse_depth.len() {
        return Err(Error::invalid(
            "depth_u/depth_v/depth_inverse_depth",
            format!(
                "must have the same length, got {}, {} and {}",
                q.depth_u.len(),
                q.depth_v.len(),
                q.depth_inverse_depth.len()
            ),
        ));
    }
    let intrinsics = match q.intrinsics {
        Some(k) => Some(intrinsics(Some(k))?),
        None => None,
    };
    Ok(domain::PlaceQuery {
        map: q.map,
        image: q.image,
        intrinsics,
        top_k: q.top_k as usize,
        verify: q.verify,
        depth: q
            .depth_u
            .iter()
            .zip(&q.depth_v)
            .zip(&q.depth_inverse_depth)
            .map(|((u, v), d)| DepthPoint {
                u: *u,
                v: *v,
                inverse_depth: *d,
            })
            .collect(),
    })
}

/// Place hits to wire.
pub fn place_hits_out(hits: &[domain::PlaceHit]) -> pb::QueryPlaceResponse {
    pb::QueryPlaceResponse {
        hits: hits
            .iter()
            .map(|h| pb::PlaceHit {
                session_id: h.session_id.clone(),
                keyframe_id: h.keyframe_id,
                score: h.score,
                verified: h.verified,
                same_place: h.same_place,
                keyframe_from_query: h.keyframe_from_query.as_ref().map(sim3_out),
                map_from_camera: h.map_from_camera.as_ref().map(sim3_out),
                map_frame_session_id: h.map_frame_session_id.clone(),
                inliers: h.inliers,
                reason: h.reason.clone(),
            })
            .collect(),
    }
}
