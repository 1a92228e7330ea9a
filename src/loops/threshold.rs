//! The loop-detection similarity threshold: a rolling quantile of recent scores (the default), the
//! paper's adaptive rule, or a fixed value.
//!
//! ## The paper's rule (`mode = "paper"`)
//!
//! The paper (Zhang et al., "Loop Closure using AnyLoc Visual Place Recognition in DPV-SLAM")
//! collects "a small set (e.g. 5) of similarity scores from valid loop closure candidates",
//! takes their median as the initial `loop_thresh`, then "updates the loop_thresh with the
//! maximum observed threshold value". It leaves *valid* and the update open; loopd reads them so:
//!
//! * A **valid candidate** is the best-scoring retrieved keyframe of one query after the
//!   temporal exclusion (same session, fewer than `temporal_exclusion` keyframes apart) and the
//!   suppression around accepted loops. Each query contributes at most one score, whether or not
//!   it later passes verification: the threshold must be known before verification runs.
//! * **Bootstrap**: the first `n` valid scores are collected (no loop is attempted meanwhile);
//!   their median becomes the threshold.
//! * **Update**: afterwards every valid score enters a window of the last `n` valid scores; the
//!   *candidate threshold* is the window's median, and the threshold becomes
//!   `max(threshold, candidate)`. It never falls.
//!
//! A threshold that only rises is fragile where similarities drift upward (for example a camera
//! that looks at the same room for a long time): the window median can climb above the score
//! of the true loops that come later, and then every later loop is rejected. The state keeps a
//! history of every change so this can be seen (`GET /v1/sessions/{id}/threshold`), and the
//! end-to-end report counts the candidates rejected by the threshold that verification would
//! have accepted.
//!
//! ## The rolling quantile (`mode = "rolling"`, the default)
//!
//! The same bootstrap (the median of the first `n` valid scores), then after every valid score the
//! threshold is the `q`-quantile of the last `window` valid scores: it follows the score distribution of
//! the current surroundings down as well as up, so a stretch of high similarities (one room seen
//! for a long time) does not lock later loops out. About a fraction 1 − q of the queries passes;
//! the streak of consecutive passes, geometric verification and the pose graph's gates are what
//! reject false loops. The history keeps the last [`ROLLING_HISTORY`] changes.

use loopd_geometry::median;
use serde::{Deserialize, Serialize};

/// Changes a rolling threshold keeps in its history (the newest).
pub const ROLLING_HISTORY: usize = 64;

/// How the threshold is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ThresholdMode {
    /// A quantile of the recent valid scores, rising and falling (see the module docs).
    Rolling,
    /// The paper's adaptive rule, which only rises (see the module docs); stored states and
    /// configurations written before it was renamed say `adaptive`.
    #[serde(alias = "adaptive")]
    Paper,
    /// A constant (DPV-SLAM's DBoW2 threshold is 0.04).
    Fixed,
}

crate::domain::named_set!(ThresholdMode, "threshold mode", {
    Rolling => "rolling",
    Paper => "paper",
    Fixed => "fixed",
});

/// One change of the threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThresholdChange {
    /// Query keyframe whose score caused it.
    pub keyframe_id: u64,
    /// Value after the change.
    pub value: f64,
    /// Why it changed.
    pub reason: ThresholdChangeReason,
}

/// Why the threshold changed (serialised `bootstrap`, `raised` or `lowered`, as stored in the
/// session's pipeline state).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ThresholdChangeReason {
    /// The bootstrap median set it.
    Bootstrap,
    /// The window's median (quantile) rose above it.
    Raised,
    /// The window's quantile fell below it (rolling mode only).
    Lowered,
}

impl ThresholdChangeReason {
    /// `bootstrap`, `raised` or `lowered`.
    pub fn as_str(&self) -> &'static str {
        match self {
            ThresholdChangeReason::Bootstrap => "bootstrap",
            ThresholdChangeReason::Raised => "raised",
            ThresholdChangeReason::Lowered => "lowered",
        }
    }
}

/// The persistent threshold state of one session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThresholdState {
    /// Rolling, paper or fixed.
    pub mode: ThresholdMode,
    /// The quantile of the rolling mode (0.5 = the median; unused by the others).
    #[serde(default = "half")]
    pub quantile: f64,
    /// Scores in the rolling window (0: `bootstrap_count`, as the paper's rule).
    #[serde(default)]
    pub window: usize,
    /// Scores in the bootstrap median and in the running window.
    pub bootstrap_count: usize,
    /// The threshold, once set.
    pub value: Option<f64>,
    /// Scores collected while bootstrapping.
    pub collected: Vec<f64>,
    /// The last `bootstrap_count` valid scores.
    pub recent: Vec<f64>,
    /// Every change, oldest first.
    pub history: Vec<ThresholdChange>,
}

/// What the threshold says about one valid candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Still collecting scores: no loop is attempted.
    Bootstrapping,
    /// The score is below the threshold.
    Below {
        /// The threshold the score was compared with.
        threshold: f64,
    },
    /// The score reaches the threshold.
    Pass {
        /// The threshold the score was compared with.
        threshold: f64,
    },
}

