//! The global-descriptor interface every place-recognition backend implements.
//!
//! A descriptor is a unit-length `f32` vector; two descriptors of the same model are compared
//! by their dot product (cosine similarity). Descriptors of different models, weights or
//! settings are not comparable: each backend reports a [`DescriptorModelId`] that the store
//! and the index keep next to the vectors, and [`DescriptorModelId::ensure_same`] refuses a
//! query made with other settings.

use std::io::Read;
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{PlaceError, Result};

/// Identity of the model that made a descriptor.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct DescriptorModelId {
    /// Backend family: `anyloc`, `disk-vlad`, `bovw`.
    pub backend: String,
    /// Model name, e.g. `dinov2_vitg14`.
    pub model: String,
    /// SHA-256 (hex) over the weights and vocabulary files, in that order.
    pub weights_sha256: String,
    /// Canonical JSON of every setting that changes the output (layer, facet, resize, K, ...).
    pub settings: String,
    /// Output dimension.
    pub dim: usize,
}

impl DescriptorModelId {
    /// A short stable fingerprint of all fields (hex SHA-256 of their JSON).
    pub fn fingerprint(&self) -> String {
        let json = serde_json::to_string(self).unwrap_or_default();
        hex::encode(Sha256::digest(json.as_bytes()))
    }

    /// Errors unless `other` names the same model, weights and settings.
    pub fn ensure_same(&self, other: &Self) -> Result<()> {
        if self == other {
            return Ok(());
        }
        Err(PlaceError::Input(format!(
            "descriptor model mismatch: stored {}/{} (weights {}, settings {}), query {}/{} (weights {}, settings {})",
            self.backend,
            self.model,
            short(&self.weights_sha256),
            self.settings,
            other.backend,
            other.model,
            short(&other.weights_sha256),
            other.settings
        )))
    }
}

fn short(s: &str) -> &str {
    &s[..s.len().min(12)]
}

/// Hex SHA-256 of the concatenated contents of `paths`.
pub fn sha256_files(paths: &[&Path]) -> Result<String> {
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    for p in paths {
        let mut f = std::fs::File::open(p).map_err(|e| PlaceError::io(*p, e))?;
        loop {
            let n = f.read(&mut buf).map_err(|e| PlaceError::io(*p, e))?;
            if n == 0 {
                break;
            }
            h.update(&buf[..n]);
        }
    }
    Ok(hex::encode(h.finalize()))
}

/// A global image descriptor backend.
pub trait GlobalDescriptor: Send + Sync {
    /// What made the descriptors.
    fn model_id(&self) -> &DescriptorModelId;

    /// Describes an RGB image: a unit-length vector of `model_id().dim` values.
    fn describe(&self, image: &image::DynamicImage) -> Result<Vec<f32>>;

    /// Decodes an image file and describes it.
    fn describe_path(&self, path: &Path) -> Result<Vec<f32>> {
        let img = image::open(path).map_err(|e| PlaceError::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        self.describe(&img)
    }
}

/// Cosine similarity of two unit-length descriptors (their dot product).
pub fn similarity(a: &[f32], b: &[f32]) -> f32 {
    crate::vlad::dot(a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(settings: &str) -> DescriptorModelId {
        DescriptorModelId {
            backend: "anyloc".into(),
            model: "dinov2_vitg14".into(),
            weights_sha256: "ab".repeat(32),
            settings: settings.into(),
            dim: 49152,
        }
    }

    #[test]
    fn mismatched_settings_are_refused_and_fingerprints_differ() {
        let a = id(r#"{"layer":31}"#);
        let b = id(r#"{"layer":30}"#);
        assert!(a.ensure_same(&a.clone()).is_ok());
        let err = a.ensure_same(&b).unwrap_err().to_string();
        assert!(err.contains("descriptor model mismatch"), "{err}");
        assert_ne!(a.fingerprint(), b.fingerprint());
        assert_eq!(a.fingerprint(), id(r#"{"layer":31}"#).fingerprint());
    }
}
