//! Gauss–Legendre quadrature on `[0, 1]`, used for integrals of entire functions (the Sim(3)
//! `W` coefficients near the origin and the group Jacobians `∫₀¹ Ad(Exp(sξ)) ds`).
//!
//! With n nodes the rule is exact for polynomials of degree 2n − 1; for the integrands used here
//! (products of `e^{sσ}`, `sin(sθ)`, `cos(sθ)` and polynomials, |σ| ≲ 14, θ ≤ π) 16 nodes give
//! errors far below double-precision rounding.

use std::sync::OnceLock;

/// Number of nodes of the rule.
pub const NODES: usize = 16;

/// Nodes `s_k ∈ (0, 1)` and weights `w_k` (summing to 1) of the 16-point rule on `[0, 1]`.
pub fn gauss_legendre_01() -> &'static [(f64, f64); NODES] {
    static RULE: OnceLock<[(f64, f64); NODES]> = OnceLock::new();
    RULE.get_or_init(|| {
        let n = NODES;
        let mut rule = [(0.0, 0.0); NODES];
        for (i, slot) in rule.iter_mut().enumerate() {
            // Newton iteration on P_n from the Chebyshev-like initial guess.
            let mut x = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
            let mut dp = 1.0;
            for _ in 0..100 {
                let (p, d) = legendre(n, x);
                dp = d;
                let dx = p / d;
                x -= dx;
                if dx.abs() < 1e-17 {
                    break;
                }
            }
            let (_, d) = legendre(n, x);
            if d != 0.0 {
                dp = d;
            }
            let w = 2.0 / ((1.0 - x * x) * dp * dp);
            // Map [-1, 1] → [0, 1].
            *slot = (0.5 * (x + 1.0), 0.5 * w);
        }
        rule
    })
}

/// `P_n(x)` and `P_n'(x)` by the three-term recurrence.
fn legendre(n: usize, x: f64) -> (f64, f64) {
    let mut p0 = 1.0;
    let mut p1 = x;
    for k in 2..=n {
        let kf = k as f64;
        let p2 = ((2.0 * kf - 1.0) * x * p1 - (kf - 1.0) * p0) / kf;
        p0 = p1;
        p1 = p2;
    }
    let d = n as f64 * (x * p1 - p0) / (x * x - 1.0);
    (p1, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integrates_polynomials_and_exponentials_exactly() {
        let rule = gauss_legendre_01();
        let sum_w: f64 = rule.iter().map(|(_, w)| w).sum();
        assert!((sum_w - 1.0).abs() < 1e-15);
        // ∫₀¹ s^31 ds = 1/32 (degree 2n − 1 is exact).
        let i: f64 = rule.iter().map(|(s, w)| w * s.powi(31)).sum();
        assert!((i - 1.0 / 32.0).abs() < 1e-15, "{i}");
        // ∫₀¹ e^{7s} sin(πs) ds, closed form.
        let (a, b) = (7.0f64, std::f64::consts::PI);
        let exact = (a.exp() * (a * b.sin() - b * b.cos()) + b) / (a * a + b * b);
        let i: f64 = rule
            .iter()
            .map(|(s, w)| w * (a * s).exp() * (b * s).sin())
            .sum();
        assert!(((i - exact) / exact).abs() < 1e-14, "{i} vs {exact}");
    }
}