fn half() -> f64 {
    0.5
}

impl ThresholdState {
    /// A new state of the paper's rule over `n ≥ 1` scores.
    pub fn paper(n: usize) -> Self {
        Self {
            mode: ThresholdMode::Paper,
            quantile: 0.5,
            window: 0,
            bootstrap_count: n.max(1),
            value: None,
            collected: Vec::new(),
            recent: Vec::new(),
            history: Vec::new(),
        }
    }

    /// A rolling state: bootstrap over `n ≥ 1` scores, then the `quantile` (clamped to [0, 1])
    /// of the last `window` (at least 1).
    pub fn rolling(n: usize, window: usize, quantile: f64) -> Self {
        Self {
            mode: ThresholdMode::Rolling,
            quantile: quantile.clamp(0.0, 1.0),
            window: window.max(1),
            ..Self::paper(n)
        }
    }

    /// A fixed threshold.
    pub fn fixed(value: f64) -> Self {
        Self {
            mode: ThresholdMode::Fixed,
            quantile: 0.5,
            window: 0,
            bootstrap_count: 0,
            value: Some(value),
            collected: Vec::new(),
            recent: Vec::new(),
            history: Vec::new(),
        }
    }

    /// Feeds the score of the valid candidate of query `keyframe_id` and judges it.
    ///
    /// The comparison uses the threshold *before* this score updates it, so a score cannot
    /// raise the bar it is judged against.
    pub fn observe(&mut self, keyframe_id: u64, score: f64) -> Verdict {
        if self.mode == ThresholdMode::Fixed {
            let t = self.value.unwrap_or(0.0);
            return if score >= t {
                Verdict::Pass { threshold: t }
            } else {
                Verdict::Below { threshold: t }
            };
        }
        let n = self.bootstrap_count;
        let Some(current) = self.value else {
            self.collected.push(score);
            self.push_recent(score);
            if self.collected.len() >= n {
                let m = median(&self.collected).expect("n ≥ 1 scores collected");
                self.value = Some(m);
                self.history.push(ThresholdChange {
                    keyframe_id,
                    value: m,
                    reason: ThresholdChangeReason::Bootstrap,
                });
            }
            return Verdict::Bootstrapping;
        };
        let verdict = if score >= current {
            Verdict::Pass { threshold: current }
        } else {
            Verdict::Below { threshold: current }
        };
        self.push_recent(score);
        if self.mode == ThresholdMode::Rolling {
            let q = quantile(&self.recent, self.quantile);
            if q != current {
                self.value = Some(q);
                self.history.push(ThresholdChange {
                    keyframe_id,
                    value: q,
                    reason: if q > current {
                        ThresholdChangeReason::Raised
                    } else {
                        ThresholdChangeReason::Lowered
                    },
                });
                if self.history.len() > ROLLING_HISTORY {
                    let drop = self.history.len() - ROLLING_HISTORY;
                    self.history.drain(..drop);
                }
            }
        } else if self.recent.len() >= n {
            let candidate = median(&self.recent).expect("n ≥ 1 recent scores");
            if candidate > current {
                self.value = Some(candidate);
                self.history.push(ThresholdChange {
                    keyframe_id,
                    value: candidate,
                    reason: ThresholdChangeReason::Raised,
                });
            }
        }
        verdict
    }

    fn push_recent(&mut self, score: f64) {
        if !score.is_finite() {
            return;
        }
        self.recent.push(score);
        let n = if self.window > 0 {
            self.window
        } else {
            self.bootstrap_count.max(1)
        };
        if self.recent.len() > n {
            let drop = self.recent.len() - n;
            self.recent.drain(..drop);
        }
    }
}

