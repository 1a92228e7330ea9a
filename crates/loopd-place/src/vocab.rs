//! VLAD vocabularies (cluster centres) on disk.
//!
//! loopd writes `safetensors` with one `f32` tensor `centres` `[K, D]` and string metadata
//! (`kind = "vlad"`, `descriptor` = what the centres cluster, e.g.
//! `dinov2_vitg14/l31/value`, plus free-form provenance). It also reads AnyLoc's published
//! `c_centers.pt` (a bare `torch.save`d `[32, 1536]` tensor, see [`crate::torch_tensor`]),
//! a dictionary checkpoint holding `c_centers` / `centres` / `centroids`, and safetensors
//! files using those names.

use std::collections::HashMap;
use std::path::Path;

use crate::error::{PlaceError, Result};
use crate::torch_tensor::read_bare_tensor;
use crate::weights::{HostTensor, WeightMap, read_safetensors_metadata, write_safetensors};

/// Cluster centres and their provenance.
#[derive(Debug, Clone, PartialEq)]
pub struct Vocabulary {
    /// `[K, D]`, not renormalised (as k-means produced them).
    pub centres: HostTensor,
    /// String metadata (`kind`, `descriptor`, ...).
    pub metadata: HashMap<String, String>,
}

const NAMES: [&str; 4] = ["centres", "c_centers", "centroids", "centers"];

impl Vocabulary {
    /// Number of clusters K.
    pub fn clusters(&self) -> usize {
        self.centres.shape[0]
    }

    /// Descriptor dimension D.
    pub fn dim(&self) -> usize {
        self.centres.shape[1]
    }

    /// What the centres cluster (metadata `descriptor`), if recorded.
    pub fn descriptor(&self) -> Option<&str> {
        self.metadata.get("descriptor").map(String::as_str)
    }

    /// Writes `centres` and the metadata as safetensors.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut meta = self.metadata.clone();
        meta.entry("kind".into()).or_insert_with(|| "vlad".into());
        write_safetensors(path, &[("centres", &self.centres)], meta)
    }

    /// Loads a vocabulary; `.pt` / `.pth` files may be bare tensors (AnyLoc's `c_centers.pt`,
    /// `expected_clusters` rows, 32 for AnyLoc) or dictionaries.
    pub fn load(path: &Path, expected_clusters: Option<usize>) -> Result<Self> {
        let is_torch = matches!(
            path.extension().and_then(|e| e.to_str()),
            Some("pt" | "pth")
        );
        let (centres, metadata) = if is_torch {
            match WeightMap::from_pytorch(path) {
                Ok(w) => (pick(w, path)?, HashMap::new()),
                Err(_) => {
                    let k = expected_clusters.unwrap_or(32);
                    let (shape, data) = read_bare_tensor(path, &[k, 0])?;
                    let mut meta = HashMap::new();
                    meta.insert("source".into(), "torch.save tensor".into());
                    (HostTensor::new(shape, data)?, meta)
                }
            }
        } else {
            let w = WeightMap::from_safetensors(path)?;
            (pick(w, path)?, read_safetensors_metadata(path)?)
        };
        if centres.shape.len() != 2 || centres.shape[0] == 0 || centres.shape[1] == 0 {
            return Err(PlaceError::bad_file(
                path,
                format!("centres must be [K, D], got {:?}", centres.shape),
            ));
        }
        if let Some(k) = expected_clusters
            && centres.shape[0] != k
        {
            return Err(PlaceError::bad_file(
                path,
                format!("vocabulary has {} clusters, expected {k}", centres.shape[0]),
            ));
        }
        Ok(Self { centres, metadata })
    }
}

fn pick(mut w: WeightMap, path: &Path) -> Result<HostTensor> {
    for n in NAMES {
        if w.contains(n) {
            return w.take(n, None, "vocabulary");
        }
    }
    if w.len() == 1 {
        let name = w.keys().next().unwrap_or_default().to_string();
        return w.take(&name, None, "vocabulary");
    }
    Err(PlaceError::bad_file(
        path,
        format!("no centres tensor (looked for {NAMES:?})"),
    ))
}
