//! The REST contract: every JSON body the HTTP API reads or writes, as its own types, converted
//! from the domain's. Renaming a domain field cannot change these; `openapi.json` documents them
//! and `tests/it/http_api.rs` checks real responses against its schemas.

use serde::{Deserialize, Serialize};

use crate::domain;

/// `Pose`: `a_from_b`, translation and quaternion `[qx, qy, qz, qw]`.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Pose {
    pub translation: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

impl From<&domain::Pose> for Pose {
    fn from(p: &domain::Pose) -> Self {
        Self {
            translation: p.translation,
            rotation_xyzw: p.rotation_xyzw,
        }
    }
}

impl From<Pose> for domain::Pose {
    fn from(p: Pose) -> Self {
        Self {
            translation: p.translation,
            rotation_xyzw: p.rotation_xyzw,
        }
    }
}

/// `Sim3`: a pose and a scale.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Sim3 {
    pub pose: Pose,
    pub scale: f64,
}

impl From<&domain::Sim3Pose> for Sim3 {
    fn from(s: &domain::Sim3Pose) -> Self {
        Self {
            pose: (&s.pose).into(),
            scale: s.scale,
        }
    }
}

/// `Intrinsics`: pinhole in pixels, OpenCV distortion, image size.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Vec<f64>,
    pub width: u32,
    pub height: u32,
}

impl From<&domain::Intrinsics> for Intrinsics {
    fn from(k: &domain::Intrinsics) -> Self {
        Self {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            distortion: k.distortion.clone(),
            width: k.width,
            height: k.height,
        }
    }
}

impl From<Intrinsics> for domain::Intrinsics {
    fn from(k: Intrinsics) -> Self {
        Self {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            distortion: k.distortion,
            width: k.width,
            height: k.height,
        }
    }
}

/// `OdometryNoise`: σ per keyframe step.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OdometryNoise {
    pub translation: f64,
    pub rotation_rad: f64,
    pub log_scale: f64,
}

impl From<&domain::OdometryNoise> for OdometryNoise {
    fn from(n: &domain::OdometryNoise) -> Self {
        Self {
            translation: n.translation,
            rotation_rad: n.rotation_rad,
            log_scale: n.log_scale,
        }
    }
}

impl From<OdometryNoise> for domain::OdometryNoise {
    fn from(n: OdometryNoise) -> Self {
        Self {
            translation: n.translation,
            rotation_rad: n.rotation_rad,
            log_scale: n.log_scale,
        }
    }
}

/// `Session`.
#[derive(Debug, Clone, Serialize)]
pub struct Session {
    pub id: String,
    pub name: String,
    pub map: String,
    pub intrinsics: Intrinsics,
    pub created_at: f64,
    pub keyframe_count: u64,
    pub trajectory_revision: u64,
    pub odometry_noise: Option<OdometryNoise>,
}

impl From<&domain::Session> for Session {
    fn from(s: &domain::Session) -> Self {
        Self {
            id: s.id.clone(),
            name: s.name.clone(),
            map: s.map.clone(),
            intrinsics: (&s.intrinsics).into(),
            created_at: s.created_at,
            keyframe_count: s.keyframe_count,
            trajectory_revision: s.trajectory_revision,
            odometry_noise: s.odometry_noise.as_ref().map(Into::into),
        }
    }
}

/// `GET /v1/sessions`.
#[derive(Debug, Serialize)]
pub struct SessionList {
    pub sessions: Vec<Session>,
}

/// `DELETE /v1/sessions/{id}`.
#[derive(Debug, Serialize)]
pub struct Deleted {
    pub deleted_keyframes: u64,
}

/// `KeyframeInfo`.
#[derive(Debug, Clone, Serialize)]
pub struct KeyframeInfo {
    pub keyframe_id: u64,
    pub timestamp: f64,
    pub world_from_camera: Pose,
    pub original_world_from_camera: Pose,
    pub image_format: &'static str,
    pub image_bytes: u64,
    pub depth_kind: &'static str,
    pub depth_points: u32,
    pub received_at: f64,
}

