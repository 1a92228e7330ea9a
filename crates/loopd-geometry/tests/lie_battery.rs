//! One test battery for both Lie groups (SE(3) with D = 6 and Sim(3) with D = 7), written once as
//! generic functions over [`LieGroup`] and instantiated by a macro.
//!
//! Every analytic Jacobian is compared with central finite differences of the group operations
//! themselves (an independent reference), on the hard cases: identity, a rotation of 1e-6 rad, a
//! rotation of π − 1e-6, large translations, and (Sim(3)) scales 1e-3 and 1e3, and both sides of
//! the switch between the series and the quadrature evaluation of the Sim(3) `J_r⁻¹`.

use loopd_geometry::{LieGroup, SE3, Sim3, relative_residual};
use nalgebra::{SMatrix, SVector, Vector3};
use proptest::prelude::*;

const PI: f64 = std::f64::consts::PI;
/// Finite-difference step: small enough not to cross θ = π from π − 1e-6.
const H: f64 = 2e-7;

fn tangent<const D: usize>(rho: [f64; 3], omega: [f64; 3], sigma: f64) -> SVector<f64, D> {
    let mut xi = SVector::<f64, D>::zeros();
    for k in 0..3 {
        xi[k] = rho[k];
        xi[3 + k] = omega[k];
    }
    if D == 7 {
        xi[6] = sigma;
    }
    xi
}

/// The hard cases, as tangent vectors.
fn hard_cases<const D: usize>() -> Vec<SVector<f64, D>> {
    let ax = {
        let a = Vector3::new(0.3, -0.5, 0.8).normalize();
        [a.x, a.y, a.z]
    };
    let rot = |t: f64| [ax[0] * t, ax[1] * t, ax[2] * t];
    let mut v = vec![
        tangent([0.0; 3], [0.0; 3], 0.0),
        tangent([0.4, -0.2, 0.9], rot(1e-6), 0.0),
        tangent([1e-7, 0.0, -2e-7], rot(1e-6), 1e-9),
        tangent([0.4, -0.2, 0.9], rot(PI - 1e-6), 0.0),
        tangent([-0.1, 0.7, 0.3], rot(0.8), 0.2),
        tangent([1.5e3, -4e3, 2e3], rot(1.1), 0.0),
        tangent([2e5, 1e5, -3e5], rot(1e-6), 0.0),
        tangent([3e4, -1e4, 5e4], rot(PI - 1e-6), 0.0),
    ];
    if D == 7 {
        for s in [1e-3f64, 1e3] {
            v.push(tangent([0.5, 0.3, -0.4], rot(0.0), s.ln()));
            v.push(tangent([0.5, 0.3, -0.4], rot(1e-6), s.ln()));
            v.push(tangent([0.5, 0.3, -0.4], rot(PI - 1e-6), s.ln()));
            v.push(tangent([2e3, -1e3, 4e2], rot(1.3), s.ln()));
        }
        // Sim(3) J_r⁻¹ is a Bernoulli series of ad(ξ) for √(θ² + σ²) ≤ 0.3 and a quadrature
        // inverse above: both sides of the switch, large translations, both signs of σ.
        v.push(tangent([0.5, 0.3, -0.4], rot(0.2), 0.2));
        v.push(tangent([2e3, -1e3, 4e2], rot(0.25), -0.15));
        v.push(tangent([-40.0, 25.0, 3.0], rot(0.3 - 1e-9), 0.0));
        v.push(tangent([-40.0, 25.0, 3.0], rot(0.3 + 1e-9), 0.0));
        v.push(tangent([1.0, -2.0, 0.5], rot(0.0), 0.3 - 1e-9));
        v.push(tangent([1.0, -2.0, 0.5], rot(0.0), -0.3 - 1e-9));
    }
    v
}

fn mat_close(a: &nalgebra::Matrix4<f64>, b: &nalgebra::Matrix4<f64>, tol: f64) -> bool {
    (a - b).norm() <= tol * a.norm().max(b.norm()).max(1.0)
}

