//! Row-major descriptor storage in `f32` or `f16`.

use half::f16;
use half::slice::HalfFloatSliceExt;

use crate::Precision;

/// `n × dim` descriptors, row-major, in the chosen precision.
pub(crate) enum Rows {
    F32(Vec<f32>),
    F16(Vec<f16>),
}

impl Rows {
    pub(crate) fn new(precision: Precision) -> Self {
        match precision {
            Precision::F32 => Rows::F32(Vec::new()),
            Precision::F16 => Rows::F16(Vec::new()),
        }
    }

    pub(crate) fn precision(&self) -> Precision {
        match self {
            Rows::F32(_) => Precision::F32,
            Rows::F16(_) => Precision::F16,
        }
    }

    pub(crate) fn reserve(&mut self, values: usize) {
        match self {
            Rows::F32(v) => v.reserve_exact(values),
            Rows::F16(v) => v.reserve_exact(values),
        }
    }

    /// Appends values (rounded to nearest for `f16`).
    pub(crate) fn extend(&mut self, values: &[f32]) {
        match self {
            Rows::F32(v) => v.extend_from_slice(values),
            Rows::F16(v) => {
                let start = v.len();
                v.resize(start + values.len(), f16::ZERO);
                v[start..].convert_from_f32_slice(values);
            }
        }
    }

    /// Rows `start..start+count` as `f32`: borrowed for `f32` storage, converted into
    /// `scratch` for `f16` storage.
    pub(crate) fn block<'a>(
        &'a self,
        dim: usize,
        start: usize,
        count: usize,
        scratch: &'a mut Vec<f32>,
    ) -> &'a [f32] {
        let range = start * dim..(start + count) * dim;
        match self {
            Rows::F32(v) => &v[range],
            Rows::F16(v) => {
                scratch.resize(count * dim, 0.0);
                v[range].convert_to_f32_slice(&mut scratch[..count * dim]);
                &scratch[..count * dim]
            }
        }
    }

    /// Heap bytes held by the descriptor values.
    pub(crate) fn bytes(&self) -> usize {
        match self {
            Rows::F32(v) => v.capacity() * 4,
            Rows::F16(v) => v.capacity() * 2,
        }
    }
}
