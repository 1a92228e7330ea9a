//! The int8-bounded scan against the brute-force f64 reference and the full f32 scan.

mod common;

use common::{brute_scores, brute_topk, gaussian, search_kept, unit_vectors};
use loopd_index::{
    DescriptorSettings, FlatIndex, Precision, QueryFilter, Scan, SearchOptions, SettingsId,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const DIM: usize = 96;

fn build(
    precision: Precision,
    scan: Scan,
    rows: &[f32],
    options: SearchOptions,
) -> (FlatIndex, SettingsId) {
    common::build(DIM, precision, scan, rows, options)
}

/// Rows clustered around a few centres: `normalise(c + spread·g)`. With `spread = 0.3` the
/// scores near the top differ by about as much as the int8 bound (≈ 0.02), so the scan keeps
/// some rows and prunes others; random unit vectors are the easy case (top scores far apart).
fn clustered(n: usize, centres: usize, spread: f64, seed: u64) -> Vec<f32> {
    let c = unit_vectors(centres, DIM, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 1);
    let mut out = Vec::with_capacity(n * DIM);
    for i in 0..n {
        let centre = &c[(i % centres) * DIM..(i % centres + 1) * DIM];
        let row: Vec<f64> = centre
            .iter()
            .map(|&v| f64::from(v) + spread * gaussian(&mut rng) / (DIM as f64).sqrt())
            .collect();
        let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt();
        out.extend(row.iter().map(|v| (v / norm) as f32));
    }
    out
}

/// `n` random unit rows and 12 queries, and `n` clustered rows (4 centres) with 12 queries near
/// the same centres, seeded from `seed`.
fn random_and_clustered(n: usize, seed: u64) -> [(&'static str, Vec<f32>, Vec<f32>); 2] {
    [
        (
            "random",
            unit_vectors(n, DIM, seed),
            unit_vectors(12, DIM, seed + 1),
        ),
        (
            "clustered",
            clustered(n, 4, 0.3, seed + 2),
            clustered(12, 4, 0.3, seed + 9),
        ),
    ]
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(*y))
        .sum()
}

/// The index's top 10 for each query under `filter` equals the brute-force top 10 of `rows`
/// among those `keep` accepts (rows in order, scores within 1e-5 of the f64 dot products, groups
/// as built); returns the expected rows per query.
fn assert_brute_topk(
    index: &FlatIndex,
    sid: &SettingsId,
    rows: &[f32],
    queries: &[f32],
    filter: &QueryFilter<'_>,
    keep: &dyn Fn(usize) -> bool,
    what: &str,
) -> Vec<Vec<usize>> {
    let got = index
        .search_batch(sid, queries, 10, std::slice::from_ref(filter))
        .unwrap();
    let mut wants = Vec::new();
    for (qi, (q, hits)) in queries.chunks(DIM).zip(&got).enumerate() {
        let scores = brute_scores(rows, DIM, q);
        let want = brute_topk(&scores, 10, keep);
        let got_rows: Vec<usize> = hits.iter().map(|h| (h.id - 1000) as usize).collect();
        assert_eq!(got_rows, want, "{what}, query {qi}, {filter:?}");
        for h in hits {
            let exact = scores[(h.id - 1000) as usize];
            assert!((f64::from(h.score) - exact).abs() < 1e-5, "{what}");
            assert_eq!(h.group, ((h.id - 1000) % 3) as u32);
        }
        wants.push(want);
    }
    wants
}

fn options() -> [SearchOptions; 3] {
    [
        SearchOptions {
            block_bytes: 41 * DIM,
            parallel: true,
        },
        SearchOptions {
            block_bytes: 41 * DIM,
            parallel: false,
        },
        SearchOptions::default(),
    ]
}

/// f32 storage: the int8 scan returns the brute-force top-k (ids, in order) with scores within
/// 1e-5 of the f64 dot products, on random and on clustered rows, with and without filters.
#[test]
fn int8_scan_on_f32_rows_returns_the_exact_topk() {
    let odd_only = |id: u64, _g: u32| id % 2 == 1;
    let filters = [
        QueryFilter::none(),
        QueryFilter::temporal(1, 3500, 1200),
        QueryFilter::none().with_predicate(&odd_only),
    ];
    let keeps: [&dyn Fn(usize) -> bool; 3] = [
        &|_| true,
        &|r| !(r % 3 == 1 && (2300..=4700).contains(&(1000 + r))),
        &|r| (1000 + r) % 2 == 1,
    ];
    for (name, rows, queries) in random_and_clustered(5000, 11) {
        for opts in options() {
            let (index, sid) = build(Precision::F32, Scan::Int8Bounded, &rows, opts);
            for (filter, keep) in filters.iter().zip(keeps) {
                assert_brute_topk(&index, &sid, &rows, &queries, filter, keep, name);
            }
        }
    }
}

/// f16 storage: the int8 scan returns what the full scan of the same stored (f16) values
/// returns: same ids and groups in the same order, scores within 1e-6.
#[test]
fn int8_scan_on_f16_rows_equals_the_full_scan() {
    for rows in [unit_vectors(4000, DIM, 21), clustered(4000, 3, 0.3, 22)] {
        let queries = unit_vectors(10, DIM, 23);
        let (full, sid) = build(Precision::F16, Scan::Full, &rows, SearchOptions::default());
        for opts in options() {
            let (int8, _) = build(Precision::F16, Scan::Int8Bounded, &rows, opts);
            let a = full
                .search_batch(&sid, &queries, 15, &[QueryFilter::none()])
                .unwrap();
            let b = int8
                .search_batch(&sid, &queries, 15, &[QueryFilter::none()])
                .unwrap();
            for (ha, hb) in a.iter().zip(&b) {
                assert_eq!(ha.len(), hb.len());
                for (x, y) in ha.iter().zip(hb) {
                    assert_eq!((x.id, x.group), (y.id, y.group));
                    assert!(
                        (x.score - y.score).abs() < 1e-6,
                        "{} vs {}",
                        x.score,
                        y.score
                    );
                }
            }
        }
    }
}

/// Rows added before and after switching the scan on are all searched; k above the number of
/// kept rows returns every kept row; memory accounting includes the codes.
#[test]
fn int8_scan_covers_rows_added_before_and_after_it_is_enabled() {
    let rows = unit_vectors(3000, DIM, 31);
    let queries = unit_vectors(4, DIM, 32);
    let settings = DescriptorSettings::raw("test-model", DIM);
    let sid = settings.id();
    let mut index = FlatIndex::new(settings, Precision::F32);
    let first: Vec<u64> = (0..1000).collect();
    index
        .add_batch(&sid, &first, &vec![0; 1000], &rows[..1000 * DIM])
        .unwrap();
    let mut index = index.with_scan(Scan::Int8Bounded);
    assert_eq!(index.scan(), Scan::Int8Bounded);
    for (i, row) in rows[1000 * DIM..].chunks(DIM).enumerate() {
        index.add(&sid, 1000 + i as u64, 0, row).unwrap();
    }
    for q in queries.chunks(DIM) {
        let want = brute_topk(&brute_scores(&rows, DIM, q), 7, |_| true);
        let got: Vec<usize> = index
            .search(&sid, q, 7, &QueryFilter::none())
            .unwrap()
            .iter()
            .map(|h| h.id as usize)
            .collect();
        assert_eq!(got, want);
    }
    let few = |id: u64, _: u32| id.is_multiple_of(1000);
    let three = search_kept(&index, &sid, &queries[..DIM], 50, &few);
    assert_eq!(
        three.iter().map(|h| h.id).collect::<Vec<_>>(),
        {
            let mut ids = vec![0u64, 1000, 2000];
            let q = &queries[..DIM];
            let score = |i: u64| dot(&rows[i as usize * DIM..(i as usize + 1) * DIM], q);
            ids.sort_by(|&a, &b| score(b).total_cmp(&score(a)));
            ids
        },
        "{three:?}"
    );
    assert_eq!(index.bytes_per_descriptor(), DIM * 4 + 12 + DIM + 12);
    // Zero rows and a zero query have a zero bound and score 0.
    index.add(&sid, 5000, 1, &[0.0; DIM]).unwrap();
    let only_zero = |_: u64, g: u32| g == 1;
    let z = search_kept(&index, &sid, &queries[..DIM], 3, &only_zero);
    assert_eq!(z.len(), 1);
    assert_eq!((z[0].id, z[0].score), (5000, 0.0));
    let hits = index
        .search(&sid, &[0.0; DIM], 2, &QueryFilter::none())
        .unwrap();
    assert_eq!(hits.iter().map(|h| h.id).collect::<Vec<_>>(), vec![0, 1]);
}

/// Int8 storage, written independently: `s = max|x|/127`, `c = round(x/s)`, `x̂ = s·c`.
fn quantised(rows: &[f32]) -> Vec<f32> {
    rows.chunks(DIM)
        .flat_map(|x| {
            let max = x.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let s = max / 127.0;
            x.iter()
                .map(move |&v| if s == 0.0 { 0.0 } else { s * (v / s).round() })
                .collect::<Vec<_>>()
        })
        .collect()
}

/// Int8 storage: both scans return the brute-force top-k of the independently quantised rows
/// (ids in order, scores within 1e-5 of their f64 dot products), with and without filters; the
/// stored rows are the quantised ones, not the originals (on clustered rows the original top-k
/// differs); memory is one byte per component plus 24 per row.
#[test]
fn int8_storage_returns_the_exact_topk_of_the_quantised_rows() {
    let odd_only = |id: u64, _g: u32| id % 2 == 1;
    let filters = [
        QueryFilter::none(),
        QueryFilter::none().with_predicate(&odd_only),
    ];
    let keeps: [&dyn Fn(usize) -> bool; 2] = [&|_| true, &|r| (1000 + r) % 2 == 1];
    let mut differs_from_unquantised = 0;
    for (name, mut rows, queries) in random_and_clustered(4000, 41) {
        rows[17 * DIM..18 * DIM].fill(0.0); // a zero row stays zero
        let stored = quantised(&rows);
        for scan in [Scan::Full, Scan::Int8Bounded] {
            for opts in options() {
                let (index, sid) = build(Precision::Int8, scan, &rows, opts);
                assert_eq!(index.bytes_per_descriptor(), DIM + 24);
                for (filter, keep) in filters.iter().zip(keeps) {
                    let what = format!("{name}, {scan:?}");
                    let wants =
                        assert_brute_topk(&index, &sid, &stored, &queries, filter, keep, &what);
                    for (q, want) in queries.chunks(DIM).zip(wants) {
                        let original = brute_topk(&brute_scores(&rows, DIM, q), 10, keep);
                        differs_from_unquantised += usize::from(original != want);
                    }
                }
            }
        }
    }
    assert!(
        differs_from_unquantised > 0,
        "the test cannot tell x̂ from x"
    );
}
