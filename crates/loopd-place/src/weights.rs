//! Host-side tensors read from checkpoint files (safetensors and PyTorch `.pth`).
//!
//! Every tensor is converted to `f32` (from f32, f16, bf16 or f64) and kept row-major with its
//! shape, so the model builders can remap, split, fuse and transpose keys of either layout before
//! anything is uploaded to a device.

use std::collections::HashMap;
use std::path::Path;

use burn::store::pytorch_reader::{DType as PtDType, PytorchReader};
use safetensors::{Dtype as StDtype, SafeTensors};

use crate::error::{PlaceError, Result};

/// A dense row-major `f32` tensor in host memory.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    /// Extents, outermost first.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values, row-major.
    pub data: Vec<f32>,
}

impl HostTensor {
    /// A tensor from its shape and data; errors when the sizes disagree.
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Result<Self> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(PlaceError::Input(format!(
                "tensor of shape {shape:?} needs {n} values, got {}",
                data.len()
            )));
        }
        Ok(Self { shape, data })
    }

    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.data.len()
    }

    /// The transpose of a 2-D tensor (`[r, c]` → `[c, r]`).
    pub fn transposed_2d(&self) -> Result<Self> {
        let [r, c] = self.shape[..] else {
            return Err(PlaceError::Input(format!(
                "transpose needs a 2-D tensor, got shape {:?}",
                self.shape
            )));
        };
        let mut out = vec![0.0f32; r * c];
        for i in 0..r {
            for j in 0..c {
                out[j * r + i] = self.data[i * c + j];
            }
        }
        Ok(Self {
            shape: vec![c, r],
            data: out,
        })
    }
}

/// Named host tensors from one checkpoint file.
#[derive(Debug, Clone, Default)]
pub struct WeightMap {
    tensors: HashMap<String, HostTensor>,
    /// Where the tensors came from (for error messages).
    pub source: String,
}

impl WeightMap {
    /// A map from already built tensors.
    pub fn from_tensors(tensors: HashMap<String, HostTensor>, source: impl Into<String>) -> Self {
        Self {
            tensors,
            source: source.into(),
        }
    }

    /// Reads a `.safetensors` file, or a PyTorch checkpoint (`.pth`, `.pt`, `.bin`) through
    /// burn's PyTorch reader, by extension.
    pub fn from_file(path: &Path) -> Result<Self> {
        match path.extension().and_then(|e| e.to_str()) {
            Some("safetensors") => Self::from_safetensors(path),
            Some("pth" | "pt" | "bin" | "ckpt") => Self::from_pytorch(path),
            _ => Err(PlaceError::bad_file(
                path,
                "unknown weights format: expected .safetensors, .pth or .pt",
            )),
        }
    }

