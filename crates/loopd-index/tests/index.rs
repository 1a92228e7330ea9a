//! The flat index against a brute-force f64 reference on random data.

mod common;

use common::{brute_scores, brute_topk, search_kept, unit_vectors};
use loopd_index::{
    DescriptorSettings, ExcludeRange, FlatIndex, IndexError, Precision, QueryFilter, Scan,
    SearchOptions, SettingsId,
};

const DIM: usize = 96;
const N: usize = 5000;

fn build(precision: Precision, rows: &[f32], options: SearchOptions) -> (FlatIndex, SettingsId) {
    common::build(DIM, precision, Scan::Full, rows, options)
}

/// Small blocks so that the scan really crosses many blocks and threads.
fn small_blocks(parallel: bool) -> SearchOptions {
    SearchOptions {
        block_bytes: 37 * 4 * DIM,
        parallel,
    }
}

#[test]
fn f32_topk_equals_brute_force() {
    let rows = unit_vectors(N, DIM, 1);
    let queries = unit_vectors(25, DIM, 2);
    for options in [
        small_blocks(true),
        small_blocks(false),
        SearchOptions::default(),
    ] {
        let (index, sid) = build(Precision::F32, &rows, options);
        let got = index
            .search_batch(&sid, &queries, 10, &[QueryFilter::none()])
            .unwrap();
        for (q, hits) in queries.chunks(DIM).zip(&got) {
            let scores = brute_scores(&rows, DIM, q);
            let want = brute_topk(&scores, 10, |_| true);
            let got_rows: Vec<usize> = hits.iter().map(|h| (h.id - 1000) as usize).collect();
            assert_eq!(got_rows, want);
            for h in hits {
                let exact = scores[(h.id - 1000) as usize];
                assert!(
                    (h.score as f64 - exact).abs() < 1e-5,
                    "{} vs {exact}",
                    h.score
                );
                assert_eq!(h.group, ((h.id - 1000) % 3) as u32);
            }
        }
        // The single-query path (GEMV kernel) gives the same ids as the batch path (GEMM kernel);
        // scores may differ in the last bits (another summation order).
        let one = index
            .search(&sid, &queries[..DIM], 10, &QueryFilter::none())
            .unwrap();
        assert_eq!(one.len(), got[0].len());
        for (a, b) in one.iter().zip(&got[0]) {
            assert_eq!((a.id, a.group), (b.id, b.group));
            assert!((a.score - b.score).abs() < 1e-6);
        }
    }
}

/// f16 storage: every returned score is within 1e-3 of the exact f64 dot product of the same
/// pair (per-component rounding ≤ 2⁻¹¹ relative, so |Δ| ≤ 2⁻¹¹·Σ|x_i q_i| ≤ 4.9e-4 for unit
/// vectors, plus f32 accumulation), and recall of the exact top-10 is ≥ 0.95.
#[test]
fn f16_topk_close_to_brute_force() {
    let rows = unit_vectors(N, DIM, 3);
    let queries = unit_vectors(40, DIM, 4);
    let (index, sid) = build(Precision::F16, &rows, small_blocks(true));
    let got = index
        .search_batch(&sid, &queries, 10, &[QueryFilter::none()])
        .unwrap();
    let (mut found, mut total) = (0usize, 0usize);
    for (q, hits) in queries.chunks(DIM).zip(&got) {
        let scores = brute_scores(&rows, DIM, q);
        let want = brute_topk(&scores, 10, |_| true);
        for h in hits {
            let exact = scores[(h.id - 1000) as usize];
            assert!(
                (h.score as f64 - exact).abs() < 1e-3,
                "{} vs {exact}",
                h.score
            );
        }
        found += want
            .iter()
            .filter(|w| hits.iter().any(|h| (h.id - 1000) as usize == **w))
            .count();
        total += want.len();
    }
    let recall = found as f64 / total as f64;
    assert!(recall >= 0.95, "f16 recall of the exact top-10: {recall}");
}

