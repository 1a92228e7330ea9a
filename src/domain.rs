//! Domain types that the service layer takes and returns; wire types are converted to these at the
//! API edge.
//!
//! Conventions: poses are `world_from_camera` (camera coordinates into world coordinates),
//! translations in metres or the session's odometry units, quaternions stored `[qx, qy, qz, qw]`.

use serde::{Deserialize, Serialize};

/// A rigid-body pose `a_from_b`: `p_a = R(q) p_b + t`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Translation `[tx, ty, tz]`.
    pub translation: [f64; 3],
    /// Unit quaternion `[qx, qy, qz, qw]` (scalar last).
    pub rotation_xyzw: [f64; 4],
}

impl Pose {
    /// The identity pose.
    pub const IDENTITY: Pose = Pose {
        translation: [0.0; 3],
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };

    /// The seven numbers `tx ty tz qx qy qz qw`, as TUM writes them.
    pub fn to_array(&self) -> [f64; 7] {
        let [tx, ty, tz] = self.translation;
        let [qx, qy, qz, qw] = self.rotation_xyzw;
        [tx, ty, tz, qx, qy, qz, qw]
    }

    /// From `tx ty tz qx qy qz qw`.
    pub fn from_array(v: [f64; 7]) -> Self {
        Pose {
            translation: [v[0], v[1], v[2]],
            rotation_xyzw: [v[3], v[4], v[5], v[6]],
        }
    }
}

/// Pinhole intrinsics in pixels with optional OpenCV distortion `k1 k2 p1 p2 [k3]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// Distortion coefficients: empty, 4 or 5 values.
    pub distortion: Vec<f64>,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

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
    /// `none`, `sparse` or `image`.
    pub fn kind(&self) -> &'static str {
        match self {
            Depth::None => "none",
            Depth::Sparse(_) => "sparse",
            Depth::Image { .. } => "image",
        }
    }
}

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
    /// `none`, `sparse` or `image`.
    pub depth_kind: String,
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

/// A Sim(3) transform `a_from_b`: `p_a = s R p_b + t`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sim3Pose {
    /// Rotation and translation.
    pub pose: Pose,
    /// Scale.
    pub scale: f64,
}

/// A loop constraint, accepted or rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopRecord {
    /// Server-assigned id.
    pub id: u64,
    /// Session of the query keyframe.
    pub session_id: String,
    /// Query (newer) keyframe.
    pub query_keyframe_id: u64,
    /// Session of the matched keyframe.
    pub match_session_id: String,
    /// Matched (older) keyframe.
    pub match_keyframe_id: u64,
    /// Measured `match_from_query`, if estimated.
    pub match_from_query: Option<Sim3Pose>,
    /// RANSAC inliers.
    pub inliers: u32,
    /// Place-recognition similarity.
    pub similarity: f64,
    /// `accepted`; `downweighted` or `outlier` (set by the pose graph); `rejected`; `place` (the
    /// two-view check found the same place, but there is no metric transform: not in the graph).
    pub status: String,
    /// Why it was rejected.
    pub reason: String,
    /// Both keyframes' 3-D points came from the client's depth images, not from triangulation
    /// along the odometry (sparse depth only seeds the triangulation): the measured translation
    /// and scale are metric, and the pose graph weighs them with `loop_sigma` instead of
    /// `loop_sigma_triangulated`.
    pub depth_lifted: bool,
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

/// A map with its sessions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapInfo {
    /// Name.
    pub map: String,
    /// Sessions, oldest first.
    pub sessions: Vec<MapSession>,
    /// Accepted loops between different sessions.
    pub inter_session_loops: u64,
    /// Verified places (loop status `place`) between different sessions.
    pub inter_session_places: u64,
}
