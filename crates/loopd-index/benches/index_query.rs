//! Index query latency and memory, printed as a table.
//!
//! `cargo bench -p loopd-index --bench index_query` (or run the built binary). Environment:
//! * `LOOPD_BENCH_MEM_GIB` (default 20): combos whose descriptors exceed it are skipped;
//! * `LOOPD_BENCH_SIZES` (default `10000,100000,1000000`), `LOOPD_BENCH_DIMS` (default `512,12288`);
//! * `LOOPD_BENCH_QUERIES` (default 20) single queries timed per combo, batch of 64 queries;
//! * `LOOPD_BENCH_SCANS` (default `full,int8`): which scans ([`loopd_index::Scan`]) to time;
//! * `LOOPD_BENCH_PRECISIONS` (default `f32,f16,int8`): which storage
//!   ([`loopd_index::Precision`]) to time;
//! * `LOOPD_BENCH_BLOCK_KIB`: the scan's block size ([`loopd_index::SearchOptions::block_bytes`]).
//!
//! Reference column: a straightforward single-threaded scalar scan (dot product per row, then a
//! full sort), so the ratio shows what the blocked, threaded GEMM scan buys. Floor column: the
//! time the same threads take just to read the scanned bytes once (a parallel sum of 64-bit
//! words over a buffer of the same size), with 4 KiB pages and with transparent huge pages (what
//! the index's buffers ask for): an exact scan cannot beat it, so it is what a latency goal has
//! to be compared with. Data are random unit
//! vectors (timing does not depend on the values). The NumPy reference (what AnyLoc's faiss
//! `IndexFlatIP` does: `X @ q` + argpartition) is `tools/reference/index/numpy_flat_ip.py`; run it
//! right after this binary on the same machine for the side-by-side ratio.

use std::time::Instant;

use loopd_index::{DescriptorSettings, FlatIndex, Precision, QueryFilter, Scan};
use rayon::prelude::*;

fn env_list(name: &str, default: &str) -> Vec<usize> {
    std::env::var(name)
        .unwrap_or_else(|_| default.to_string())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect()
}

/// Fast deterministic pseudo-random unit-ish vectors (xorshift per row, then normalised).
fn fill(n: usize, dim: usize, seed: u64, out: &mut [f32]) {
    out.par_chunks_mut(dim).enumerate().for_each(|(i, row)| {
        let mut s = (seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)) | 1;
        let mut norm = 0.0f32;
        for v in row.iter_mut() {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            *v = ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5;
            norm += *v * *v;
        }
        let inv = 1.0 / norm.sqrt();
        row.iter_mut().for_each(|v| *v *= inv);
    });
    let _ = n;
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let mem_gib: f64 = std::env::var("LOOPD_BENCH_MEM_GIB")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let sizes = env_list("LOOPD_BENCH_SIZES", "10000,100000,1000000");
    let dims = env_list("LOOPD_BENCH_DIMS", "512,12288");
    let nq = env_list("LOOPD_BENCH_QUERIES", "20")[0].max(1);
    let scans = std::env::var("LOOPD_BENCH_SCANS").unwrap_or_else(|_| "full,int8".into());
    let scans: Vec<&str> = scans.split(',').map(str::trim).collect();
    let precisions =
        std::env::var("LOOPD_BENCH_PRECISIONS").unwrap_or_else(|_| "f32,f16,int8".into());
    let precisions: Vec<Precision> = precisions
        .split(',')
        .map(|p| {
            p.trim()
                .parse()
                .unwrap_or_else(|e| panic!("LOOPD_BENCH_PRECISIONS: {e}"))
        })
        .collect();
    let batch = 64usize;
    let k = 10usize;
    println!(
        "threads: {}   k = {k}   memory limit {mem_gib} GiB   single queries timed: {nq} (median)   batch: {batch}",
        rayon::current_num_threads()
    );
    println!(
        "| N | dim | storage | bytes/desc | index MiB | query ms (median) | scalar ref ms | ratio ours/ref | read floor ms, 4 KiB / 2 MiB pages | ratio ours/floor (2 MiB) | batch {batch} ms total | batch ms/query |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for &dim in &dims {
        for &n in &sizes {
            for (precision, scan) in [
                (Precision::F32, Scan::Full),
                (Precision::F16, Scan::Full),
                (Precision::F32, Scan::Int8Bounded),
                (Precision::F16, Scan::Int8Bounded),
                (Precision::Int8, Scan::Full),
                (Precision::Int8, Scan::Int8Bounded),
            ] {
                if !scans.contains(&scan_name(scan)) || !precisions.contains(&precision) {
                    continue;
                }
                // The index's own count, less the 12 bytes of id and group.
                let per_row = FlatIndex::new(DescriptorSettings::raw("bench", dim), precision)
                    .with_scan(scan)
                    .bytes_per_descriptor()
                    - 12;
                let value_bytes = n * per_row;
                let need_gib = (value_bytes + n * dim * 4 / 16) as f64 / (1u64 << 30) as f64;
                if need_gib > mem_gib {
                    println!(
                        "| {n} | {dim} | {} | {} | skipped: needs {need_gib:.1} GiB > limit {mem_gib} GiB | | | | | | | |",
                        storage_name(precision, scan),
                        value_bytes / n + 12
                    );
                    continue;
                }
                run_combo(n, dim, precision, scan, nq, batch, k);
            }
        }
    }
}

