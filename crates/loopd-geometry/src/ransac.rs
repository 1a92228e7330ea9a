//! RANSAC for a Sim(3) from 3-D–3-D correspondences, around [`crate::umeyama`].
//!
//! Each iteration fits Umeyama (with scale) to 3 distinct random correspondences; the best
//! sample model is re-fitted on its inliers (twice, re-counting inliers each time) and kept if it
//! has the most inliers so far. Iteration stops at `iterations`, or earlier once the adaptive
//! bound `N = ln(1 − confidence) / ln(1 − w³)` (w = best inlier ratio) is reached. A model is
//! returned only if it has at least `min_inliers` inliers. Defaults follow DPV-SLAM: 400
//! iterations, ≥ 30 inliers.
//!
//! **Inlier test (scale-free, unlike DPV-SLAM's fixed 0.1):** with `q = s·R·p_src + t` the mapped
//! source point (target frame),
//! - [`InlierTest::RelativeDepth`]: `‖q − p_tgt‖ / ‖p_tgt‖ < ratio`. Both clouds are camera-frame
//!   points, so `‖p_tgt‖` is the range from the target camera and the test is a relative error:
//!   it does not change if the clouds are rescaled (monocular scale ambiguity).
//! - [`InlierTest::Reprojection`]: both `q` and `p_tgt` are projected with the target camera's
//!   pinhole intrinsics and the pixel distance must be `< max_px` (and `q` in front of the camera).

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::GeometryError;
use crate::sim3::Sim3;
use crate::umeyama::umeyama;

/// How a correspondence is judged an inlier (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum InlierTest {
    /// `‖q − p_tgt‖ / ‖p_tgt‖ < ratio` (dimensionless).
    RelativeDepth {
        /// Maximum relative error, e.g. 0.05.
        ratio: f64,
    },
    /// Pixel reprojection error in the target camera `< max_px`.
    Reprojection {
        /// Focal length x (px).
        fx: f64,
        /// Focal length y (px).
        fy: f64,
        /// Principal point x (px).
        cx: f64,
        /// Principal point y (px).
        cy: f64,
        /// Maximum reprojection error (px).
        max_px: f64,
    },
}

/// RANSAC parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacParams {
    /// Maximum number of 3-point samples (DPV-SLAM: 400).
    pub iterations: usize,
    /// Minimum inliers to accept a model (DPV-SLAM: 30).
    pub min_inliers: usize,
    /// Confidence of the adaptive early stop.
    pub confidence: f64,
    /// Inlier test.
    pub inlier_test: InlierTest,
    /// Seed of the ChaCha8 generator (reproducible results).
    pub seed: u64,
}

impl Default for RansacParams {
    fn default() -> Self {
        Self {
            iterations: 400,
            min_inliers: 30,
            confidence: 0.999,
            inlier_test: InlierTest::RelativeDepth { ratio: 0.05 },
            seed: 0,
        }
    }
}

/// RANSAC result. `model` is `None` when no model reached `min_inliers`.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacResult {
    /// `target_from_source` Sim(3), refitted on its inliers.
    pub model: Option<Sim3>,
    /// Inlier mask of the best model (all false when there is none).
    pub inliers: Vec<bool>,
    /// Number of `true` entries of `inliers`.
    pub num_inliers: usize,
    /// Number of samples drawn.
    pub iterations: usize,
}

fn is_inlier(test: &InlierTest, q: &Vector3<f64>, p: &Vector3<f64>) -> bool {
    match *test {
        InlierTest::RelativeDepth { ratio } => (q - p).norm() < ratio * p.norm(),
        InlierTest::Reprojection {
            fx,
            fy,
            cx,
            cy,
            max_px,
        } => {
            if q.z <= 0.0 || p.z <= 0.0 {
                return false;
            }
            let du = fx * (q.x / q.z - p.x / p.z);
            let dv = fy * (q.y / q.z - p.y / p.z);
            let _ = (cx, cy); // the principal point cancels in the difference
            du * du + dv * dv < max_px * max_px
        }
    }
}

/// RANSAC's adaptive stopping rule: the draws of `sample_size` points that include an
/// all-inlier draw with probability `confidence` when a fraction `inlier_ratio` of the points
/// are inliers, `⌈ln(1 − confidence) / ln(1 − w^sample_size)⌉`; 0 when every point is an inlier
/// (any draw is clean), `max` when the formula gives no finite count.
pub(crate) fn draws_needed(
    inlier_ratio: f64,
    sample_size: i32,
    confidence: f64,
    max: usize,
) -> usize {
    let miss = 1.0 - inlier_ratio.powi(sample_size);
    if miss <= f64::EPSILON {
        return 0;
    }
    let k = ((1.0 - confidence).ln() / miss.ln()).ceil();
    if k.is_finite() && k >= 0.0 {
        k as usize
    } else {
        max
    }
}

