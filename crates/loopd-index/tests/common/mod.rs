//! Shared helpers: seeded random unit vectors and a brute-force f64 reference.
#![allow(dead_code)]

use loopd_index::{
    DescriptorSettings, FlatIndex, Hit, Precision, QueryFilter, Scan, SearchOptions, SettingsId,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `n` random unit vectors of `dim` components (row-major), uniform on the sphere via
/// normalised Gaussians (Box–Muller).
pub fn unit_vectors(n: usize, dim: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(n * dim);
    for _ in 0..n {
        let row: Vec<f64> = (0..dim).map(|_| gaussian(&mut rng)).collect();
        let norm = row.iter().map(|v| v * v).sum::<f64>().sqrt();
        out.extend(row.iter().map(|v| (v / norm) as f32));
    }
    out
}

pub fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Exact scores in f64 of every row against `q`.
pub fn brute_scores(rows: &[f32], dim: usize, q: &[f32]) -> Vec<f64> {
    rows.chunks(dim)
        .map(|r| r.iter().zip(q).map(|(a, b)| *a as f64 * *b as f64).sum())
        .collect()
}

/// Indices of the top-k of `scores` among those `keep` accepts, best first (ties by index).
pub fn brute_topk(scores: &[f64], k: usize, keep: impl Fn(usize) -> bool) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..scores.len()).filter(|&i| keep(i)).collect();
    idx.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    idx.truncate(k);
    idx
}

/// An index of the row-major `rows` (`dim` each) under model `test-model`: id `1000 + row`,
/// group `row % 3`.
pub fn build(
    dim: usize,
    precision: Precision,
    scan: Scan,
    rows: &[f32],
    options: SearchOptions,
) -> (FlatIndex, SettingsId) {
    let settings = DescriptorSettings::raw("test-model", dim);
    let sid = settings.id();
    let mut index = FlatIndex::new(settings, precision)
        .with_options(options)
        .with_scan(scan);
    let n = rows.len() / dim;
    let ids: Vec<u64> = (0..n as u64).map(|i| 1000 + i).collect();
    let groups: Vec<u32> = (0..n as u32).map(|i| i % 3).collect();
    index.add_batch(&sid, &ids, &groups, rows).unwrap();
    (index, sid)
}

/// One query's hits among the entries `keep` accepts.
pub fn search_kept(
    index: &FlatIndex,
    sid: &SettingsId,
    q: &[f32],
    k: usize,
    keep: &(dyn Fn(u64, u32) -> bool + Sync),
) -> Vec<Hit> {
    index
        .search(sid, q, k, &QueryFilter::none().with_predicate(keep))
        .unwrap()
}
