//! The settings of loop verification (`[pipeline.verification]`) and of the local features it
//! matches (`[pipeline.disk]`, `[pipeline.xfeat]`). Their defaults are `deploy/loopd.toml`'s; a
//! config test checks that the two agree key by key.

use serde::{Deserialize, Serialize};

/// Detector settings of one local-feature network: the local features every keyframe is
/// described with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorParams {
    /// Keypoints per keyframe (DPV-SLAM: 2048).
    pub keypoints: usize,
    /// NMS window, pixels (DPV-SLAM's DISK: 15).
    pub nms_window: usize,
    /// Score threshold (DPV-SLAM's DISK: a logit of 40; XFeat: a probability, 0.05).
    pub score_threshold: f32,
    /// Downscale images so the long side is at most this before the detector (0: full
    /// resolution, as DPV-SLAM). Keypoints are scaled back to full-resolution pixels, so
    /// intrinsics stay valid. On a CPU host 320–480 cuts DISK's cost 2–4×.
    pub max_side: u32,
}

impl DetectorParams {
    /// The detector's settings.
    pub fn detector(&self) -> loopd_features::DetectorConfig {
        loopd_features::DetectorConfig {
            max_keypoints: Some(self.keypoints),
            nms_window: self.nms_window,
            score_threshold: self.score_threshold,
        }
    }
}

/// `[pipeline.disk]`: DISK's settings (DPV-SLAM's by default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct DiskParams(pub DetectorParams);

impl Default for DiskParams {
    fn default() -> Self {
        Self(DetectorParams {
            keypoints: 2048,
            nms_window: 15,
            score_threshold: 40.0,
            max_side: 0,
        })
    }
}

/// `[pipeline.xfeat]`: XFeat's settings (the reference's: window 5, threshold 0.05).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct XfeatParams(pub DetectorParams);

impl Default for XfeatParams {
    fn default() -> Self {
        let d = loopd_features::DetectorConfig::xfeat();
        Self(DetectorParams {
            keypoints: d.max_keypoints.unwrap_or(2048),
            nms_window: d.nms_window,
            score_threshold: d.score_threshold,
            max_side: 0,
        })
    }
}