fn check_axioms<G: LieGroup<D>, const D: usize>(x: &G, y: &G, z: &G) {
    let tol = 1e-12;
    let xy_z = x.compose(y).compose(z).to_matrix();
    let x_yz = x.compose(&y.compose(z)).to_matrix();
    assert!(mat_close(&xy_z, &x_yz, tol), "associativity");
    let id = G::identity().to_matrix();
    assert!(mat_close(
        &x.compose(&G::identity()).to_matrix(),
        &x.to_matrix(),
        tol
    ));
    assert!(mat_close(
        &G::identity().compose(x).to_matrix(),
        &x.to_matrix(),
        tol
    ));
    // Rounding in x·x⁻¹ scales with ‖x‖·‖x⁻¹‖ (large translations, extreme scales).
    let cond = x.to_matrix().norm() * x.inverse().to_matrix().norm();
    let e = (x.compose(&x.inverse()).to_matrix() - id).norm();
    assert!(e <= tol * cond, "x·x⁻¹: {e:e}, cond {cond:e}");
    let e = (x.inverse().compose(x).to_matrix() - id).norm();
    assert!(e <= tol * cond, "x⁻¹·x: {e:e}, cond {cond:e}");
    // The 4×4 matrix is a homomorphism and the action agrees with it.
    let prod = x.to_matrix() * y.to_matrix();
    assert!(
        mat_close(&x.compose(y).to_matrix(), &prod, tol),
        "homomorphism"
    );
    let p = Vector3::new(0.3, -1.2, 2.5);
    let ph = x.to_matrix() * p.push(1.0);
    let q = x.act(&p);
    assert!((q - ph.xyz()).norm() <= tol * q.norm().max(1.0), "action");
}

fn check_round_trips<G: LieGroup<D>, const D: usize>(xi: &SVector<f64, D>) {
    let x = G::exp(xi);
    let back = x.log();
    let err = (back - xi).norm();
    assert!(
        err <= 1e-9 * xi.norm().max(1.0),
        "log∘exp: {xi:?} → {back:?} ({err:e})"
    );
    let x2 = G::exp(&back);
    assert!(mat_close(&x2.to_matrix(), &x.to_matrix(), 1e-12), "exp∘log");
}

/// Central-difference Jacobian of `f: R^D → R^M` at 0.
fn fd<const D: usize, const M: usize>(
    f: impl Fn(&SVector<f64, D>) -> SVector<f64, M>,
) -> SMatrix<f64, M, D> {
    let mut j = SMatrix::<f64, M, D>::zeros();
    for k in 0..D {
        let mut e = SVector::<f64, D>::zeros();
        e[k] = H;
        let col = (f(&e) - f(&(-e))) / (2.0 * H);
        j.set_column(k, &col);
    }
    j
}

fn assert_jac<const M: usize, const D: usize>(
    name: &str,
    analytic: &SMatrix<f64, M, D>,
    numeric: &SMatrix<f64, M, D>,
    scale: f64,
) {
    let err = (analytic - numeric).norm();
    let tol = 2e-6 * analytic.norm().max(1.0) * scale.max(1.0);
    assert!(
        err <= tol,
        "{name}: |analytic − fd| = {err:e} > {tol:e}\nanalytic {analytic:.6}\nfd {numeric:.6}"
    );
}

fn check_jacobians<G: LieGroup<D>, const D: usize>(xi: &SVector<f64, D>) {
    let x = G::exp(xi);
    let mag = xi.norm();
    // Left and right Jacobians of Exp.
    let jl = G::left_jacobian(xi);
    let num = fd(|d| G::exp(&(xi + d)).compose(&x.inverse()).log());
    assert_jac("J_l", &jl, &num, mag);
    let jr = G::right_jacobian(xi);
    let num = fd(|d| x.inverse().compose(&G::exp(&(xi + d))).log());
    assert_jac("J_r", &jr, &num, mag);
    // Inverse Jacobians of Log (perturb the group element).
    let l = x.log();
    let jr_inv = G::right_jacobian_inverse(&l).expect("J_r invertible");
    let num = fd(|d| x.compose(&G::exp(d)).log() - l);
    assert_jac("J_r⁻¹", &jr_inv, &num, mag);
    let jl_inv = G::left_jacobian_inverse(&l).expect("J_l invertible");
    let num = fd(|d| G::exp(d).compose(&x).log() - l);
    assert_jac("J_l⁻¹", &jl_inv, &num, mag);
    // Adjoint.
    let num = fd(|d| x.compose(&G::exp(d)).compose(&x.inverse()).log());
    assert_jac("Ad", &x.adjoint(), &num, mag);
    // Action on a point.
    let p = Vector3::new(0.7, -0.4, 1.9);
    let num = fd(|d| x.compose(&G::exp(d)).act(&p));
    assert_jac("act", &x.act_jacobian(&p), &num, mag);
    // Relative-pose residual of the pose graph, both blocks.
    let t_i =
        G::exp(&(xi * 0.5)).compose(&G::exp(&tangent([0.1, 0.2, -0.3], [0.2, 0.1, 0.3], 0.1)));
    let t_j = x;
    let z = G::between(&t_i, &t_j).compose(&G::exp(&tangent(
        [0.05, -0.02, 0.03],
        [0.01, 0.03, -0.02],
        0.02,
    )));
    let rr = relative_residual(&t_i, &t_j, &z).expect("residual");
    let num = fd(|d| {
        relative_residual(&t_i.compose(&G::exp(d)), &t_j, &z)
            .expect("r")
            .residual
    });
    assert_jac("dr/dT_i", &rr.d_i, &num, mag);
    let num = fd(|d| {
        relative_residual(&t_i, &t_j.compose(&G::exp(d)), &z)
            .expect("r")
            .residual
    });
    assert_jac("dr/dT_j", &rr.d_j, &num, mag);
}

