//! PCA-whitening to a lower dimension, then L2 normalisation.
//!
//! Fit on a training set `X` (`n × D`, rows are descriptors):
//! * mean `μ = (1/n) Σ_i x_i`, centred `X_c = X − 1 μᵀ`,
//! * covariance `C = X_cᵀ X_c / (n − 1)` with eigenpairs `C v_j = λ_j v_j`, `λ_1 ≥ λ_2 ≥ …`
//!   (when `n ≤ D` the `n × n` Gram matrix `G = X_c X_cᵀ / (n − 1)` is decomposed instead:
//!   `G u_j = λ_j u_j` and `v_j = X_cᵀ u_j / √((n − 1) λ_j)`, same `λ_j`),
//! * regulariser `ε = regularizer · λ_1` (relative to the largest eigenvalue),
//! * projection `P = diag(1/√(λ_j + ε))_{j ≤ d} · [v_1 … v_d]ᵀ` (`d × D`).
//!
//! Apply: `y = P (x − μ)`, then `y / ‖y‖₂`. Each `v_j` is signed so that its largest-magnitude
//! component is positive (the decomposition is otherwise unique only up to sign).

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par, Side};

use crate::IndexError;

/// What to fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WhiteningConfig {
    /// Output dimension `d` (≤ rank of the centred training set, `min(n − 1, D)`).
    pub out_dim: usize,
    /// `ε / λ_1`; 0 is plain whitening. Default 1e-3 keeps near-null directions from exploding.
    pub regularizer: f64,
}

impl WhiteningConfig {
    pub fn new(out_dim: usize) -> Self {
        Self {
            out_dim,
            regularizer: 1e-3,
        }
    }
}

/// A fitted PCA-whitening model (`D → d`).
#[derive(Debug, Clone, PartialEq)]
pub struct PcaWhitening {
    in_dim: usize,
    out_dim: usize,
    regularizer: f64,
    mean: Vec<f32>,
    /// Eigenvalues `λ_1..λ_d` of the training covariance, descending.
    eigenvalues: Vec<f64>,
    /// `P`, row-major `d × D`.
    projection: Vec<f32>,
}

const MAGIC: &[u8; 8] = b"LOOPDPCA";
const VERSION: u32 = 1;

