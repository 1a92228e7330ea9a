//! Sparse bag-of-words vectors and DBoW2's L1 score.

/// Sparse vector of `(word id, weight)` sorted by word id, no duplicates.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BowVector(pub Vec<(u32, f64)>);

impl BowVector {
    /// From `(word, weight)` pairs in any order; weights of repeated words add up.
    pub fn from_pairs(mut pairs: Vec<(u32, f64)>) -> Self {
        pairs.sort_by_key(|p| p.0);
        let mut out: Vec<(u32, f64)> = Vec::with_capacity(pairs.len());
        for (w, v) in pairs {
            match out.last_mut() {
                Some(last) if last.0 == w => last.1 += v,
                _ => out.push((w, v)),
            }
        }
        BowVector(out)
    }

    pub fn l1_norm(&self) -> f64 {
        self.0.iter().map(|p| p.1.abs()).sum()
    }

    /// Divides by the L1 norm (no-op for the zero vector).
    pub fn normalize_l1(&mut self) {
        let n = self.l1_norm();
        if n > 0.0 {
            self.0.iter_mut().for_each(|p| p.1 /= n);
        }
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// DBoW2's L1 similarity `s(v, w) = 1 − ½ ‖v/‖v‖₁ − w/‖w‖₁‖₁ ∈ [0, 1]` (1 for identical
/// directions, 0 for disjoint supports). The zero vector scores 0 against everything.
pub fn l1_score(v: &BowVector, w: &BowVector) -> f64 {
    let (nv, nw) = (v.l1_norm(), w.l1_norm());
    if nv == 0.0 || nw == 0.0 {
        return 0.0;
    }
    let (mut i, mut j) = (0, 0);
    let mut dist = 0.0;
    while i < v.0.len() || j < w.0.len() {
        let wi = v.0.get(i).map_or(u32::MAX, |p| p.0);
        let wj = w.0.get(j).map_or(u32::MAX, |p| p.0);
        if wi == wj {
            dist += (v.0[i].1 / nv - w.0[j].1 / nw).abs();
            i += 1;
            j += 1;
        } else if wi < wj {
            dist += (v.0[i].1 / nv).abs();
            i += 1;
        } else {
            dist += (w.0[j].1 / nw).abs();
            j += 1;
        }
    }
    1.0 - 0.5 * dist
}
