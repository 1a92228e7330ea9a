//! Geometric verification of a loop candidate, as DPV-SLAM's `close_loop` (see
//! `docs/architecture.md` and the reference notes §1.4–1.5), free of I/O:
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

use loopd_features::{FeatureSet, MatchInput};
use loopd_geometry::triangulate::{Pinhole, TriangulationParams, triangulate_hosted};
use loopd_geometry::{
    FundamentalParams, InlierTest, LoopBaParams, LoopTrack, PairObservation, RansacParams,
    RefineParams, SE3, Sim3, ransac_fundamental, ransac_sim3, refine_loop_ba, refine_sim3,
};
use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Verification settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerifyParams {
    /// DISK keypoints per keyframe (DPV-SLAM: 2048).
    pub disk_keypoints: usize,
    /// DISK NMS window, pixels (DPV-SLAM: 15).
    pub disk_nms_window: usize,
    /// DISK score threshold (DPV-SLAM: 40).
    pub disk_score_threshold: f32,
    /// Downscale images so the long side is at most this before DISK (0: full resolution, as
    /// DPV-SLAM). Keypoints are scaled back to full-resolution pixels, so intrinsics stay valid.
    /// On a CPU host 320–480 cuts DISK's cost 2–4×.
    pub disk_max_side: u32,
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
            disk_keypoints: 2048,
            disk_nms_window: 15,
            disk_score_threshold: 40.0,
            disk_max_side: 0,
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

/// Matches two feature sets: `(index in a, index in b)` pairs.
pub trait PairMatcher {
    /// Runs the matcher.
    fn pairs(&self, a: MatchInput<'_>, b: MatchInput<'_>) -> Result<Vec<[u32; 2]>>;
}

/// Depth the client sent with a keyframe, for lifting its keypoints.
#[derive(Debug, Clone)]
pub enum HostDepth {
    /// Nothing: triangulate from the neighbours.
    None,
    /// Sparse inverse depths; only their median is used (initial inverse depth).
    SparseMedianInverse(f64),
    /// Sparse inverse depths' median: it seeds the triangulation, and the triangulated points
    /// are then scaled to have its depth as their median ([`SparseDepthUse::Scale`]).
    SparseScale(f64),
    /// Sparse inverse depths `(u, v, 1/z)` used directly: a keypoint takes the depth of the
    /// nearest point within `radius_px` (for a single image, which has no neighbours).
    SparsePoints {
        /// The points.
        points: Vec<[f64; 3]>,
        /// Search radius, pixels.
        radius_px: f64,
    },
    /// A dense depth map in the session's units: `depth[v * width + u]`, 0 = no data, registered
    /// to the *distorted* image (keypoints are undistorted; they are distorted back with
    /// `distortion` to look their depth up).
    Dense {
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// Depth per pixel.
        depth: Vec<f32>,
        /// OpenCV distortion of the camera (empty: none).
        distortion: Vec<f64>,
    },
}

/// One keyframe with its neighbours, ready to be lifted.
pub struct Triplet<'a> {
    /// The keyframe.
    pub host: &'a FeatureSet,
    /// Its pose, world_from_camera (the latest odometry).
    pub world_from_host: SE3,
    /// Neighbour keyframes with their poses.
    pub neighbours: Vec<(&'a FeatureSet, SE3)>,
    /// Client depth.
    pub depth: HostDepth,
    /// Intrinsics.
    pub camera: Pinhole,
}

/// Keypoints of a host keyframe with a 3-D point in its camera frame.
#[derive(Debug, Clone, Default)]
pub struct LiftedPoints {
    /// Keypoint indices into the host's feature set.
    pub keypoints: Vec<u32>,
    /// Camera-frame points, same order.
    pub points: Vec<Vector3<f64>>,
    /// Keypoints that had enough observations to be tried.
    pub tried: usize,
    /// The neighbour observations each triangulated point was lifted from,
    /// `(neighbour_from_host, keypoint px)`, same order as `points`; kept only for
    /// `VerifyParams::joint_ba`, empty otherwise and when the points came from the client's
    /// depth.
    pub observations: Vec<Vec<(SE3, Vector2<f64>)>>,
}

/// Outcome of a verification.
#[derive(Debug, Clone, PartialEq)]
pub struct Verification {
    /// Accepted?
    pub accepted: bool,
    /// `match_from_query` (camera i → camera j), when RANSAC found a model.
    pub match_from_query: Option<Sim3>,
    /// RANSAC inliers (0 before RANSAC).
    pub inliers: usize,
    /// 3-D points of the query and of the match.
    pub lifted: (usize, usize),
    /// 3-D pairs after matching.
    pub pairs: usize,
    /// Empty when accepted, else the stage and numbers that refused it.
    pub reason: String,
    /// Refused before RANSAC for lack of 3-D points or pairs: no metric model could be tried
    /// (the case the two-view place check is for).
    pub no_metric_model: bool,
}

/// Outcome of the two-view place check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoViewCheck {
    /// A verified place?
    pub accepted: bool,
    /// LightGlue matches between all keypoints of the two keyframes.
    pub matches: usize,
    /// Fundamental-matrix inliers among them.
    pub inliers: usize,
}

