//! Authentication and authorisation: bearer tokens with roles and map scopes
//! ([`token`]), and the rule each operation applies to its caller ([`policy`]).
//!
//! The protocol adapters only read the `authorization` value; the service turns it into a
//! [`Principal`] and checks every operation against it, so gRPC and HTTP apply the same rules.

pub mod policy;
pub mod token;

pub use policy::{Access, Denial, Principal};
pub use token::{BearerToken, IssuedToken, MalformedToken, NewToken, Role, TokenRecord};

/// When requests must carry a token (`[server.auth] mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum AuthMode {
    /// Required once the store holds any token (created ever, revoked ones included) or when a
    /// listen address is not loopback; otherwise open.
    Auto,
    /// Always required.
    Required,
    /// Never checked (every caller is an admin). Refused on a non-loopback address without
    /// `--insecure`.
    Off,
}
