//! PCA-whitening against an independent computation: nalgebra's SVD of the centred data.

mod common;

use common::gaussian;
use loopd_index::{IndexError, PcaWhitening, WhiteningConfig};
use nalgebra::DMatrix;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// `n × dim` Gaussian data with distinct per-axis scales, mixed by a random matrix and shifted,
/// so the covariance has a well-separated spectrum and a non-zero mean.
fn anisotropic(n: usize, dim: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mix = DMatrix::<f64>::from_fn(dim, dim, |_, _| gaussian(&mut rng));
    let shift: Vec<f64> = (0..dim).map(|_| 3.0 * gaussian(&mut rng)).collect();
    let mut out = Vec::with_capacity(n * dim);
    for _ in 0..n {
        let z = nalgebra::DVector::<f64>::from_fn(dim, |j, _| {
            gaussian(&mut rng) * 2.0f64.powf(-(j as f64) * 0.35)
        });
        let x = &mix * z;
        out.extend((0..dim).map(|j| (x[j] + shift[j]) as f32));
    }
    out
}

/// Whitened, L2-normalised output computed from nalgebra's SVD `X_c = U Σ Vᵀ`:
/// `λ_j = σ_j² / (n − 1)`, `y_j = v_jᵀ (x − μ) / √(λ_j + ε)`, each `v_j` signed so that its
/// largest-magnitude component is positive.
fn reference(
    train: &[f32],
    dim: usize,
    out_dim: usize,
    reg: f64,
    x: &[f32],
) -> (Vec<f64>, Vec<f64>) {
    let n = train.len() / dim;
    let xm = DMatrix::<f64>::from_fn(n, dim, |i, j| train[i * dim + j] as f64);
    let mean = xm.row_mean();
    let xc = DMatrix::<f64>::from_fn(n, dim, |i, j| xm[(i, j)] - mean[j]);
    let svd = xc.svd(false, true);
    let vt = svd.v_t.expect("v_t requested");
    let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let lambdas: Vec<f64> = order
        .iter()
        .map(|&i| svd.singular_values[i].powi(2) / (n - 1) as f64)
        .collect();
    let eps = reg * lambdas[0];
    let rows = x.len() / dim;
    let mut out = Vec::new();
    for r in 0..rows {
        let mut y: Vec<f64> = order[..out_dim]
            .iter()
            .zip(&lambdas)
            .map(|(&i, &l)| {
                let v = vt.row(i);
                let (mut best, mut sign) = (0.0f64, 1.0f64);
                for c in 0..dim {
                    if v[c].abs() > best {
                        best = v[c].abs();
                        sign = v[c].signum();
                    }
                }
                let dot: f64 = (0..dim)
                    .map(|c| v[c] * (x[r * dim + c] as f64 - mean[c]))
                    .sum();
                sign * dot / (l + eps).sqrt()
            })
            .collect();
        let norm = y.iter().map(|v| v * v).sum::<f64>().sqrt();
        y.iter_mut().for_each(|v| *v /= norm);
        out.extend(y);
    }
    (lambdas[..out_dim].to_vec(), out)
}

fn check(n: usize, dim: usize, out_dim: usize, reg: f64, seed: u64) {
    let train = anisotropic(n, dim, seed);
    let test = anisotropic(20, dim, seed + 100);
    let model = PcaWhitening::fit(
        &train,
        dim,
        WhiteningConfig {
            out_dim,
            regularizer: reg,
        },
    )
    .unwrap();
    let (lambdas, want) = reference(&train, dim, out_dim, reg, &test);
    for (a, b) in model.eigenvalues().iter().zip(&lambdas) {
        assert!(
            (a - b).abs() <= 1e-8 * b.abs().max(lambdas[0] * 1e-6),
            "λ {a} vs {b}"
        );
    }
    let got = model.apply(&test).unwrap();
    let max_err = got
        .iter()
        .zip(&want)
        .map(|(a, b)| (*a as f64 - b).abs())
        .fold(0.0, f64::max);
    assert!(
        max_err < 2e-4,
        "n={n} D={dim} d={out_dim}: max |Δ| = {max_err}"
    );
}

#[test]
fn covariance_path_matches_nalgebra_svd() {
    // n > D: eigen-decomposition of the D × D covariance.
    check(400, 24, 10, 0.0, 11);
    check(400, 24, 24, 1e-2, 12);
}

#[test]
fn gram_path_matches_nalgebra_svd() {
    // n ≤ D: eigen-decomposition of the n × n Gram matrix (the 12 288-d AnyLoc case).
    check(30, 80, 12, 0.0, 13);
    check(30, 80, 29, 1e-3, 14);
}

#[test]
fn whitened_training_set_has_identity_covariance() {
    let (n, dim, d) = (500, 16, 8);
    let train = anisotropic(n, dim, 15);
    let model = PcaWhitening::fit(
        &train,
        dim,
        WhiteningConfig {
            out_dim: d,
            regularizer: 0.0,
        },
    )
    .unwrap();
    let y = model.project_unnormalized(&train).unwrap();
    for a in 0..d {
        for b in 0..d {
            let c: f64 = (0..n)
                .map(|i| y[i * d + a] as f64 * y[i * d + b] as f64)
                .sum::<f64>()
                / (n - 1) as f64;
            let want = if a == b { 1.0 } else { 0.0 };
            assert!((c - want).abs() < 1e-3, "cov[{a}][{b}] = {c}");
        }
    }
}

#[test]
fn bytes_roundtrip_and_bad_input() {
    let train = anisotropic(100, 12, 16);
    let model = PcaWhitening::fit(&train, 12, WhiteningConfig::new(6)).unwrap();
    let bytes = model.to_bytes();
    let back = PcaWhitening::from_bytes(&bytes).unwrap();
    assert_eq!(back, model);
    assert_eq!(back.id(), model.id());
    let other = PcaWhitening::fit(&train[..12 * 99], 12, WhiteningConfig::new(6)).unwrap();
    assert_ne!(other.id(), model.id());
    assert!(matches!(
        PcaWhitening::from_bytes(&bytes[..bytes.len() - 1]),
        Err(IndexError::Format(_))
    ));
    assert!(matches!(
        PcaWhitening::from_bytes(b"NOTAPCA!xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx"),
        Err(IndexError::Format(_))
    ));
    // out_dim above min(n − 1, D) is refused.
    assert!(matches!(
        PcaWhitening::fit(&train[..12 * 5], 12, WhiteningConfig::new(5)),
        Err(IndexError::Pca(_))
    ));
    assert!(matches!(
        PcaWhitening::fit(&train[..12 * 5 + 1], 12, WhiteningConfig::new(2)),
        Err(IndexError::Pca(_))
    ));
}
