//! Inverted-file image database with DBoW2's L1 query.
//!
//! For a query `q` and entry `d` (both L1-normalised) DBoW2 accumulates over the words they
//! share `Σ (|q_w − d_w| − |q_w| − |d_w|)` and returns `−½` of it, which equals
//! `1 − ½‖q − d‖₁` ([`crate::l1_score`]). Entries sharing no word are not returned (score 0).

use crate::bow::BowVector;

/// One query result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BowHit {
    /// Entry id returned by [`BowDatabase::add`].
    pub entry: usize,
    pub score: f64,
}

/// Database of image vectors with an inverted file `word → [(entry, weight)]`.
#[derive(Debug, Clone, Default)]
pub struct BowDatabase {
    entries: Vec<BowVector>,
    inverted: Vec<Vec<(u32, f64)>>,
}

impl BowDatabase {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn entry(&self, id: usize) -> Option<&BowVector> {
        self.entries.get(id)
    }

    /// Adds a vector (normalised to unit L1 norm) and returns its entry id (0, 1, 2, …).
    pub fn add(&mut self, v: &BowVector) -> usize {
        let mut v = v.clone();
        v.normalize_l1();
        let id = self.entries.len();
        for &(w, value) in &v.0 {
            let w = w as usize;
            if self.inverted.len() <= w {
                self.inverted.resize(w + 1, Vec::new());
            }
            self.inverted[w].push((id as u32, value));
        }
        self.entries.push(v);
        id
    }

    /// The `k` best entries that `keep` accepts, by L1 score (descending, ties by entry id).
    pub fn query(&self, v: &BowVector, k: usize, keep: impl Fn(usize) -> bool) -> Vec<BowHit> {
        let mut q = v.clone();
        q.normalize_l1();
        let mut acc = vec![0.0f64; self.entries.len()];
        let mut touched = vec![false; self.entries.len()];
        for &(w, qv) in &q.0 {
            if let Some(list) = self.inverted.get(w as usize) {
                for &(e, dv) in list {
                    acc[e as usize] += (qv - dv).abs() - qv.abs() - dv.abs();
                    touched[e as usize] = true;
                }
            }
        }
        let mut hits: Vec<BowHit> = (0..self.entries.len())
            .filter(|&e| touched[e] && keep(e))
            .map(|e| BowHit {
                entry: e,
                score: -0.5 * acc[e],
            })
            .collect();
        hits.sort_by(|a, b| b.score.total_cmp(&a.score).then(a.entry.cmp(&b.entry)));
        hits.truncate(k);
        hits
    }
}