impl From<&domain::KeyframeInfo> for KeyframeInfo {
    fn from(k: &domain::KeyframeInfo) -> Self {
        Self {
            keyframe_id: k.keyframe_id,
            timestamp: k.timestamp,
            world_from_camera: (&k.world_from_camera).into(),
            original_world_from_camera: (&k.original_world_from_camera).into(),
            image_format: k.image_format.as_str(),
            image_bytes: k.image_bytes,
            depth_kind: k.depth_kind.as_str(),
            depth_points: k.depth_points,
            received_at: k.received_at,
        }
    }
}

/// `GET /v1/sessions/{id}/keyframes`.
#[derive(Debug, Serialize)]
pub struct KeyframeList {
    pub session_id: String,
    pub keyframes: Vec<KeyframeInfo>,
}

/// `POST /v1/sessions/{id}/keyframes`.
#[derive(Debug, Serialize)]
pub struct KeyframeAck {
    pub session_id: String,
    pub keyframe_id: u64,
    pub duplicate: bool,
}

/// `KeyframePose`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct KeyframePose {
    pub keyframe_id: u64,
    pub timestamp: f64,
    pub world_from_camera: Pose,
    pub scale: f64,
}

/// `Trajectory`.
#[derive(Debug, Serialize)]
pub struct Trajectory {
    pub session_id: String,
    pub revision: u64,
    pub poses: Vec<KeyframePose>,
}

impl From<&domain::Trajectory> for Trajectory {
    fn from(t: &domain::Trajectory) -> Self {
        Self {
            session_id: t.session_id.clone(),
            revision: t.revision,
            poses: t
                .poses
                .iter()
                .map(|p| KeyframePose {
                    keyframe_id: p.keyframe_id,
                    timestamp: p.timestamp,
                    world_from_camera: (&p.world_from_camera).into(),
                    scale: p.scale,
                })
                .collect(),
        }
    }
}

/// `Loop`.
#[derive(Debug, Serialize)]
pub struct Loop {
    pub id: u64,
    pub session_id: String,
    pub query_keyframe_id: u64,
    pub match_session_id: String,
    pub match_keyframe_id: u64,
    pub match_from_query: Option<Sim3>,
    pub inliers: u32,
    pub similarity: f64,
    pub status: &'static str,
    pub reason: String,
    pub depth_lifted: bool,
}

impl From<&domain::LoopRecord> for Loop {
    fn from(l: &domain::LoopRecord) -> Self {
        Self {
            id: l.id,
            session_id: l.session_id.clone(),
            query_keyframe_id: l.query_keyframe_id,
            match_session_id: l.match_session_id.clone(),
            match_keyframe_id: l.match_keyframe_id,
            match_from_query: l.match_from_query.as_ref().map(Into::into),
            inliers: l.inliers,
            similarity: l.similarity,
            status: l.status.as_str(),
            reason: l.reason.clone(),
            depth_lifted: l.depth_lifted,
        }
    }
}

/// `GET /v1/sessions/{id}/loops`.
#[derive(Debug, Serialize)]
pub struct LoopList {
    pub session_id: String,
    pub loops: Vec<Loop>,
}

/// One change of the threshold.
#[derive(Debug, Serialize)]
pub struct ThresholdChange {
    pub keyframe_id: u64,
    pub value: f64,
    pub reason: &'static str,
}

/// `ThresholdState`: the loop threshold of a session.
#[derive(Debug, Serialize)]
pub struct ThresholdState {
    pub session_id: String,
    pub backend: String,
    pub mode: &'static str,
    pub ready: bool,
    pub value: Option<f64>,
    pub bootstrap_count: usize,
    pub collected: Vec<f64>,
    pub recent: Vec<f64>,
    pub history: Vec<ThresholdChange>,
}

impl ThresholdState {
    /// The threshold `t` of session `session_id`.
    pub fn new(session_id: &str, t: &domain::ThresholdReport) -> Self {
        Self {
            session_id: session_id.to_string(),
            backend: t.backend.clone(),
            mode: t.mode.as_str(),
            ready: t.value.is_some(),
            value: t.value,
            bootstrap_count: t.bootstrap_count,
            collected: t.collected.clone(),
            recent: t.recent.clone(),
            history: t
                .history
                .iter()
                .map(|c| ThresholdChange {
                    keyframe_id: c.keyframe_id,
                    value: c.value,
                    reason: c.reason.as_str(),
                })
                .collect(),
        }
    }
}