fn run_hard_cases<G: LieGroup<D>, const D: usize>() {
    let cases = hard_cases::<D>();
    for (k, xi) in cases.iter().enumerate() {
        check_round_trips::<G, D>(xi);
        check_jacobians::<G, D>(xi);
        let y = G::exp(&cases[(k + 1) % cases.len()]);
        let z = G::exp(&cases[(k + 3) % cases.len()]);
        check_axioms(&G::exp(xi), &y, &z);
    }
}

fn arb_tangent<const D: usize>() -> impl Strategy<Value = SVector<f64, D>> {
    (
        prop::array::uniform3(-50.0f64..50.0),
        prop::array::uniform3(-1.0f64..1.0),
        0.0f64..(PI - 1e-3),
        -5.0f64..5.0,
    )
        .prop_map(|(rho, axis, angle, sigma)| {
            let a = Vector3::from(axis);
            let a = if a.norm() < 1e-3 {
                Vector3::x()
            } else {
                a.normalize()
            } * angle;
            tangent::<D>(rho, [a.x, a.y, a.z], sigma)
        })
}

macro_rules! lie_battery {
    ($name:ident, $group:ty, $dof:literal) => {
        mod $name {
            use super::*;

            #[test]
            fn hard_cases_axioms_round_trips_and_jacobians() {
                run_hard_cases::<$group, $dof>();
            }

            proptest! {
                #![proptest_config(ProptestConfig::with_cases(200))]
                #[test]
                fn random_elements(a in arb_tangent::<$dof>(), b in arb_tangent::<$dof>(), c in arb_tangent::<$dof>()) {
                    check_round_trips::<$group, $dof>(&a);
                    check_jacobians::<$group, $dof>(&a);
                    check_axioms(&<$group>::exp(&a), &<$group>::exp(&b), &<$group>::exp(&c));
                }
            }
        }
    };
}

lie_battery!(se3_battery, SE3, 6);
lie_battery!(sim3_battery, Sim3, 7);

#[test]
fn se3_isometry_round_trip_and_known_values() {
    let x = SE3::exp(&tangent([1.0, 2.0, 3.0], [0.0, 0.0, PI / 2.0], 0.0));
    let iso: nalgebra::Isometry3<f64> = x.into();
    let back = SE3::from(iso);
    assert!((back.to_matrix() - x.to_matrix()).norm() < 1e-15);
    // A pure translation: Exp([ρ, 0]) = (I, ρ).
    let t = SE3::exp(&tangent([1.0, -2.0, 0.5], [0.0; 3], 0.0));
    assert_eq!(t.translation, Vector3::new(1.0, -2.0, 0.5));
    // 90° about z maps x to y.
    let r = SE3::exp(&tangent([0.0; 3], [0.0, 0.0, PI / 2.0], 0.0));
    assert!((r.act(&Vector3::x()) - Vector3::y()).norm() < 1e-15);
    // Sim(3) scale acts on points: Exp([0, 0, ln 2]) doubles them.
    let s = Sim3::exp(&tangent([0.0; 3], [0.0; 3], 2f64.ln()));
    assert!((s.act(&Vector3::new(1.0, 2.0, 3.0)) - Vector3::new(2.0, 4.0, 6.0)).norm() < 1e-14);
}
