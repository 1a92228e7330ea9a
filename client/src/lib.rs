//! loopd's bundled client.
//!
//! - [`dataset`]: image sequences (TUM RGB-D, EuRoC, KITTI odometry, plain folders) with their calibration.
//! - [`drift`]: seeded synthetic odometry drift, to corrupt ground-truth poses by a known amount.
//! - [`camera`]: undistortion and crop of input images for the odometry.
//! - [`vo`]: DPVO-style monocular visual odometry.
//! - [`link`]: the gRPC link to a loopd server: session creation, keyframe streaming with
//!   acknowledgements, reconnection and resending, and the server's corrections.

pub mod camera;
pub mod commands;
pub mod dataset;
pub mod drift;
pub mod link;
pub mod vo;
