//! Loops as the service reports them: the record, its status, the threshold, and the
//! alignment of a session in its map; and [`UnknownName`], the error of every closed set read
//! from text.

use serde::{Deserialize, Serialize};

use super::pose::Sim3Pose;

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
    /// What became of it (see [`LoopStatus`]).
    pub status: LoopStatus,
    /// Why it was rejected.
    pub reason: String,
    /// Both keyframes' 3-D points came from the client's depth images, not from triangulation
    /// along the odometry (sparse depth only seeds the triangulation): the measured translation
    /// and scale are metric, and the pose graph weighs them with `loop_sigma` instead of
    /// `loop_sigma_triangulated`.
    pub depth_lifted: bool,
}

/// A session's alignment in its map.
#[derive(Debug, Clone, PartialEq)]
pub struct Alignment {
    /// The session.
    pub session_id: String,
    /// The session whose world frame is the map frame of this component.
    pub reference_session_id: String,
    /// map_from_session.
    pub map_from_session: Sim3Pose,
}

/// What became of a verified loop candidate. Stored, sent and served as [`Self::as_str`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LoopStatus {
    /// Verified with a metric Sim(3); an edge of the pose graph.
    Accepted,
    /// Kept in the pose graph with a robust weight (set by the pose graph).
    #[serde(rename = "downweighted")]
    DownWeighted,
    /// Removed from the pose graph by its χ² gates (set by the pose graph).
    Outlier,
    /// Refused by verification.
    Rejected,
    /// The two-view check found the same place, but there is no metric transform: not in the
    /// pose graph.
    Place,
}

impl LoopStatus {
    /// The statuses whose loops are edges of a map's pose graph.
    pub const IN_GRAPH: [LoopStatus; 3] = [
        LoopStatus::Accepted,
        LoopStatus::DownWeighted,
        LoopStatus::Outlier,
    ];

    /// The statuses of loops that currently hold (accepted, or kept with a robust weight).
    pub const HOLDING: [LoopStatus; 2] = [LoopStatus::Accepted, LoopStatus::DownWeighted];
}

super::names::named_set!(LoopStatus, "loop status", {
    Accepted => "accepted",
    DownWeighted => "downweighted",
    Outlier => "outlier",
    Rejected => "rejected",
    Place => "place",
});

/// A session's loop threshold as the API reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct ThresholdReport {
    /// The backend whose similarities the threshold is in.
    pub backend: String,
    /// `adaptive` or `fixed`.
    pub mode: crate::loops::ThresholdMode,
    /// The threshold, once set.
    pub value: Option<f64>,
    /// Scores in the bootstrap median and in the running window.
    pub bootstrap_count: usize,
    /// Scores collected while bootstrapping.
    pub collected: Vec<f64>,
    /// The running window.
    pub recent: Vec<f64>,
    /// Every change, oldest first.
    pub history: Vec<crate::loops::ThresholdChange>,
}