impl PcaWhitening {
    /// Fits on `n = train.len() / in_dim` row-major training descriptors.
    pub fn fit(train: &[f32], in_dim: usize, config: WhiteningConfig) -> Result<Self, IndexError> {
        if in_dim == 0 || !train.len().is_multiple_of(in_dim) {
            return Err(IndexError::Pca(format!(
                "training data length {} is not a multiple of the dimension {in_dim}",
                train.len()
            )));
        }
        let n = train.len() / in_dim;
        if n < 2 {
            return Err(IndexError::Pca(format!("need at least 2 samples, got {n}")));
        }
        if let Some(i) = train.iter().position(|v| !v.is_finite()) {
            return Err(IndexError::NonFinite {
                what: "PCA training data",
                index: i,
            });
        }
        let rank_bound = (n - 1).min(in_dim);
        if config.out_dim == 0 || config.out_dim > rank_bound {
            return Err(IndexError::Pca(format!(
                "out_dim {} must be in 1..={rank_bound} (min(n − 1, D) with n = {n}, D = {in_dim})",
                config.out_dim
            )));
        }
        if config.regularizer.is_nan()
            || config.regularizer < 0.0
            || config.regularizer.is_infinite()
        {
            return Err(IndexError::Pca(format!(
                "regularizer must be finite and ≥ 0, got {}",
                config.regularizer
            )));
        }
        let par = Par::rayon(0);
        let x = MatRef::from_row_major_slice(train, n, in_dim);
        let mut mean = vec![0.0f64; in_dim];
        for i in 0..n {
            for (m, v) in mean
                .iter_mut()
                .zip(train[i * in_dim..(i + 1) * in_dim].iter())
            {
                *m += *v as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let xc = Mat::<f64>::from_fn(n, in_dim, |i, j| x[(i, j)] as f64 - mean[j]);
        let denom = (n - 1) as f64;
        let d = config.out_dim;

        // Top-d eigenpairs (λ_j, v_j) of the covariance, v_j as columns of `v` (D × d).
        let (lambdas, v) = if n > in_dim {
            let mut cov = Mat::<f64>::zeros(in_dim, in_dim);
            matmul(
                cov.as_mut(),
                Accum::Replace,
                xc.transpose(),
                xc.as_ref(),
                1.0 / denom,
                par,
            );
            let eig = cov
                .self_adjoint_eigen(Side::Lower)
                .map_err(|e| IndexError::Eigen(format!("{e:?}")))?;
            let s = eig.S().column_vector();
            let u = eig.U();
            let lambdas: Vec<f64> = (0..d).map(|j| s[in_dim - 1 - j]).collect();
            let v = Mat::<f64>::from_fn(in_dim, d, |r, j| u[(r, in_dim - 1 - j)]);
            (lambdas, v)
        } else {
            let mut gram = Mat::<f64>::zeros(n, n);
            matmul(
                gram.as_mut(),
                Accum::Replace,
                xc.as_ref(),
                xc.transpose(),
                1.0 / denom,
                par,
            );
            let eig = gram
                .self_adjoint_eigen(Side::Lower)
                .map_err(|e| IndexError::Eigen(format!("{e:?}")))?;
            let s = eig.S().column_vector();
            let u = eig.U();
            let lambdas: Vec<f64> = (0..d).map(|j| s[n - 1 - j]).collect();
            let u_top = Mat::<f64>::from_fn(n, d, |r, j| u[(r, n - 1 - j)]);
            let mut v = Mat::<f64>::zeros(in_dim, d);
            matmul(
                v.as_mut(),
                Accum::Replace,
                xc.transpose(),
                u_top.as_ref(),
                1.0,
                par,
            );
            for (j, &l) in lambdas.iter().enumerate() {
                let scale = 1.0 / (denom * l).sqrt();
                for r in 0..in_dim {
                    v[(r, j)] *= scale;
                }
            }
            (lambdas, v)
        };
        let lambda_max = lambdas[0];
        if lambda_max.is_nan() || lambda_max <= 0.0 {
            return Err(IndexError::Pca("training data has zero variance".into()));
        }
        if let Some(j) = lambdas
            .iter()
            .position(|&l| l.is_nan() || l <= lambda_max * 1e-12)
        {
            return Err(IndexError::Pca(format!(
                "out_dim {d} exceeds the numerical rank of the training data (eigenvalue {j} is {:.3e})",
                lambdas[j]
            )));
        }
        let eps = config.regularizer * lambda_max;
        let mut projection = vec![0.0f32; d * in_dim];
        for j in 0..d {
            // Sign: largest-magnitude component positive.
            let (mut best, mut sign) = (0.0f64, 1.0f64);
            for r in 0..in_dim {
                if v[(r, j)].abs() > best {
                    best = v[(r, j)].abs();
                    sign = v[(r, j)].signum();
                }
            }
            let w = sign / (lambdas[j] + eps).sqrt();
            for r in 0..in_dim {
                projection[j * in_dim + r] = (v[(r, j)] * w) as f32;
            }
        }
        Ok(Self {
            in_dim,
            out_dim: d,
            regularizer: config.regularizer,
            mean: mean.iter().map(|&m| m as f32).collect(),
            eigenvalues: lambdas,
            projection,
        })
    }

    pub fn in_dim(&self) -> usize {
        self.in_dim
    }

    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    pub fn regularizer(&self) -> f64 {
        self.regularizer
    }

    /// `λ_1..λ_d`, descending.
    pub fn eigenvalues(&self) -> &[f64] {
        &self.eigenvalues
    }

    pub fn mean(&self) -> &[f32] {
        &self.mean
    }

    /// Row-major `d × D` projection `P` (whitening weights included).
    pub fn projection(&self) -> &[f32] {
        &self.projection
    }

    /// 64-bit FNV-1a fingerprint of the model (dimensions, regulariser, mean and projection
    /// bits). Goes into [`crate::DescriptorSettings::whitening_id`].
    pub fn id(&self) -> u64 {
        let mut h = Fnv1a::new();
        h.write(&(self.in_dim as u64).to_le_bytes());
        h.write(&(self.out_dim as u64).to_le_bytes());
        h.write(&self.regularizer.to_le_bytes());
        for v in self.mean.iter().chain(self.projection.iter()) {
            h.write(&v.to_le_bytes());
        }
        h.finish()
    }

    /// `y = P (x − μ)` without the final normalisation, for `x.len() / D` row-major inputs.
    pub fn project_unnormalized(&self, x: &[f32]) -> Result<Vec<f32>, IndexError> {
        if !x.len().is_multiple_of(self.in_dim) {
            return Err(IndexError::DimensionMismatch {
                what: "whitening input (length must be a multiple of D)",
                expected: self.in_dim,
                got: x.len(),
            });
        }
        let n = x.len() / self.in_dim;
        let xc = Mat::<f32>::from_fn(n, self.in_dim, |i, j| x[i * self.in_dim + j] - self.mean[j]);
        let p = MatRef::from_row_major_slice(&self.projection, self.out_dim, self.in_dim);
        let mut y = Mat::<f32>::zeros(n, self.out_dim);
        matmul(
            y.as_mut(),
            Accum::Replace,
            xc.as_ref(),
            p.transpose(),
            1.0,
            Par::rayon(0),
        );
        let mut out = vec![0.0f32; n * self.out_dim];
        for i in 0..n {
            for j in 0..self.out_dim {
                out[i * self.out_dim + j] = y[(i, j)];
            }
        }
        Ok(out)
    }

    /// Whitened, L2-normalised descriptors (`x.len() / D` rows of `d` values). A row whose
    /// projection is exactly zero stays zero.
    pub fn apply(&self, x: &[f32]) -> Result<Vec<f32>, IndexError> {
        let mut y = self.project_unnormalized(x)?;
        for row in y.chunks_mut(self.out_dim) {
            let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
            if norm > 0.0 {
                row.iter_mut().for_each(|v| *v /= norm);
            }
        }
        Ok(y)
    }

    /// Little-endian binary: `LOOPDPCA`, version u32, D u64, d u64, regulariser f64,
    /// λ (d × f64), μ (D × f32), P (d·D × f32).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(
            40 + 8 * self.out_dim + 4 * (self.mean.len() + self.projection.len()),
        );
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&(self.in_dim as u64).to_le_bytes());
        b.extend_from_slice(&(self.out_dim as u64).to_le_bytes());
        b.extend_from_slice(&self.regularizer.to_le_bytes());
        self.eigenvalues
            .iter()
            .for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
        self.mean
            .iter()
            .for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
        self.projection
            .iter()
            .for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
        b
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, IndexError> {
        let fmt = |m: &str| IndexError::Format(m.to_string());
        if bytes.len() < 36 || &bytes[..8] != MAGIC {
            return Err(fmt("not a loopd PCA-whitening file (bad magic)"));
        }
        let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap_or([0; 4]));
        let u64_at = |o: usize| u64::from_le_bytes(bytes[o..o + 8].try_into().unwrap_or([0; 8]));
        let version = u32_at(8);
        if version != VERSION {
            return Err(IndexError::Format(format!(
                "unsupported version {version} (expected {VERSION})"
            )));
        }
        let in_dim = u64_at(12) as usize;
        let out_dim = u64_at(20) as usize;
        let regularizer = f64::from_bits(u64_at(28));
        let need = 36usize
            .checked_add(out_dim.checked_mul(8).ok_or_else(|| fmt("size overflow"))?)
            .and_then(|v| v.checked_add(in_dim.checked_mul(4)?))
            .and_then(|v| v.checked_add(out_dim.checked_mul(in_dim)?.checked_mul(4)?))
            .ok_or_else(|| fmt("size overflow"))?;
        if bytes.len() != need {
            return Err(IndexError::Format(format!(
                "length {} does not match D = {in_dim}, d = {out_dim} (expected {need})",
                bytes.len()
            )));
        }
        let mut o = 36;
        let eigenvalues = (0..out_dim)
            .map(|i| f64::from_bits(u64_at(o + 8 * i)))
            .collect();
        o += 8 * out_dim;
        let f32s = |o: usize, n: usize| -> Vec<f32> {
            (0..n).map(|i| f32::from_bits(u32_at(o + 4 * i))).collect()
        };
        let mean = f32s(o, in_dim);
        o += 4 * in_dim;
        let projection = f32s(o, in_dim * out_dim);
        Ok(Self {
            in_dim,
            out_dim,
            regularizer,
            mean,
            eigenvalues,
            projection,
        })
    }
}

/// 64-bit FNV-1a.
struct Fnv1a(u64);

impl Fnv1a {
    fn new() -> Self {
        Fnv1a(0xcbf2_9ce4_8422_2325)
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn finish(&self) -> u64 {
        self.0
    }
}