#[test]
fn exclusion_filters_match_brute_force() {
    let rows = unit_vectors(N, DIM, 5);
    let queries = unit_vectors(6, DIM, 6);
    let (index, sid) = build(Precision::F32, &rows, small_blocks(true));
    let odd_only = |id: u64, _g: u32| id % 2 == 1;
    let filters = vec![
        // temporal neighbours of id 1000+2500 within group 1
        QueryFilter::temporal(1, 3500, 1200),
        QueryFilter {
            exclude_groups: vec![0, 2],
            ..Default::default()
        },
        QueryFilter {
            only_groups: Some(vec![2]),
            ..Default::default()
        },
        QueryFilter::none().with_predicate(&odd_only),
        QueryFilter {
            exclude_ranges: vec![ExcludeRange {
                group: None,
                ids: 0..4000,
            }],
            ..Default::default()
        },
        QueryFilter::none(),
    ];
    let keeps: Vec<Box<dyn Fn(usize) -> bool>> = vec![
        Box::new(|r| !(r % 3 == 1 && (2300..=4700).contains(&(1000 + r)))),
        Box::new(|r| r % 3 == 1),
        Box::new(|r| r % 3 == 2),
        Box::new(|r| (1000 + r) % 2 == 1),
        Box::new(|r| 1000 + r >= 4000),
        Box::new(|_| true),
    ];
    let got = index.search_batch(&sid, &queries, 15, &filters).unwrap();
    for ((q, hits), keep) in queries.chunks(DIM).zip(&got).zip(&keeps) {
        let scores = brute_scores(&rows, DIM, q);
        let want = brute_topk(&scores, 15, keep);
        let got_rows: Vec<usize> = hits.iter().map(|h| (h.id - 1000) as usize).collect();
        assert_eq!(got_rows, want);
    }
    // A filter that keeps nothing gives no hits; k larger than what is kept gives all kept.
    let nothing = |_: u64, _: u32| false;
    let empty = search_kept(&index, &sid, &queries[..DIM], 5, &nothing);
    assert!(empty.is_empty());
    let few = |id: u64, _: u32| id < 1003;
    let three = search_kept(&index, &sid, &queries[..DIM], 50, &few);
    assert_eq!(three.len(), 3);
}

#[test]
fn mismatched_settings_are_refused() {
    let rows = unit_vectors(100, DIM, 7);
    let (mut index, sid) = build(Precision::F16, &rows, SearchOptions::default());
    let other_model = DescriptorSettings::raw("other-model", DIM).id();
    let whitened = DescriptorSettings {
        model_id: "test-model".into(),
        dim: DIM,
        whitening_id: Some(42),
    }
    .id();
    for bad in [&other_model, &whitened] {
        let err = index
            .search(bad, &rows[..DIM], 3, &QueryFilter::none())
            .unwrap_err();
        assert_eq!(
            err,
            IndexError::SettingsMismatch {
                expected: sid.0.clone(),
                got: bad.0.clone()
            }
        );
        assert!(matches!(
            index.add(bad, 1, 0, &rows[..DIM]),
            Err(IndexError::SettingsMismatch { .. })
        ));
    }
    assert_eq!(index.len(), 100, "refused adds must not change the index");
    // Wrong dimension, non-finite values and k = 0 are refused with named errors.
    assert!(matches!(
        index.search(&sid, &rows[..DIM - 1], 3, &QueryFilter::none()),
        Err(IndexError::DimensionMismatch { .. })
    ));
    // A single query of several rows' length (a descriptor of a larger dimension) is refused,
    // not read as a batch.
    assert_eq!(
        index.search(&sid, &rows[..2 * DIM], 3, &QueryFilter::none()),
        Err(IndexError::DimensionMismatch {
            what: "query",
            expected: DIM,
            got: 2 * DIM
        })
    );
    let mut nan = rows[..DIM].to_vec();
    nan[7] = f32::NAN;
    assert_eq!(
        index.add(&sid, 1, 0, &nan),
        Err(IndexError::NonFinite {
            what: "descriptors",
            index: 7
        })
    );
    assert_eq!(
        index.search(&sid, &rows[..DIM], 0, &QueryFilter::none()),
        Err(IndexError::ZeroK)
    );
}

#[test]
fn incremental_append_sees_new_entries() {
    let rows = unit_vectors(3000, DIM, 8);
    let queries = unit_vectors(5, DIM, 9);
    let settings = DescriptorSettings::raw("test-model", DIM);
    let sid = settings.id();
    let mut index = FlatIndex::new(settings, Precision::F32).with_options(small_blocks(true));
    for (chunk_no, chunk) in rows.chunks(700 * DIM).enumerate() {
        let start = chunk_no * 700;
        for (i, row) in chunk.chunks(DIM).enumerate() {
            index.add(&sid, (start + i) as u64, 0, row).unwrap();
        }
        let stored = &rows[..index.len() * DIM];
        for q in queries.chunks(DIM) {
            let want = brute_topk(&brute_scores(stored, DIM, q), 7, |_| true);
            let got: Vec<usize> = index
                .search(&sid, q, 7, &QueryFilter::none())
                .unwrap()
                .iter()
                .map(|h| h.id as usize)
                .collect();
            assert_eq!(got, want, "after {} entries", index.len());
        }
    }
    assert_eq!(index.len(), 3000);
    assert_eq!(index.bytes_per_descriptor(), DIM * 4 + 12);
}
