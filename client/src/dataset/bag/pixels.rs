//! `sensor_msgs/Image` pixel buffers to `image` buffers: colour and grey frames to
//! [`image::DynamicImage`], depth (`16UC1` in millimetres or sensor units, `32FC1` in metres) to
//! a 16-bit depth map with its units per metre.
//!
//! Rows are `step` bytes apart (at least `width × bytes per pixel`; padding is dropped);
//! multi-byte samples are little- or big-endian as `is_bigendian` says.

use super::msgs::Image;

/// Why an image message cannot be converted.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PixelError {
    #[error(
        "encoding `{0}` is not supported (rgb8, rgba8, bgr8, bgra8, mono8, mono16, 16UC1, 32FC1)"
    )]
    Encoding(String),
    #[error("{width}x{height} {encoding} needs rows of at least {need} bytes, step is {step}")]
    Step {
        width: u32,
        height: u32,
        encoding: String,
        need: u64,
        step: u32,
    },
    #[error("{height} rows of {step} bytes need {need} bytes, the message holds {have}")]
    Short {
        height: u32,
        step: u32,
        need: u64,
        have: usize,
    },
    #[error("{0} is a depth encoding; pass its topic as --depth-topic, not as the image topic")]
    DepthAsImage(String),
}

/// Bytes per pixel of a colour or grey encoding, `None` when it is not one.
fn colour_bpp(encoding: &str) -> Option<usize> {
    Some(match encoding {
        "rgb8" | "bgr8" | "8UC3" => 3,
        "rgba8" | "bgra8" | "8UC4" => 4,
        "mono8" | "8UC1" => 1,
        "mono16" => 2,
        _ => return None,
    })
}

fn is_depth(encoding: &str) -> bool {
    matches!(encoding, "16UC1" | "32FC1")
}

/// The rows of `img` without padding, checked against its size.
fn rows(img: &Image, bpp: usize) -> Result<Vec<&[u8]>, PixelError> {
    let need = u64::from(img.width) * bpp as u64;
    if u64::from(img.step) < need {
        return Err(PixelError::Step {
            width: img.width,
            height: img.height,
            encoding: img.encoding.clone(),
            need,
            step: img.step,
        });
    }
    let total = u64::from(img.step) * u64::from(img.height);
    if (img.data.len() as u64) < total {
        return Err(PixelError::Short {
            height: img.height,
            step: img.step,
            need: total,
            have: img.data.len(),
        });
    }
    Ok(img
        .data
        .chunks(img.step as usize)
        .take(img.height as usize)
        .map(|r| &r[..need as usize])
        .collect())
}

/// A colour or grey image message as an `image` buffer (RGB8, RGBA8, L8 or L16).
pub fn to_dynamic_image(img: &Image) -> Result<image::DynamicImage, PixelError> {
    if is_depth(&img.encoding) {
        return Err(PixelError::DepthAsImage(img.encoding.clone()));
    }
    let bpp =
        colour_bpp(&img.encoding).ok_or_else(|| PixelError::Encoding(img.encoding.clone()))?;
    let rows = rows(img, bpp)?;
    let mut flat: Vec<u8> = Vec::with_capacity(rows.len() * img.width as usize * bpp);
    for r in &rows {
        flat.extend_from_slice(r);
    }
    if matches!(img.encoding.as_str(), "bgr8" | "bgra8") {
        for px in flat.chunks_exact_mut(bpp) {
            px.swap(0, 2);
        }
    }
    let (w, h) = (img.width, img.height);
    let dynamic = match img.encoding.as_str() {
        "rgb8" | "bgr8" | "8UC3" => {
            image::RgbImage::from_raw(w, h, flat).map(image::DynamicImage::ImageRgb8)
        }
        "rgba8" | "bgra8" | "8UC4" => {
            image::RgbaImage::from_raw(w, h, flat).map(image::DynamicImage::ImageRgba8)
        }
        "mono8" | "8UC1" => {
            image::GrayImage::from_raw(w, h, flat).map(image::DynamicImage::ImageLuma8)
        }
        "mono16" => {
            let v = samples_u16(&flat, img.is_bigendian);
            image::ImageBuffer::from_raw(w, h, v).map(image::DynamicImage::ImageLuma16)
        }
        other => return Err(PixelError::Encoding(other.to_string())),
    };
    // The buffer length is width × height × channels by construction.
    Ok(dynamic.expect("buffer sized from the message's width and height"))
}

fn samples_u16(bytes: &[u8], big_endian: bool) -> Vec<u16> {
    bytes
        .chunks_exact(2)
        .map(|b| {
            if big_endian {
                u16::from_be_bytes([b[0], b[1]])
            } else {
                u16::from_le_bytes([b[0], b[1]])
            }
        })
        .collect()
}

