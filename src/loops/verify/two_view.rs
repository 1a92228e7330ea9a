//! The two-view place check (see the [module docs](super)): when no metric model can be
//! fitted, every keypoint of both keyframes is matched and a fundamental matrix fitted by RANSAC.

use loopd_features::FeatureSet;
use loopd_geometry::{FundamentalParams, ransac_fundamental};
use nalgebra::Vector2;

use super::matcher::PairMatcher;
use super::metric::Verification;
use crate::config::VerifyParams;
use crate::error::Result;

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
    let r = ransac_fundamental(&x1, &x2, &params)?;
    out.inliers = r.num_inliers;
    out.accepted = p.two_view_min_inliers > 0 && r.num_inliers >= p.two_view_min_inliers;
    Ok(out)
}