/// Verification settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerifyParams {
    /// Worst reprojection error of a triangulated point, pixels (DPV-SLAM: 2; loopd: 4, see
    /// `deploy/loopd.toml`).
    pub max_reprojection_px: f64,
    /// Neighbour observations a keypoint needs to be triangulated (DPV-SLAM: 2, both neighbours;
    /// loopd: 1).
    pub min_observations: usize,
    /// Keyframes on each side of a keyframe used to triangulate it (DPV-SLAM: 1, the triplet
    /// `k−1, k, k+1`; 2 adds `k±2`, which doubles the baseline of a mostly rotating camera).
    pub neighbours: usize,
    /// Minimum ray parallax, degrees.
    pub min_parallax_deg: f64,
    /// Points farther than this × the median depth are dropped (DPV-SLAM: 20).
    pub far_ratio: f64,
    /// Minimum lifted points per keyframe, and 3-D pairs, before RANSAC (DPV-SLAM: 10).
    pub min_points: usize,
    /// RANSAC iterations (DPV-SLAM: 400).
    pub ransac_iterations: usize,
    /// RANSAC inlier test: `‖s·R·P_i + t − P_j‖ / ‖P_j‖ <` this (used when `inlier_px` is 0).
    pub inlier_ratio: f64,
    /// RANSAC inlier test in pixels (0: off, use `inlier_ratio`): `s·R·P_i + t` projected into
    /// camera `j` lands within this many pixels of `j`'s keypoint. Scale-free like the ratio, but
    /// it does not punish depth error along the ray, which is what triangulation from a small
    /// baseline gets wrong most.
    pub inlier_px: f64,
    /// Inliers needed to accept (DPV-SLAM: 30).
    pub min_inliers: usize,
    /// Refine RANSAC's model by the reprojection error in both images, and count as inliers the
    /// pairs within this many pixels in both (0: off, as DPV-SLAM; the inliers are RANSAC's).
    /// loopd: 4. On TUM fr1_rpy with the client's odometry (`tools/bench-e2e.sh --modes run`,
    /// 15-keyframe exclusion) the verified loops' rotation error fell from 10–27° to 0.4–3.7°.
    pub refine_px: f64,
    /// After the refinement, estimate the loop and its points' depths together from every
    /// camera that saw them: both keyframes and their neighbours, odometry poses fixed
    /// (`loopd_geometry::refine_loop_ba`; not in DPV-SLAM). Only for loops triangulated on both
    /// sides (depth-lifted points are kept as measured). Inliers are then the tracks whose every
    /// observation reprojects within `refine_px`.
    pub joint_ba: bool,
    /// Match all keypoints of i and j and keep the pairs lifted on both sides (`true`), or match
    /// only the lifted keypoints (`false`, DPV-SLAM).
    pub match_all_keypoints: bool,
    /// How a keyframe's sparse client depths (`loopd-client run` sends its odometry's patch
    /// depths) lift its keypoints when it has no depth image; see [`SparseDepthUse`].
    pub sparse_depth: SparseDepthUse,
    /// `sparse_depth = "points"`: a keypoint takes the depth of the nearest sparse point within
    /// this many pixels (undistorted).
    pub sparse_radius_px: f64,
    /// Two-view place check when no Sim(3) can be estimated (too few 3-D points or pairs): the
    /// fundamental-matrix inliers that make the pair a verified place (0: off). loopd: 40. On
    /// Gardens Point with identity poses (tools/bench-multisession.sh,
    /// docs/bench/multisession-gardens-point.md) pairs of different places reached 30 inliers
    /// (1 of 154; 30 is DPV-SLAM's Sim(3) count), the same place 12–150.
    pub two_view_min_inliers: usize,
    /// Inlier distance of the two-view check, pixels (Sampson distance).
    pub two_view_px: f64,
    /// RANSAC seed.
    pub seed: u64,
}

impl Default for VerifyParams {
    fn default() -> Self {
        Self {
            max_reprojection_px: 4.0,
            min_observations: 1,
            neighbours: 1,
            min_parallax_deg: 0.5,
            far_ratio: 20.0,
            min_points: 10,
            ransac_iterations: 400,
            inlier_ratio: 0.1,
            inlier_px: 0.0,
            min_inliers: 30,
            refine_px: 4.0,
            joint_ba: false,
            match_all_keypoints: false,
            sparse_depth: SparseDepthUse::Seed,
            sparse_radius_px: 4.0,
            two_view_min_inliers: 40,
            two_view_px: 2.0,
            seed: 0,
        }
    }
}

/// What a keyframe's sparse client depths `(u, v, 1/z)` do when its keypoints are lifted (a
/// dense depth image always lifts them directly).
///
/// A monocular front end's depths and poses share one arbitrary unit, so any of these keeps the
/// loop in the odometry's units; they differ in *where* the unit is read. Triangulation along the
/// odometry reads it from the keyframe steps, the client's depths from its map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SparseDepthUse {
    /// Their median seeds the triangulation's inverse depth (DPV-SLAM starts from the median
    /// patch depth); the points keep the depth the neighbours give them.
    #[default]
    Seed,
    /// Triangulate as `seed`, then scale the keyframe's points about its camera centre so that
    /// their median depth is the sparse depths' median: the cloud's shape from the neighbours,
    /// its size from the client's map. With `loopd-client run` on TUM fr1_rpy the two sizes
    /// nearly agree (the loops' translation moved by −26 % to +46 %, ATE by −0.0017 to +0.0001 m
    /// over five client seeds; docs/bench/e2e-fr1_rpy.md, session 14).
    Scale,
    /// No triangulation: a keypoint takes the depth of the nearest sparse point within
    /// `sparse_radius_px` (keypoints without one are not lifted).
    Points,
}
