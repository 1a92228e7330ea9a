//! Visual place recognition evaluation: ground truth and recall@k.
//!
//! recall@k = fraction of queries for which at least one of the `k` best-ranked database
//! entries is a true match (VPR-Bench / AnyLoc convention).

use std::collections::HashSet;
use std::fmt;
use std::path::Path;

/// For each query index, the set of matching database indices.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    pub matches: Vec<HashSet<usize>>,
}

/// Error reading a ground-truth file.
#[derive(Debug, thiserror::Error)]
pub enum GroundTruthError {
    #[error("cannot read ground truth {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("ground truth line {line}: {message}")]
    Parse { line: usize, message: String },
}

impl GroundTruth {
    /// Parses the `query_index,ref_indices` CSV of `gardens_point_walking` (`#` comment lines,
    /// a header line, then `q,r1 r2 r3`). Query indices must be `0..n` in order.
    pub fn parse_csv(text: &str) -> Result<Self, GroundTruthError> {
        let mut matches = Vec::new();
        for (lineno, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') || line.starts_with("query_index") {
                continue;
            }
            let err = |message: String| GroundTruthError::Parse {
                line: lineno + 1,
                message,
            };
            let (q, refs) = line
                .split_once(',')
                .ok_or_else(|| err("expected `query_index,ref_indices`".into()))?;
            let q: usize = q
                .trim()
                .parse()
                .map_err(|e| err(format!("query index `{q}`: {e}")))?;
            if q != matches.len() {
                return Err(err(format!(
                    "query index {q} out of order (expected {})",
                    matches.len()
                )));
            }
            let set = refs
                .split_whitespace()
                .map(|r| {
                    r.parse::<usize>()
                        .map_err(|e| err(format!("ref index `{r}`: {e}")))
                })
                .collect::<Result<HashSet<_>, _>>()?;
            matches.push(set);
        }
        Ok(Self { matches })
    }

    pub fn from_csv(path: &Path) -> Result<Self, GroundTruthError> {
        let text = std::fs::read_to_string(path).map_err(|source| GroundTruthError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse_csv(&text)
    }

    pub fn len(&self) -> usize {
        self.matches.len()
    }

    pub fn is_empty(&self) -> bool {
        self.matches.is_empty()
    }
}

/// recall@1/5/10 in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recall {
    pub r1: f64,
    pub r5: f64,
    pub r10: f64,
    /// Number of queries evaluated.
    pub queries: usize,
}

impl fmt::Display for Recall {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "R@1 {:.1} %  R@5 {:.1} %  R@10 {:.1} %  ({} queries)",
            100.0 * self.r1,
            100.0 * self.r5,
            100.0 * self.r10,
            self.queries
        )
    }
}

/// Fraction of queries with a true match among the first `k` of their ranking.
/// `rankings[q]` lists database indices best first.
pub fn recall_at(rankings: &[Vec<usize>], gt: &GroundTruth, k: usize) -> f64 {
    if rankings.is_empty() {
        return 0.0;
    }
    let hits = rankings
        .iter()
        .enumerate()
        .filter(|(q, ranked)| {
            gt.matches
                .get(*q)
                .is_some_and(|m| ranked.iter().take(k).any(|d| m.contains(d)))
        })
        .count();
    hits as f64 / rankings.len() as f64
}

/// recall@1/5/10 of `rankings` (one per query, in query order).
pub fn recall(rankings: &[Vec<usize>], gt: &GroundTruth) -> Recall {
    Recall {
        r1: recall_at(rankings, gt, 1),
        r5: recall_at(rankings, gt, 5),
        r10: recall_at(rankings, gt, 10),
        queries: rankings.len(),
    }
}

/// Rankings from a dense similarity matrix `sim[q][d]` (higher is more similar), best first,
/// ties by database index.
pub fn rank_by_similarity(sim: &[Vec<f32>]) -> Vec<Vec<usize>> {
    sim.iter()
        .map(|row| {
            let mut idx: Vec<usize> = (0..row.len()).collect();
            idx.sort_by(|&a, &b| row[b].total_cmp(&row[a]).then(a.cmp(&b)));
            idx
        })
        .collect()
}
