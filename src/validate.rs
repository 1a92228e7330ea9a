//! Checks of incoming data, each failing with an [`Error::InvalidArgument`] that names the field.
//!
//! Nothing here touches the store: a request is validated completely before anything is written,
//! so a refused request leaves stored data unchanged.

use crate::domain::{
    ClientPoseUpdate, Depth, ImageFormat, Intrinsics, KeyframeInput, NewSession, Pose,
};
use crate::error::{Error, Result};

/// Largest accepted deviation of a quaternion's norm from 1.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// Checks that every number of `pose` is finite and its quaternion is a unit quaternion.
pub fn pose(field: &str, pose: &Pose) -> Result<()> {
    for (name, v) in ["tx", "ty", "tz", "qx", "qy", "qz", "qw"]
        .iter()
        .zip(pose.to_array())
    {
        if !v.is_finite() {
            return Err(Error::invalid(
                format!("{field}.{name}"),
                format!("must be finite, got {v}"),
            ));
        }
    }
    let norm = pose.rotation_xyzw.iter().map(|q| q * q).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(Error::invalid(
            format!("{field}.q"),
            format!(
                "quaternion norm is {norm:.6}, must be within {QUATERNION_NORM_TOLERANCE} of 1"
            ),
        ));
    }
    Ok(())
}

/// Most poses in one `PoseBatch`.
pub const MAX_POSE_BATCH: usize = 100_000;

/// Checks pose updates (`field` names the request): each pose as [`pose`], a finite positive
/// scale (the caller's 0 already read as 1), each keyframe at most once, at least one and at
/// most [`MAX_POSE_BATCH`].
pub fn pose_updates(field: &str, updates: &[ClientPoseUpdate]) -> Result<()> {
    if updates.is_empty() {
        return Err(Error::invalid(
            format!("{field}.poses"),
            "is empty: send at least one pose",
        ));
    }
    if updates.len() > MAX_POSE_BATCH {
        return Err(Error::invalid(
            format!("{field}.poses"),
            format!(
                "holds {} poses, at most {MAX_POSE_BATCH}: split the batch",
                updates.len()
            ),
        ));
    }
    let mut seen = std::collections::HashSet::with_capacity(updates.len());
    for u in updates {
        pose(&format!("{field}.world_from_camera"), &u.world_from_camera)?;
        if !(u.scale.is_finite() && u.scale > 0.0) {
            return Err(Error::invalid(
                format!("{field}.scale"),
                format!(
                    "must be finite and positive (0 reads as 1), got {} for keyframe {}",
                    u.scale, u.keyframe_id
                ),
            ));
        }
        if !seen.insert(u.keyframe_id) {
            return Err(Error::invalid(
                format!("{field}.poses"),
                format!("names keyframe {} twice", u.keyframe_id),
            ));
        }
    }
    Ok(())
}

/// Checks a session request: non-empty name, positive finite intrinsics, a sane image size.
pub fn new_session(req: &NewSession) -> Result<()> {
    if req.name.trim().is_empty() {
        return Err(Error::invalid("name", "must not be empty"));
    }
    if req.name.chars().count() > 200 {
        return Err(Error::invalid("name", "must be at most 200 characters"));
    }
    if let Some(map) = &req.map
        && !is_name(map)
    {
        return Err(Error::invalid(
            "map",
            "must be 1 to 200 characters when given",
        ));
    }
    if let Some(n) = &req.odometry_noise {
        finite_positive(
            "odometry_noise",
            &[
                ("translation", n.translation),
                ("rotation_rad", n.rotation_rad),
                ("log_scale", n.log_scale),
            ],
            " (leave odometry_noise out for the server's default)",
        )?;
    }
    if let Some(a) = &req.anchor {
        if req.map.is_none() {
            return Err(Error::invalid(
                "map",
                "is required with map_from_session: name the map the reference session is in",
            ));
        }
        pose("map_from_session.pose", &a.map_from_session.pose)?;
        finite_positive(
            "map_from_session",
            &[("scale", a.map_from_session.scale)],
            "",
        )?;
    }
    intrinsics("intrinsics", &req.intrinsics)
}

/// A new session's anchor from its two request fields, which go together: both, or neither.
pub fn session_anchor(
    map_from_session: Option<crate::domain::Sim3Pose>,
    reference_session_id: Option<String>,
) -> Result<Option<crate::domain::SessionAnchor>> {
    match (map_from_session, reference_session_id) {
        (None, None) => Ok(None),
        (Some(map_from_session), Some(reference_session_id)) => {
            Ok(Some(crate::domain::SessionAnchor {
                reference_session_id,
                map_from_session,
            }))
        }
        _ => Err(Error::invalid(
            "map_from_session",
            "and reference_session_id go together: give both, or neither",
        )),
    }
}

