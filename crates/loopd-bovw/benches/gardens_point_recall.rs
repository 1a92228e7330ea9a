//! Gardens Point Walking recall@1/5/10 for the BoVW baseline (DBoW2-style ORB + vocabulary).
//!
//! Database `day_left`; queries `night_right` and `day_right`; ±2-frame ground truth
//! (`ground_truth_vprbench.csv`). Vocabularies are never built on the queried traversal:
//! * `tum`: TUM fr1/rpy frames (indoor, a different data set), every `LOOPD_TUM_STRIDE`-th (2);
//! * `cross`: the other right-hand traversal (`day_right` when querying `night_right`,
//!   `night_right` when querying `day_right`).
//!
//! `cargo bench -p loopd-bovw --bench gardens_point_recall`; `LOOPD_BOVW_LEVELS` (default `4,5`),
//! `LOOPD_BOVW_K` (default 10), `LOOPD_SHARED` to point at the shared folder.

use std::path::PathBuf;
use std::time::Instant;

use loopd_bovw::eval::{extract_all, list_images, rank_queries};
use loopd_bovw::{Descriptor, OrbExtractor, OrbParams, Vocabulary, VocabularyParams};
use loopd_index::vpr::{GroundTruth, recall};

fn shared_data() -> PathBuf {
    if let Ok(s) = std::env::var("LOOPD_SHARED") {
        return PathBuf::from(s).join("data");
    }
    let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        let cand = dir.join("shared/data");
        if cand.is_dir() {
            return cand;
        }
        assert!(dir.pop(), "shared/data not found; set LOOPD_SHARED");
    }
}

fn main() -> anyhow::Result<()> {
    let data = shared_data();
    let gp = data.join("gardens_point_walking");
    let gt = GroundTruth::from_csv(&gp.join("ground_truth_vprbench.csv"))?;
    let levels: Vec<usize> = std::env::var("LOOPD_BOVW_LEVELS")
        .unwrap_or_else(|_| "4,5".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let k: usize = std::env::var("LOOPD_BOVW_K")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let tum_stride: usize = std::env::var("LOOPD_TUM_STRIDE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    let orb = OrbExtractor::new(OrbParams::default())?;

    let t = Instant::now();
    let mut feats = std::collections::HashMap::<&str, Vec<Vec<Descriptor>>>::new();
    for name in ["day_left", "day_right", "night_right"] {
        feats.insert(
            name,
            extract_all(&list_images(&gp.join(name))?, &orb, name)?,
        );
    }
    let tum_paths: Vec<PathBuf> = list_images(&data.join("tum_fr1_rpy/rgb"))?
        .into_iter()
        .step_by(tum_stride)
        .collect();
    feats.insert("tum", extract_all(&tum_paths, &orb, "tum_fr1_rpy")?);
    let n_img = 600 + tum_paths.len();
    println!(
        "ORB (500 features, 8 levels, 1.2) on {n_img} images: {:.1} s ({:.1} ms/image, {} threads)",
        t.elapsed().as_secs_f64(),
        t.elapsed().as_secs_f64() * 1e3 / n_img as f64,
        rayon::current_num_threads()
    );

    println!(
        "| query | vocabulary trained on | k | L | words | build s | R@1 % | R@5 % | R@10 % |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for &l in &levels {
        let params = VocabularyParams {
            k,
            levels: l,
            ..VocabularyParams::default()
        };
        let mut vocabs: Vec<(&str, Vocabulary, f64)> = Vec::new();
        for train in ["tum", "day_right", "night_right"] {
            let t = Instant::now();
            let v = Vocabulary::build(&feats[train], params)?;
            vocabs.push((train, v, t.elapsed().as_secs_f64()));
        }
        for query in ["night_right", "day_right"] {
            for (train, voc, secs) in &vocabs {
                if *train == query {
                    continue; // never train on the queried traversal
                }
                let rankings = rank_queries(voc, &feats["day_left"], &feats[query], 10);
                let r = recall(&rankings, &gt);
                let label = if *train == "tum" {
                    format!(
                        "tum_fr1_rpy (every {tum_stride}th, {} frames)",
                        tum_paths.len()
                    )
                } else {
                    train.to_string()
                };
                println!(
                    "| {query} | {label} | {k} | {l} | {} | {secs:.1} | {:.1} | {:.1} | {:.1} |",
                    voc.n_words(),
                    100.0 * r.r1,
                    100.0 * r.r5,
                    100.0 * r.r10
                );
            }
        }
    }
    Ok(())
}