impl TwoViewCheck {
    /// What the check found, for a loop's reason.
    pub fn describe(&self, p: &VerifyParams) -> String {
        format!(
            "two-view check: {} of {} LightGlue matches fit one fundamental matrix within {} px (need {})",
            self.inliers, self.matches, p.two_view_px, p.two_view_min_inliers
        )
    }
}

/// The two-view place check for a verification `v` that found no metric model, when the check is
/// on (`two_view_min_inliers > 0`); `None` otherwise.
pub fn two_view_fallback(
    v: &Verification,
    query: &FeatureSet,
    matched: &FeatureSet,
    matcher: &dyn PairMatcher,
    p: &VerifyParams,
) -> Result<Option<TwoViewCheck>> {
    if v.accepted || !v.no_metric_model || p.two_view_min_inliers == 0 {
        return Ok(None);
    }
    verify_two_view(query, matched, matcher, p).map(Some)
}

/// The two-view place check (see the module docs): LightGlue on every keypoint of both
/// keyframes, then RANSAC for a fundamental matrix on the undistorted pixels.
pub fn verify_two_view(
    query: &FeatureSet,
    matched: &FeatureSet,
    matcher: &dyn PairMatcher,
    p: &VerifyParams,
) -> Result<TwoViewCheck> {
    let pairs = matcher.pairs(query.into(), matched.into())?;
    let mut out = TwoViewCheck {
        accepted: false,
        matches: pairs.len(),
        inliers: 0,
    };
    if pairs.len() < 8 {
        return Ok(out);
    }
    let px = |k: [f32; 2]| Vector2::new(k[0] as f64, k[1] as f64);
    let x1: Vec<Vector2<f64>> = pairs
        .iter()
        .map(|[a, _]| px(query.keypoints[*a as usize]))
        .collect();
    let x2: Vec<Vector2<f64>> = pairs
        .iter()
        .map(|[_, b]| px(matched.keypoints[*b as usize]))
        .collect();
    let params = FundamentalParams {
        max_px: p.two_view_px,
        seed: p.seed,
        ..FundamentalParams::default()
    };
    let r = ransac_fundamental(&x1, &x2, &params)
        .map_err(|e| Error::Internal(format!("fundamental-matrix RANSAC: {e}")))?;
    out.inliers = r.num_inliers;
    out.accepted = p.two_view_min_inliers > 0 && r.num_inliers >= p.two_view_min_inliers;
    Ok(out)
}