/// The `q`-quantile of `xs` (non-empty) by linear interpolation between order statistics
/// (numpy's default): position q·(n − 1) in the sorted values.
fn quantile(xs: &[f64], q: f64) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// numpy.quantile([0.1, 0.4, 0.2, 0.8], q) for q = 0, 0.25, 0.5, 0.9, 1: 0.1, 0.175, 0.3,
    /// 0.68, 0.8.
    #[test]
    fn quantile_matches_numpys_linear_rule() {
        let xs = [0.1, 0.4, 0.2, 0.8];
        for (q, want) in [
            (0.0, 0.1),
            (0.25, 0.175),
            (0.5, 0.3),
            (0.9, 0.68),
            (1.0, 0.8),
        ] {
            assert!((quantile(&xs, q) - want).abs() < 1e-12, "q {q}");
        }
    }

    #[test]
    fn rolling_threshold_falls_back_where_the_paper_rule_rejects_a_later_loop() {
        // The scores of a_rising_threshold_can_reject_a_later_true_loop, then a quieter stretch
        // (0.3) before the true loop at 0.6: the paper's threshold stays at its peak (0.84 after
        // 20 rising scores), the rolling median follows the quiet scores down and lets it pass.
        let scores: Vec<f64> = (0..20)
            .map(|k| 0.5 + 0.02 * k as f64)
            .chain(std::iter::repeat_n(0.3, 5))
            .collect();
        let mut paper = ThresholdState::paper(5);
        let mut rolling = ThresholdState::rolling(5, 5, 0.5);
        for (k, s) in scores.iter().enumerate() {
            paper.observe(k as u64, *s);
            rolling.observe(k as u64, *s);
        }
        assert!(matches!(paper.observe(25, 0.6), Verdict::Below { .. }));
        assert_eq!(rolling.value, Some(0.3));
        assert_eq!(rolling.observe(25, 0.6), Verdict::Pass { threshold: 0.3 });
        assert!(
            rolling
                .history
                .iter()
                .any(|c| c.reason == ThresholdChangeReason::Lowered)
        );
        // The bootstrap is the paper's: the median of the first five scores.
        assert_eq!(rolling.history[0].reason, ThresholdChangeReason::Bootstrap);
        assert!((rolling.history[0].value - 0.54).abs() < 1e-12);
    }

    #[test]
    fn rolling_history_is_bounded() {
        let mut t = ThresholdState::rolling(3, 3, 0.5);
        for k in 0..500 {
            t.observe(k, (k % 7) as f64 * 0.1);
        }
        assert!(t.history.len() <= ROLLING_HISTORY);
        let back: ThresholdState =
            serde_json::from_str(&serde_json::to_string(&t).unwrap()).unwrap();
        assert_eq!(back, t);
    }

    /// A state stored before the rename reads as the paper's rule.
    #[test]
    fn stored_adaptive_state_reads_as_paper() {
        let old = r#"{"mode":"adaptive","bootstrap_count":5,"value":0.4,"collected":[],"recent":[],"history":[]}"#;
        let t: ThresholdState = serde_json::from_str(old).unwrap();
        assert_eq!(t.mode, ThresholdMode::Paper);
        assert_eq!(t.quantile, 0.5);
    }

    #[test]
    fn bootstrap_takes_the_median_of_the_first_five_scores_and_attempts_nothing_before() {
        let mut t = ThresholdState::paper(5);
        for (k, s) in [0.3, 0.9, 0.5, 0.1, 0.7].into_iter().enumerate() {
            assert_eq!(t.observe(k as u64, s), Verdict::Bootstrapping);
        }
        // Sorted: 0.1 0.3 0.5 0.7 0.9.
        assert_eq!(t.value, Some(0.5));
        assert_eq!(t.history.len(), 1);
        assert_eq!(t.history[0].reason, ThresholdChangeReason::Bootstrap);
        assert_eq!(t.history[0].keyframe_id, 4);
        assert_eq!(t.observe(5, 0.49), Verdict::Below { threshold: 0.5 });
        assert_eq!(t.observe(6, 0.5), Verdict::Pass { threshold: 0.5 });
    }

    #[test]
    fn threshold_rises_to_the_window_median_and_never_falls() {
        let mut t = ThresholdState::paper(3);
        for (k, s) in [0.2, 0.4, 0.3].into_iter().enumerate() {
            t.observe(k as u64, s);
        }
        assert_eq!(t.value, Some(0.3));
        // Window becomes [0.4, 0.3, 0.8] → median 0.4 > 0.3: raised, judged against 0.3.
        assert_eq!(t.observe(3, 0.8), Verdict::Pass { threshold: 0.3 });
        assert_eq!(t.value, Some(0.4));
        // Low scores: window median falls, the threshold does not.
        for k in 4..10 {
            t.observe(k, 0.1);
        }
        assert_eq!(t.value, Some(0.4));
        let values: Vec<f64> = t.history.iter().map(|c| c.value).collect();
        assert!(values.windows(2).all(|w| w[1] > w[0]), "{values:?}");
    }

    #[test]
    fn a_rising_threshold_can_reject_a_later_true_loop() {
        // Scores that climb (a camera staring at one room), then a true loop at 0.6.
        let mut t = ThresholdState::paper(5);
        for k in 0..20 {
            t.observe(k, 0.5 + 0.02 * k as f64);
        }
        assert!(matches!(t.observe(20, 0.6), Verdict::Below { .. }));
    }

    #[test]
    fn fixed_mode_compares_with_the_constant() {
        let mut t = ThresholdState::fixed(0.04);
        assert_eq!(t.observe(0, 0.05), Verdict::Pass { threshold: 0.04 });
        assert_eq!(t.observe(1, 0.03), Verdict::Below { threshold: 0.04 });
        assert!(t.history.is_empty());
    }

    #[test]
    fn state_round_trips_through_json() {
        let mut t = ThresholdState::paper(5);
        for k in 0..7 {
            t.observe(k, k as f64 * 0.1);
        }
        let back: ThresholdState =
            serde_json::from_str(&serde_json::to_string(&t).unwrap()).unwrap();
        assert_eq!(back, t);
    }
}
