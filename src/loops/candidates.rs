//! Candidate selection after retrieval, as DPV-SLAM's classical loop closure
//! (`dpvo/loop_closure/retrieval/retrieval_dbow.py`), on keyframe *ordinals* (a keyframe's
//! position in its session, 0-based):
//!
//! 1. retrieval already excluded the query's temporal neighbours (same session, fewer than
//!    `temporal_exclusion` = 50 keyframes apart) and every keyframe newer than the query;
//! 2. **suppression**: a candidate `(i, j)` near an accepted loop `(a, b)` of the same pair of
//!    sessions, `(i − a)² + (j − b)² < r²` with `r = 50`, is dropped;
//! 3. **temporal consistency**: a candidate is attempted only when the last `consecutive_hits`
//!    (3) *consecutive* queries each produced one that passed the threshold; the middle one of the
//!    streak is verified (DPV-SLAM returns the middle pair) and the streak is cleared after each
//!    attempt. Optionally (`consistency_window > 0`, off in DPV-SLAM) the matched keyframes of
//!    the streak must also lie within that many keyframes of each other in one session.

use serde::{Deserialize, Serialize};

/// Candidate-selection settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SelectionParams {
    /// Same-session keyframes closer than this are never candidates (DPV-SLAM: 50).
    pub temporal_exclusion: usize,
    /// Consecutive passing queries needed before an attempt (DPV-SLAM: 3; 1 disables).
    pub consecutive_hits: usize,
    /// Radius around accepted loops in (i, j) ordinal space (DPV-SLAM: 50; 0 disables).
    pub suppression_radius: f64,
    /// Maximum spread of the streak's matched ordinals (0: not checked, as DPV-SLAM).
    pub consistency_window: usize,
}

impl Default for SelectionParams {
    fn default() -> Self {
        Self {
            temporal_exclusion: 50,
            consecutive_hits: 3,
            suppression_radius: 50.0,
            consistency_window: 0,
        }
    }
}

/// A retrieved keyframe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Its session.
    pub session_id: String,
    /// Its keyframe id.
    pub keyframe_id: u64,
    /// Its ordinal in its session.
    pub ordinal: usize,
    /// Descriptor similarity to the query.
    pub score: f64,
}

/// An accepted loop, for suppression.
#[derive(Debug, Clone, PartialEq)]
pub struct AcceptedLoop {
    /// Query session.
    pub query_session: String,
    /// Query ordinal.
    pub query_ordinal: usize,
    /// Match session.
    pub match_session: String,
    /// Match ordinal.
    pub match_ordinal: usize,
}

/// Whether `(query_session, i) ↔ c` lies within `radius` of an accepted loop of the same pair.
pub fn suppressed(
    query_session: &str,
    i: usize,
    c: &Candidate,
    accepted: &[AcceptedLoop],
    radius: f64,
) -> bool {
    if radius <= 0.0 {
        return false;
    }
    accepted.iter().any(|l| {
        let (a, b) = if l.query_session == query_session && l.match_session == c.session_id {
            (l.query_ordinal, l.match_ordinal)
        } else if l.match_session == query_session && l.query_session == c.session_id {
            (l.match_ordinal, l.query_ordinal)
        } else {
            return false;
        };
        let di = i as f64 - a as f64;
        let dj = c.ordinal as f64 - b as f64;
        di * di + dj * dj < radius * radius
    })
}

/// The streak of consecutive passing queries of one session.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Streak {
    /// `(query ordinal, query keyframe id, candidate)`, oldest first.
    pub hits: Vec<(usize, u64, Candidate)>,
}

