//! Picture of a match: both images side by side, a line per match coloured by its score.

use image::{Rgb, RgbImage};

/// Draw `a` and `b` side by side (tops aligned) with a line from each keypoint in `a` to its
/// match in `b`; colour goes from red (score 0) to green (score 1).
pub fn draw_matches(a: &RgbImage, b: &RgbImage, lines: &[([f32; 2], [f32; 2], f32)]) -> RgbImage {
    let (w, h) = (a.width() + b.width(), a.height().max(b.height()));
    let mut out = RgbImage::new(w, h);
    image::imageops::replace(&mut out, a, 0, 0);
    image::imageops::replace(&mut out, b, i64::from(a.width()), 0);
    let dx = a.width() as f32;
    for &(pa, pb, s) in lines {
        let s = s.clamp(0.0, 1.0);
        let colour = Rgb([(255.0 * (1.0 - s)) as u8, (255.0 * s) as u8, 40]);
        line(&mut out, pa, [pb[0] + dx, pb[1]], colour);
    }
    out
}

/// Straight line by uniform sampling (one sample per pixel of the longer axis).
fn line(img: &mut RgbImage, p: [f32; 2], q: [f32; 2], colour: Rgb<u8>) {
    let steps = (q[0] - p[0]).abs().max((q[1] - p[1]).abs()).ceil().max(1.0) as usize;
    for k in 0..=steps {
        let t = k as f32 / steps as f32;
        let (x, y) = (
            (p[0] + t * (q[0] - p[0])).round(),
            (p[1] + t * (q[1] - p[1])).round(),
        );
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, colour);
        }
    }
}
