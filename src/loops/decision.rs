//! The decision on one queried keyframe: from its best retrieved candidate (after exclusion and
//! suppression, [`super::candidates`]) and the session's [`SelectionState`] to a
//! [`QueryDecision`], and the pair to verify when the streak completes.

use serde::{Deserialize, Serialize};

use super::candidates::{Candidate, SelectionParams, Streak};
use super::threshold::{ThresholdMode, ThresholdState, Verdict};

/// The per-session selection state persisted with each query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionState {
    /// The similarity threshold.
    pub threshold: ThresholdState,
    /// The streak of passing queries.
    pub streak: Streak,
}

impl SelectionState {
    /// The state of a session never queried: the threshold of `mode` (the rolling `quantile` of
    /// `window` scores after a `bootstrap`, the paper's rule over `bootstrap` scores, or the
    /// constant `fixed`) and no streak.
    pub fn fresh(
        mode: ThresholdMode,
        bootstrap: usize,
        window: usize,
        quantile: f64,
        fixed: f64,
    ) -> Self {
        Self {
            threshold: match mode {
                ThresholdMode::Rolling => ThresholdState::rolling(bootstrap, window, quantile),
                ThresholdMode::Paper => ThresholdState::paper(bootstrap),
                ThresholdMode::Fixed => ThresholdState::fixed(fixed),
            },
            streak: Streak::default(),
        }
    }
}

/// What a query decided. Stored as [`Self::as_str`] with the query.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum QueryDecision {
    /// Nothing was retrieved outside the exclusion and the suppression.
    NoCandidate,
    /// The adaptive threshold is still collecting its bootstrap scores.
    Bootstrap,
    /// The best candidate scored below the threshold.
    BelowThreshold,
    /// It passed, but the streak of consecutive passing queries is not long enough yet.
    Streak,
    /// The streak completed: its middle pair was verified.
    Attempted,
}

crate::domain::named_set!(QueryDecision, "query decision", {
    NoCandidate => "no-candidate",
    Bootstrap => "bootstrap",
    BelowThreshold => "below-threshold",
    Streak => "streak",
    Attempted => "attempted",
});

/// The pair to verify: `(query ordinal, query keyframe id, matched candidate)`.
pub type Attempt = (usize, u64, Candidate);

/// What one query decided, and what it records.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryOutcome {
    /// The decision.
    pub decision: QueryDecision,
    /// The best candidate, if any.
    pub candidate: Option<Candidate>,
    /// The threshold the candidate was compared with (none while bootstrapping).
    pub threshold: Option<f64>,
    /// The pair to verify, when the streak completed (the streak's middle pair, which may be an
    /// earlier query than this one).
    pub attempt: Option<Attempt>,
}

/// Decides query `(ordinal, keyframe_id)` of a session from its best candidate `best`,
/// updating `state` (the threshold sees the score; the streak grows or breaks).
pub fn decide(
    state: &mut SelectionState,
    ordinal: usize,
    keyframe_id: u64,
    best: Option<Candidate>,
    params: &SelectionParams,
) -> QueryOutcome {
    let mut out = QueryOutcome {
        decision: QueryDecision::NoCandidate,
        candidate: best.clone(),
        threshold: None,
        attempt: None,
    };
    let Some(c) = best else {
        state.streak.miss();
        return out;
    };
    match state.threshold.observe(keyframe_id, c.score) {
        Verdict::Bootstrapping => {
            state.streak.miss();
            out.decision = QueryDecision::Bootstrap;
        }
        Verdict::Below { threshold } => {
            state.streak.miss();
            out.threshold = Some(threshold);
            out.decision = QueryDecision::BelowThreshold;
        }
        Verdict::Pass { threshold } => {
            out.threshold = Some(threshold);
            match state.streak.pass(ordinal, keyframe_id, c, params) {
                None => out.decision = QueryDecision::Streak,
                Some(attempt) => {
                    out.decision = QueryDecision::Attempted;
                    out.attempt = Some(attempt);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(ordinal: usize, score: f64) -> Candidate {
        Candidate {
            session_id: "s".into(),
            keyframe_id: ordinal as u64,
            ordinal,
            timestamp_s: ordinal as f64,
            score,
        }
    }

    /// The paper's rule end to end on plain values: five bootstrap scores (median 0.5), then
    /// three consecutive passing queries verify the middle one; a miss or a low score breaks
    /// the streak.
    #[test]
    fn bootstrap_then_a_streak_of_three_attempts_the_middle_pair() {
        let p = SelectionParams::default();
        let mut s = SelectionState::fresh(ThresholdMode::Paper, 5, 5, 0.5, 0.0);
        for (k, score) in [0.3, 0.9, 0.5, 0.1, 0.7].into_iter().enumerate() {
            let o = decide(&mut s, 100 + k, k as u64, Some(cand(k, score)), &p);
            assert_eq!(o.decision, QueryDecision::Bootstrap);
            assert_eq!(o.threshold, None);
        }
        let o = decide(&mut s, 105, 5, Some(cand(5, 0.4)), &p);
        assert_eq!(
            (o.decision, o.threshold),
            (QueryDecision::BelowThreshold, Some(0.5))
        );
        assert_eq!(
            decide(&mut s, 106, 6, None, &p).decision,
            QueryDecision::NoCandidate
        );
        let d: Vec<_> = (107..110)
            .map(|q| decide(&mut s, q, q as u64, Some(cand(q - 100, 0.95)), &p))
            .collect();
        assert_eq!(d[0].decision, QueryDecision::Streak);
        assert_eq!(d[1].decision, QueryDecision::Streak);
        assert_eq!(d[2].decision, QueryDecision::Attempted);
        let (qo, qid, c) = d[2].attempt.clone().unwrap();
        assert_eq!((qo, qid, c.ordinal), (108, 108, 8));
        // The streak was cleared by the attempt.
        assert_eq!(
            decide(&mut s, 110, 110, Some(cand(10, 0.99)), &p).decision,
            QueryDecision::Streak
        );
    }

    #[test]
    fn decisions_round_trip_through_their_names() {
        for d in QueryDecision::ALL {
            assert_eq!(d.as_str().parse::<QueryDecision>(), Ok(d));
            assert_eq!(
                serde_json::to_string(&d).unwrap(),
                format!("\"{}\"", d.as_str())
            );
        }
        let err = "maybe".parse::<QueryDecision>().unwrap_err().to_string();
        assert!(
            err.contains("maybe") && err.contains("below-threshold"),
            "{err}"
        );
    }
}