impl Streak {
    /// Records that query `ordinal` passed with `c`; returns the pair to verify once the streak
    /// is long enough (the middle one), clearing the streak.
    pub fn pass(
        &mut self,
        ordinal: usize,
        keyframe_id: u64,
        c: Candidate,
        params: &SelectionParams,
    ) -> Option<(usize, u64, Candidate)> {
        if let Some((last, _, _)) = self.hits.last()
            && *last + 1 != ordinal
        {
            self.hits.clear();
        }
        self.hits.push((ordinal, keyframe_id, c));
        let need = params.consecutive_hits.max(1);
        if self.hits.len() > need {
            self.hits.remove(0);
        }
        if self.hits.len() < need {
            return None;
        }
        if params.consistency_window > 0 {
            let same = self
                .hits
                .iter()
                .all(|h| h.2.session_id == self.hits[0].2.session_id);
            let lo = self.hits.iter().map(|h| h.2.ordinal).min().unwrap_or(0);
            let hi = self.hits.iter().map(|h| h.2.ordinal).max().unwrap_or(0);
            if !same || hi - lo > params.consistency_window {
                // Not consistent: keep the newest hit as the start of a new streak.
                let newest = self.hits.pop();
                self.hits.clear();
                self.hits.extend(newest);
                return None;
            }
        }
        let mid = self.hits[need / 2].clone();
        self.hits.clear();
        Some(mid)
    }

    /// Query `ordinal` produced no passing candidate: the streak breaks.
    pub fn miss(&mut self) {
        self.hits.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(ordinal: usize) -> Candidate {
        Candidate {
            session_id: "s".into(),
            keyframe_id: ordinal as u64 * 10,
            ordinal,
            score: 0.5,
        }
    }

    #[test]
    fn three_consecutive_hits_verify_the_middle_pair_and_clear() {
        let p = SelectionParams::default();
        let mut s = Streak::default();
        assert!(s.pass(100, 1000, cand(10), &p).is_none());
        assert!(s.pass(101, 1010, cand(11), &p).is_none());
        let got = s.pass(102, 1020, cand(12), &p).unwrap();
        assert_eq!((got.0, got.2.ordinal), (101, 11));
        assert!(s.hits.is_empty());
    }

    #[test]
    fn a_gap_or_a_miss_restarts_the_streak() {
        let p = SelectionParams::default();
        let mut s = Streak::default();
        s.pass(100, 0, cand(10), &p);
        s.pass(101, 0, cand(11), &p);
        assert!(s.pass(103, 0, cand(12), &p).is_none());
        assert_eq!(s.hits.len(), 1);
        s.miss();
        assert!(s.pass(104, 0, cand(12), &p).is_none());
        assert!(s.pass(105, 0, cand(12), &p).is_none());
        assert!(s.pass(106, 0, cand(12), &p).is_some());
    }

    #[test]
    fn one_hit_suffices_when_consistency_is_off() {
        let p = SelectionParams {
            consecutive_hits: 1,
            ..Default::default()
        };
        let mut s = Streak::default();
        assert_eq!(s.pass(7, 70, cand(1), &p).unwrap().0, 7);
    }

    #[test]
    fn consistency_window_rejects_scattered_matches() {
        let p = SelectionParams {
            consistency_window: 5,
            ..Default::default()
        };
        let mut s = Streak::default();
        s.pass(100, 0, cand(10), &p);
        s.pass(101, 0, cand(40), &p);
        assert!(s.pass(102, 0, cand(12), &p).is_none());
        let mut s = Streak::default();
        s.pass(100, 0, cand(10), &p);
        s.pass(101, 0, cand(13), &p);
        assert!(s.pass(102, 0, cand(12), &p).is_some());
    }

    #[test]
    fn suppression_uses_the_radius_in_ordinal_space_of_the_same_session_pair() {
        let acc = [AcceptedLoop {
            query_session: "s".into(),
            query_ordinal: 200,
            match_session: "s".into(),
            match_ordinal: 20,
        }];
        // (230-200)² + (60-20)² = 900 + 1600 = 2500 = 50²: not strictly inside.
        assert!(!suppressed("s", 230, &cand(60), &acc, 50.0));
        assert!(suppressed("s", 229, &cand(60), &acc, 50.0));
        let mut other = cand(20);
        other.session_id = "t".into();
        assert!(!suppressed("s", 200, &other, &acc, 50.0));
        assert!(!suppressed("s", 200, &cand(20), &acc, 0.0));
    }
}
