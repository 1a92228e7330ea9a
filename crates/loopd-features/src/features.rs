//! DISK features of one image as a value that can be cached (e.g. per keyframe in the server's
//! store) and turned into bytes and back.
//!
//! Byte layout (little-endian): magic `b"LDFS"`, format version `u16` (= 1), descriptor
//! encoding `u8` (0 = f32, 1 = f16), reserved `u8`, header length `u32`, the JSON header
//! ([`ModelId`], image size, keypoint count), then `n` keypoints as `f32` (x, y), `n` scores as
//! `f32`, and `n × 128` descriptor values in the chosen encoding.

use serde::{Deserialize, Serialize};

use crate::disk::{DESCRIPTOR_DIM, DiskConfig};
use crate::error::{FeaturesError, Result};

/// Which network, which weights and which settings produced a feature set. Two feature sets
/// are comparable only if their model ids are equal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelId {
    /// Network name, `disk-depth`.
    pub name: String,
    /// SHA-256 of the weights file.
    pub weights_sha256: String,
    /// Detector settings.
    pub config: DiskConfig,
}

impl ModelId {
    /// A compact string form, `disk-depth@<first 12 hex of sha>/n2048-w5-t0`.
    pub fn short(&self) -> String {
        let n = self
            .config
            .max_keypoints
            .map_or("all".to_string(), |n| n.to_string());
        format!(
            "{}@{}/n{}-w{}-t{}",
            self.name,
            &self.weights_sha256[..self.weights_sha256.len().min(12)],
            n,
            self.config.nms_window,
            self.config.score_threshold
        )
    }
}

/// Keypoints, scores and L2-normalised descriptors of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureSet {
    /// What made them.
    pub model: ModelId,
    /// Image width in pixels.
    pub image_width: u32,
    /// Image height in pixels.
    pub image_height: u32,
    /// Keypoints `(x, y)` in pixels (x right, y down, origin at the top-left pixel's centre).
    pub keypoints: Vec<[f32; 2]>,
    /// Detection logit per keypoint.
    pub scores: Vec<f32>,
    /// `n × 128` row-major descriptors, each of unit L2 norm.
    pub descriptors: Vec<f32>,
}

/// How descriptors are stored in bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DescriptorEncoding {
    /// Exact.
    F32,
    /// Half the size; LightGlue's parity fixtures are made from f16-rounded descriptors.
    #[default]
    F16,
}

const MAGIC: &[u8; 4] = b"LDFS";
const VERSION: u16 = 1;

#[derive(Serialize, Deserialize)]
struct Header {
    model: ModelId,
    image_width: u32,
    image_height: u32,
    num_keypoints: usize,
    descriptor_dim: usize,
}

