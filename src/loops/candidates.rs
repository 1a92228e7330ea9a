//! Candidate selection after retrieval, as DPV-SLAM's classical loop closure
//! (`dpvo/loop_closure/retrieval/retrieval_dbow.py`), on keyframe *ordinals* (a keyframe's
//! position in its session, 0-based) and keyframe *timestamps* (seconds):
//!
//! 1. retrieval already excluded the query's temporal neighbours ([`excluded`]: same session,
//!    fewer than `temporal_exclusion` keyframes or `temporal_exclusion_secs` seconds apart) and
//!    every keyframe newer than the query;
//! 2. **suppression** ([`suppressed`]): a candidate `(i, j)` near an accepted loop `(a, b)` of the
//!    same pair of sessions, `(i − a)² + (j − b)² < r²` in ordinals or in seconds, is dropped;
//!
//! DPV-SLAM counts keyframes (exclusion and radius 50), so the span of its rules in time depends
//! on the front end's keyframe rate: loopd's defaults are in seconds (the keyframe rules are
//! kept, 0 = off).
//!
//! 3. **temporal consistency**: a candidate is attempted only when the last `consecutive_hits`
//!    (3) *consecutive* queries each produced one that passed the threshold; the middle one of the
//!    streak is verified (DPV-SLAM returns the middle pair) and the streak is cleared after each
//!    attempt. Optionally (`consistency_window > 0`, off in DPV-SLAM) the matched keyframes of
//!    the streak must also lie within that many keyframes of each other in one session.

use serde::{Deserialize, Serialize};

/// Candidate-selection settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SelectionParams {
    /// Same-session keyframes closer than this many keyframes are never candidates (DPV-SLAM:
    /// 50; 0 disables).
    pub temporal_exclusion: usize,
    /// Same-session keyframes closer than this in time (seconds) are never candidates (0
    /// disables).
    pub temporal_exclusion_secs: f64,
    /// Consecutive passing queries needed before an attempt (DPV-SLAM: 3; 1 disables).
    pub consecutive_hits: usize,
    /// Radius around accepted loops in (i, j) ordinal space (DPV-SLAM: 50; 0 disables).
    pub suppression_radius: f64,
    /// Radius around accepted loops in (t_i, t_j) time, seconds (0 disables).
    pub suppression_radius_secs: f64,
    /// Maximum spread of the streak's matched ordinals (0: not checked, as DPV-SLAM).
    pub consistency_window: usize,
}

