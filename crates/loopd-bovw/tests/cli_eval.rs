//! The CLI entry points end to end on a small real subset: build a vocabulary on TUM fr1/rpy
//! frames with `run_vocab_build`, then `eval_vpr` on the first 40 Gardens Point frames
//! (database day_left, queries day_right).

mod common;

use std::path::Path;

use common::shared_data;
use loopd_bovw::cli::{VocabBuildArgs, run_vocab_build};
use loopd_bovw::{BovwError, OrbParams, Vocabulary, eval_vpr};

const N: usize = 40;

fn link_subset(src: &Path, dst: &Path, n: usize) {
    std::fs::create_dir_all(dst).unwrap();
    for i in 0..n {
        let name = format!("Image{i:03}.jpg");
        std::os::unix::fs::symlink(src.join(&name), dst.join(&name)).unwrap();
    }
}

#[test]
fn vocab_build_then_eval_vpr_on_a_subset() {
    let data = shared_data();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("tum.bovw");
    run_vocab_build(&VocabBuildArgs {
        images: vec![data.join("tum_fr1_rpy/rgb")],
        out: out.clone(),
        branching: 10,
        levels: 3,
        features: 500,
        stride: 24,
        seed: 0,
    })
    .unwrap();
    let voc = Vocabulary::load(&out).unwrap();
    assert!(
        voc.n_words() > 300 && voc.n_words() <= 1000,
        "{} words",
        voc.n_words()
    );

    let gp = data.join("gardens_point_walking");
    let (db, query) = (tmp.path().join("db"), tmp.path().join("query"));
    link_subset(&gp.join("day_left"), &db, N);
    link_subset(&gp.join("day_right"), &query, N);
    // ±2-frame ground truth clipped to the subset.
    let mut gt = String::from("query_index,ref_indices\n");
    for q in 0..N {
        let refs: Vec<String> = (q.saturating_sub(2)..=(q + 2).min(N - 1))
            .map(|r| r.to_string())
            .collect();
        gt.push_str(&format!("{q},{}\n", refs.join(" ")));
    }
    let gt_path = tmp.path().join("gt.csv");
    std::fs::write(&gt_path, &gt).unwrap();

    let r = eval_vpr(&db, &query, &gt_path, &voc, &OrbParams::default()).unwrap();
    eprintln!("subset day_left/day_right, TUM vocabulary k10 L3: {r}");
    assert_eq!(r.queries, N);
    assert!(r.r1 <= r.r5 && r.r5 <= r.r10);
    // Chance level for R@1 is about 5/40; BoVW does far better on day/day.
    assert!(r.r1 >= 0.3, "{r}");

    // A ground truth with another number of rows than query images is refused by name.
    std::fs::write(&gt_path, "query_index,ref_indices\n0,0 1 2\n").unwrap();
    let err = eval_vpr(&db, &query, &gt_path, &voc, &OrbParams::default()).unwrap_err();
    assert!(matches!(err, BovwError::Eval(_)), "{err}");
    assert!(err.to_string().contains("40 query images"), "{err}");
}