impl FeatureSet {
    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// Whether there are no keypoints.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// Descriptor of keypoint `i`.
    pub fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * DESCRIPTOR_DIM..(i + 1) * DESCRIPTOR_DIM]
    }

    /// Check that the lengths agree and every value is finite.
    pub fn validate(&self) -> Result<()> {
        let n = self.keypoints.len();
        if self.scores.len() != n || self.descriptors.len() != n * DESCRIPTOR_DIM {
            return Err(FeaturesError::InvalidInput(format!(
                "{n} keypoints but {} scores and {} descriptor values (expected {})",
                self.scores.len(),
                self.descriptors.len(),
                n * DESCRIPTOR_DIM
            )));
        }
        let finite = self
            .keypoints
            .iter()
            .flatten()
            .chain(&self.scores)
            .chain(&self.descriptors)
            .all(|v| v.is_finite());
        if !finite {
            return Err(FeaturesError::InvalidInput(
                "non-finite keypoint, score or descriptor value".into(),
            ));
        }
        Ok(())
    }

    /// Serialise.
    pub fn to_bytes(&self, encoding: DescriptorEncoding) -> Result<Vec<u8>> {
        self.validate()?;
        let header = serde_json::to_vec(&Header {
            model: self.model.clone(),
            image_width: self.image_width,
            image_height: self.image_height,
            num_keypoints: self.len(),
            descriptor_dim: DESCRIPTOR_DIM,
        })
        .map_err(|e| FeaturesError::Decode(e.to_string()))?;
        let n = self.len();
        let desc_bytes = match encoding {
            DescriptorEncoding::F32 => 4,
            DescriptorEncoding::F16 => 2,
        };
        let mut out =
            Vec::with_capacity(12 + header.len() + n * (12 + DESCRIPTOR_DIM * desc_bytes));
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.push(match encoding {
            DescriptorEncoding::F32 => 0,
            DescriptorEncoding::F16 => 1,
        });
        out.push(0);
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
        out.extend_from_slice(&header);
        for kp in &self.keypoints {
            out.extend_from_slice(&kp[0].to_le_bytes());
            out.extend_from_slice(&kp[1].to_le_bytes());
        }
        for s in &self.scores {
            out.extend_from_slice(&s.to_le_bytes());
        }
        for &d in &self.descriptors {
            match encoding {
                DescriptorEncoding::F32 => out.extend_from_slice(&d.to_le_bytes()),
                DescriptorEncoding::F16 => {
                    out.extend_from_slice(&half::f16::from_f32(d).to_le_bytes())
                }
            }
        }
        Ok(out)
    }

    /// Deserialise bytes written by [`FeatureSet::to_bytes`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let bad = |m: String| FeaturesError::Decode(m);
        if bytes.len() < 12 || &bytes[..4] != MAGIC {
            return Err(bad("not a loopd feature set (missing LDFS magic)".into()));
        }
        let version = u16::from_le_bytes([bytes[4], bytes[5]]);
        if version != VERSION {
            return Err(bad(format!(
                "format version {version}, this build reads {VERSION}"
            )));
        }
        let encoding = match bytes[6] {
            0 => DescriptorEncoding::F32,
            1 => DescriptorEncoding::F16,
            e => return Err(bad(format!("unknown descriptor encoding {e}"))),
        };
        let hlen = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
        let body = bytes.get(12..).unwrap_or_default();
        let header: Header = serde_json::from_slice(
            body.get(..hlen)
                .ok_or_else(|| bad("truncated header".into()))?,
        )
        .map_err(|e| bad(format!("header: {e}")))?;
        if header.descriptor_dim != DESCRIPTOR_DIM {
            return Err(bad(format!(
                "descriptor dim {}, expected {DESCRIPTOR_DIM}",
                header.descriptor_dim
            )));
        }
        let n = header.num_keypoints;
        let dsize = if encoding == DescriptorEncoding::F32 {
            4
        } else {
            2
        };
        let expected = n
            .checked_mul(12 + DESCRIPTOR_DIM * dsize)
            .ok_or_else(|| bad(format!("keypoint count {n} overflows")))?;
        let data = &body[hlen..];
        if data.len() != expected {
            return Err(bad(format!(
                "{} payload bytes for {n} keypoints, expected {expected}",
                data.len()
            )));
        }
        let f32_at =
            |o: usize| f32::from_le_bytes([data[o], data[o + 1], data[o + 2], data[o + 3]]);
        let keypoints = (0..n).map(|i| [f32_at(8 * i), f32_at(8 * i + 4)]).collect();
        let scores = (0..n).map(|i| f32_at(8 * n + 4 * i)).collect();
        let d0 = 12 * n;
        let descriptors = (0..n * DESCRIPTOR_DIM)
            .map(|i| match encoding {
                DescriptorEncoding::F32 => f32_at(d0 + 4 * i),
                DescriptorEncoding::F16 => {
                    half::f16::from_le_bytes([data[d0 + 2 * i], data[d0 + 2 * i + 1]]).to_f32()
                }
            })
            .collect();
        let fs = Self {
            model: header.model,
            image_width: header.image_width,
            image_height: header.image_height,
            keypoints,
            scores,
            descriptors,
        };
        fs.validate()?;
        Ok(fs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: usize) -> FeatureSet {
        let mut descriptors = Vec::with_capacity(n * DESCRIPTOR_DIM);
        for i in 0..n {
            let row: Vec<f32> = (0..DESCRIPTOR_DIM)
                .map(|c| ((i * 31 + c * 7) % 17) as f32 - 8.0)
                .collect();
            let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
            descriptors.extend(row.iter().map(|v| v / norm));
        }
        FeatureSet {
            model: ModelId {
                name: "disk-depth".into(),
                weights_sha256: "ab".repeat(32),
                config: DiskConfig::dpv_slam(),
            },
            image_width: 640,
            image_height: 480,
            keypoints: (0..n).map(|i| [i as f32, (2 * i) as f32 + 0.5]).collect(),
            scores: (0..n).map(|i| i as f32 * 0.25 - 3.0).collect(),
            descriptors,
        }
    }

    #[test]
    fn f32_round_trip_is_exact() {
        let f = sample(37);
        let back = FeatureSet::from_bytes(&f.to_bytes(DescriptorEncoding::F32).expect("encode"))
            .expect("decode");
        assert_eq!(back, f);
    }

    #[test]
    fn f16_round_trip_keeps_everything_but_rounds_descriptors() {
        let f = sample(37);
        let bytes = f.to_bytes(DescriptorEncoding::F16).expect("encode");
        let back = FeatureSet::from_bytes(&bytes).expect("decode");
        assert_eq!(
            (&back.model, &back.keypoints, &back.scores),
            (&f.model, &f.keypoints, &f.scores)
        );
        let max_err = back
            .descriptors
            .iter()
            .zip(&f.descriptors)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        // f16 has an 11-bit significand: relative error ≤ 2^-11 on values ≤ 1.
        assert!(max_err <= 2f32.powi(-11), "{max_err}");
        assert!(bytes.len() < f.to_bytes(DescriptorEncoding::F32).expect("encode").len());
    }

    #[test]
    fn empty_set_round_trips() {
        let f = sample(0);
        assert_eq!(
            FeatureSet::from_bytes(&f.to_bytes(DescriptorEncoding::F16).expect("encode"))
                .expect("decode"),
            f
        );
    }

    #[test]
    fn corrupt_bytes_give_errors_not_panics() {
        let bytes = sample(5).to_bytes(DescriptorEncoding::F32).expect("encode");
        assert!(FeatureSet::from_bytes(b"nope").is_err());
        assert!(FeatureSet::from_bytes(&bytes[..bytes.len() - 1]).is_err());
        let mut wrong_magic = bytes.clone();
        wrong_magic[0] = b'X';
        assert!(
            FeatureSet::from_bytes(&wrong_magic)
                .unwrap_err()
                .to_string()
                .contains("magic")
        );
        let mut wrong_version = bytes;
        wrong_version[4] = 9;
        assert!(
            FeatureSet::from_bytes(&wrong_version)
                .unwrap_err()
                .to_string()
                .contains("version")
        );
    }

    #[test]
    fn inconsistent_lengths_are_rejected() {
        let mut f = sample(3);
        f.scores.pop();
        assert!(f.to_bytes(DescriptorEncoding::F32).is_err());
    }
}
