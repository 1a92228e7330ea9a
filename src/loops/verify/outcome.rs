//! What a verification makes of a loop candidate: its status, inliers and reason.

use super::metric::Verification;
use super::two_view::TwoViewCheck;
use crate::config::VerifyParams;
use crate::domain::LoopStatus;

/// The verdict on one candidate, as it is recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopOutcome {
    /// `accepted`, `rejected` or `place` (the pose graph may later down-weight or reject).
    pub status: LoopStatus,
    /// RANSAC's inliers, or the two-view check's when it ran.
    pub inliers: usize,
    /// Empty when accepted, else every stage that refused it.
    pub reason: String,
}

/// The outcome of metric verification `v`, and of the two-view check when it ran (only when no
/// metric model could be tried; see [`super::two_view_fallback`]).
pub fn loop_outcome(
    v: &Verification,
    two_view: Option<&TwoViewCheck>,
    p: &VerifyParams,
) -> LoopOutcome {
    let (status, inliers, reason) = match two_view {
        None if v.accepted => (LoopStatus::Accepted, v.inliers, v.reason.clone()),
        None => (LoopStatus::Rejected, v.inliers, v.reason.clone()),
        Some(c) if c.accepted => (
            LoopStatus::Place,
            c.inliers,
            format!(
                "same place, no metric transform: {}; {}",
                v.reason,
                c.describe(p)
            ),
        ),
        Some(c) => (
            LoopStatus::Rejected,
            c.inliers,
            format!("{}; {}", v.reason, c.describe(p)),
        ),
    };
    LoopOutcome {
        status,
        inliers,
        reason,
    }
}
