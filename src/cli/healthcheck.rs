//! `loopd healthcheck`: asks the running server's own `/readyz` (or `/livez`) on loopback and exits
//! 0 when it answers 200, for a container `HEALTHCHECK` or a Kubernetes exec probe (neither can
//! speak TLS to a server whose certificate their image does not trust).
//!
//! It reads the server's configuration the way `loopd serve` does (file, `LOOPD_*`, flags): the
//! HTTP listen address (an unspecified 0.0.0.0 or `::` becomes the loopback address of its family)
//! and `[server.tls]`. With TLS, the server must present exactly the first certificate of the
//! configured `cert` file (the certificate is pinned; the handshake signature is still verified),
//! so no CA is needed; with mutual TLS, pass a client certificate and key.

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context as _, bail};
use clap::Args;
use tokio::io::{AsyncRead, AsyncReadExt as _, AsyncWrite, AsyncWriteExt as _};
use tokio::net::TcpStream;
use tokio_rustls::TlsConnector;
use tokio_rustls::rustls::client::danger::{
    HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier,
};
use tokio_rustls::rustls::pki_types::{CertificateDer, ServerName, UnixTime};
use tokio_rustls::rustls::{self, ClientConfig, DigitallySignedStruct, SignatureScheme};

use crate::config::{Config, Overrides};

/// `loopd healthcheck`.
#[derive(Args)]
pub struct HealthcheckArgs {
    /// The server's configuration (the same flags and `LOOPD_*` variables as `loopd serve`).
    #[command(flatten)]
    pub server: Overrides,
    /// Ask `/livez` (the process answers) instead of `/readyz` (the store takes writes).
    #[arg(long)]
    pub live: bool,
    /// Give up after this long, e.g. `5s`.
    #[arg(long, default_value = "5s", value_parser = humantime::parse_duration)]
    pub timeout: Duration,
    /// Client certificate (PEM), for a server with mutual TLS.
    #[arg(long, env = "LOOPD_HEALTHCHECK_CLIENT_CERT", requires = "client_key")]
    pub client_cert: Option<PathBuf>,
    /// Client key (PEM), for a server with mutual TLS.
    #[arg(long, env = "LOOPD_HEALTHCHECK_CLIENT_KEY", requires = "client_cert")]
    pub client_key: Option<PathBuf>,
    /// Print the answer on stderr when healthy too.
    #[arg(long)]
    pub verbose: bool,
}

/// The address a local probe connects to for a listen address: loopback for an unspecified one.
pub fn probe_addr(listen: SocketAddr) -> SocketAddr {
    let ip = match listen.ip() {
        IpAddr::V4(ip) if ip.is_unspecified() => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V6(ip) if ip.is_unspecified() => IpAddr::V6(Ipv6Addr::LOCALHOST),
        ip => ip,
    };
    SocketAddr::new(ip, listen.port())
}

