//! Domain types that the service layer takes and returns; wire types are converted to these at the
//! API edge.
//!
//! Conventions: poses are `world_from_camera` (camera coordinates into world coordinates),
//! translations in metres or the session's odometry units, quaternions stored `[qx, qy, qz, qw]`.

mod loops;
mod names;
mod pose;

use serde::{Deserialize, Serialize};

pub use loops::{Alignment, LoopRecord, LoopStatus, ThresholdReport};
pub use names::UnknownName;
pub(crate) use names::named_set;
pub use pose::{Pose, Sim3Pose};

/// Pinhole intrinsics in pixels with optional OpenCV distortion `k1 k2 p1 p2 [k3]` and the image
/// size: the one camera model of loopd ([`loopd_geometry::Camera`]).
pub use loopd_geometry::Camera as Intrinsics;

/// A request to create a session.
#[derive(Debug, Clone)]
pub struct NewSession {
    /// Human-readable name.
    pub name: String,
    /// Camera of every keyframe.
    pub intrinsics: Intrinsics,
    /// Map to join; `None` creates a map named after the session id.
    pub map: Option<String>,
    /// The client's odometry noise; `None`: the server's `odometry_sigma`.
    pub odometry_noise: Option<OdometryNoise>,
    /// An initial alignment to the map (relocalisation); `None`: aligned by its first
    /// inter-session loop.
    pub anchor: Option<SessionAnchor>,
}

/// Where a new session starts in its map: `map_from_session` into the world frame of
/// `reference_session_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionAnchor {
    /// A session of the same map.
    pub reference_session_id: String,
    /// Maps the new session's world coordinates into the reference's.
    pub map_from_session: Sim3Pose,
}

/// Standard deviations of a client's odometry between consecutive keyframes, which weight its
/// edges in the pose graph against the loops.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OdometryNoise {
    /// Translation σ of one step, in units of the session's median keyframe step.
    pub translation: f64,
    /// Rotation σ of one step, radians.
    pub rotation_rad: f64,
    /// σ of one step's change of log-scale.
    pub log_scale: f64,
}

impl OdometryNoise {
    /// `[translation, rotation, log-scale]`, the order of `pipeline.optimisation.odometry_sigma`.
    pub fn sigma(&self) -> [f64; 3] {
        [self.translation, self.rotation_rad, self.log_scale]
    }
}

/// A stored session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Session {
    /// Server-assigned id.
    pub id: String,
    /// Name given at creation.
    pub name: String,
    /// The map it belongs to.
    pub map: String,
    /// Camera of every keyframe.
    pub intrinsics: Intrinsics,
    /// Creation time, seconds since the Unix epoch.
    pub created_at: f64,
    /// Number of keyframes stored.
    pub keyframe_count: u64,
    /// Latest trajectory revision (0: client poses only).
    pub trajectory_revision: u64,
    /// The odometry noise the client declared (`None`: the server's default applies).
    #[serde(default)]
    pub odometry_noise: Option<OdometryNoise>,
}

impl Session {
    /// A session as created: no keyframes, revision 0.
    pub fn new(id: &str, name: &str, map: &str, intrinsics: Intrinsics, created_at: f64) -> Self {
        Session {
            id: id.to_string(),
            name: name.to_string(),
            map: map.to_string(),
            intrinsics,
            created_at,
            keyframe_count: 0,
            trajectory_revision: 0,
            odometry_noise: None,
        }
    }
}

/// One sparse depth sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthPoint {
    /// Column, pixels.
    pub u: f32,
    /// Row, pixels.
    pub v: f32,
    /// Inverse depth, 1/metres (or 1/odometry units).
    pub inverse_depth: f32,
}

/// Depth sent with a keyframe.
#[derive(Debug, Clone, PartialEq)]
pub enum Depth {
    /// No depth.
    None,
    /// Sparse points from the client's odometry.
    Sparse(Vec<DepthPoint>),
    /// A 16-bit PNG; `depth_m = value / scale`.
    Image {
        /// The encoded PNG.
        png: Vec<u8>,
        /// Units per metre.
        scale: f64,
    },
}

impl Depth {
    /// What kind of depth it is.
    pub fn kind(&self) -> DepthKind {
        match self {
            Depth::None => DepthKind::None,
            Depth::Sparse(_) => DepthKind::Sparse,
            Depth::Image { .. } => DepthKind::Image,
        }
    }
}

/// The kind of a keyframe's depth, as stored and served.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthKind {
    /// No depth.
    None,
    /// Sparse points.
    Sparse,
    /// A depth image.
    Image,
}

named_set!(DepthKind, "depth kind", {
    None => "none",
    Sparse => "sparse",
    Image => "image",
});

