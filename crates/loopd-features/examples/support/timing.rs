//! Timing helpers shared by the feature benches: medians, peak RSS, the faer GEMM roofline and
//! runs paired with it, and LightGlue's FLOP count.
#![allow(dead_code)]

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;

use faer::{Accum, Mat, Par};

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn time<T>(reps: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut out = f();
    let mut ts = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        out = f();
        ts.push(t.elapsed().as_secs_f64());
    }
    (median(ts), out)
}

pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).map(|l| {
                l.split_whitespace()
                    .nth(1)
                    .unwrap_or("0")
                    .parse::<f64>()
                    .unwrap_or(0.0)
            })
        })
        .unwrap_or(0.0)
        / 1024.0
}

/// LightGlue matmul FLOPs (descriptors of `input_dim` projected to `d`) with the points active at each layer (from the prune counters), as
/// the reference runs them; with `folded`, less the message projections (`out_proj`, `to_out`:
/// 2·256² per point and block) that loopd's host path folds into the FFN's first layer.
pub fn lightglue_flops(
    prune0: &[u8],
    prune1: &[u8],
    layers: usize,
    (input_dim, d): (f64, f64),
    folded: bool,
) -> f64 {
    let projection = if folded { 0.0 } else { 1.0 };
    let active = |p: &[u8], i: usize| p.iter().filter(|&&c| usize::from(c) > i).count() as f64;
    let (m, n) = (prune0.len() as f64, prune1.len() as f64);
    let mut f = 2.0 * (m + n) * input_dim * d;
    let (mut n0, mut n1) = (m, n);
    for i in 0..layers {
        n0 = active(prune0, i).max(1.0);
        n1 = active(prune1, i).max(1.0);
        for x in [n0, n1] {
            f += 2.0 * x * d * 3.0 * d
                + 4.0 * x * x * d
                + 2.0 * x * d * d * projection
                + 2.0 * x * (2.0 * d) * (2.0 * d)
                + 2.0 * x * 2.0 * d * d;
        }
        f += 2.0 * (n0 + n1) * d * d * (2.0 + projection) + 6.0 * n0 * n1 * d;
        f += 2.0 * (n0 + n1) * ((2.0 * d) * (2.0 * d) + 2.0 * d * d);
    }
    f + 2.0 * (n0 + n1) * d * d + 2.0 * n0 * n1 * d
}

pub fn faer_rate(threads: usize) -> f64 {
    let (a, mut c) = roofline_operands();
    let flops = 2.0 * (a.nrows() as f64).powi(3);
    // The fastest of 9 runs: a roofline is the best the machine gives, and on a shared machine
    // the median moves with the neighbours' load.
    let t = (0..9)
        .map(|_| roofline_seconds(flops, threads, &a, &mut c))
        .fold(f64::INFINITY, f64::min);
    flops / t
}

/// The 1024 × 1024 operand and result of the roofline's matmuls.
pub fn roofline_operands() -> (Mat<f32>, Mat<f32>) {
    let n = 1024;
    let a = Mat::<f32>::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 13) as f32);
    (a, Mat::<f32>::zeros(n, n))
}

/// Seconds that 1024³ f32 faer matmuls at `threads` threads take for `flops` FLOPs (whole
/// matmuls, at least one, the time scaled to `flops`): the roofline of a case, run.
pub fn roofline_seconds(flops: f64, threads: usize, a: &Mat<f32>, c: &mut Mat<f32>) -> f64 {
    let per = 2.0 * (a.nrows() as f64).powi(3);
    let count = (flops / per).round().max(1.0) as usize;
    let t = Instant::now();
    for _ in 0..count {
        faer::linalg::matmul::matmul(
            c.as_mut(),
            Accum::Replace,
            a.as_ref(),
            a.as_ref(),
            1.0,
            Par::rayon(threads),
        );
    }
    t.elapsed().as_secs_f64() * flops / (count as f64 * per)
}

/// A case timed `reps` times after a warm-up, each run next to its roofline: the case's FLOPs
/// (`flops_of` its warm-up output) run as 1024³ matmuls before the first run and after every
/// run. A run's ratio divides its time by the faster of the rooflines on either side, so the
/// case and the GEMM it is held against are measured within a second of each other: on a
/// shared machine whose GEMM rate moves by 2× within a minute, that pairs the two in the same
/// moment, where one rate for the whole run pairs most cases with another moment's.
/// Gives the median time, the median ratio, and the warm-up output.
pub fn paired<T>(
    reps: usize,
    threads: usize,
    mut f: impl FnMut() -> T,
    flops_of: impl Fn(&T) -> f64,
) -> (f64, f64, T) {
    let out = f();
    let flops = flops_of(&out);
    let (a, mut c) = roofline_operands();
    let mut before = roofline_seconds(flops, threads, &a, &mut c);
    let (mut ts, mut ratios) = (Vec::new(), Vec::new());
    for _ in 0..reps {
        let t = Instant::now();
        std::hint::black_box(f());
        let t = t.elapsed().as_secs_f64();
        let after = roofline_seconds(flops, threads, &a, &mut c);
        ts.push(t);
        ratios.push(t / before.min(after));
        before = after;
    }
    (median(ts), median(ratios), out)
}

/// The benches' command line: `[--threads N] [--reps N] [--python PY]`.
pub struct BenchArgs {
    /// Threads of rayon's global pool (burn-flex and faer share it) and of PyTorch.
    pub threads: usize,
    /// Timed runs per case.
    pub reps: usize,
    /// The reference venv's Python.
    pub python: PathBuf,
    /// The repository root.
    pub root: PathBuf,
    /// The shared datasets (`../shared/data` next to the repository).
    pub data: PathBuf,
}

impl BenchArgs {
    /// Parse the process's arguments, keep freed memory as the `loopd` binary does, and size
    /// rayon's global pool.
    pub fn parse(default_reps: usize) -> anyhow::Result<Self> {
        loopd_features::allocator::keep_freed_memory();
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .canonicalize()?;
        let data = root.parent().context("repo parent")?.join("shared/data");
        let mut a = Self {
            threads: 2,
            reps: default_reps,
            python: PathBuf::from(std::env::var("HOME").unwrap_or_default())
                .join(".venvs/loopd-ref/bin/python"),
            root,
            data,
        };
        let mut args = std::env::args().skip(1);
        while let Some(arg) = args.next() {
            match arg.as_str() {
                "--threads" => a.threads = args.next().context("--threads N")?.parse()?,
                "--reps" => a.reps = args.next().context("--reps N")?.parse()?,
                "--python" => a.python = args.next().context("--python PATH")?.into(),
                other => anyhow::bail!("unknown argument {other}"),
            }
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(a.threads)
            .build_global()
            .ok();
        Ok(a)
    }
}