impl Default for SelectionParams {
    fn default() -> Self {
        Self {
            temporal_exclusion: 50,
            temporal_exclusion_secs: 0.0,
            consecutive_hits: 3,
            suppression_radius: 50.0,
            suppression_radius_secs: 0.0,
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
    /// Its timestamp, seconds.
    #[serde(default)]
    pub timestamp_s: f64,
    /// Descriptor similarity to the query.
    pub score: f64,
}

/// A keyframe's place in its session: `(ordinal, timestamp in seconds)`.
pub type Stamp = (usize, f64);

/// An accepted loop, for suppression.
#[derive(Debug, Clone, PartialEq)]
pub struct AcceptedLoop {
    /// Query session.
    pub query_session: String,
    /// Query ordinal and timestamp.
    pub query: Stamp,
    /// Match session.
    pub match_session: String,
    /// Match ordinal and timestamp.
    pub matched: Stamp,
}

/// Whether a keyframe of session `key_session` at `key` is within the temporal exclusion of
/// query `query` of `query_session` (same session, fewer than `temporal_exclusion` keyframes or
/// `temporal_exclusion_secs` seconds before or after it), or newer than the query, or the query
/// itself.
pub fn excluded(
    query_session: &str,
    query: Stamp,
    key_session: &str,
    key: Stamp,
    params: &SelectionParams,
) -> bool {
    key_session == query_session
        && (key.0 + params.temporal_exclusion.max(1) > query.0
            || (params.temporal_exclusion_secs > 0.0
                && (query.1 - key.1).abs() < params.temporal_exclusion_secs))
}

/// Whether `(query_session, query) ↔ c` lies within the suppression radius (in ordinals, or in
/// seconds) of an accepted loop of the same pair of sessions.
pub fn suppressed(
    query_session: &str,
    query: Stamp,
    c: &Candidate,
    accepted: &[AcceptedLoop],
    params: &SelectionParams,
) -> bool {
    let (rk, rs) = (params.suppression_radius, params.suppression_radius_secs);
    if rk <= 0.0 && rs <= 0.0 {
        return false;
    }
    let inside = |di: f64, dj: f64, r: f64| r > 0.0 && di * di + dj * dj < r * r;
    accepted.iter().any(|l| {
        let (a, b) = if l.query_session == query_session && l.match_session == c.session_id {
            (l.query, l.matched)
        } else if l.match_session == query_session && l.query_session == c.session_id {
            (l.matched, l.query)
        } else {
            return false;
        };
        inside(
            query.0 as f64 - a.0 as f64,
            c.ordinal as f64 - b.0 as f64,
            rk,
        ) || inside(query.1 - a.1, c.timestamp_s - b.1, rs)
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
            timestamp_s: ordinal as f64 * 0.25,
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

    fn radii(keyframes: f64, secs: f64) -> SelectionParams {
        SelectionParams {
            suppression_radius: keyframes,
            suppression_radius_secs: secs,
            ..Default::default()
        }
    }

    #[test]
    fn suppression_uses_the_radius_in_ordinal_space_of_the_same_session_pair() {
        let acc = [AcceptedLoop {
            query_session: "s".into(),
            query: (200, 50.0),
            match_session: "s".into(),
            matched: (20, 5.0),
        }];
        let p = radii(50.0, 0.0);
        // (230-200)² + (60-20)² = 900 + 1600 = 2500 = 50²: not strictly inside.
        assert!(!suppressed("s", (230, 57.5), &cand(60), &acc, &p));
        assert!(suppressed("s", (229, 57.25), &cand(60), &acc, &p));
        let mut other = cand(20);
        other.session_id = "t".into();
        assert!(!suppressed("s", (200, 50.0), &other, &acc, &p));
        assert!(!suppressed(
            "s",
            (200, 50.0),
            &cand(20),
            &acc,
            &radii(0.0, 0.0)
        ));
    }

    /// In seconds: (t_i − 50)² + (t_j − 5)² < 2²; ordinals do not matter (here 4 keyframes per
    /// second, so 2 s span 8 keyframes).
    #[test]
    fn suppression_in_seconds_uses_the_timestamps() {
        let acc = [AcceptedLoop {
            query_session: "s".into(),
            query: (200, 50.0),
            match_session: "s".into(),
            matched: (20, 5.0),
        }];
        let p = radii(0.0, 2.0);
        // cand(24): t = 6.0; query at 51.5: 1.5² + 1² = 3.25 < 4.
        assert!(suppressed("s", (206, 51.5), &cand(24), &acc, &p));
        // cand(28): t = 7.0; 1.5² + 2² > 4.
        assert!(!suppressed("s", (206, 51.5), &cand(28), &acc, &p));
    }

    #[test]
    fn exclusion_in_keyframes_or_seconds_applies_to_the_same_session_only() {
        let keyframes = SelectionParams {
            temporal_exclusion: 10,
            temporal_exclusion_secs: 0.0,
            ..Default::default()
        };
        let secs = SelectionParams {
            temporal_exclusion: 0,
            temporal_exclusion_secs: 4.0,
            ..Default::default()
        };
        // 10 keyframes back, 1 s back (a fast keyframe rate): excluded by the count only.
        assert!(!excluded("s", (100, 30.0), "s", (90, 29.0), &keyframes));
        assert!(excluded("s", (100, 30.0), "s", (91, 29.1), &keyframes));
        assert!(excluded("s", (100, 30.0), "s", (90, 29.0), &secs));
        // 4 s back passes the time rule, 3.9 s does not.
        assert!(!excluded("s", (100, 30.0), "s", (60, 26.0), &secs));
        assert!(excluded("s", (100, 30.0), "s", (60, 26.1), &secs));
        // Other sessions are never excluded.
        assert!(!excluded("s", (100, 30.0), "t", (100, 30.0), &secs));
        // With both rules off, only newer keyframes are.
        let off = SelectionParams {
            temporal_exclusion: 0,
            temporal_exclusion_secs: 0.0,
            ..Default::default()
        };
        assert!(!excluded("s", (100, 30.0), "s", (99, 29.9), &off));
        assert!(excluded("s", (100, 30.0), "s", (101, 30.1), &off));
        assert!(excluded("s", (100, 30.0), "s", (100, 30.0), &off));
    }
}