/// Image container formats accepted for keyframes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageFormat {
    /// JPEG.
    Jpeg,
    /// PNG.
    Png,
}

impl ImageFormat {
    /// `jpeg` or `png`.
    pub fn as_str(&self) -> &'static str {
        match self {
            ImageFormat::Jpeg => "jpeg",
            ImageFormat::Png => "png",
        }
    }

    /// Parses [`ImageFormat::as_str`].
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "jpeg" => Some(ImageFormat::Jpeg),
            "png" => Some(ImageFormat::Png),
            _ => None,
        }
    }

    /// The HTTP content type.
    pub fn mime(&self) -> &'static str {
        match self {
            ImageFormat::Jpeg => "image/jpeg",
            ImageFormat::Png => "image/png",
        }
    }
}

/// A keyframe as received (before validation).
#[derive(Debug, Clone)]
pub struct KeyframeInput {
    /// Session id.
    pub session_id: String,
    /// The client's id, unique in the session.
    pub keyframe_id: u64,
    /// Capture time, seconds.
    pub timestamp: f64,
    /// Encoded image bytes (JPEG or PNG).
    pub image: Vec<u8>,
    /// Odometry pose, world_from_camera.
    pub world_from_camera: Pose,
    /// Optional depth.
    pub depth: Depth,
    /// Trajectory revision the client had applied when it computed the pose (0: none).
    pub applied_revision: u64,
}

/// What is stored about a keyframe, without its image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyframeInfo {
    /// The client's id.
    pub keyframe_id: u64,
    /// Capture time, seconds.
    pub timestamp: f64,
    /// The client's latest pose, world_from_camera.
    pub world_from_camera: Pose,
    /// The pose as first sent.
    pub original_world_from_camera: Pose,
    /// Image encoding.
    pub image_format: ImageFormat,
    /// Encoded image size, bytes.
    pub image_bytes: u64,
    /// The kind of depth sent with it.
    pub depth_kind: DepthKind,
    /// Number of sparse depth points.
    pub depth_points: u32,
    /// Storage time, seconds since the Unix epoch.
    pub received_at: f64,
}

/// An acknowledgement: the keyframe or pose update is durable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Ack {
    /// The keyframe.
    pub keyframe_id: u64,
    /// An identical resend of a stored keyframe.
    pub duplicate: bool,
}

/// A new odometry pose for a stored keyframe (`PoseUpdate`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClientPoseUpdate {
    /// The keyframe.
    pub keyframe_id: u64,
    /// The new client pose, `world_from_camera`.
    pub world_from_camera: Pose,
    /// The revision the client had applied when it computed the pose (0: none).
    pub applied_revision: u64,
    /// The scale the client has applied to the keyframe's depths since it first sent it (1: none);
    /// see [`crate::loops::graph`].
    pub scale: f64,
}

/// The pose of one keyframe in a trajectory revision.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KeyframePose {
    /// The client's id.
    pub keyframe_id: u64,
    /// Capture time, seconds.
    pub timestamp: f64,
    /// Camera pose, world_from_camera.
    pub world_from_camera: Pose,
    /// Sim(3) scale after optimisation (1 when never optimised).
    pub scale: f64,
}

/// The latest poses of a session's keyframes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// The session.
    pub session_id: String,
    /// 0 = client poses; n = after the n-th optimisation.
    pub revision: u64,
    /// Poses in keyframe-id order.
    pub poses: Vec<KeyframePose>,
}

impl Trajectory {
    /// The trajectory as TUM text: `timestamp tx ty tz qx qy qz qw` per line.
    pub fn to_tum(&self) -> String {
        let mut out = String::with_capacity(self.poses.len() * 96);
        out.push_str(&format!(
            "# loopd session {} revision {}: timestamp tx ty tz qx qy qz qw (world_from_camera)\n",
            self.session_id, self.revision
        ));
        for p in &self.poses {
            let v = p.world_from_camera.to_array();
            out.push_str(&format!(
                "{:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}\n",
                p.timestamp, v[0], v[1], v[2], v[3], v[4], v[5], v[6]
            ));
        }
        out
    }
}

/// An event for the streams attached to a session.
#[derive(Debug, Clone)]
pub enum Event {
    /// A loop was accepted.
    LoopClosed(LoopRecord),
    /// A new trajectory revision.
    TrajectoryUpdated(Trajectory),
}

