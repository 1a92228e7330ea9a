//! Thin protocol adapters over [`crate::service::Service`]: they convert wire types to domain
//! types, call the service, and map the domain error exactly once per protocol.

pub mod grpc;
pub mod http;