/// The element at `len / 2` of the sorted values (the upper median); `None` when empty.
pub(crate) fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// Lifts a host keyframe's keypoints to camera-frame 3-D points.
pub fn lift(t: &Triplet<'_>, matcher: &dyn PairMatcher, p: &VerifyParams) -> Result<LiftedPoints> {
    let host = t.host;
    let mut out = LiftedPoints::default();
    if let HostDepth::Dense {
        width,
        height,
        depth,
        distortion,
    } = &t.depth
    {
        let c = &t.camera;
        for (k, kp) in host.keypoints.iter().enumerate() {
            let (ud, vd) = distort_pixel(
                c.fx,
                c.fy,
                c.cx,
                c.cy,
                distortion,
                kp[0] as f64,
                kp[1] as f64,
            );
            let (u, v) = (ud.round() as isize, vd.round() as isize);
            if u < 0 || v < 0 || u as usize >= *width || v as usize >= *height {
                continue;
            }
            let z = depth[v as usize * width + u as usize] as f64;
            out.tried += 1;
            if z > 0.0 && z.is_finite() {
                let uv = Vector2::new(kp[0] as f64, kp[1] as f64);
                out.keypoints.push(k as u32);
                out.points.push(t.camera.unproject(&uv, 1.0 / z));
            }
        }
        return Ok(far_filter(out, p.far_ratio));
    }
    if let HostDepth::SparsePoints { points, radius_px } = &t.depth {
        for (k, kp) in host.keypoints.iter().enumerate() {
            let (u, v) = (kp[0] as f64, kp[1] as f64);
            let best = points
                .iter()
                .map(|q| ((q[0] - u).powi(2) + (q[1] - v).powi(2), q[2]))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            out.tried += 1;
            if let Some((d2, inv)) = best
                && d2 <= radius_px * radius_px
                && inv > 0.0
            {
                out.keypoints.push(k as u32);
                out.points
                    .push(t.camera.unproject(&Vector2::new(u, v), inv));
            }
        }
        return Ok(far_filter(out, p.far_ratio));
    }
    let mut obs: Vec<Vec<(SE3, Vector2<f64>)>> = vec![Vec::new(); host.len()];
    for (nb, pose) in &t.neighbours {
        for [a, b] in matcher.pairs((*nb).into(), host.into())? {
            let kp = nb.keypoints[a as usize];
            obs[b as usize].push((*pose, Vector2::new(kp[0] as f64, kp[1] as f64)));
        }
    }
    let init = match t.depth {
        HostDepth::SparseMedianInverse(d) | HostDepth::SparseScale(d) if d > 0.0 => Some(d),
        _ => None,
    };
    let tp = TriangulationParams {
        max_reprojection_px: p.max_reprojection_px,
        min_depth: 1e-9,
        max_depth: f64::INFINITY,
        min_parallax_deg: p.min_parallax_deg,
        ..TriangulationParams::default()
    };
    for (k, o) in obs.iter().enumerate() {
        if o.len() < p.min_observations.max(1) {
            continue;
        }
        out.tried += 1;
        let kp = host.keypoints[k];
        let uv = Vector2::new(kp[0] as f64, kp[1] as f64);
        if let Ok(pt) = triangulate_hosted(&t.camera, &t.world_from_host, &uv, o, init, &tp) {
            out.keypoints.push(k as u32);
            out.points.push(pt.p_host);
            if p.joint_ba {
                out.observations.push(
                    o.iter()
                        .map(|(world_from_nb, uv)| {
                            (world_from_nb.inverse().compose(&t.world_from_host), *uv)
                        })
                        .collect(),
                );
            }
        }
    }
    let mut out = far_filter(out, p.far_ratio);
    if let HostDepth::SparseScale(d) = t.depth
        && d > 0.0
        && let Some(m) = median(out.points.iter().map(|p| p.z).collect())
    {
        let k = 1.0 / (d * m);
        for q in &mut out.points {
            *q *= k;
        }
    }
    Ok(out)
}

fn far_filter(mut l: LiftedPoints, far_ratio: f64) -> LiftedPoints {
    let Some(m) = median(l.points.iter().map(|p| p.z).collect()) else {
        return l;
    };
    let keep: Vec<bool> = l
        .points
        .iter()
        .map(|p| p.z > 0.0 && p.z < far_ratio * m)
        .collect();
    retain_flagged(&mut l.keypoints, &keep);
    retain_flagged(&mut l.points, &keep);
    if !l.observations.is_empty() {
        retain_flagged(&mut l.observations, &keep);
    }
    l
}

/// Keeps the elements of `v` whose flag in `keep` (same length) is set.
fn retain_flagged<T>(v: &mut Vec<T>, keep: &[bool]) {
    let mut flags = keep.iter();
    v.retain(|_| *flags.next().expect("one flag per element"));
}

