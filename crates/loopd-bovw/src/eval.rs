//! Visual place recognition with the BoVW baseline: image folders in, recall@1/5/10 out.

use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use loopd_index::vpr::{GroundTruth, Recall, recall};
use rayon::prelude::*;

use crate::{
    BovwError, BowDatabase as BovwDatabase, Descriptor, GrayImage, OrbExtractor, OrbParams,
    Vocabulary,
};

/// Image files (`.jpg`, `.jpeg`, `.png`, any case) directly inside `dir`, sorted by file name.
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>, BovwError> {
    let io = |source| BovwError::Io {
        path: dir.display().to_string(),
        source,
    };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase());
        if path.is_file() && matches!(ext.as_deref(), Some("jpg" | "jpeg" | "png")) {
            out.push(path);
        }
    }
    out.sort();
    if out.is_empty() {
        return Err(BovwError::NoImages(dir.display().to_string()));
    }
    Ok(out)
}

fn progress(len: usize, msg: &str) -> ProgressBar {
    let pb = ProgressBar::new(len as u64);
    if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {elapsed}") {
        pb.set_style(style);
    }
    pb.set_message(msg.to_string());
    pb
}

/// ORB descriptors of each image (in order), extracted in parallel.
pub fn extract_all(
    paths: &[PathBuf],
    orb: &OrbExtractor,
    label: &str,
) -> Result<Vec<Vec<Descriptor>>, BovwError> {
    let pb = progress(paths.len(), label);
    let out = paths
        .par_iter()
        .map(|p| {
            let img = GrayImage::open(p)?;
            let f = orb.detect_and_compute(&img);
            pb.inc(1);
            Ok(f.descriptors)
        })
        .collect::<Result<Vec<_>, BovwError>>();
    pb.finish_and_clear();
    out
}

/// Rankings (database indices, best first, at most `k`) of each query against the database.
pub fn rank_queries(
    vocab: &Vocabulary,
    db: &[Vec<Descriptor>],
    queries: &[Vec<Descriptor>],
    k: usize,
) -> Vec<Vec<usize>> {
    let mut database = BovwDatabase::new();
    for d in db {
        database.add(&vocab.transform(d));
    }
    queries
        .par_iter()
        .map(|q| {
            database
                .query(&vocab.transform(q), k, |_| true)
                .into_iter()
                .map(|h| h.entry)
                .collect()
        })
        .collect()
}

/// recall@1/5/10 of BoVW retrieval: every image of `query_dir` against all images of `db_dir`
/// (sorted by file name; image `i` is index `i` of the ground truth `gt_csv`,
/// `query_index,ref_indices` as in `gardens_point_walking/ground_truth_vprbench.csv`).
pub fn eval_vpr(
    db_dir: &Path,
    query_dir: &Path,
    gt_csv: &Path,
    vocab: &Vocabulary,
    orb: &OrbParams,
) -> Result<Recall, BovwError> {
    let gt = GroundTruth::from_csv(gt_csv)?;
    let db_paths = list_images(db_dir)?;
    let q_paths = list_images(query_dir)?;
    if q_paths.len() != gt.len() {
        return Err(BovwError::Eval(format!(
            "{} query images in {} but {} ground-truth rows in {}",
            q_paths.len(),
            query_dir.display(),
            gt.len(),
            gt_csv.display()
        )));
    }
    let orb = OrbExtractor::new(*orb)?;
    let db = extract_all(&db_paths, &orb, "database ORB")?;
    let queries = extract_all(&q_paths, &orb, "query ORB")?;
    let rankings = rank_queries(vocab, &db, &queries, 10);
    Ok(recall(&rankings, &gt))
}