/// A place query (relocalisation) against a map.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaceQuery {
    /// The map.
    pub map: String,
    /// Encoded JPEG or PNG.
    pub image: Vec<u8>,
    /// Intrinsics of the image (needed for verification).
    pub intrinsics: Option<Intrinsics>,
    /// Hits to return.
    pub top_k: usize,
    /// Verify the hits geometrically.
    pub verify: bool,
    /// Sparse inverse depths of the query image (for verification).
    pub depth: Vec<DepthPoint>,
}

/// One keyframe found by a place query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlaceHit {
    /// Its session.
    pub session_id: String,
    /// The keyframe.
    pub keyframe_id: u64,
    /// Descriptor similarity.
    pub score: f64,
    /// Geometric verification ran and accepted it.
    pub verified: bool,
    /// No metric transform, but the two-view check found the same place.
    pub same_place: bool,
    /// keyframe_from_query when verified.
    pub keyframe_from_query: Option<Sim3Pose>,
    /// Relocalisation: the query camera's pose in the map frame, `map_from_camera` =
    /// map_from_session ∘ world_from_keyframe (latest revision) ∘ keyframe_from_query, when
    /// verified with a metric transform. Metric where the map is (depth-lifted sessions).
    pub map_from_camera: Option<Sim3Pose>,
    /// The session whose world frame `map_from_camera` is in: the reference session of the
    /// hit's aligned component (the hit's own session when it is not aligned to any other).
    pub map_frame_session_id: String,
    /// RANSAC inliers.
    pub inliers: u32,
    /// Why verification refused it.
    pub reason: String,
}

/// Progress of the pipeline on one session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PipelineStatus {
    /// The session.
    pub session_id: String,
    /// Keyframes stored.
    pub keyframes: u64,
    /// Described.
    pub described: u64,
    /// Queried.
    pub queried: u64,
    /// Verifications run.
    pub verifications: u64,
    /// Loops accepted.
    pub loops_accepted: u64,
    /// Latest revision.
    pub revision: u64,
    /// Nothing queued or running.
    pub idle: bool,
    /// Backend in use.
    pub backend: String,
    /// Descriptor model id (empty when off).
    pub descriptor_model: String,
    /// Values per dense descriptor as stored (after whitening); 0 for bovw or when off.
    pub descriptor_dim: u32,
}

/// One session of a map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapSession {
    /// Session id.
    pub session_id: String,
    /// Name.
    pub name: String,
    /// Aligned by an inter-session loop (or the reference itself).
    pub aligned: bool,
    /// map_from_session.
    pub map_from_session: Option<Sim3Pose>,
    /// The session whose frame is the map frame of its component.
    pub reference_session_id: String,
    /// Keyframes stored.
    pub keyframes: u64,
}

/// Labels a map carries for people and tools (`site = "lab"`), at most
/// [`crate::validate::MAX_MAP_METADATA`] entries.
pub type MapMetadata = std::collections::BTreeMap<String, String>;

/// What a map is and how much it holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapSummary {
    /// Name (unique on the server).
    pub name: String,
    /// Creation time, seconds since the Unix epoch.
    pub created_at: f64,
    /// Labels given at creation or by an update.
    pub metadata: MapMetadata,
    /// Sessions in the map.
    pub sessions: u64,
    /// Keyframes of its sessions.
    pub keyframes: u64,
    /// Loops recorded for its sessions (every status).
    pub loops: u64,
    /// Bytes of its keyframes' images and depth, descriptors and local features as stored.
    pub stored_bytes: u64,
}

/// A new map.
#[derive(Debug, Clone, PartialEq)]
pub struct NewMap {
    /// Its name.
    pub name: String,
    /// Its labels.
    pub metadata: MapMetadata,
}

/// Changes to a map: a new name, new labels (replacing the old ones), or both.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MapUpdate {
    /// Rename to this (sessions, and tokens limited to the map, follow).
    pub name: Option<String>,
    /// Replace the labels with these.
    pub metadata: Option<MapMetadata>,
}

/// What deleting a map removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MapDeleted {
    /// Sessions deleted.
    pub sessions: u64,
    /// Keyframes deleted.
    pub keyframes: u64,
}

/// A session moved to another map.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionMoved {
    /// The map it left.
    pub from_map: String,
    /// The map it is in now.
    pub to_map: String,
    /// Loops it had with the old map's sessions (and its own), deleted: its keyframes are queried
    /// again against the new map.
    pub loops_removed: u64,
}

/// A map with its sessions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapInfo {
    /// Name.
    pub map: String,
    /// Its labels, creation time and sizes.
    pub summary: MapSummary,
    /// Sessions, oldest first.
    pub sessions: Vec<MapSession>,
    /// Accepted loops between different sessions.
    pub inter_session_loops: u64,
    /// Verified places (loop status `place`) between different sessions.
    pub inter_session_places: u64,
}
