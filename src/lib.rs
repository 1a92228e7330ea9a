//! loopd: a loop-closure server for monocular visual SLAM.
//!
//! Data flow: `api::grpc` and `api::http` convert wire types and call [`service::Service`], which
//! authenticates and authorises ([`auth`]), validates ([`validate`]) and stores ([`store`]) before it acknowledges. The [`pipeline`]
//! threads run the pure loop logic of [`loops`] over the store, off the request path. Loop and
//! trajectory events fan out to streams through [`events`]. `ARCHITECTURE.md` maps the tree. The geometry, evaluation, feature and
//! place-recognition algorithms live in the workspace crates `loopd-geometry`, `loopd-eval`,
//! `loopd-features`, `loopd-place`, `loopd-bovw` and `loopd-index`, free of I/O.

pub mod api;
pub mod auth;
pub mod cli;
pub mod config;
pub mod domain;
pub mod error;
pub mod events;
pub mod fuzz;
pub mod loops;
pub mod metrics;
pub mod pipeline;
pub mod server;
pub mod service;
pub mod store;
pub mod sync;
pub mod tls;
pub mod validate;

pub use error::{Error, Result};
