//! Visual place recognition evaluation: recall@k with a per-query list of true database
//! matches (VPR-Bench / Gardens Point `ground_truth_vprbench.csv`: `query_index,ref_indices`
//! with space-separated reference indices, ±2 frames; `#` lines are comments).
//!
//! recall@k = (number of queries whose k most similar database descriptors, by dot product,
//! contain a true match) / (number of queries with at least one true match in the database).

use std::path::{Path, PathBuf};

use crate::error::{PlaceError, Result};
use crate::vlad::dot;

/// True database indices per query index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GroundTruth {
    /// `positives[q]` = database indices that show query `q`'s place.
    pub positives: Vec<Vec<usize>>,
}

impl GroundTruth {
    /// Parses the VPR-Bench CSV text; indices `≥ db_len` are dropped (the Gardens Point file
    /// lists 200 and 201 for the last queries).
    pub fn parse(text: &str, db_len: usize) -> Result<Self> {
        let mut positives: Vec<Vec<usize>> = Vec::new();
        for (no, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') || line.starts_with("query_index") {
                continue;
            }
            let bad = || PlaceError::Input(format!("ground truth line {}: `{line}`", no + 1));
            let (q, refs) = line.split_once(',').ok_or_else(bad)?;
            let q: usize = q.trim().parse().map_err(|_| bad())?;
            let refs = refs
                .split_whitespace()
                .map(|r| r.parse::<usize>().map_err(|_| bad()))
                .collect::<Result<Vec<_>>>()?;
            if positives.len() <= q {
                positives.resize(q + 1, Vec::new());
            }
            positives[q] = refs.into_iter().filter(|&r| r < db_len).collect();
        }
        Ok(Self { positives })
    }

    /// Reads and parses a ground-truth file.
    pub fn load(path: &Path, db_len: usize) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| PlaceError::io(path, e))?;
        Self::parse(&text, db_len)
    }
}

/// Indices of the `k` largest dot products of `query` with the database rows, best first
/// (ties: lower index first).
pub fn top_k(db: &[Vec<f32>], query: &[f32], k: usize) -> Vec<usize> {
    let mut scored: Vec<(f32, usize)> = db
        .iter()
        .enumerate()
        .map(|(i, d)| (dot(d, query), i))
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    scored.into_iter().take(k).map(|(_, i)| i).collect()
}

/// Recall at each `k` in `ks`; also returns the number of queries evaluated.
pub fn recall_at_k(
    db: &[Vec<f32>],
    queries: &[Vec<f32>],
    gt: &GroundTruth,
    ks: &[usize],
) -> Result<(Vec<f64>, usize)> {
    recall_ranked(queries, gt, ks, |q, k| Ok(top_k(db, q, k)))
}

/// [`recall_at_k`] with the database held in the server's descriptor index
/// ([`loopd_index::FlatIndex`], int8 scan) stored in `precision`: the recall that the index's
/// storage precision leaves (`f32` gives [`recall_at_k`]'s answer, up to the order of equal
/// scores).
pub fn recall_at_k_indexed(
    db: &[Vec<f32>],
    queries: &[Vec<f32>],
    gt: &GroundTruth,
    ks: &[usize],
    precision: loopd_index::Precision,
) -> Result<(Vec<f64>, usize)> {
    let dim = db.first().map_or(0, Vec::len);
    let settings = loopd_index::DescriptorSettings::raw("eval-vpr", dim);
    let sid = settings.id();
    let mut index =
        loopd_index::FlatIndex::new(settings, precision).with_scan(loopd_index::Scan::Int8Bounded);
    let flat: Vec<f32> = db.iter().flatten().copied().collect();
    let ids: Vec<u64> = (0..db.len() as u64).collect();
    let index_error = |e: loopd_index::IndexError| PlaceError::Input(format!("index: {e}"));
    index
        .add_batch(&sid, &ids, &vec![0; db.len()], &flat)
        .map_err(index_error)?;
    let filter = loopd_index::QueryFilter::none();
    recall_ranked(queries, gt, ks, |q, k| {
        let hits = index.search(&sid, q, k, &filter).map_err(index_error)?;
        Ok(hits.iter().map(|h| h.id as usize).collect())
    })
}

/// Recall at each `k` in `ks` with `rank(query, k)` giving the `k` best database indices.
fn recall_ranked(
    queries: &[Vec<f32>],
    gt: &GroundTruth,
    ks: &[usize],
    mut rank: impl FnMut(&[f32], usize) -> Result<Vec<usize>>,
) -> Result<(Vec<f64>, usize)> {
    let kmax = ks.iter().copied().max().unwrap_or(1);
    let mut hits = vec![0usize; ks.len()];
    let mut evaluated = 0usize;
    for (q, desc) in queries.iter().enumerate() {
        let Some(pos) = gt.positives.get(q).filter(|p| !p.is_empty()) else {
            continue;
        };
        evaluated += 1;
        let ranked = rank(desc, kmax)?;
        for (h, &k) in hits.iter_mut().zip(ks) {
            if ranked.iter().take(k).any(|i| pos.contains(i)) {
                *h += 1;
            }
        }
    }
    if evaluated == 0 {
        return Err(PlaceError::Input(
            "no query has a true match in the database".into(),
        ));
    }
    Ok((
        hits.iter().map(|&h| h as f64 / evaluated as f64).collect(),
        evaluated,
    ))
}

/// Image files (`jpg`, `jpeg`, `png`) of a folder, sorted by name (index k = k-th file).
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| PlaceError::io(dir, e))?;
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(PlaceError::Input(format!(
            "no jpg/png images in {}",
            dir.display()
        )));
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_vprbench_csv_and_clips_out_of_range() {
        let text = "# comment\nquery_index,ref_indices\n0,0 1 2\n1,0 1 2 3\n2,1 2 3 4 5\n";
        let gt = GroundTruth::parse(text, 4).unwrap();
        assert_eq!(
            gt.positives,
            vec![vec![0, 1, 2], vec![0, 1, 2, 3], vec![1, 2, 3]]
        );
        assert!(GroundTruth::parse("0;1", 4).is_err());
    }

    #[test]
    fn recall_counts_hits_in_the_top_k() {
        // Database: unit axes e0..e3. Query 0 is nearest e0 (true match 0): hit at 1.
        // Query 1 ranks e3 > e2 > e1 (true match 1): hit only at k = 3.
        let e = |i: usize| {
            (0..4)
                .map(|j| if i == j { 1.0 } else { 0.0 })
                .collect::<Vec<f32>>()
        };
        let db: Vec<Vec<f32>> = (0..4).map(e).collect();
        let queries = vec![vec![0.9, 0.1, 0.0, 0.0], vec![0.0, 0.2, 0.5, 0.8]];
        let gt = GroundTruth {
            positives: vec![vec![0], vec![1]],
        };
        let (r, n) = recall_at_k(&db, &queries, &gt, &[1, 2, 3]).unwrap();
        assert_eq!(n, 2);
        assert_eq!(r, vec![0.5, 0.5, 1.0]);
        assert_eq!(top_k(&db, &queries[1], 2), vec![3, 2]);
        // The same through the descriptor index, in every storage precision (the axes and
        // these queries' ranking survive int8 rounding).
        use loopd_index::Precision;
        for p in [Precision::F32, Precision::F16, Precision::Int8] {
            let got = recall_at_k_indexed(&db, &queries, &gt, &[1, 2, 3], p).unwrap();
            assert_eq!(got, (vec![0.5, 0.5, 1.0], 2), "{p:?}");
        }
    }
}
