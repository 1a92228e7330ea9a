//! Row-major descriptor storage in `f32`, `f16` or int8 codes.

use half::f16;
use half::slice::HalfFloatSliceExt;

use crate::Precision;
use crate::codes::Int8Codes;
use crate::pages::HugePageVec;

/// `n × dim` descriptors, row-major, in the chosen precision.
pub(crate) enum Rows {
    F32(HugePageVec<f32>),
    F16(HugePageVec<f16>),
    /// Each row as its int8 codes and scale (`x̂ = s·c`, see `codes`); `dim` components per row.
    Int8 {
        dim: usize,
        codes: Int8Codes,
    },
}

impl Rows {
    pub(crate) fn new(precision: Precision, dim: usize) -> Self {
        match precision {
            Precision::F32 => Rows::F32(HugePageVec::default()),
            Precision::F16 => Rows::F16(HugePageVec::default()),
            Precision::Int8 => Rows::Int8 {
                dim,
                codes: Int8Codes::default(),
            },
        }
    }

    pub(crate) fn precision(&self) -> Precision {
        match self {
            Rows::F32(_) => Precision::F32,
            Rows::F16(_) => Precision::F16,
            Rows::Int8 { .. } => Precision::Int8,
        }
    }

    /// The codes when the rows are stored as int8 codes (a search scans them directly).
    pub(crate) fn codes(&self) -> Option<&Int8Codes> {
        match self {
            Rows::Int8 { codes, .. } => Some(codes),
            _ => None,
        }
    }

    pub(crate) fn reserve(&mut self, rows: usize, dim: usize) {
        match self {
            Rows::F32(v) => v.reserve_exact(rows * dim),
            Rows::F16(v) => v.reserve_exact(rows * dim),
            Rows::Int8 { codes, .. } => codes.reserve(rows, dim),
        }
    }

    /// Appends values (rounded to nearest for `f16`, quantised for int8).
    pub(crate) fn extend(&mut self, values: &[f32]) {
        match self {
            Rows::F32(v) => v.extend_from_slice(values),
            Rows::F16(v) => {
                let start = v.len();
                v.resize(start + values.len(), f16::ZERO);
                v.as_mut_slice()[start..].convert_from_f32_slice(values);
            }
            Rows::Int8 { dim, codes } => codes.extend_stored(*dim, values),
        }
    }

    /// Rows `start..start+count` as `f32`: borrowed for `f32` storage, converted (`f16`) or
    /// dequantised (int8, `fl(s·c_j)`) into `scratch` otherwise.
    pub(crate) fn block<'a>(
        &'a self,
        dim: usize,
        start: usize,
        count: usize,
        scratch: &'a mut Vec<f32>,
    ) -> &'a [f32] {
        let range = start * dim..(start + count) * dim;
        match self {
            Rows::F32(v) => &v.as_slice()[range],
            Rows::F16(v) => {
                scratch.resize(count * dim, 0.0);
                widen(
                    v.as_slice()[range].reinterpret_cast(),
                    &mut scratch[..count * dim],
                );
                &scratch[..count * dim]
            }
            Rows::Int8 { codes, .. } => {
                codes.dequantize(dim, start, count, scratch);
                &scratch[..count * dim]
            }
        }
    }

    /// Bytes held per row of `dim` components (values, and for int8 the scale, norm and error).
    pub(crate) fn bytes_per_row(&self, dim: usize) -> usize {
        match self {
            Rows::F32(_) => 4 * dim,
            Rows::F16(_) => 2 * dim,
            Rows::Int8 { .. } => dim + 12,
        }
    }

    /// Heap bytes held by the descriptor values.
    pub(crate) fn bytes(&self) -> usize {
        match self {
            Rows::F32(v) => v.capacity() * 4,
            Rows::F16(v) => v.capacity() * 2,
            Rows::Int8 { codes, .. } => codes.bytes(),
        }
    }
}

/// One f16 bit pattern widened to f32 exactly (see [`widen`]).
#[inline(always)]
fn widen_one(h: u16) -> f32 {
    let h = u32::from(h);
    let sign = (h & 0x8000) << 16;
    let rest = (h & 0x7fff) << 13;
    let finite = f32::from_bits(sign | rest) * F16_TO_F32_BIAS;
    let special = f32::from_bits(sign | 0x7f80_0000 | (rest & 0x007f_ffff));
    if h & 0x7c00 == 0x7c00 {
        special
    } else {
        finite
    }
}

/// 2¹¹² = 2^(127 − 15): rescales an f16 exponent field placed in an f32 to the f32 bias.
const F16_TO_F32_BIAS: f32 = f32::from_bits((127 + 112) << 23);

/// `dst[i] = f32(src[i])` for IEEE binary16 bit patterns, exactly (subnormals, infinities and
/// NaN included). Branch-free integer/float operations under `pulp` dispatch, so it vectorises
/// to the host's widest SIMD; the `half` crate's slice conversion checks the CPU feature per
/// 4 values, which made an f16 scan compute-bound (1M × 512 single query: 124 → 94 ms with this, 3.0× → 1.9× its memory-read time).
///
/// Finite values: the sign moves to bit 31, exponent and mantissa shift left by 13 into the f32
/// fields, and a multiplication by 2¹¹² re-biases the exponent (a subnormal f16 becomes a
/// subnormal f32 pattern that the product normalises). Exponent 31 (∞, NaN) becomes 255.
pub(crate) fn widen(src: &[u16], dst: &mut [f32]) {
    pulp::Arch::new().dispatch(Widen { src, dst });
}

struct Widen<'a> {
    src: &'a [u16],
    dst: &'a mut [f32],
}

impl pulp::WithSimd for Widen<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let n = self.src.len().min(self.dst.len());
        let (src, dst) = (&self.src[..n], &mut self.dst[..n]);
        for i in 0..n {
            dst[i] = widen_one(src[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every one of the 65 536 binary16 patterns against the `half` crate's conversion.
    #[test]
    fn widening_is_exact_for_every_f16() {
        let src: Vec<u16> = (0..=u16::MAX).collect();
        let mut dst = vec![0.0f32; src.len()];
        widen(&src, &mut dst);
        for (&h, &got) in src.iter().zip(&dst) {
            let want = f16::from_bits(h).to_f32();
            if want.is_nan() {
                assert!(got.is_nan(), "{h:#06x}: {got} is not NaN");
            } else {
                assert_eq!(got.to_bits(), want.to_bits(), "{h:#06x}: {got} vs {want}");
            }
        }
    }
}