fn subset(f: &FeatureSet, idx: &[u32]) -> (Vec<[f32; 2]>, Vec<f32>) {
    let kps = idx.iter().map(|&i| f.keypoints[i as usize]).collect();
    let mut desc = Vec::with_capacity(idx.len() * 128);
    for &i in idx {
        desc.extend_from_slice(f.descriptor(i as usize));
    }
    (kps, desc)
}

fn reject(lifted: (usize, usize), pairs: usize, reason: String) -> Verification {
    Verification {
        accepted: false,
        match_from_query: None,
        inliers: 0,
        lifted,
        pairs,
        reason,
        no_metric_model: true,
    }
}

/// Verifies query keyframe `i` against match keyframe `j` from their lifted points;
/// `cameras` are `(i's, j's)` undistorted pinhole cameras, for the pixel inlier test and the
/// refinement.
#[allow(clippy::too_many_arguments)]
pub fn verify_lifted(
    query: &FeatureSet,
    qi: &LiftedPoints,
    matched: &FeatureSet,
    mj: &LiftedPoints,
    (query_camera, match_camera): (&Pinhole, &Pinhole),
    matcher: &dyn PairMatcher,
    p: &VerifyParams,
) -> Result<Verification> {
    let lifted = (qi.points.len(), mj.points.len());
    if qi.points.len() < p.min_points {
        return Ok(reject(
            lifted,
            0,
            format!(
                "query keyframe: {} of {} keypoints lifted to 3-D (need {})",
                qi.points.len(),
                qi.tried,
                p.min_points
            ),
        ));
    }
    if mj.points.len() < p.min_points {
        return Ok(reject(
            lifted,
            0,
            format!(
                "matched keyframe: {} of {} keypoints lifted to 3-D (need {})",
                mj.points.len(),
                mj.tried,
                p.min_points
            ),
        ));
    }
    let pairs = if p.match_all_keypoints {
        // Match every keypoint (LightGlue sees the whole image), keep pairs lifted on both sides;
        // indices are mapped to positions in the lifted lists.
        let pos = |l: &LiftedPoints, n: usize| {
            let mut v = vec![u32::MAX; n];
            for (i, k) in l.keypoints.iter().enumerate() {
                v[*k as usize] = i as u32;
            }
            v
        };
        let (qpos, mpos) = (pos(qi, query.len()), pos(mj, matched.len()));
        matcher
            .pairs(query.into(), matched.into())?
            .into_iter()
            .filter_map(|[a, b]| {
                let (x, y) = (qpos[a as usize], mpos[b as usize]);
                (x != u32::MAX && y != u32::MAX).then_some([x, y])
            })
            .collect()
    } else {
        let (qk, qd) = subset(query, &qi.keypoints);
        let (mk, md) = subset(matched, &mj.keypoints);
        matcher.pairs(
            MatchInput {
                keypoints: &qk,
                descriptors: &qd,
                image_size: (query.image_width, query.image_height),
            },
            MatchInput {
                keypoints: &mk,
                descriptors: &md,
                image_size: (matched.image_width, matched.image_height),
            },
        )?
    };
    if pairs.len() < p.min_points {
        return Ok(reject(
            lifted,
            pairs.len(),
            format!(
                "LightGlue: {} matches between the lifted keypoints (need {})",
                pairs.len(),
                p.min_points
            ),
        ));
    }
    let src: Vec<Vector3<f64>> = pairs.iter().map(|[a, _]| qi.points[*a as usize]).collect();
    let dst: Vec<Vector3<f64>> = pairs.iter().map(|[_, b]| mj.points[*b as usize]).collect();
    // RANSAC keeps its best model whatever its support (min 3), so a rejection can report how
    // many inliers the best model had; acceptance at `min_inliers` is decided here.
    let params = RansacParams {
        iterations: p.ransac_iterations,
        min_inliers: 3,
        inlier_test: if p.inlier_px > 0.0 {
            InlierTest::Reprojection {
                fx: match_camera.fx,
                fy: match_camera.fy,
                cx: match_camera.cx,
                cy: match_camera.cy,
                max_px: p.inlier_px,
            }
        } else {
            InlierTest::RelativeDepth {
                ratio: p.inlier_ratio,
            }
        },
        seed: p.seed,
        ..RansacParams::default()
    };
    let mut r =
        ransac_sim3(&src, &dst, &params).map_err(|e| Error::Internal(format!("RANSAC: {e}")))?;
    let mut stage = "RANSAC Sim(3)".to_string();
    if p.refine_px > 0.0
        && let Some(m) = r.model
    {
        let obs: Vec<PairObservation> = pairs
            .iter()
            .map(|&[a, b]| {
                let ka = query.keypoints[qi.keypoints[a as usize] as usize];
                let kb = matched.keypoints[mj.keypoints[b as usize] as usize];
                PairObservation {
                    p_source: qi.points[a as usize],
                    uv_source: Vector2::new(ka[0] as f64, ka[1] as f64),
                    p_target: mj.points[b as usize],
                    uv_target: Vector2::new(kb[0] as f64, kb[1] as f64),
                }
            })
            .collect();
        let rp = RefineParams {
            inlier_px: p.refine_px,
            huber_px: 0.5 * p.refine_px,
            ..RefineParams::default()
        };
        let f = refine_sim3(&obs, query_camera, match_camera, &m, &r.inliers, &rp)
            .map_err(|e| Error::Internal(format!("Sim(3) refinement: {e}")))?;
        r.model = Some(f.model);
        r.inliers = f.inliers;
        r.num_inliers = f.num_inliers;
        stage = format!("Sim(3) refined by reprojection ({} px)", p.refine_px);
        let triangulated = |l: &LiftedPoints| l.observations.len() == l.points.len();
        if p.joint_ba && triangulated(qi) && triangulated(mj) {
            let tracks: Vec<LoopTrack> = pairs
                .iter()
                .zip(&obs)
                .map(|(&[a, b], o)| LoopTrack {
                    uv_source: o.uv_source,
                    inv_depth: 1.0 / o.p_source.z,
                    source_neighbours: qi.observations[a as usize].clone(),
                    uv_target: o.uv_target,
                    target_neighbours: mj.observations[b as usize].clone(),
                })
                .collect();
            let bp = LoopBaParams {
                inlier_px: p.refine_px,
                huber_px: 0.5 * p.refine_px,
                ..LoopBaParams::default()
            };
            let ba = refine_loop_ba(
                &tracks,
                query_camera,
                match_camera,
                &f.model,
                &r.inliers,
                &bp,
            )
            .map_err(|e| Error::Internal(format!("joint loop refinement: {e}")))?;
            r.model = Some(ba.model);
            r.inliers = ba.inliers;
            r.num_inliers = ba.num_inliers;
            stage = format!("loop and depths refined jointly ({} px)", p.refine_px);
        }
    }
    let inliers = r.num_inliers;
    match r.model {
        Some(m) if inliers >= p.min_inliers => Ok(Verification {
            accepted: true,
            match_from_query: Some(m),
            inliers,
            lifted,
            pairs: pairs.len(),
            reason: String::new(),
            no_metric_model: false,
        }),
        m => Ok(Verification {
            accepted: false,
            match_from_query: m,
            inliers,
            lifted,
            pairs: pairs.len(),
            reason: format!(
                "{stage}: {inliers} inliers of {} pairs (need {})",
                pairs.len(),
                p.min_inliers
            ),
            no_metric_model: false,
        }),
    }
}

