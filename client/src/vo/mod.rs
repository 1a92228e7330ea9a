//! DPVO-style monocular visual odometry with a classical correspondence step.
//!
//! The architecture follows DPVO (Teed, Lipson, Deng 2023; `princeton-vl/DPVO`): a patch graph of
//! M = 96 patches per frame, each with one inverse depth, edges from every patch to the frames
//! within its lifetime, a bundle adjustment over the last 10 poses and all patch depths (Schur
//! complement on the depths, two Gauss–Newton iterations per update) and DPVO's keyframe
//! removal. DPVO's learned update operator is replaced by pyramidal inverse-compositional
//! Lucas–Kanade ([`lk`]) with a forward–backward check; its confidence comes from the photometric
//! residual.
//!
//! Files: [`config`] (defaults), [`image`] (pyramids), [`patches`] (selection), [`lk`]
//! (correspondence), [`projection`] (reprojection and Jacobians), [`ba`] (solver),
//! [`motion`] (motion model), [`rotation_prior`] (a new frame's rotation before its edges), [`odometry`] (the graph and the loop),
//! [`proximity`] (DPV-SLAM's proximity loop closure and global bundle adjustment), [`correction`]
//! (loop-closure callback), [`runner`] (datasets in, TUM trajectories out).

pub mod ba;
pub mod cli;
pub mod config;
pub mod correction;
pub mod image;
pub mod lk;
pub mod motion;
pub mod odometry;
pub mod patches;
pub mod projection;
pub mod proximity;
pub mod rotation_prior;
pub mod runner;

pub use config::{ProximityConfig, VoConfig};
pub use correction::KeyframeCorrection;
pub use odometry::{FrameOutcome, Odometry, StableKeyframe};
pub use runner::{VoRunner, run_dataset};

#[cfg(test)]
mod tests;
