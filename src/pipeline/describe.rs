//! Describe: a keyframe's DISK features (in undistorted full-resolution pixels) and its place
//! descriptor, stored together in one transaction and added to its map's index.

use std::sync::Arc;
use std::time::Instant;

use image::DynamicImage;
use loopd_features::{DescriptorEncoding, FeatureSet, RgbF32};

use super::caches::{Caches, SessionInfo};
use super::context::Context;
use super::indices;
use super::models::Models;
use super::place::PlaceKey;
use crate::domain::{DepthPoint, Intrinsics};
use crate::error::{Error, Result};
use crate::store::KeyframeFeatures;

/// Decodes an encoded JPEG or PNG.
pub(crate) fn decode(bytes: &[u8]) -> Result<DynamicImage> {
    image::load_from_memory(bytes)
        .map_err(|e| Error::invalid("image", format!("cannot be decoded: {e}")))
}

/// Describes keyframe `id` of session `sid`. `image` is the keyframe's image when ingestion
/// handed it over decoded; otherwise it is read from the store and decoded.
pub(crate) fn describe(
    ctx: &Context,
    caches: &mut Caches,
    info: &SessionInfo,
    sid: &str,
    id: u64,
    image: Option<Arc<DynamicImage>>,
) -> Result<()> {
    let m = ctx.models()?;
    let img = match image {
        Some(img) => img,
        None => {
            let Some((_, bytes, _)) = ctx.store.keyframe_payload(sid, id)? else {
                return Ok(());
            };
            Arc::new(decode(&bytes)?)
        }
    };
    // DISK runs once per keyframe: a keyframe described again for another place model (a new
    // vocabulary or whitening, another dense backend) reuses its stored local features.
    let fbytes = match ctx.store.local_features(sid, id, &m.local_model_id)? {
        Some(bytes) => bytes,
        None => {
            let t = Instant::now();
            let f = extract(ctx, m, &img, &info.intrinsics)?;
            ctx.observe(m.features.as_str(), t.elapsed().as_secs_f64());
            f.to_bytes(DescriptorEncoding::F16)?
        }
    };
    // What is stored (f16-rounded) is what every later step uses, so a restart sees the same.
    let f = FeatureSet::from_bytes(&fbytes)?;
    let t = Instant::now();
    let d = m.place.describe(&img, &f)?;
    ctx.observe("describe", t.elapsed().as_secs_f64());
    indices::ensure(ctx, &info.map)?;
    let descriptor = d.to_bytes();
    ctx.store.put_features(
        sid,
        id,
        &KeyframeFeatures {
            model_id: &ctx.model_id(),
            dtype: d.dtype(),
            dim: d.dim(),
            descriptor: &descriptor,
            local_model_id: &m.local_model_id,
            local: &fbytes,
        },
    )?;
    let key = PlaceKey {
        session_id: sid.to_string(),
        keyframe_id: id,
        ordinal: caches.ordinal(ctx, sid, id)?,
    };
    indices::add(ctx, &info.map, key, &d)?;
    caches.cache_features(sid, id, Arc::new(f));
    ctx.shrink_backlog(sid);
    ctx.metrics.keyframes_described.inc();
    Ok(())
}

/// The image size DISK sees: the long side scaled down to `max_side` (0: full resolution).
fn disk_size(w: u32, h: u32, max_side: u32) -> Option<(u32, u32)> {
    if max_side == 0 || w.max(h) <= max_side {
        return None;
    }
    let scaled = |a: u32, b: u32| ((a as u64 * max_side as u64) / b as u64).max(1) as u32;
    Some(if w >= h {
        (max_side, scaled(h, w))
    } else {
        (scaled(w, h), max_side)
    })
}

/// DISK features of an image in full-resolution, *undistorted* pixels (see
/// `DiskParams::max_side` and [`Intrinsics::undistort_pixel`]): every later step (LightGlue,
/// triangulation, RANSAC) then works with the ideal pinhole camera `fx fy cx cy`.
pub(crate) fn extract(
    ctx: &Context,
    m: &Models,
    img: &DynamicImage,
    k: &Intrinsics,
) -> Result<FeatureSet> {
    let rgb = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    let max_side = ctx.config.detector_params(m.features).max_side;
    let small = disk_size(w, h, max_side).map(|(nw, nh)| {
        image::imageops::resize(&rgb, nw, nh, image::imageops::FilterType::Triangle)
    });
    let input = small.as_ref().unwrap_or(&rgb);
    let mut f = m
        .extractor
        .extract(&RgbF32::from_rgb8(input), &m.detector)?;
    if small.is_some() {
        let (sx, sy) = (
            w as f32 / input.width() as f32,
            h as f32 / input.height() as f32,
        );
        // Pixel centres: x_full + 0.5 = (x_small + 0.5)·s.
        for k in &mut f.keypoints {
            k[0] = (k[0] + 0.5) * sx - 0.5;
            k[1] = (k[1] + 0.5) * sy - 0.5;
        }
        f.image_width = w;
        f.image_height = h;
    }
    for p in &mut f.keypoints {
        let (u, v) = k.undistort_pixel(p[0] as f64, p[1] as f64);
        *p = [u as f32, v as f32];
    }
    Ok(f)
}

/// Sparse depth points as `(u, v, 1/z)` in undistorted pixels: clients send image pixels, and
/// keypoints are undistorted (see [`extract`]).
pub(crate) fn undistorted_points<'a>(
    k: &Intrinsics,
    points: impl Iterator<Item = &'a DepthPoint>,
) -> Vec<[f64; 3]> {
    points
        .map(|q| {
            let (u, v) = k.undistort_pixel(q.u as f64, q.v as f64);
            [u, v, q.inverse_depth as f64]
        })
        .collect()
}