/// Removes OpenCV radial–tangential distortion `[k1, k2, p1, p2, (k3)]` from a pixel: returns the
/// pixel the ideal pinhole camera `(fx, fy, cx, cy)` would have seen. Distortion acts on
/// normalised coordinates `x = (u − cx)/fx`:
/// `x_d = x·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)`, likewise for y; it is inverted
/// by fixed-point iteration as OpenCV's `undistortPoints` (20 iterations, enough for TUM's
/// k1 = 0.26 to reach 1e-6 px across the image).
pub fn undistort_pixel(
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    d: &[f64],
    u: f64,
    v: f64,
) -> (f64, f64) {
    if d.is_empty() || d.iter().all(|c| *c == 0.0) {
        return (u, v);
    }
    let (k1, k2, p1, p2) = (d[0], d[1], d[2], d[3]);
    let k3 = d.get(4).copied().unwrap_or(0.0);
    let (xd, yd) = ((u - cx) / fx, (v - cy) / fy);
    let (mut x, mut y) = (xd, yd);
    for _ in 0..20 {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        x = (xd - dx) / radial;
        y = (yd - dy) / radial;
    }
    (fx * x + cx, fy * y + cy)
}

/// Applies OpenCV radial–tangential distortion to an ideal pixel (the forward model that
/// [`undistort_pixel`] inverts).
pub fn distort_pixel(fx: f64, fy: f64, cx: f64, cy: f64, d: &[f64], u: f64, v: f64) -> (f64, f64) {
    if d.len() < 4 {
        return (u, v);
    }
    let k3 = d.get(4).copied().unwrap_or(0.0);
    let (x, y) = ((u - cx) / fx, (v - cy) / fy);
    let r2 = x * x + y * y;
    let radial = 1.0 + d[0] * r2 + d[1] * r2 * r2 + k3 * r2 * r2 * r2;
    let xd = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x);
    let yd = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y;
    (fx * xd + cx, fy * yd + cy)
}

