//! loopd's integration tests, in one binary: real gRPC and HTTP over loopback, the server in
//! process or as a child process (for the crash tests), real keyframes from TUM fr1_rpy.

mod auth;
mod bad_input;
mod bags;
mod common;
mod crash;
mod deploy;
mod fuzz_corpus;
mod http_api;
mod http_client;
mod http_contract;
mod limits;
mod maps;
mod persistence;
mod pipeline;

mod readme_examples;
mod tls;
