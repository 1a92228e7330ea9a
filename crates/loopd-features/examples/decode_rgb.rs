//! Write the RGB pixels that loopd decodes (the `image` crate, zune-jpeg) for each image, as
//! raw `height × width × 3` u8 files `<out>/<index>.rgb`, for the fixture script
//! (`make_fixtures.py --rgb-dir`), so that the reference networks see exactly loopd's pixels.
//!
//! `cargo run --release -p loopd-features --example decode_rgb -- OUT_DIR IMAGE...`

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let out = std::path::PathBuf::from(
        args.next()
            .ok_or_else(|| anyhow::anyhow!("usage: decode_rgb OUT_DIR IMAGE..."))?,
    );
    std::fs::create_dir_all(&out)?;
    for (i, path) in args.enumerate() {
        let img = loopd_features::image_input::open_rgb8(path.as_ref())?;
        std::fs::write(out.join(format!("{i}.rgb")), img.as_raw())?;
        println!("{i} {} {} {path}", img.width(), img.height());
    }
    Ok(())
}
