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

use std::process::Command;

#[path = "support/timing.rs"]
mod timing;
use timing::{BenchArgs, faer_rate, lightglue_flops, paired, peak_rss_mib, time};

use anyhow::Context;
use loopd_features::{Device, Disk, DiskConfig, LightGlue, LightGlueConfig, ModelsDir, RgbF32};

/// The allocator of the `loopd` binary (see its `main.rs`), so the numbers are the server's.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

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

fn main() -> anyhow::Result<()> {
    let BenchArgs {
        threads,
        reps,
        python,
        root,
        data,
    } = BenchArgs::parse(3)?;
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
                    lightglue_flops(&m.prune0, &m.prune1, m.layers_run, (128.0, 256.0), false)
                })
            },
        );
        let m = m?;
        rust_lg.push((
            k,
            t,
            m.layers_run,
            m.pairs.len(),
            lightglue_flops(&m.prune0, &m.prune1, m.layers_run, (128.0, 256.0), false),
            lightglue_flops(&m.prune0, &m.prune1, m.layers_run, (128.0, 256.0), true),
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
