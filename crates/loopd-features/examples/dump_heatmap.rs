//! Write DISK's detection logits for an image as raw little-endian f32 (`height × width`), to
//! compare the dense map with the reference when a parity test fails.
//!
//! `cargo run --release -p loopd-features --example dump_heatmap -- IMAGE OUT.f32`

use loopd_features::{Device, Disk, ModelsDir, RgbF32};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(args.len() == 2, "usage: dump_heatmap IMAGE OUT.f32");
    let disk = Disk::from_models_dir(&ModelsDir::resolve(None), &Device::flex())?;
    let img = RgbF32::open(args[0].as_ref())?;
    let t = std::time::Instant::now();
    let h = disk.heatmap(&img)?;
    eprintln!(
        "{}×{} in {:.2} s",
        img.width,
        img.height,
        t.elapsed().as_secs_f64()
    );
    std::fs::write(
        &args[1],
        h.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>(),
    )?;
    Ok(())
}
