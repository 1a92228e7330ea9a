//! The metric check (steps 2–5 of the [module docs](super)): match the lifted keypoints of the
//! query `i` and the match `j`, fit `j_from_i` by RANSAC + Umeyama Sim(3), refine it by
//! reprojection (optionally jointly with the points' depths) and accept at `min_inliers`.

use loopd_features::{FeatureSet, MatchInput};
use loopd_geometry::{
    InlierTest, LoopBaParams, LoopTrack, PairObservation, Pinhole, RansacParams, RansacResult,
    RefineParams, Sim3, ransac_sim3, refine_loop_ba, refine_sim3,
};
use nalgebra::{Vector2, Vector3};

use super::lift::LiftedPoints;
use super::matcher::PairMatcher;
use crate::config::VerifyParams;
use crate::error::Result;

/// One side of a verification: a keyframe's features, its lifted points and its undistorted
/// pinhole camera (for the pixel inlier test and the refinement).
#[derive(Clone, Copy)]
pub struct LiftedView<'a> {
    /// The keyframe's DISK features (undistorted pixels).
    pub features: &'a FeatureSet,
    /// Its keypoints lifted to 3-D in its camera frame.
    pub lifted: &'a LiftedPoints,
    /// Its ideal pinhole camera.
    pub camera: &'a Pinhole,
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

/// Verifies query keyframe `i` against match keyframe `j` from their lifted points.
pub fn verify_lifted(
    query: LiftedView<'_>,
    matched: LiftedView<'_>,
    matcher: &dyn PairMatcher,
    p: &VerifyParams,
) -> Result<Verification> {
    let (qi, mj) = (query.lifted, matched.lifted);
    let lifted = (qi.points.len(), mj.points.len());
    for (side, l) in [("query", qi), ("matched", mj)] {
        if l.points.len() < p.min_points {
            return Ok(reject(
                lifted,
                0,
                format!(
                    "{side} keyframe: {} of {} keypoints lifted to 3-D (need {})",
                    l.points.len(),
                    l.tried,
                    p.min_points
                ),
            ));
        }
    }
    let pairs = lifted_pairs(query, matched, matcher, p)?;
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
    let mut r = ransac_sim3(&src, &dst, &ransac_params(matched.camera, p))?;
    let mut stage = "RANSAC Sim(3)".to_string();
    if p.refine_px > 0.0
        && let Some(m) = r.model
    {
        stage = refine(query, matched, &pairs, m, &mut r, p)?;
    }
    let inliers = r.num_inliers;
    Ok(match r.model {
        Some(m) if inliers >= p.min_inliers => Verification {
            accepted: true,
            match_from_query: Some(m),
            inliers,
            lifted,
            pairs: pairs.len(),
            reason: String::new(),
            no_metric_model: false,
        },
        m => Verification {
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
        },
    })
}

/// LightGlue pairs `(position in i's lifted list, position in j's)`: with
/// `match_all_keypoints` every keypoint is matched (LightGlue sees the whole image) and the
/// pairs lifted on both sides kept; otherwise only the lifted keypoints are matched (DPV-SLAM).
fn lifted_pairs(
    query: LiftedView<'_>,
    matched: LiftedView<'_>,
    matcher: &dyn PairMatcher,
    p: &VerifyParams,
) -> Result<Vec<[u32; 2]>> {
    let (qf, mf) = (query.features, matched.features);
    let (qi, mj) = (query.lifted, matched.lifted);
    if p.match_all_keypoints {
        let pos = |l: &LiftedPoints, n: usize| {
            let mut v = vec![u32::MAX; n];
            for (i, k) in l.keypoints.iter().enumerate() {
                v[*k as usize] = i as u32;
            }
            v
        };
        let (qpos, mpos) = (pos(qi, qf.len()), pos(mj, mf.len()));
        return Ok(matcher
            .pairs(qf.into(), mf.into())?
            .into_iter()
            .filter_map(|[a, b]| {
                let (x, y) = (qpos[a as usize], mpos[b as usize]);
                (x != u32::MAX && y != u32::MAX).then_some([x, y])
            })
            .collect());
    }
    let (qk, qd) = subset(qf, &qi.keypoints);
    let (mk, md) = subset(mf, &mj.keypoints);
    matcher.pairs(
        MatchInput {
            keypoints: &qk,
            descriptors: &qd,
            image_size: (qf.image_width, qf.image_height),
        },
        MatchInput {
            keypoints: &mk,
            descriptors: &md,
            image_size: (mf.image_width, mf.image_height),
        },
    )
}

/// RANSAC settings: the pixel inlier test in `match_camera` when `inlier_px > 0`, else the
/// scale-free relative-depth test.
fn ransac_params(match_camera: &Pinhole, p: &VerifyParams) -> RansacParams {
    RansacParams {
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
    }
}

/// Refines RANSAC's model `m` by the reprojection error in both images (and, with `joint_ba`
/// and both sides triangulated, jointly with the points' depths), replacing `r`'s model and
/// inliers; returns the name of the stage that decided the inliers.
fn refine(
    query: LiftedView<'_>,
    matched: LiftedView<'_>,
    pairs: &[[u32; 2]],
    m: Sim3,
    r: &mut RansacResult,
    p: &VerifyParams,
) -> Result<String> {
    let (qi, mj) = (query.lifted, matched.lifted);
    let obs: Vec<PairObservation> = pairs
        .iter()
        .map(|&[a, b]| {
            let ka = query.features.keypoints[qi.keypoints[a as usize] as usize];
            let kb = matched.features.keypoints[mj.keypoints[b as usize] as usize];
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
    let f = refine_sim3(&obs, query.camera, matched.camera, &m, &r.inliers, &rp)?;
    r.model = Some(f.model);
    r.inliers = f.inliers;
    r.num_inliers = f.num_inliers;
    let triangulated = |l: &LiftedPoints| l.observations.len() == l.points.len();
    if !(p.joint_ba && triangulated(qi) && triangulated(mj)) {
        return Ok(format!(
            "Sim(3) refined by reprojection ({} px)",
            p.refine_px
        ));
    }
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
        query.camera,
        matched.camera,
        &f.model,
        &r.inliers,
        &bp,
    )?;
    r.model = Some(ba.model);
    r.inliers = ba.inliers;
    r.num_inliers = ba.num_inliers;
    Ok(format!(
        "loop and depths refined jointly ({} px)",
        p.refine_px
    ))
}