fn count_inliers(
    model: &Sim3,
    src: &[Vector3<f64>],
    tgt: &[Vector3<f64>],
    test: &InlierTest,
    mask: &mut [bool],
) -> usize {
    let mut n = 0;
    for ((s, t), m) in src.iter().zip(tgt).zip(mask.iter_mut()) {
        *m = is_inlier(test, &model.act(s), t);
        n += usize::from(*m);
    }
    n
}

fn refit(src: &[Vector3<f64>], tgt: &[Vector3<f64>], mask: &[bool]) -> Option<Sim3> {
    let (s, t): (Vec<_>, Vec<_>) = src
        .iter()
        .zip(tgt)
        .zip(mask)
        .filter(|(_, m)| **m)
        .map(|((s, t), _)| (*s, *t))
        .unzip();
    umeyama(&s, &t, true).ok()
}

fn validate(
    src: &[Vector3<f64>],
    tgt: &[Vector3<f64>],
    p: &RansacParams,
) -> Result<(), GeometryError> {
    if src.len() != tgt.len() {
        return Err(GeometryError::LengthMismatch {
            source_len: src.len(),
            target_len: tgt.len(),
        });
    }
    if src.len() < 3 {
        return Err(GeometryError::TooFewPoints(src.len()));
    }
    if !(p.confidence > 0.0 && p.confidence < 1.0) {
        return Err(GeometryError::InvalidParameter {
            name: "confidence",
            reason: format!("{} is not in (0, 1)", p.confidence),
        });
    }
    let bad = match p.inlier_test {
        InlierTest::RelativeDepth { ratio } => ratio.is_nan() || ratio <= 0.0,
        InlierTest::Reprojection { fx, fy, max_px, .. } => !(fx > 0.0 && fy > 0.0 && max_px > 0.0),
    };
    if bad {
        return Err(GeometryError::InvalidParameter {
            name: "inlier_test",
            reason: format!(
                "{:?}: thresholds and focal lengths must be > 0",
                p.inlier_test
            ),
        });
    }
    Ok(())
}

/// Estimates `target_from_source` with RANSAC (see the module docs).
///
/// # Errors
/// Mismatched lengths, fewer than 3 correspondences, or invalid parameters.
pub fn ransac_sim3(
    source: &[Vector3<f64>],
    target: &[Vector3<f64>],
    params: &RansacParams,
) -> Result<RansacResult, GeometryError> {
    validate(source, target, params)?;
    let n = source.len();
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let mut best: Option<Sim3> = None;
    let mut best_mask = vec![false; n];
    let mut best_count = 0usize;
    let mut mask = vec![false; n];
    let mut needed = params.iterations;
    let mut it = 0;
    while it < needed.min(params.iterations) {
        it += 1;
        let idx = rand::seq::index::sample(&mut rng, n, 3);
        let s: Vec<_> = idx.iter().map(|k| source[k]).collect();
        let t: Vec<_> = idx.iter().map(|k| target[k]).collect();
        let Ok(sample_model) = umeyama(&s, &t, true) else {
            continue; // degenerate sample
        };
        let count = count_inliers(
            &sample_model,
            source,
            target,
            &params.inlier_test,
            &mut mask,
        );
        if count <= best_count || count < 3 {
            continue;
        }
        // Refit on the inliers and re-count (two rounds).
        let (mut model, mut model_count) = (sample_model, count);
        let mut model_mask = mask.clone();
        for _ in 0..2 {
            let Some(m) = refit(source, target, &model_mask) else {
                break;
            };
            let c = count_inliers(&m, source, target, &params.inlier_test, &mut mask);
            if c < model_count {
                break;
            }
            model = m;
            model_count = c;
            model_mask.copy_from_slice(&mask);
        }
        if model_count > best_count {
            best = Some(model);
            best_count = model_count;
            best_mask = model_mask;
            needed = draws_needed(
                best_count as f64 / n as f64,
                3,
                params.confidence,
                params.iterations,
            );
        }
    }
    if best_count < params.min_inliers {
        return Ok(RansacResult {
            model: None,
            inliers: vec![false; n],
            num_inliers: 0,
            iterations: it,
        });
    }
    Ok(RansacResult {
        model: best,
        inliers: best_mask,
        num_inliers: best_count,
        iterations: it,
    })
}