/// `PipelineStatus`.
#[derive(Debug, Serialize)]
pub struct PipelineStatus {
    pub session_id: String,
    pub keyframes: u64,
    pub described: u64,
    pub queried: u64,
    pub verifications: u64,
    pub loops_accepted: u64,
    pub revision: u64,
    pub idle: bool,
    pub backend: String,
    pub descriptor_model: String,
    pub descriptor_dim: u32,
}

impl From<&domain::PipelineStatus> for PipelineStatus {
    fn from(s: &domain::PipelineStatus) -> Self {
        Self {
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
}

/// One session of a `Map`.
#[derive(Debug, Serialize)]
pub struct MapSession {
    pub session_id: String,
    pub name: String,
    pub aligned: bool,
    pub map_from_session: Option<Sim3>,
    pub reference_session_id: String,
    pub keyframes: u64,
}

/// `MapSummary`.
#[derive(Debug, Serialize)]
pub struct MapSummary {
    pub name: String,
    pub created_at: f64,
    pub metadata: domain::MapMetadata,
    pub sessions: u64,
    pub keyframes: u64,
    pub loops: u64,
    pub stored_bytes: u64,
}

impl From<&domain::MapSummary> for MapSummary {
    fn from(m: &domain::MapSummary) -> Self {
        Self {
            name: m.name.clone(),
            created_at: m.created_at,
            metadata: m.metadata.clone(),
            sessions: m.sessions,
            keyframes: m.keyframes,
            loops: m.loops,
            stored_bytes: m.stored_bytes,
        }
    }
}

/// `GET /v1/maps`.
#[derive(Debug, Serialize)]
pub struct MapList {
    pub maps: Vec<MapSummary>,
}

/// `POST /v1/maps`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateMap {
    pub name: String,
    #[serde(default)]
    pub metadata: domain::MapMetadata,
}

/// `PATCH /v1/maps/{id}`: each field may be left out, but not given as `null`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UpdateMap {
    #[serde(default, deserialize_with = "present")]
    pub name: Option<String>,
    #[serde(default, deserialize_with = "present")]
    pub metadata: Option<domain::MapMetadata>,
}

/// An optional field that, when present, holds a `T` (a JSON `null` is refused).
fn present<'de, D: serde::Deserializer<'de>, T: Deserialize<'de>>(
    d: D,
) -> Result<Option<T>, D::Error> {
    T::deserialize(d).map(Some)
}

/// `DELETE /v1/maps/{id}`.
#[derive(Debug, Serialize)]
pub struct MapDeleted {
    pub deleted_sessions: u64,
    pub deleted_keyframes: u64,
}

/// `POST /v1/maps/{id}/merge`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MergeMaps {
    pub from: String,
}

/// `POST /v1/sessions/{id}/move`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MoveSession {
    pub map: String,
}

/// The answer of `POST /v1/sessions/{id}/move`.
#[derive(Debug, Serialize)]
pub struct SessionMoved {
    pub from_map: String,
    pub to_map: String,
    pub loops_removed: u64,
}

/// `Map`.
#[derive(Debug, Serialize)]
pub struct Map {
    pub map: String,
    pub summary: MapSummary,
    pub sessions: Vec<MapSession>,
    pub inter_session_loops: u64,
    pub inter_session_places: u64,
}

impl From<&domain::MapInfo> for Map {
    fn from(m: &domain::MapInfo) -> Self {
        Self {
            map: m.map.clone(),
            summary: (&m.summary).into(),
            sessions: m
                .sessions
                .iter()
                .map(|s| MapSession {
                    session_id: s.session_id.clone(),
                    name: s.name.clone(),
                    aligned: s.aligned,
                    map_from_session: s.map_from_session.as_ref().map(Into::into),
                    reference_session_id: s.reference_session_id.clone(),
                    keyframes: s.keyframes,
                })
                .collect(),
            inter_session_loops: m.inter_session_loops,
            inter_session_places: m.inter_session_places,
        }
    }
}

