//! A place descriptor and its stored bytes: a dense unit vector or a bag of words.

use loopd_bovw::BowVector;

use crate::error::{Error, Result};

/// A place descriptor.
#[derive(Debug, Clone, PartialEq)]
pub enum PlaceDescriptor {
    /// Unit-length dense vector (cosine similarity).
    Dense(Vec<f32>),
    /// Bag-of-words vector (DBoW2 L1 score).
    Bow(BowVector),
}

impl PlaceDescriptor {
    /// Little-endian bytes: `f32` values, or `(u32 word, f64 weight)` pairs.
    pub fn to_bytes(&self) -> Vec<u8> {
        match self {
            PlaceDescriptor::Dense(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            PlaceDescriptor::Bow(b) => {
                b.0.iter()
                    .flat_map(|(w, x)| {
                        let mut o = w.to_le_bytes().to_vec();
                        o.extend_from_slice(&x.to_le_bytes());
                        o
                    })
                    .collect()
            }
        }
    }

    /// Parses [`Self::to_bytes`] for the given dtype (`f32` or `bow`).
    pub fn from_bytes(dtype: &str, bytes: &[u8]) -> Result<Self> {
        match dtype {
            "f32" if bytes.len().is_multiple_of(4) => Ok(PlaceDescriptor::Dense(
                bytes
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            )),
            "bow" if bytes.len().is_multiple_of(12) => Ok(PlaceDescriptor::Bow(BowVector(
                bytes
                    .chunks_exact(12)
                    .map(|c| {
                        let w = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                        let mut f = [0u8; 8];
                        f.copy_from_slice(&c[4..]);
                        (w, f64::from_le_bytes(f))
                    })
                    .collect(),
            ))),
            _ => Err(Error::Storage(format!(
                "stored descriptor of dtype `{dtype}` has a malformed length {}",
                bytes.len()
            ))),
        }
    }

    /// `f32` or `bow`.
    pub fn dtype(&self) -> &'static str {
        match self {
            PlaceDescriptor::Dense(_) => "f32",
            PlaceDescriptor::Bow(_) => "bow",
        }
    }

    /// Dense dimension or number of words.
    pub fn dim(&self) -> usize {
        match self {
            PlaceDescriptor::Dense(v) => v.len(),
            PlaceDescriptor::Bow(b) => b.len(),
        }
    }
}