/// Most labels a map may carry.
pub const MAX_MAP_METADATA: usize = 64;

/// A map's labels: at most [`MAX_MAP_METADATA`], keys 1 to 64 characters, values up to 1 024.
pub fn map_metadata(field: &str, m: &crate::domain::MapMetadata) -> Result<()> {
    if m.len() > MAX_MAP_METADATA {
        return Err(Error::invalid(
            field,
            format!("has {} labels; at most {MAX_MAP_METADATA}", m.len()),
        ));
    }
    for (k, v) in m {
        if k.trim().is_empty() || k.chars().count() > 64 {
            return Err(Error::invalid(
                format!("{field}.{k}"),
                "a label's key must be 1 to 64 characters, not only white space",
            ));
        }
        if v.chars().count() > 1024 {
            return Err(Error::invalid(
                format!("{field}.{k}"),
                "a label's value must be at most 1024 characters",
            ));
        }
    }
    Ok(())
}

/// A new map: a name and valid labels.
pub fn new_map(req: &crate::domain::NewMap) -> Result<()> {
    if !is_name(&req.name) {
        return Err(Error::invalid(
            "name",
            "must be 1 to 200 characters, not only white space",
        ));
    }
    map_metadata("metadata", &req.metadata)
}

/// A map update: a valid new name and labels where given, and at least one of them.
pub fn map_update(u: &crate::domain::MapUpdate) -> Result<()> {
    if u.name.is_none() && u.metadata.is_none() {
        return Err(Error::invalid(
            "name",
            "give a new `name`, new `metadata`, or both",
        ));
    }
    if let Some(n) = &u.name
        && !is_name(n)
    {
        return Err(Error::invalid(
            "name",
            "must be 1 to 200 characters, not only white space",
        ));
    }
    match &u.metadata {
        Some(m) => map_metadata("metadata", m),
        None => Ok(()),
    }
}

/// A name of people's choosing (session, map, token): 1 to 200 characters (Unicode scalar
/// values, as JSON Schema's `maxLength` counts), not only white space.
pub fn is_name(s: &str) -> bool {
    !s.trim().is_empty() && s.chars().count() <= 200
}

/// Each `(name, value)` must be finite and > 0; the error names `field.name` and ends with `hint`.
fn finite_positive(field: &str, values: &[(&str, f64)], hint: &str) -> Result<()> {
    for &(name, v) in values {
        if !(v.is_finite() && v > 0.0) {
            return Err(Error::invalid(
                format!("{field}.{name}"),
                format!("must be finite and > 0, got {v}{hint}"),
            ));
        }
    }
    Ok(())
}

pub fn intrinsics(field: &str, k: &Intrinsics) -> Result<()> {
    finite_positive(field, &[("fx", k.fx), ("fy", k.fy)], "")?;
    for (name, v) in [("cx", k.cx), ("cy", k.cy)] {
        if !v.is_finite() {
            return Err(Error::invalid(
                format!("{field}.{name}"),
                format!("must be finite, got {v}"),
            ));
        }
    }
    if !matches!(k.distortion.len(), 0 | 4 | 5) {
        return Err(Error::invalid(
            format!("{field}.distortion"),
            format!(
                "needs 0, 4 (k1 k2 p1 p2) or 5 (k1 k2 p1 p2 k3) values, got {}",
                k.distortion.len()
            ),
        ));
    }
    if let Some(v) = k.distortion.iter().find(|v| !v.is_finite()) {
        return Err(Error::invalid(
            format!("{field}.distortion"),
            format!("must be finite, got {v}"),
        ));
    }
    for (name, v) in [("width", k.width), ("height", k.height)] {
        if v == 0 || v > 16384 {
            return Err(Error::invalid(
                format!("{field}.{name}"),
                format!("must be 1..=16384 pixels, got {v}"),
            ));
        }
    }
    Ok(())
}

/// Sniffs the container format from the first bytes.
pub fn image_format(bytes: &[u8]) -> Option<ImageFormat> {
    if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some(ImageFormat::Jpeg)
    } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some(ImageFormat::Png)
    } else {
        None
    }
}

/// True if a JPEG ends with its end-of-image marker `FF D9` (padding of up to 64 bytes after it
/// is tolerated). Lenient decoders fill a truncated image with grey instead of failing, so the
/// marker is what tells a cut-off upload.
fn jpeg_has_end_marker(bytes: &[u8]) -> bool {
    let tail = &bytes[bytes.len().saturating_sub(66)..];
    tail.windows(2).any(|w| w == [0xFF, 0xD9])
}