fn scan_name(scan: Scan) -> &'static str {
    match scan {
        Scan::Full => "full",
        Scan::Int8Bounded => "int8",
    }
}

fn storage_name(precision: Precision, scan: Scan) -> String {
    match (precision, scan) {
        (_, Scan::Full) => format!("{precision:?}"),
        (Precision::Int8, Scan::Int8Bounded) => "Int8, int8 scan".into(),
        (_, Scan::Int8Bounded) => format!("{precision:?} + int8 scan"),
    }
}

fn run_combo(
    n: usize,
    dim: usize,
    precision: Precision,
    scan: Scan,
    nq: usize,
    batch: usize,
    k: usize,
) {
    let settings = DescriptorSettings::raw("bench", dim);
    let sid = settings.id();
    let mut index = FlatIndex::new(settings, precision).with_scan(scan);
    if let Some(kib) = std::env::var("LOOPD_BENCH_BLOCK_KIB")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
    {
        index = index.with_options(loopd_index::SearchOptions {
            block_bytes: kib * 1024,
            ..Default::default()
        });
    }
    index.reserve(n);
    // Append in chunks of 16 MiB of f32 so the f16 case never holds an f32 copy of everything.
    let chunk = ((16usize << 20) / (4 * dim)).max(1);
    let mut buf = vec![0.0f32; chunk * dim];
    let mut done = 0usize;
    while done < n {
        let m = chunk.min(n - done);
        fill(m, dim, 1 + done as u64, &mut buf[..m * dim]);
        let ids: Vec<u64> = (done as u64..(done + m) as u64).collect();
        let groups = vec![0u32; m];
        index
            .add_batch(&sid, &ids, &groups, &buf[..m * dim])
            .expect("add");
        done += m;
    }
    let mut queries = vec![0.0f32; batch.max(nq) * dim];
    fill(batch.max(nq), dim, 999_999, &mut queries);
    let filter = QueryFilter::temporal(0, 17, 50);
    // warm-up
    let _ = index
        .search(&sid, &queries[..dim], k, &filter)
        .expect("search");
    let mut times = Vec::new();
    for q in queries.chunks(dim).take(nq) {
        let t = Instant::now();
        let hits = index.search(&sid, q, k, &filter).expect("search");
        times.push(t.elapsed().as_secs_f64() * 1e3);
        assert_eq!(hits.len(), k);
    }
    let ours = median(times);
    // Scalar reference: only on the f32 rows, a few queries (it is slow at scale).
    let reference = if precision == Precision::F32 && scan == Scan::Full {
        Some(scalar_reference(&index, &queries[..dim], n, dim, k))
    } else {
        None
    };
    let t = Instant::now();
    let res = index
        .search_batch(
            &sid,
            &queries[..batch * dim],
            k,
            std::slice::from_ref(&filter),
        )
        .expect("batch");
    let batch_ms = t.elapsed().as_secs_f64() * 1e3;
    assert_eq!(res.len(), batch);
    let (ref_s, ratio_s) = match reference {
        Some(r) => (format!("{r:.2}"), format!("{:.3}", ours / r)),
        None => ("-".into(), "-".into()),
    };
    let scanned_bytes = match (precision, scan) {
        (Precision::Int8, _) | (_, Scan::Int8Bounded) => n * (dim + 12),
        (_, Scan::Full) => n * dim * precision.bytes_per_value(),
    };
    let floor_4k = read_floor_ms(scanned_bytes, nq, false);
    let floor = read_floor_ms(scanned_bytes, nq, true);
    println!(
        "| {n} | {dim} | {} | {} | {:.0} | {ours:.2} | {ref_s} | {ratio_s} | {floor_4k:.2} / {floor:.2} | {:.2} | {batch_ms:.1} | {:.2} |",
        storage_name(precision, scan),
        index.bytes_per_descriptor(),
        index.heap_bytes() as f64 / (1u64 << 20) as f64,
        ours / floor,
        batch_ms / batch as f64
    );
}

