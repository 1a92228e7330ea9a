//! Speed of loopd's DISK and LightGlue (burn, CPU) against the PyTorch reference, same images,
//! same thread count, one run; plus the GEMM roofline (faer) for the same FLOPs.
//!
//! `cargo run --release -p loopd-features --example bench -- [--threads 2] [--reps 3] [--python PY]`
//!
//! Prints one table; ratios are Rust / PyTorch (< 1 = Rust faster) and Rust / roofline.
//! The roofline is `FLOPs / R`, with `R` the rate of a 1024³ f32 faer matmul at the same thread count
//! (the fastest of 9 runs, measured before each Rust case and after the last; the highest rate is
//! used). A second, paired ratio holds each timed run against the same FLOPs run as 1024³
//! matmuls right before and after it ([`paired`]).

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::Context;
use faer::{Accum, Mat, Par};
use loopd_features::{Device, Disk, DiskConfig, LightGlue, LightGlueConfig, ModelsDir, RgbF32};

/// The allocator of the `loopd` binary (see its `main.rs`), so the numbers are the server's.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time<T>(reps: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut out = f();
    let mut ts = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        out = f();
        ts.push(t.elapsed().as_secs_f64());
    }
    (median(ts), out)
}

fn peak_rss_mib() -> f64 {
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

/// DISK U-Net convolution FLOPs (2·MACs) at the padded size.
fn disk_flops(w: usize, h: usize) -> f64 {
    let (w, h) = (w.div_ceil(16) * 16, h.div_ceil(16) * 16);
    let hw = (w * h) as f64;
    let convs: [(f64, f64, f64); 9] = [
        (3.0, 16.0, 1.0),
        (16.0, 32.0, 4.0),
        (32.0, 64.0, 16.0),
        (64.0, 64.0, 64.0),
        (64.0, 64.0, 256.0),
        (128.0, 64.0, 64.0),
        (128.0, 64.0, 16.0),
        (96.0, 64.0, 4.0),
        (80.0, 129.0, 1.0),
    ];
    convs
        .iter()
        .map(|(ci, co, div)| 2.0 * ci * co * 25.0 * hw / div)
        .sum()
}

/// LightGlue matmul FLOPs with the points active at each layer (from the prune counters), as
/// the reference runs them; with `folded`, less the message projections (`out_proj`, `to_out`:
/// 2·256² per point and block) that loopd's host path folds into the FFN's first layer.
fn lightglue_flops(prune0: &[u8], prune1: &[u8], layers: usize, folded: bool) -> f64 {
    let projection = if folded { 0.0 } else { 1.0 };
    let d = 256.0;
    let active = |p: &[u8], i: usize| p.iter().filter(|&&c| usize::from(c) > i).count() as f64;
    let (m, n) = (prune0.len() as f64, prune1.len() as f64);
    let mut f = 2.0 * (m + n) * 128.0 * d;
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

fn faer_rate(threads: usize) -> f64 {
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
fn roofline_operands() -> (Mat<f32>, Mat<f32>) {
    let n = 1024;
    let a = Mat::<f32>::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 13) as f32);
    (a, Mat::<f32>::zeros(n, n))
}

/// Seconds that 1024³ f32 faer matmuls at `threads` threads take for `flops` FLOPs (whole
/// matmuls, at least one, the time scaled to `flops`): the roofline of a case, run.
fn roofline_seconds(flops: f64, threads: usize, a: &Mat<f32>, c: &mut Mat<f32>) -> f64 {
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
fn paired<T>(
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

fn main() -> anyhow::Result<()> {
    // As the `loopd` binary does.
    loopd_features::allocator::keep_freed_memory();
    let mut threads = 2usize;
    let mut reps = 3usize;
    let mut python = PathBuf::from(std::env::var("HOME").unwrap_or_default())
        .join(".venvs/loopd-ref/bin/python");
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--threads" => threads = args.next().context("--threads N")?.parse()?,
            "--reps" => reps = args.next().context("--reps N")?.parse()?,
            "--python" => python = args.next().context("--python PATH")?.into(),
            other => anyhow::bail!("unknown argument {other}"),
        }
    }
    // burn-flex and faer share rayon's global pool.
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .ok();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()?;
    let data = root.parent().context("repo parent")?.join("shared/data");
    let img640 = data.join("tum_fr1_rpy/rgb/1305031229.528748.jpg");
    let img960a = data.join("gardens_point_walking/day_left/Image100.jpg");
    let img960b = data.join("gardens_point_walking/day_right/Image100.jpg");
    let keypoints = [512usize, 1024, 2048];

    let device = Device::flex();
    let dir = ModelsDir::resolve(None);
    let disk = Disk::from_models_dir(&dir, &device)?;
    let glue = LightGlue::from_models_dir(&dir, &device)?;
    // The roofline's rate is measured before every case and once at the end, and the highest is
    // used: on a shared machine a single measurement can fall in a slow moment (one run here
    // measured 166 GFLOP/s where the others measured 185), which would flatter every ratio.
    let mut rates = vec![faer_rate(threads)];

    let burn_conv = disk.clone().with_burn_conv();
    let mut rust_disk = Vec::new();
    for p in [&img640, &img960a] {
        rates.push(faer_rate(threads));
        let img = RgbF32::open(p)?;
        let f = disk_flops(img.width, img.height);
        let (t, paired_ratio, _) = paired(
            reps,
            threads,
            || disk.extract(&img, &DiskConfig::default()),
            |_| f,
        );
        let (tb, _) = time(reps, || burn_conv.extract(&img, &DiskConfig::default()));
        rust_disk.push((img.width, img.height, t, tb, paired_ratio));
    }
    let after_disk = peak_rss_mib();
    let (a, b) = (RgbF32::open(&img960a)?, RgbF32::open(&img960b)?);
    let mut rust_lg = Vec::new();
    for &k in &keypoints {
        let cfg = DiskConfig {
            max_keypoints: Some(k),
            ..Default::default()
        };
        let (fa, fb) = (disk.extract(&a, &cfg)?, disk.extract(&b, &cfg)?);
        rates.push(faer_rate(threads));
        let (t, paired_ratio, m) = paired(
            reps,
            threads,
            || glue.match_features((&fa).into(), (&fb).into(), &LightGlueConfig::default()),
            |m| {
                m.as_ref().map_or(1.0, |m| {
                    lightglue_flops(&m.prune0, &m.prune1, m.layers_run, false)
                })
            },
        );
        let m = m?;
        rust_lg.push((
            k,
            t,
            m.layers_run,
            m.pairs.len(),
            lightglue_flops(&m.prune0, &m.prune1, m.layers_run, false),
            lightglue_flops(&m.prune0, &m.prune1, m.layers_run, true),
            paired_ratio,
        ));
    }
    let rust_peak = peak_rss_mib();
    rates.push(faer_rate(threads));
    let rate = rates.iter().copied().fold(0.0, f64::max);
    let slowest = rates.iter().copied().fold(f64::INFINITY, f64::min);

    let script = root.join("tools/reference/disk_lightglue/bench_reference.py");
    let mut cmd = Command::new(&python);
    cmd.arg(&script).args([
        "--threads",
        &threads.to_string(),
        "--reps",
        &reps.to_string(),
        "--disk",
    ]);
    cmd.arg(&img640)
        .arg(&img960a)
        .arg("--pair")
        .arg(&img960a)
        .arg(&img960b)
        .arg("--keypoints");
    cmd.args(keypoints.iter().map(|k| k.to_string()));
    let out = cmd
        .output()
        .with_context(|| format!("running {}", python.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "reference bench failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: serde_json::Value = serde_json::from_slice(&out.stdout)?;

    println!(
        "loopd-features bench: {threads} threads, median of {reps}; faer 1024³ f32 matmul: {:.1} GFLOP/s \
         (highest of {} measurements, lowest {:.1})",
        rate / 1e9,
        rates.len(),
        slowest / 1e9
    );
    println!(
        "| case | Rust (s) | PyTorch (s) | Rust/PyTorch | GFLOP | roofline (s) | Rust/roofline | Rust/roofline, paired | layers Rust/Py |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (i, (w, h, t, tb, pr)) in rust_disk.iter().enumerate() {
        let tp = py["disk"][i]["seconds"].as_f64().unwrap_or(f64::NAN);
        let f = disk_flops(*w, *h);
        for (label, t, pr) in [
            ("fused host conv blocks", *t, format!("{pr:.2}")),
            ("burn-flex ops", *tb, String::new()),
        ] {
            println!(
                "| DISK {w}×{h} ({label}) | {t:.3} | {tp:.3} | {:.2} | {:.1} | {:.3} | {:.2} | {pr} | |",
                t / tp,
                f / 1e9,
                f / rate,
                t / (f / rate)
            );
        }
    }
    for (i, (k, t, layers, nm, f, _, pr)) in rust_lg.iter().enumerate() {
        let e = &py["lightglue"][i];
        let tp = e["seconds"].as_f64().unwrap_or(f64::NAN);
        println!(
            "| LightGlue {k} kpts ({nm} matches) | {t:.3} | {tp:.3} | {:.2} | {:.1} | {:.3} | {:.2} | {pr:.2} | {layers}/{} |",
            t / tp,
            f / 1e9,
            f / rate,
            t / (f / rate),
            e["layers"]
        );
    }
    let pp = py["peak_rss_mib"].as_f64().unwrap_or(f64::NAN);
    println!(
        "| peak RSS (MiB) | {rust_peak:.0} (after DISK {after_disk:.0}) | {pp:.0} | {:.2} | | | | | |",
        rust_peak / pp
    );
    println!(
        "\n`Rust/roofline` divides by the highest 1024³ rate of the run; `paired` is the median over \
         the runs of each run's time over the faster of the rooflines (the same FLOPs as 1024³ \
         matmuls) timed just before and just after it."
    );
    let own: Vec<String> = rust_lg
        .iter()
        .map(|(k, t, _, _, f, run, _)| {
            format!(
                "{k}: {:.1} of {:.1} GFLOP, Rust/roofline {:.2}",
                run / 1e9,
                f / 1e9,
                t / (run / rate)
            )
        })
        .collect();
    println!(
        "\nLightGlue's GFLOP and roofline above are the reference's work. loopd folds each block's \
         message projection into its FFN and runs less; against its own FLOPs: {}.",
        own.join("; ")
    );
    Ok(())
}