/// Decodes an encoded image fully (so truncated or corrupt data is caught) and returns its format
/// and the decoded image. The image must have the session's size.
pub fn image(
    field: &str,
    bytes: &[u8],
    width: u32,
    height: u32,
) -> Result<(ImageFormat, image::DynamicImage)> {
    if bytes.is_empty() {
        return Err(Error::invalid(field, "is empty; send a JPEG or PNG image"));
    }
    let format = image_format(bytes)
        .ok_or_else(|| Error::invalid(field, "is neither JPEG nor PNG (unknown file signature)"))?;
    if format == ImageFormat::Jpeg && !jpeg_has_end_marker(bytes) {
        return Err(Error::invalid(
            field,
            "cannot be decoded as jpeg: truncated (no end-of-image marker)",
        ));
    }
    let container = match format {
        ImageFormat::Jpeg => image::ImageFormat::Jpeg,
        ImageFormat::Png => image::ImageFormat::Png,
    };
    let img = decode_sized(field, bytes, container, width, height)?;
    Ok((format, img))
}

/// Decodes `bytes` as `container` only if its header states `width`×`height`, and with the
/// decoder's allocations bounded by that size: a header claiming a huge image is refused before
/// any pixel buffer exists.
fn decode_sized(
    field: &str,
    bytes: &[u8],
    container: image::ImageFormat,
    width: u32,
    height: u32,
) -> Result<image::DynamicImage> {
    let name = match container {
        image::ImageFormat::Png => "png",
        _ => "jpeg",
    };
    let cannot =
        |e: image::ImageError| Error::invalid(field, format!("cannot be decoded as {name}: {e}"));
    let reader = || image::ImageReader::with_format(std::io::Cursor::new(bytes), container);
    let (w, h) = reader().into_dimensions().map_err(cannot)?;
    if w != width || h != height {
        return Err(Error::invalid(
            field,
            format!("is {w}x{h} pixels, the session's images are {width}x{height}"),
        ));
    }
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(width);
    limits.max_image_height = Some(height);
    // Four 16-bit channels, and slack for the decoders' own tables.
    limits.max_alloc = Some(u64::from(width) * u64::from(height) * 8 + (8 << 20));
    let mut r = reader();
    r.limits(limits);
    r.decode().map_err(cannot)
}

/// A keyframe that passed validation: its image's format and the image, decoded once here and
/// handed to the pipeline.
pub struct ValidKeyframe {
    /// The container format.
    pub format: ImageFormat,
    /// The decoded image.
    pub image: image::DynamicImage,
}

/// Validates a whole keyframe against its session's intrinsics.
pub fn keyframe(kf: &KeyframeInput, k: &Intrinsics) -> Result<ValidKeyframe> {
    if !kf.timestamp.is_finite() {
        return Err(Error::invalid(
            "keyframe.timestamp",
            format!("must be finite, got {}", kf.timestamp),
        ));
    }
    pose("keyframe.world_from_camera", &kf.world_from_camera)?;
    let (format, image) = image("keyframe.image", &kf.image, k.width, k.height)?;
    match &kf.depth {
        Depth::None => {}
        Depth::Sparse(points) => {
            for (i, p) in points.iter().enumerate() {
                let field = format!("keyframe.sparse_depth.points[{i}]");
                if !(p.u.is_finite() && p.v.is_finite() && p.inverse_depth.is_finite()) {
                    return Err(Error::invalid(
                        field,
                        "u, v and inverse_depth must be finite",
                    ));
                }
                if p.inverse_depth <= 0.0 {
                    return Err(Error::invalid(
                        field,
                        format!("inverse_depth must be > 0, got {}", p.inverse_depth),
                    ));
                }
                if p.u < -0.5
                    || p.v < -0.5
                    || p.u > k.width as f32 - 0.5
                    || p.v > k.height as f32 - 0.5
                {
                    return Err(Error::invalid(
                        field,
                        format!(
                            "({}, {}) lies outside the {}x{} image",
                            p.u, p.v, k.width, k.height
                        ),
                    ));
                }
            }
        }
        Depth::Image { png, scale } => {
            if !(scale.is_finite() && *scale > 0.0) {
                return Err(Error::invalid(
                    "keyframe.depth_image.scale",
                    format!("must be finite and > 0, got {scale}"),
                ));
            }
            let field = "keyframe.depth_image.png";
            if image_format(png) != Some(ImageFormat::Png) {
                return Err(Error::invalid(field, "must be a 16-bit PNG"));
            }
            let img = decode_sized(field, png, image::ImageFormat::Png, k.width, k.height)?;
            if img.color() != image::ColorType::L16 {
                return Err(Error::invalid(
                    field,
                    format!("must be 16-bit grayscale, got {:?}", img.color()),
                ));
            }
        }
    }
    Ok(ValidKeyframe { format, image })
}