/// Median time (ms) for rayon's threads to read `bytes` once: a parallel wrapping sum of the
/// 64-bit words of a buffer of that size, in chunks of 512 KiB (the index scan's block). With
/// `huge_pages` the buffer is advised to use transparent huge pages before it is first written,
/// as the index's own buffers are (Linux; elsewhere both floors read 4 KiB pages).
fn read_floor_ms(bytes: usize, reps: usize, huge_pages: bool) -> f64 {
    let mut words: Vec<u64> = Vec::with_capacity(bytes / 8);
    if huge_pages {
        loopd_index::advise_huge_pages(words.as_ptr().cast(), words.capacity() * 8);
    }
    words.extend((0..bytes / 8).map(|i| i as u64));
    let mut times = Vec::new();
    for _ in 0..reps.max(3) {
        let t = Instant::now();
        let s = words
            .par_chunks(64 * 1024)
            .map(|c| c.iter().fold(0u64, |a, &w| a.wrapping_add(w)))
            .reduce(|| 0, u64::wrapping_add);
        std::hint::black_box(s);
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    median(times)
}

/// Single-threaded scalar reference: dot product per row, then selection of the top k. The rows
/// are regenerated chunk by chunk with the same generator (the index does not expose its
/// storage); only the scan and the selection are timed.
fn scalar_reference(_index: &FlatIndex, q: &[f32], n: usize, dim: usize, k: usize) -> f64 {
    let chunk = ((16usize << 20) / (4 * dim)).max(1);
    let mut buf = vec![0.0f32; chunk * dim];
    // Generate first (not timed), then time only the scan of each chunk.
    let mut elapsed = 0.0;
    let mut scores: Vec<(f32, usize)> = Vec::with_capacity(n);
    let mut done = 0usize;
    while done < n {
        let m = chunk.min(n - done);
        fill(m, dim, 1 + done as u64, &mut buf[..m * dim]);
        let t = Instant::now();
        for (r, row) in buf[..m * dim].chunks(dim).enumerate() {
            let s: f32 = row.iter().zip(q).map(|(a, b)| a * b).sum();
            scores.push((s, done + r));
        }
        elapsed += t.elapsed().as_secs_f64();
        done += m;
    }
    let t = Instant::now();
    scores.select_nth_unstable_by(k, |a, b| b.0.total_cmp(&a.0));
    scores[..k].sort_by(|a, b| b.0.total_cmp(&a.0));
    std::hint::black_box(&scores[..k]);
    elapsed += t.elapsed().as_secs_f64();
    elapsed * 1e3
}
