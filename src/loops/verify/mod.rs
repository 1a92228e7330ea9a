//! Geometric verification of a loop candidate, as DPV-SLAM's `close_loop` (see
//! `ARCHITECTURE.md` and the reference notes §1.4–1.5), free of I/O:
//!
//! 1. **Lift** each of the two keyframes (query `i`, match `j`) to 3-D in its own camera frame:
//!    its DISK keypoints are matched by LightGlue with its neighbours (`i−1`, `i+1`), and every
//!    keypoint seen in at least `min_observations` neighbours is triangulated with the odometry
//!    poses held fixed (one inverse depth per point, Gauss–Newton on the pixel reprojection
//!    error; kept if the worst reprojection error is `< max_reprojection_px` (2 px), the depth
//!    is positive, below `far_ratio` × the median depth (DPV-SLAM's `z < 20` in units where the
//!    mean inverse depth is 1) and the rays have parallax). With a dense depth image from the
//!    client the keypoints are lifted with it directly instead; sparse client depths give the
//!    initial inverse depth (their median, as DPV-SLAM starts from the median patch depth).
//! 2. **Match** the lifted keypoints of `i` and `j` with LightGlue: pairs of 3-D points
//!    `(P_i in camera i, P_j in camera j)`.
//! 3. **RANSAC + Umeyama Sim(3)** (`loopd_geometry::ransac_sim3`): `j_from_i` with
//!    `P_j ≈ s·R·P_i + t`; the inlier test is scale-free (relative to the point's range).
//! 4. **Refine** (`refine_px > 0`, not in DPV-SLAM): the RANSAC model is refined by its
//!    reprojection error in both images and the inliers recounted in pixels
//!    (`loopd_geometry::refine_sim3`, as ORB-SLAM's `OptimizeSim3`). Triangulated depth from a
//!    small baseline is the least reliable part of a monocular loop, and a 3-D–3-D fit spreads
//!    its error into the rotation; the keypoints do not have it.
//! 5. **Accept** at `≥ min_inliers` (30) inliers. Every rejection names its stage.
//!
//! **Two-view place check** (`two_view_min_inliers > 0`, not in DPV-SLAM): when steps 1–2 give
//! too few 3-D points for a Sim(3) — no depth, and poses without baseline (a client without
//! odometry sends identity poses) — every keypoint of `i` and `j` is matched by LightGlue and a
//! fundamental matrix is fitted by RANSAC ([`loopd_geometry::ransac_fundamental`]). At
//! `≥ two_view_min_inliers` inliers within `two_view_px` (Sampson distance) the pair is a
//! verified *place*: the same scene seen twice, but with no metric transform, so it is recorded
//! (status `place`) and not added to the pose graph. The check says two views overlap, not that
//! they are the closest pair: with forward motion a keyframe a few metres back sees most of the
//! later view too (on Gardens Point such neighbours had more inliers than the true place).
//!
//! Files: settings in `crate::config::verification`, [`lift`] (step 1), [`metric`] (steps 2–5), [`two_view`] (the
//! place check), [`outcome`] (what a verification makes of a loop), [`matcher`] (the matcher
//! interface).

pub mod lift;
pub mod matcher;
pub mod metric;
pub mod outcome;
pub mod two_view;

pub use crate::config::{DiskParams, SparseDepthUse, VerifyParams};
pub use lift::{HostDepth, LiftedPoints, Triplet, lift};
pub use matcher::PairMatcher;
pub use metric::{LiftedView, Verification, verify_lifted};
pub use outcome::{LoopOutcome, loop_outcome};
pub use two_view::{TwoViewCheck, two_view_fallback, verify_two_view};