/// A depth map as 16-bit samples and their scale (units per metre; 0 = no measurement).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    pub image: image::ImageBuffer<image::Luma<u16>, Vec<u16>>,
    pub units_per_metre: f32,
}

/// A depth message as a 16-bit map: `16UC1` is kept as it is with `units_per_metre_16`
/// (REP 118: millimetres, 1000; TUM's recordings use 5000); `32FC1` metres become
/// round(d · 5000) (0.2 mm steps, up to 13.1 m; NaN, ±∞, ≤ 0 and farther become 0).
pub fn to_depth_map(img: &Image, units_per_metre_16: f32) -> Result<DepthMap, PixelError> {
    let (w, h) = (img.width, img.height);
    match img.encoding.as_str() {
        "16UC1" | "mono16" => {
            let rows = rows(img, 2)?;
            let mut v = Vec::with_capacity((w * h) as usize);
            for r in rows {
                v.extend(samples_u16(r, img.is_bigendian));
            }
            Ok(DepthMap {
                image: image::ImageBuffer::from_raw(w, h, v).expect("sized from the message"),
                units_per_metre: units_per_metre_16,
            })
        }
        "32FC1" => {
            const SCALE: f32 = 5000.0;
            let rows = rows(img, 4)?;
            let mut v = Vec::with_capacity((w * h) as usize);
            for r in rows {
                v.extend(r.chunks_exact(4).map(|b| {
                    let b = [b[0], b[1], b[2], b[3]];
                    let d = if img.is_bigendian {
                        f32::from_be_bytes(b)
                    } else {
                        f32::from_le_bytes(b)
                    };
                    let units = (d * SCALE).round();
                    if units.is_finite() && units >= 1.0 && units <= f32::from(u16::MAX) {
                        units as u16
                    } else {
                        0
                    }
                }));
            }
            Ok(DepthMap {
                image: image::ImageBuffer::from_raw(w, h, v).expect("sized from the message"),
                units_per_metre: SCALE,
            })
        }
        other => Err(PixelError::Encoding(format!(
            "{other} (depth topics: 16UC1 or 32FC1)"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::bag::msgs::Header;

    fn msg(encoding: &str, width: u32, height: u32, step: u32, data: Vec<u8>) -> Image {
        Image {
            header: Header {
                sec: 0,
                nanosec: 0,
                frame_id: String::new(),
            },
            height,
            width,
            encoding: encoding.into(),
            is_bigendian: false,
            step,
            data,
        }
    }

    #[test]
    fn bgr_rows_with_padding_become_rgb_pixels() {
        // 2x2, step 8 (2 bytes of padding per row).
        let data = vec![1, 2, 3, 4, 5, 6, 99, 99, 7, 8, 9, 10, 11, 12, 99, 99];
        let img = to_dynamic_image(&msg("bgr8", 2, 2, 8, data))
            .unwrap()
            .into_rgb8();
        assert_eq!(img.into_raw(), vec![3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]);
    }

    #[test]
    fn short_buffers_and_unknown_encodings_are_named() {
        let e = to_dynamic_image(&msg("rgb8", 4, 2, 12, vec![0; 20])).unwrap_err();
        assert!(
            matches!(
                e,
                PixelError::Short {
                    need: 24,
                    have: 20,
                    ..
                }
            ),
            "{e}"
        );
        let e = to_dynamic_image(&msg("rgb8", 4, 2, 10, vec![0; 24])).unwrap_err();
        assert!(matches!(e, PixelError::Step { need: 12, .. }), "{e}");
        let e = to_dynamic_image(&msg("yuv422", 2, 2, 4, vec![0; 8])).unwrap_err();
        assert_eq!(e, PixelError::Encoding("yuv422".into()));
        let e = to_dynamic_image(&msg("16UC1", 2, 2, 4, vec![0; 8])).unwrap_err();
        assert_eq!(e, PixelError::DepthAsImage("16UC1".into()));
    }

    #[test]
    fn float_depth_in_metres_becomes_units_of_a_fifth_millimetre() {
        let vals = [1.0f32, f32::NAN, -2.0, 0.0002, 20.0, 0.5];
        let data: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let d = to_depth_map(&msg("32FC1", 3, 2, 12, data), 1000.0).unwrap();
        assert_eq!(d.units_per_metre, 5000.0);
        assert_eq!(d.image.into_raw(), vec![5000, 0, 0, 1, 0, 2500]);
        let be: Vec<u8> = [1000u16, 2].iter().flat_map(|v| v.to_be_bytes()).collect();
        let mut m = msg("16UC1", 2, 1, 4, be);
        m.is_bigendian = true;
        let d = to_depth_map(&m, 1000.0).unwrap();
        assert_eq!(
            (d.image.into_raw(), d.units_per_metre),
            (vec![1000, 2], 1000.0)
        );
    }
}
