//! Client side of a secured loopd: TLS (server CA, optional client certificate for mutual TLS)
//! on a tonic endpoint, and the bearer token sent with every call.
//!
//! Shared by `loopd-client` and `loopd token --grpc`, so both speak to a server the same way.

use std::path::PathBuf;

use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};

/// A channel that adds the bearer token to each request.
pub type AuthedChannel = InterceptedService<Channel, Bearer>;

/// PEM files of a TLS client.
#[derive(Debug, Clone, Default)]
pub struct ClientTls {
    /// CA certificates the server's certificate must chain to.
    pub ca_cert: Option<PathBuf>,
    /// This client's certificate chain (mutual TLS).
    pub client_cert: Option<PathBuf>,
    /// This client's private key (mutual TLS).
    pub client_key: Option<PathBuf>,
}

fn read(what: &str, p: &PathBuf) -> Result<Vec<u8>, String> {
    std::fs::read(p).map_err(|e| format!("cannot read the {what} {}: {e}", p.display()))
}

impl ClientTls {
    /// `endpoint` with TLS when its URL is `https://` (or any file is given); a certificate flag
    /// with an `http://` URL is an error, as it would silently send in plaintext.
    pub fn apply(&self, endpoint: Endpoint) -> Result<Endpoint, String> {
        let https = endpoint.uri().scheme_str() == Some("https");
        let any = self.ca_cert.is_some() || self.client_cert.is_some() || self.client_key.is_some();
        if !https {
            return if any {
                Err("certificate flags need an https:// server URL".into())
            } else {
                Ok(endpoint)
            };
        }
        let mut tls = ClientTlsConfig::new();
        if let Some(host) = endpoint.uri().host() {
            tls = tls.domain_name(host.trim_start_matches('[').trim_end_matches(']'));
        }
        match &self.ca_cert {
            Some(ca) => {
                tls = tls.ca_certificate(Certificate::from_pem(read("CA certificate", ca)?))
            }
            None => {
                return Err(
                    "an https:// server needs --ca-cert FILE (the CA that signed its certificate)"
                        .into(),
                );
            }
        }
        match (&self.client_cert, &self.client_key) {
            (Some(c), Some(k)) => {
                tls = tls.identity(Identity::from_pem(
                    read("client certificate", c)?,
                    read("client key", k)?,
                ));
            }
            (None, None) => {}
            _ => return Err("mutual TLS needs both --client-cert and --client-key".into()),
        }
        endpoint
            .tls_config(tls)
            .map_err(|e| format!("TLS configuration refused: {e}"))
    }
}

/// Adds `authorization: Bearer <token>` to every request (nothing without a token).
#[derive(Clone, Debug, Default)]
pub struct Bearer(Option<MetadataValue<Ascii>>);

impl Bearer {
    /// The interceptor for `token` (`loopd_…`); `None` sends no header.
    pub fn new(token: Option<&str>) -> Result<Self, String> {
        match token.map(str::trim).filter(|t| !t.is_empty()) {
            None => Ok(Bearer(None)),
            Some(t) => format!("Bearer {t}")
                .parse()
                .map(|v| Bearer(Some(v)))
                .map_err(|_| "the token must be ASCII (loopd_<id>_<secret>)".into()),
        }
    }
}

impl Interceptor for Bearer {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}
