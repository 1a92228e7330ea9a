//! recall@k on hand-computed examples, and the Gardens Point ground-truth file.

use loopd_index::vpr::{GroundTruth, rank_by_similarity, recall, recall_at};

#[test]
fn recall_known_answer() {
    let gt = GroundTruth::parse_csv("# c\nquery_index,ref_indices\n0,0 1\n1,5\n2,9\n").unwrap();
    // q0: hit at rank 1; q1: hit at rank 3; q2: never.
    let rankings = vec![
        vec![1, 4, 7],
        vec![2, 3, 5, 0, 1, 6],
        vec![0, 1, 2, 3, 4, 5],
    ];
    assert_eq!(recall_at(&rankings, &gt, 1), 1.0 / 3.0);
    assert_eq!(recall_at(&rankings, &gt, 2), 1.0 / 3.0);
    assert_eq!(recall_at(&rankings, &gt, 3), 2.0 / 3.0);
    let r = recall(&rankings, &gt);
    assert_eq!(
        (r.r1, r.r5, r.r10, r.queries),
        (1.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0, 3)
    );
    let sim = vec![vec![0.1, 0.9, 0.5], vec![0.3, 0.3, 0.7]];
    assert_eq!(rank_by_similarity(&sim), vec![vec![1, 2, 0], vec![2, 0, 1]]);
    assert!(
        GroundTruth::parse_csv("0,1\n2,3\n").is_err(),
        "out-of-order query index"
    );
    assert!(GroundTruth::parse_csv("0,x\n").is_err());
}

#[test]
fn gardens_point_ground_truth_parses() {
    let dir = shared_data().expect("shared/data not found: set LOOPD_SHARED to the shared folder");
    let gt = GroundTruth::from_csv(&dir.join("gardens_point_walking/ground_truth_vprbench.csv"))
        .unwrap();
    assert_eq!(gt.len(), 200);
    assert!(
        gt.matches[0].contains(&0) && gt.matches[0].contains(&2) && !gt.matches[0].contains(&3)
    );
    for (q, m) in gt.matches.iter().enumerate().skip(2).take(190) {
        assert!((q - 2..=q + 2).all(|r| m.contains(&r)), "query {q}: {m:?}");
    }
}

fn shared_data() -> Option<std::path::PathBuf> {
    if let Ok(s) = std::env::var("LOOPD_SHARED") {
        return Some(std::path::PathBuf::from(s).join("data"));
    }
    let mut dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        let cand = dir.join("shared/data");
        if cand.is_dir() {
            return Some(cand);
        }
        if !dir.pop() {
            return None;
        }
    }
}