#[cfg(test)]
mod tests {
    use super::*;

    // An independent transcription of OpenCV's `projectPoints` distortion, for the round trip.
    fn distort(fx: f64, fy: f64, cx: f64, cy: f64, d: &[f64], u: f64, v: f64) -> (f64, f64) {
        let (x, y) = ((u - cx) / fx, (v - cy) / fy);
        let r2 = x * x + y * y;
        let radial = 1.0 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2;
        let xd = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x);
        let yd = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y;
        (fx * xd + cx, fy * yd + cy)
    }

    /// Pairs keypoint k of one set with keypoint k of the other (the synthetic sets below list
    /// the same scene points in the same order).
    struct SameIndex;
    impl PairMatcher for SameIndex {
        fn pairs(&self, a: MatchInput<'_>, b: MatchInput<'_>) -> Result<Vec<[u32; 2]>> {
            let n = a.keypoints.len().min(b.keypoints.len()) as u32;
            Ok((0..n).map(|k| [k, k]).collect())
        }
    }

    fn feature_set(keypoints: Vec<[f32; 2]>) -> FeatureSet {
        let n = keypoints.len();
        FeatureSet {
            model: loopd_features::ModelId {
                name: "synthetic".into(),
                weights_sha256: String::new(),
                config: loopd_features::DiskConfig::default(),
            },
            image_width: 640,
            image_height: 480,
            scores: vec![1.0; n],
            descriptors: vec![0.0; n * 128],
            keypoints,
        }
    }

    /// A host camera at the origin and neighbours 0.1 to its left and right (world = host
    /// frame), looking at points 2–4 units deep; keypoints are their exact projections.
    struct Scene {
        truth: Vec<Vector3<f64>>,
        host: FeatureSet,
        neighbours: Vec<(FeatureSet, SE3)>,
        camera: Pinhole,
    }

    fn scene() -> Scene {
        let camera = Pinhole {
            fx: 517.3,
            fy: 516.5,
            cx: 318.6,
            cy: 255.3,
        };
        let points: Vec<Vector3<f64>> = (0..40)
            .map(|k| {
                let (a, b) = ((k % 8) as f64, (k / 8) as f64);
                Vector3::new(-0.8 + 0.2 * a, -0.5 + 0.25 * b, 2.0 + 0.05 * k as f64)
            })
            .collect();
        let project = |from_world: &SE3| -> FeatureSet {
            feature_set(
                points
                    .iter()
                    .map(|p| {
                        let uv = camera.project(&from_world.act(p)).unwrap();
                        [uv.x as f32, uv.y as f32]
                    })
                    .collect(),
            )
        };
        let host = project(&SE3::identity());
        let neighbours = [-0.1, 0.1]
            .into_iter()
            .map(|x| {
                let world_from_nb = SE3::from_parts(
                    nalgebra::UnitQuaternion::identity(),
                    Vector3::new(x, 0.0, 0.0),
                );
                (project(&world_from_nb.inverse()), world_from_nb)
            })
            .collect();
        Scene {
            truth: points,
            host,
            neighbours,
            camera,
        }
    }

    fn lift_with(depth: HostDepth, p: &VerifyParams) -> (Vec<Vector3<f64>>, LiftedPoints) {
        let Scene {
            truth,
            host,
            neighbours,
            camera,
        } = scene();
        let t = Triplet {
            host: &host,
            world_from_host: SE3::identity(),
            neighbours: neighbours.iter().map(|(f, pose)| (f, *pose)).collect(),
            depth,
            camera,
        };
        (truth, lift(&t, &SameIndex, p).unwrap())
    }

    #[test]
    fn sparse_depth_seeds_scales_or_replaces_the_triangulation() {
        let p = VerifyParams::default();
        // Seed: the neighbours decide the depth, whatever the seed says.
        let (truth, seeded) = lift_with(HostDepth::SparseMedianInverse(1.0 / 7.0), &p);
        assert_eq!(seeded.points.len(), truth.len());
        for (k, q) in seeded.keypoints.iter().zip(&seeded.points) {
            // Keypoints are f32 pixels: ~1e-5 px of rounding, times depth over baseline.
            assert!(
                (q - truth[*k as usize]).norm() < 1e-4,
                "{q} vs {}",
                truth[*k as usize]
            );
        }
        // Scale: the same cloud, scaled about the camera centre to the sparse median depth.
        let true_median = median(truth.iter().map(|p| p.z).collect()).unwrap();
        let (_, scaled) = lift_with(HostDepth::SparseScale(1.0 / (2.5 * true_median)), &p);
        assert_eq!(scaled.keypoints, seeded.keypoints);
        for (k, q) in scaled.keypoints.iter().zip(&scaled.points) {
            assert!((q - 2.5 * truth[*k as usize]).norm() < 2.5e-4);
        }
        // Points: keypoints within the radius of a sparse point take its depth; no others.
        let Scene { host, camera, .. } = scene();
        let sparse: Vec<[f64; 3]> = [3usize, 17, 30]
            .iter()
            .map(|&k| {
                let kp = host.keypoints[k];
                [kp[0] as f64 + 2.0, kp[1] as f64 - 1.0, 0.25]
            })
            .collect();
        let depth = HostDepth::SparsePoints {
            points: sparse,
            radius_px: 3.0,
        };
        let (_, direct) = lift_with(depth, &p);
        assert_eq!(direct.keypoints, vec![3, 17, 30]);
        for (k, q) in direct.keypoints.iter().zip(&direct.points) {
            let kp = host.keypoints[*k as usize];
            let uv = camera.project(q).unwrap();
            assert!((q.z - 4.0).abs() < 1e-9);
            assert!((uv.x - kp[0] as f64).abs() < 1e-4 && (uv.y - kp[1] as f64).abs() < 1e-4);
        }
        assert!(direct.observations.is_empty());
    }

    #[test]
    fn undistortion_inverts_the_opencv_model_on_tum_fr1() {
        let (fx, fy, cx, cy) = (517.306408, 516.469215, 318.643040, 255.313989);
        let d = [0.262383, -0.953104, -0.005358, 0.002628, 1.163314];
        let mut worst: f64 = 0.0;
        for i in 0..=16 {
            for j in 0..=12 {
                // Ideal pixels over the image; distort them, then undistort back.
                let (u, v) = (i as f64 * 40.0, j as f64 * 40.0);
                let (ud, vd) = distort(fx, fy, cx, cy, &d, u, v);
                let (uu, vu) = undistort_pixel(fx, fy, cx, cy, &d, ud, vd);
                worst = worst.max((uu - u).hypot(vu - v));
            }
        }
        assert!(worst < 1e-3, "worst round-trip error {worst} px");
        assert_eq!(
            undistort_pixel(fx, fy, cx, cy, &[], 10.0, 20.0),
            (10.0, 20.0)
        );
    }
}