/// `PlaceHit`.
#[derive(Debug, Serialize)]
pub struct PlaceHit {
    pub session_id: String,
    pub keyframe_id: u64,
    pub score: f64,
    pub verified: bool,
    pub same_place: bool,
    pub keyframe_from_query: Option<Sim3>,
    pub map_from_camera: Option<Sim3>,
    pub map_frame_session_id: String,
    pub inliers: u32,
    pub reason: String,
}

impl From<&domain::PlaceHit> for PlaceHit {
    fn from(h: &domain::PlaceHit) -> Self {
        Self {
            session_id: h.session_id.clone(),
            keyframe_id: h.keyframe_id,
            score: h.score,
            verified: h.verified,
            same_place: h.same_place,
            keyframe_from_query: h.keyframe_from_query.as_ref().map(Into::into),
            map_from_camera: h.map_from_camera.as_ref().map(Into::into),
            map_frame_session_id: h.map_frame_session_id.clone(),
            inliers: h.inliers,
            reason: h.reason.clone(),
        }
    }
}

/// `POST /v1/query`.
#[derive(Debug, Serialize)]
pub struct PlaceHits {
    pub hits: Vec<PlaceHit>,
}

/// `POST /v1/sessions`.
#[derive(Debug, Deserialize)]
pub struct CreateSession {
    pub name: String,
    pub intrinsics: Intrinsics,
    #[serde(default)]
    pub map: Option<String>,
    #[serde(default)]
    pub odometry_noise: Option<OdometryNoise>,
    #[serde(default)]
    pub map_from_session: Option<Sim3>,
    #[serde(default)]
    pub reference_session_id: Option<String>,
}

/// One sparse depth sample of a request.
#[derive(Debug, Clone, Copy, Deserialize)]
pub struct DepthPoint {
    pub u: f32,
    pub v: f32,
    pub inverse_depth: f32,
}

impl From<DepthPoint> for domain::DepthPoint {
    fn from(p: DepthPoint) -> Self {
        Self {
            u: p.u,
            v: p.v,
            inverse_depth: p.inverse_depth,
        }
    }
}

/// `POST /v1/sessions/{id}/keyframes`.
#[derive(Debug, Deserialize)]
pub struct AddKeyframe {
    pub keyframe_id: u64,
    pub timestamp: f64,
    /// The encoded JPEG or PNG, base64 (standard alphabet).
    pub image_base64: String,
    pub world_from_camera: Pose,
    #[serde(default)]
    pub sparse_depth: Option<Vec<DepthPoint>>,
    /// Trajectory revision the client had applied to the pose (0: none).
    #[serde(default)]
    pub applied_revision: u64,
}

/// `POST /v1/query`.
#[derive(Debug, Deserialize)]
pub struct QueryPlace {
    pub map: String,
    pub image_base64: String,
    pub intrinsics: Option<Intrinsics>,
    #[serde(default)]
    pub top_k: usize,
    #[serde(default)]
    pub verify: bool,
    #[serde(default)]
    pub sparse_depth: Vec<DepthPoint>,
}

/// `Token`: a stored token, never with its secret.
#[derive(Debug, Serialize)]
pub struct Token {
    pub id: String,
    pub name: String,
    pub role: crate::auth::Role,
    pub maps: Vec<String>,
    pub created_at: f64,
    pub expires_at: Option<f64>,
    pub revoked_at: Option<f64>,
}

impl From<&crate::auth::TokenRecord> for Token {
    fn from(t: &crate::auth::TokenRecord) -> Self {
        Self {
            id: t.id.clone(),
            name: t.name.clone(),
            role: t.role,
            maps: t.maps.clone(),
            created_at: t.created_at,
            expires_at: t.expires_at,
            revoked_at: t.revoked_at,
        }
    }
}

/// `TokenList`.
#[derive(Debug, Serialize)]
pub struct TokenList {
    pub tokens: Vec<Token>,
}

/// `CreatedToken`: the record and the bearer string, shown only here.
#[derive(Debug, Serialize)]
pub struct CreatedToken {
    pub token: Token,
    pub bearer: String,
}

/// `CreateToken`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreateToken {
    pub name: String,
    pub role: crate::auth::Role,
    #[serde(default)]
    pub maps: Vec<String>,
    /// Lifetime, seconds (absent or null: never expires).
    #[serde(default)]
    pub expires_in_secs: Option<f64>,
}
