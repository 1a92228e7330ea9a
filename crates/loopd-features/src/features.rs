//! Local features of one image (DISK or XFeat) as a value that can be cached (e.g. per keyframe
//! in the server's store) and turned into bytes and back.
//!
//! Byte layout (little-endian): magic `b"LDFS"`, format version `u16` (= 1), descriptor
//! encoding `u8` (0 = f32, 1 = f16), reserved `u8`, header length `u32`, the JSON header
//! ([`ModelId`], image size, keypoint count, descriptor dimension `d`), then `n` keypoints as
//! `f32` (x, y), `n` scores as `f32`, and `n × d` descriptor values in the chosen encoding
//! (`d` = 128 for DISK, 64 for XFeat).

use serde::{Deserialize, Serialize};

use crate::error::{FeaturesError, Result};

/// Detector settings shared by DISK and XFeat: the `n` strongest maxima of the detection map
/// in an NMS window, above a threshold. Defaults are kornia's and LightGlue's for DISK (window
/// 5, threshold 0, 2048 keypoints); [`DetectorConfig::dpv_slam`] gives DPV-SLAM's DISK settings
/// and [`DetectorConfig::xfeat`] XFeat's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DetectorConfig {
    /// Keep at most this many keypoints (the strongest); `None` keeps all maxima.
    pub max_keypoints: Option<usize>,
    /// NMS window side in pixels.
    pub nms_window: usize,
    /// Keep maxima whose detection value is strictly above this (DISK: a logit; XFeat: a
    /// keypoint probability).
    pub score_threshold: f32,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            max_keypoints: Some(2048),
            nms_window: 5,
            score_threshold: 0.0,
        }
    }
}

impl DetectorConfig {
    /// DPV-SLAM's DISK settings for loop closure: 2048 keypoints, window 15, threshold 40.
    pub fn dpv_slam() -> Self {
        Self {
            max_keypoints: Some(2048),
            nms_window: 15,
            score_threshold: 40.0,
        }
    }

    /// XFeat's (`XFeat.detectAndCompute`): window 5, probability threshold 0.05, and 2048
    /// keypoints (the reference's default `top_k` is 4096; 2048 matches DISK's budget).
    pub fn xfeat() -> Self {
        Self {
            max_keypoints: Some(2048),
            nms_window: 5,
            score_threshold: 0.05,
        }
    }
}

/// Which network, which weights and which settings produced a feature set. Two feature sets
/// are comparable only if their model ids are equal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelId {
    /// Network name: `disk-depth` ([`crate::disk::MODEL_NAME`]) or `xfeat`
    /// ([`crate::xfeat::MODEL_NAME`]).
    pub name: String,
    /// SHA-256 of the weights file.
    pub weights_sha256: String,
    /// Detector settings.
    pub config: DetectorConfig,
}

impl ModelId {
    /// The descriptor dimension of the network named `name`, or an error naming the known ones.
    pub fn descriptor_dim_of(name: &str) -> Result<usize> {
        match name {
            crate::disk::MODEL_NAME => Ok(crate::disk::DESCRIPTOR_DIM),
            crate::xfeat::MODEL_NAME => Ok(crate::xfeat::DESCRIPTOR_DIM),
            other => Err(FeaturesError::InvalidInput(format!(
                "unknown feature model `{other}` (known: {}, {})",
                crate::disk::MODEL_NAME,
                crate::xfeat::MODEL_NAME
            ))),
        }
    }

    /// The descriptor dimension of this model's features.
    pub fn descriptor_dim(&self) -> Result<usize> {
        Self::descriptor_dim_of(&self.name)
    }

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
    /// `n × d` row-major descriptors (`d` = [`ModelId::descriptor_dim`]), each of unit L2 norm.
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

    /// Descriptor dimension `d` (from the model; 0 for an unknown model, which
    /// [`FeatureSet::validate`] rejects).
    pub fn descriptor_dim(&self) -> usize {
        self.model.descriptor_dim().unwrap_or(0)
    }

    /// Descriptor of keypoint `i`.
    pub fn descriptor(&self, i: usize) -> &[f32] {
        let d = self.descriptor_dim();
        &self.descriptors[i * d..(i + 1) * d]
    }

    /// Check that the model is known, the lengths agree and every value is finite.
    pub fn validate(&self) -> Result<()> {
        let n = self.keypoints.len();
        let d = self.model.descriptor_dim()?;
        if self.scores.len() != n || self.descriptors.len() != n * d {
            return Err(FeaturesError::InvalidInput(format!(
                "{n} keypoints but {} scores and {} descriptor values (expected {} for {})",
                self.scores.len(),
                self.descriptors.len(),
                n * d,
                self.model.name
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
        let d = self.descriptor_dim();
        let header = serde_json::to_vec(&Header {
            model: self.model.clone(),
            image_width: self.image_width,
            image_height: self.image_height,
            num_keypoints: self.len(),
            descriptor_dim: d,
        })
        .map_err(|e| FeaturesError::Decode(e.to_string()))?;
        let n = self.len();
        let desc_bytes = match encoding {
            DescriptorEncoding::F32 => 4,
            DescriptorEncoding::F16 => 2,
        };
        let mut out = Vec::with_capacity(12 + header.len() + n * (12 + d * desc_bytes));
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
        let d = header.model.descriptor_dim()?;
        if header.descriptor_dim != d {
            return Err(bad(format!(
                "descriptor dim {}, expected {d} for {}",
                header.descriptor_dim, header.model.name
            )));
        }
        let n = header.num_keypoints;
        let dsize = if encoding == DescriptorEncoding::F32 {
            4
        } else {
            2
        };
        let expected = n
            .checked_mul(12 + d * dsize)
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
        let descriptors = (0..n * d)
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
    use crate::disk::DESCRIPTOR_DIM;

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
                config: DetectorConfig::dpv_slam(),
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

    /// XFeat's 64-D features round-trip; a header whose model and descriptor size disagree, or
    /// an unknown model, is an error naming the problem (stored features never mix models).
    #[test]
    fn features_record_their_model_and_its_descriptor_size() {
        let mut f = sample(0);
        f.model.name = crate::xfeat::MODEL_NAME.into();
        f.keypoints = vec![[1.0, 2.0], [3.0, 4.0]];
        f.scores = vec![0.5, 0.25];
        f.descriptors = (0..2 * 64).map(|i| (i % 7) as f32 / 8.0).collect();
        let back = FeatureSet::from_bytes(&f.to_bytes(DescriptorEncoding::F32).expect("encode"));
        assert_eq!(back.expect("decode"), f);
        assert_eq!(f.descriptor_dim(), 64);
        // The same 64-D values under DISK's name: rejected when written.
        let mut disk = f.clone();
        disk.model.name = crate::disk::MODEL_NAME.into();
        let err = disk
            .to_bytes(DescriptorEncoding::F32)
            .unwrap_err()
            .to_string();
        assert!(err.contains("disk-depth") && err.contains("256"), "{err}");
        let mut unknown = f;
        unknown.model.name = "sift".into();
        let err = unknown
            .to_bytes(DescriptorEncoding::F32)
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown feature model `sift`"), "{err}");
    }

    #[test]
    fn inconsistent_lengths_are_rejected() {
        let mut f = sample(3);
        f.scores.pop();
        assert!(f.to_bytes(DescriptorEncoding::F32).is_err());
    }
}