/// Runs the probe: `Ok` when the server answered 200.
pub fn run(args: HealthcheckArgs) -> anyhow::Result<()> {
    let config = Config::resolve(&args.server)?;
    let addr = probe_addr(config.server.http_addr);
    let path = if args.live { "/livez" } else { "/readyz" };
    let tls = if config.server.tls.enabled() {
        Some(client_config(&config, &args)?)
    } else {
        None
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let scheme = if tls.is_some() { "https" } else { "http" };
    let url = format!("{scheme}://{addr}{path}");
    let (status, body) = rt
        .block_on(async { tokio::time::timeout(args.timeout, get(addr, path, tls)).await })
        .map_err(|_| anyhow::anyhow!("{url} did not answer within {:?}", args.timeout))?
        .with_context(|| format!("asking {url}"))?;
    if status != 200 {
        bail!("{url} answered {status}: {}", body.trim());
    }
    if args.verbose {
        eprintln!("{url} answered {status}: {}", body.trim());
    }
    Ok(())
}

fn client_config(config: &Config, args: &HealthcheckArgs) -> anyhow::Result<Arc<ClientConfig>> {
    let tls = &config.server.tls;
    let pinned = crate::tls::read_certs("certificate", &tls.cert)?
        .into_iter()
        .next()
        .expect("read_certs returns at least one certificate");
    let provider = crate::tls::provider();
    let builder = ClientConfig::builder_with_provider(provider.clone())
        .with_safe_default_protocol_versions()?
        .dangerous()
        .with_custom_certificate_verifier(Arc::new(Pinned { pinned, provider }));
    let config = match (&args.client_cert, &args.client_key) {
        (Some(cert), Some(key)) => builder.with_client_auth_cert(
            crate::tls::read_certs("client certificate", cert)?,
            crate::tls::read_key(key)?,
        )?,
        _ if !tls.client_ca.as_os_str().is_empty() => bail!(
            "the server asks for client certificates ([server.tls] client_ca): pass \
             --client-cert and --client-key"
        ),
        _ => builder.with_no_client_auth(),
    };
    Ok(Arc::new(config))
}

/// `GET path` over one HTTP/1.1 connection: the status code and the body.
async fn get(
    addr: SocketAddr,
    path: &str,
    tls: Option<Arc<ClientConfig>>,
) -> anyhow::Result<(u16, String)> {
    let tcp = TcpStream::connect(addr)
        .await
        .with_context(|| format!("connecting to {addr} (is loopd serving there?)"))?;
    let request = format!("GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n");
    let response = match tls {
        None => exchange(tcp, &request).await?,
        Some(config) => {
            let name = ServerName::try_from("localhost").expect("a valid DNS name");
            let stream = TlsConnector::from(config)
                .connect(name, tcp)
                .await
                .context("TLS handshake")?;
            exchange(stream, &request).await?
        }
    };
    parse_response(&response)
}

async fn exchange<S: AsyncRead + AsyncWrite + Unpin>(
    mut stream: S,
    request: &str,
) -> anyhow::Result<Vec<u8>> {
    stream.write_all(request.as_bytes()).await?;
    stream.flush().await?;
    let mut response = Vec::new();
    // A peer that closes without TLS close_notify still delivered what it sent.
    match stream.read_to_end(&mut response).await {
        Ok(_) => Ok(response),
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof && !response.is_empty() => {
            Ok(response)
        }
        Err(e) => Err(e.into()),
    }
}

/// The status code and body of an HTTP/1.1 response (`Connection: close`, so the body is the rest).
pub fn parse_response(response: &[u8]) -> anyhow::Result<(u16, String)> {
    let text = String::from_utf8_lossy(response);
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head
        .lines()
        .next()
        .and_then(|line| line.split_whitespace().nth(1))
        .and_then(|code| code.parse::<u16>().ok())
        .with_context(|| format!("not an HTTP response: {:?}", head.lines().next()))?;
    Ok((status, body.to_string()))
}

/// Accepts exactly the pinned certificate, and checks the handshake's signatures against it.
#[derive(Debug)]
struct Pinned {
    pinned: CertificateDer<'static>,
    provider: Arc<rustls::crypto::CryptoProvider>,
}

impl ServerCertVerifier for Pinned {
    fn verify_server_cert(
        &self,
        end_entity: &CertificateDer<'_>,
        _intermediates: &[CertificateDer<'_>],
        _server_name: &ServerName<'_>,
        _ocsp_response: &[u8],
        _now: UnixTime,
    ) -> Result<ServerCertVerified, rustls::Error> {
        if end_entity.as_ref() == self.pinned.as_ref() {
            Ok(ServerCertVerified::assertion())
        } else {
            Err(rustls::Error::General(
                "the server presented another certificate than [server.tls] cert".into(),
            ))
        }
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls12_signature(
            message,
            cert,
            dss,
            &self.provider.signature_verification_algorithms,
        )
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls13_signature(
            message,
            cert,
            dss,
            &self.provider.signature_verification_algorithms,
        )
    }

    fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
        self.provider
            .signature_verification_algorithms
            .supported_schemes()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unspecified_listen_addresses_are_probed_on_loopback() {
        let p = |s: &str| probe_addr(s.parse().unwrap()).to_string();
        assert_eq!(p("0.0.0.0:8080"), "127.0.0.1:8080");
        assert_eq!(p("[::]:8080"), "[::1]:8080");
        assert_eq!(p("10.0.0.5:9000"), "10.0.0.5:9000");
    }

    #[test]
    fn responses_parse_to_status_and_body() {
        let (s, b) =
            parse_response(b"HTTP/1.1 503 Service Unavailable\r\nx: y\r\n\r\nstore down").unwrap();
        assert_eq!((s, b.as_str()), (503, "store down"));
        assert!(parse_response(b"garbage").is_err());
    }
}
