//! Geometry core of loopd: Lie groups, similarity alignment, robust estimation and the pose graph.
//!
//! This crate has no I/O (the [`g2o`] format is read from and written to strings) and depends only on nalgebra and faer (plus a seeded RNG), so every
//! algorithm can be tested alone.
//!
//! # Conventions (used everywhere in this crate)
//! - A transform named `a_from_b` maps coordinates in frame `b` into frame `a`
//!   (`world_from_camera` maps camera coordinates into the world). `a_from_b * b_from_c = a_from_c`.
//! - [`SE3`] tangent order is `[ρ (translation), ω (rotation vector, rad)]`; [`Sim3`] tangent order
//!   is `[ρ, ω, σ (log scale)]` with `s = e^σ`.
//! - Quaternions are written `qx qy qz qw` in files; in memory they are nalgebra
//!   `UnitQuaternion`s.
//! - **Perturbations are on the right**: a pose is updated as `X ← X·Exp(δ)`, so `δ` lives in the
//!   tangent space of the pose's own (body) frame `b`. Every Jacobian in the crate (action
//!   Jacobians, edge residuals, `right_jacobian`) is with respect to such a right perturbation,
//!   except [`LieGroup::left_jacobian`], which is the standard `Exp(ξ+δ) ≈ Exp(J_l δ)·Exp(ξ)`.

pub mod camera;
pub mod error;
pub mod g2o;
pub mod lie;
pub mod loop_ba;
pub mod pose_graph;
pub mod quadrature;
pub mod ransac;
pub mod sim3_refine;
pub mod sim3_w;
pub mod so3;
pub mod stats;
pub mod synthetic;
pub mod triangulate;
pub mod two_view;
pub mod umeyama;

mod se3;
mod sim3;

pub use camera::{Camera, Distortion, Pinhole};
pub use error::GeometryError;
pub use lie::{LieGroup, RelativeResidual, relative_residual};
pub use loop_ba::{LoopBa, LoopBaParams, LoopTrack, refine_loop_ba};
pub use pose_graph::{
    Edge, EdgeKind, LoopReport, LoopStatus, PoseGraphParams, PoseGraphResult, RelativeEdge,
    RobustKernel, Se3Edge,
};
pub use ransac::{InlierTest, RansacParams, RansacResult, ransac_sim3};
pub use se3::SE3;
pub use sim3::{Matrix7, Sim3, Vector7};
pub use sim3_refine::{PairObservation, RefineParams, Refined, refine_sim3};
pub use stats::{median, upper_median};
pub use triangulate::{
    HostedTrack, TriangulatedPoint, TriangulationParams, TriangulationReject, triangulate_hosted,
    triangulate_many,
};
pub use two_view::{FundamentalParams, FundamentalResult, ransac_fundamental};
pub use umeyama::umeyama;
