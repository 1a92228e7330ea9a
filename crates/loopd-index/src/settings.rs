//! Descriptor settings: which model made a descriptor, and how it was post-processed.

use std::fmt;

/// Storage precision of the stored descriptors. Scores are always accumulated in `f32`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Precision {
    /// 4 bytes per component, exact.
    F32,
    /// 2 bytes per component (IEEE binary16); relative rounding error ≤ 2⁻¹¹ per component.
    F16,
    /// 1 byte per component and 12 per row: each row `x` is stored as `x̂ = s·c` with
    /// `s = max_j |x_j| / 127` and `c_j = round(x_j / s) ∈ [−127, 127]` (symmetric scalar
    /// quantisation, as faiss's `SQ8` but with one scale per row), so every component is within
    /// `s/2` of its value. Searches return the exact top `k` of the `f32` scores of `x̂`. A
    /// quarter of `f32`'s memory: 1M × 12 288 fits in 11.5 GiB.
    Int8,
}

impl Precision {
    /// Bytes per stored component (int8 rows hold 12 bytes more each: scale, norm, error).
    pub fn bytes_per_value(self) -> usize {
        match self {
            Precision::F32 => 4,
            Precision::F16 => 2,
            Precision::Int8 => 1,
        }
    }
}

/// Parses the names the server's `[pipeline] index_precision` uses: `f32`, `f16`, `int8`.
impl std::str::FromStr for Precision {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "f32" => Ok(Precision::F32),
            "f16" => Ok(Precision::F16),
            "int8" => Ok(Precision::Int8),
            other => Err(format!(
                "unknown index precision `{other}`: use f32, f16 or int8"
            )),
        }
    }
}

/// The settings that made a descriptor: the model id (e.g. `anyloc-dinov2_vitg14-l31-value-c32`,
/// `bovw-orb500-k10L5`), the descriptor dimension *as stored* (after whitening), and the id of
/// the whitening model if one was applied. Two descriptors are comparable only when all three
/// agree.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct DescriptorSettings {
    pub model_id: String,
    pub dim: usize,
    /// Fingerprint of the [`crate::PcaWhitening`] applied, `None` for raw descriptors.
    pub whitening_id: Option<u64>,
}

impl DescriptorSettings {
    /// Settings of raw (unwhitened) descriptors.
    pub fn raw(model_id: impl Into<String>, dim: usize) -> Self {
        Self {
            model_id: model_id.into(),
            dim,
            whitening_id: None,
        }
    }

    /// The canonical string id, e.g. `model=anyloc;dim=512;pca=00c0ffee00c0ffee`.
    /// The store persists it next to each descriptor.
    pub fn id(&self) -> SettingsId {
        let pca = match self.whitening_id {
            Some(w) => format!("{w:016x}"),
            None => "none".to_string(),
        };
        SettingsId(format!(
            "model={};dim={};pca={pca}",
            self.model_id, self.dim
        ))
    }
}

/// Canonical id of a [`DescriptorSettings`]; what a query must present to the index.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct SettingsId(pub String);

impl SettingsId {
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for SettingsId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn precision_names_parse_and_a_bad_one_lists_the_choices() {
        assert_eq!("f32".parse(), Ok(Precision::F32));
        assert_eq!("f16".parse(), Ok(Precision::F16));
        assert_eq!("int8".parse(), Ok(Precision::Int8));
        let err = "f8".parse::<Precision>().unwrap_err();
        assert!(err.contains("f8") && err.contains("int8"), "{err}");
    }
}