    /// Reads every floating-point tensor of a safetensors file.
    pub fn from_safetensors(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| PlaceError::io(path, e))?;
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|e| PlaceError::bad_file(path, format!("not a safetensors file: {e}")))?;
        let mut tensors = HashMap::new();
        for (name, view) in st.tensors() {
            let data = match view.dtype() {
                StDtype::F32 => bytes_to_f32(view.data(), 4, |b| {
                    f32::from_le_bytes([b[0], b[1], b[2], b[3]])
                }),
                StDtype::F16 => bytes_to_f32(view.data(), 2, |b| {
                    half::f16::from_le_bytes([b[0], b[1]]).to_f32()
                }),
                StDtype::BF16 => bytes_to_f32(view.data(), 2, |b| {
                    half::bf16::from_le_bytes([b[0], b[1]]).to_f32()
                }),
                StDtype::F64 => bytes_to_f32(view.data(), 8, |b| {
                    f64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as f32
                }),
                _ => continue, // integer tensors (labels, indices) are read with `read_i64_safetensors`
            };
            tensors.insert(
                name.clone(),
                HostTensor {
                    shape: view.shape().to_vec(),
                    data,
                },
            );
        }
        Ok(Self::from_tensors(tensors, path.display().to_string()))
    }

    /// Reads every floating-point tensor of a PyTorch checkpoint (a state dict, possibly nested
    /// under `model` / `state_dict` / `teacher`, with dotted key paths).
    pub fn from_pytorch(path: &Path) -> Result<Self> {
        let reader = PytorchReader::new(path)
            .map_err(|e| PlaceError::bad_file(path, format!("PyTorch reader: {e}")))?;
        let mut tensors = HashMap::new();
        for (name, t) in reader.into_tensors() {
            let bytes = t
                .read()
                .map_err(|e| PlaceError::bad_file(path, format!("tensor `{name}`: {e}")))?;
            let data = match t.dtype() {
                PtDType::F32 => {
                    bytes_to_f32(&bytes, 4, |b| f32::from_ne_bytes([b[0], b[1], b[2], b[3]]))
                }
                PtDType::F16 => bytes_to_f32(&bytes, 2, |b| {
                    half::f16::from_ne_bytes([b[0], b[1]]).to_f32()
                }),
                PtDType::BF16 => bytes_to_f32(&bytes, 2, |b| {
                    half::bf16::from_ne_bytes([b[0], b[1]]).to_f32()
                }),
                PtDType::F64 => bytes_to_f32(&bytes, 8, |b| {
                    f64::from_ne_bytes(b.try_into().unwrap_or([0; 8])) as f32
                }),
                _ => continue,
            };
            tensors.insert(
                name,
                HostTensor {
                    shape: t.shape().to_vec(),
                    data,
                },
            );
        }
        // Training checkpoints nest the weights; the official `*_pretrain.pth` files are flat.
        for prefix in ["model.", "state_dict.", "teacher.backbone.", "module."] {
            if !tensors.is_empty() && tensors.keys().all(|k| k.starts_with(prefix)) {
                tensors = tensors
                    .into_iter()
                    .map(|(k, v)| (k[prefix.len()..].to_string(), v))
                    .collect();
            }
        }
        Ok(Self::from_tensors(tensors, path.display().to_string()))
    }

    /// Whether a key is present.
    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// Borrow a tensor.
    pub fn get(&self, name: &str) -> Option<&HostTensor> {
        self.tensors.get(name)
    }

    /// All keys (unordered).
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    /// Whether the map holds no tensor.
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    /// Removes and returns a tensor, checking its shape when `expected` is given.
    pub fn take(
        &mut self,
        name: &str,
        expected: Option<&[usize]>,
        layout: &'static str,
    ) -> Result<HostTensor> {
        let t = self
            .tensors
            .remove(name)
            .ok_or_else(|| PlaceError::MissingWeight {
                name: name.to_string(),
                layout,
            })?;
        if let Some(exp) = expected
            && t.shape != exp
        {
            return Err(PlaceError::WeightShape {
                name: name.to_string(),
                got: t.shape,
                expected: exp.to_vec(),
            });
        }
        Ok(t)
    }

    /// Strips a prefix shared by every key (`dinov2.` in some Hugging Face exports).
    pub fn strip_common_prefix(&mut self, prefix: &str) {
        if !self.tensors.is_empty() && self.tensors.keys().all(|k| k.starts_with(prefix)) {
            self.tensors = std::mem::take(&mut self.tensors)
                .into_iter()
                .map(|(k, v)| (k[prefix.len()..].to_string(), v))
                .collect();
        }
    }
}

fn bytes_to_f32(bytes: &[u8], width: usize, f: impl Fn(&[u8]) -> f32) -> Vec<f32> {
    bytes.chunks_exact(width).map(f).collect()
}

/// Reads an integer tensor (I64 or I32) from a safetensors file, for fixtures and label files.
pub fn read_i64_safetensors(path: &Path, name: &str) -> Result<(Vec<usize>, Vec<i64>)> {
    let bytes = std::fs::read(path).map_err(|e| PlaceError::io(path, e))?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| PlaceError::bad_file(path, format!("not a safetensors file: {e}")))?;
    let view = st
        .tensor(name)
        .map_err(|e| PlaceError::bad_file(path, format!("tensor `{name}`: {e}")))?;
    let data = match view.dtype() {
        StDtype::I64 => view
            .data()
            .chunks_exact(8)
            .map(|b| i64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
            .collect(),
        StDtype::I32 => view
            .data()
            .chunks_exact(4)
            .map(|b| i64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])))
            .collect(),
        StDtype::U8 => view.data().iter().map(|&b| i64::from(b)).collect(),
        other => {
            return Err(PlaceError::bad_file(
                path,
                format!("tensor `{name}` has dtype {other:?}, expected an integer type"),
            ));
        }
    };
    Ok((view.shape().to_vec(), data))
}

/// Writes `f32` tensors (and string metadata) to a safetensors file.
pub fn write_safetensors(
    path: &Path,
    tensors: &[(&str, &HostTensor)],
    metadata: HashMap<String, String>,
) -> Result<()> {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, t)| t.data.iter().flat_map(|v| v.to_le_bytes()).collect())
        .collect();
    let mut views = Vec::with_capacity(tensors.len());
    for ((name, t), b) in tensors.iter().zip(&bytes) {
        let view = safetensors::tensor::TensorView::new(StDtype::F32, t.shape.clone(), b)
            .map_err(|e| PlaceError::Input(format!("tensor `{name}`: {e}")))?;
        views.push((name.to_string(), view));
    }
    let out = safetensors::serialize(views, Some(metadata))
        .map_err(|e| PlaceError::Input(format!("serialising {}: {e}", path.display())))?;
    std::fs::write(path, out).map_err(|e| PlaceError::io(path, e))
}

/// Reads the string metadata of a safetensors file.
pub fn read_safetensors_metadata(path: &Path) -> Result<HashMap<String, String>> {
    let bytes = std::fs::read(path).map_err(|e| PlaceError::io(path, e))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes)
        .map_err(|e| PlaceError::bad_file(path, format!("not a safetensors file: {e}")))?;
    Ok(meta.metadata().clone().unwrap_or_default())
}
