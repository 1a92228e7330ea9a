//! DINOv2 S/14 and B/14 time per image on the CPU, burn (flex) side by side with PyTorch
//! (Hugging Face transformers `Dinov2Model`, its default sdpa attention) in one run, random weights.
//!
//! ```text
//! cargo run --release -p loopd-place --example bench_dinov2 -- \
//!     [--python ~/.venvs/loopd-ref/bin/python] [--threads 2] [--reps 3] [--arch s,b] [--sizes 224,322,448]
//! ```
//! Both run the full model (all blocks + final norm) on one 3×S×S image, S ∈ {224, 322, 448} (320 is not a multiple of 14; 322 = 23·14);
//! the time is the median of `reps` runs after one warm-up. Ratio = burn / PyTorch
//! (≤ 1 means burn is at least as fast).

use std::process::Command;
use std::time::Instant;

use burn::tensor::{Device, Tensor};
use loopd_place::dinov2::random::random_params;
use loopd_place::dinov2::{DinoV2, DinoV2Arch};

/// The allocator of the `loopd` binary (see its `main.rs`).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    // As the `loopd` binary does.
    loopd_features::allocator::keep_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    let opt = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let reps: usize = opt("--reps").map_or(Ok(3), |s| s.parse())?;
    let threads = opt("--threads").unwrap_or_else(|| "2".into());
    let python = opt("--python");
    let sizes: Vec<usize> = match opt("--sizes") {
        Some(list) => list.split(',').map(str::parse).collect::<Result<_, _>>()?,
        None => vec![224, 322, 448],
    };
    let archs: Vec<DinoV2Arch> = match opt("--arch") {
        Some(list) => list
            .split(',')
            .map(DinoV2Arch::parse)
            .collect::<Result<_, _>>()?,
        None => vec![DinoV2Arch::Small, DinoV2Arch::Base],
    };
    let device = Device::flex();
    println!(
        "threads {threads} (RAYON_NUM_THREADS for burn, torch.set_num_threads for PyTorch), reps {reps}"
    );
    println!(
        "{:<8} {:>5} {:>12} {:>12} {:>7}",
        "model", "size", "burn ms", "torch ms", "ratio"
    );
    for &arch in &archs {
        let cfg = arch.config(false);
        let model = DinoV2::from_host(random_params(&cfg, 1), &device);
        let torch: Vec<f64> = match &python {
            Some(py) => {
                let script = concat!(
                    env!("CARGO_MANIFEST_DIR"),
                    "/../../tools/reference/dinov2/bench_torch.py"
                );
                let out = Command::new(py)
                    .args([
                        script,
                        "--arch",
                        arch.short_name(),
                        "--threads",
                        &threads,
                        "--reps",
                        &reps.to_string(),
                        "--sizes",
                        &sizes
                            .iter()
                            .map(usize::to_string)
                            .collect::<Vec<_>>()
                            .join(","),
                    ])
                    .output()?;
                anyhow::ensure!(
                    out.status.success(),
                    "torch bench failed: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
                String::from_utf8(out.stdout)?
                    .split_whitespace()
                    .map(|s| s.parse())
                    .collect::<Result<_, _>>()?
            }
            None => vec![f64::NAN; sizes.len()],
        };
        for (i, &s) in sizes.iter().enumerate() {
            let run = || -> anyhow::Result<f64> {
                let x = Tensor::<4>::ones([1, 3, s, s], &device);
                let t0 = Instant::now();
                let y = model.forward_features(x)?;
                let _ = y.into_data();
                Ok(t0.elapsed().as_secs_f64() * 1e3)
            };
            run()?;
            let ms = median((0..reps).map(|_| run()).collect::<anyhow::Result<_>>()?);
            let t = torch.get(i).copied().unwrap_or(f64::NAN);
            println!(
                "{:<8} {:>5} {:>12.1} {:>12.1} {:>7.2}",
                arch.short_name(),
                s,
                ms,
                t,
                ms / t
            );
        }
    }
    Ok(())
}
