//! Vocabulary and database on real images.

mod common;

use common::{gardens, tum_frames};
use loopd_bovw::kmajority::{cluster, majority};
use loopd_bovw::{
    BowDatabase, Descriptor, GrayImage, OrbExtractor, OrbParams, Vocabulary, VocabularyParams,
    hamming, l1_score,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn descs(img: &GrayImage) -> Vec<Descriptor> {
    OrbExtractor::new(OrbParams::default())
        .unwrap()
        .detect_and_compute(img)
        .descriptors
}

#[test]
fn majority_and_clustering_known_answers() {
    let a = [0b0000_0111u8; 32];
    let b = [0b0000_0011u8; 32];
    let c = [0b0000_0001u8; 32];
    let all = [a, b, c];
    // bit 0: 3/3, bit 1: 2/3, bit 2: 1/3 → 0b011 (≥ ⌈3/2⌉ = 2)
    assert_eq!(majority(&all, &[0, 1, 2]), [0b0000_0011u8; 32]);
    // even count: ≥ n/2 members set the bit (DBoW2 FORB::meanValue): 2/2, 1/2, 1/2 → 0b111
    assert_eq!(majority(&all, &[0, 2]), [0b0000_0111u8; 32]);
    // Two well-separated groups are recovered exactly.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut data = Vec::new();
    for i in 0..40u8 {
        let mut d = if i < 20 { [0u8; 32] } else { [0xFFu8; 32] };
        d[(i % 32) as usize] ^= 1 << (i % 8);
        data.push(d);
    }
    let members: Vec<usize> = (0..data.len()).collect();
    let clusters = cluster(&data, &members, 2, 50, &mut rng);
    assert_eq!(clusters.len(), 2);
    for (centre, group) in &clusters {
        let low = group.iter().all(|&m| m < 20);
        let high = group.iter().all(|&m| m >= 20);
        assert!(low || high, "mixed cluster {group:?}");
        assert_eq!(group.len(), 20);
        assert!(hamming(centre, if low { &[0; 32] } else { &[0xFF; 32] }) == 0);
    }
}

#[test]
fn vocabulary_scores_self_one_and_ranks_near_duplicate_first() {
    // Vocabulary trained on TUM fr1/rpy frames (indoor), evaluated on Gardens Point (outdoor):
    // training and test sets are disjoint.
    let training: Vec<Vec<Descriptor>> = tum_frames(12, 40)
        .iter()
        .map(|p| descs(&GrayImage::open(p).unwrap()))
        .collect();
    let params = VocabularyParams {
        k: 10,
        levels: 4,
        ..VocabularyParams::default()
    };
    let voc = Vocabulary::build(&training, params).unwrap();
    assert!(voc.n_words() > 1000, "{} words", voc.n_words());

    // Tree structure: children after their parent, at most k of them, leaves numbered in order.
    let mut leaves = 0;
    for (i, n) in voc.nodes().iter().enumerate() {
        if n.n_children == 0 {
            assert_eq!(n.word as usize, leaves);
            leaves += 1;
        } else {
            assert!(n.first_child as usize > i && n.n_children as usize <= 10);
        }
    }
    assert_eq!(leaves, voc.n_words());

    let query_img = gardens("day_left", 100);
    let q = voc.transform(&descs(&query_img));
    assert!((q.l1_norm() - 1.0).abs() < 1e-12);
    assert!(
        (l1_score(&q, &q) - 1.0).abs() < 1e-12,
        "self score {}",
        l1_score(&q, &q)
    );

    // Database: far-away frames of the same traversal + TUM frames + a near-duplicate of the
    // query (the same view shifted by 6 px and darkened).
    let mut db = BowDatabase::new();
    let mut names = Vec::new();
    for i in [0usize, 30, 60, 140, 170, 199] {
        db.add(&voc.transform(&descs(&gardens("day_left", i))));
        names.push(format!("day_left/{i}"));
    }
    for p in tum_frames(97, 5) {
        db.add(&voc.transform(&descs(&GrayImage::open(&p).unwrap())));
        names.push(p.display().to_string());
    }
    let (w, h) = (query_img.width(), query_img.height());
    let shifted = query_img.crop(6, 4, w - 6, h - 4).unwrap();
    let darker = GrayImage::new(
        shifted.width(),
        shifted.height(),
        shifted
            .data()
            .iter()
            .map(|&v| (v as f32 * 0.8) as u8)
            .collect(),
    )
    .unwrap();
    let dup = db.add(&voc.transform(&descs(&darker)));
    names.push("near-duplicate".into());
    let hits = db.query(&q, 5, |_| true);
    assert_eq!(
        hits[0].entry,
        dup,
        "ranking: {:?}",
        hits.iter()
            .map(|h| (&names[h.entry], h.score))
            .collect::<Vec<_>>()
    );
    assert!(hits[0].score > 1.5 * hits[1].score, "{hits:?}");
    // Database scores equal the direct L1 score.
    for h in &hits {
        let direct = l1_score(&q, db.entry(h.entry).unwrap());
        assert!((h.score - direct).abs() < 1e-12);
    }
    // The query itself, once added, scores 1.
    let me = db.add(&q);
    let top = db.query(&q, 1, |_| true);
    assert_eq!(top[0].entry, me);
    assert!((top[0].score - 1.0).abs() < 1e-12);
    // An exclusion filter removes it again.
    let top = db.query(&q, 1, |e| e != me);
    assert_eq!(top[0].entry, dup);

    // Save / load round trip gives the same tree and the same vectors.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("voc.bin");
    voc.save(&path).unwrap();
    let back = Vocabulary::load(&path).unwrap();
    assert_eq!(back, voc);
    assert_eq!(back.model_id(), voc.model_id());
    assert_eq!(back.transform(&descs(&query_img)), q);
    let bytes = std::fs::read(&path).unwrap();
    assert!(Vocabulary::from_bytes(&bytes[..bytes.len() - 3]).is_err());
    let mut wrong_version = bytes.clone();
    wrong_version[8] = 9;
    let err = Vocabulary::from_bytes(&wrong_version)
        .unwrap_err()
        .to_string();
    assert!(err.contains("version 9"), "{err}");
}
