//! TLS on both listeners, with certificates made here by rcgen: `loopd-client`'s link against
//! TLS and mutual TLS, refused with a wrong CA, an expired server certificate or a missing
//! client certificate; HTTPS on the HTTP API; and a certificate reload (the files replaced on
//! disk) that new connections see while an open stream keeps working.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use loopd_client::link::{self, ConnectArgs, Target};
use loopd_proto::v1 as pb;
use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_rustls::rustls;

use crate::common;

/// A test CA.
struct Ca {
    issuer: CertifiedIssuer<'static, KeyPair>,
}

impl Ca {
    fn new(name: &str) -> Self {
        let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
        p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        p.distinguished_name.push(DnType::CommonName, name);
        Ca {
            issuer: CertifiedIssuer::self_signed(p, KeyPair::generate().unwrap()).unwrap(),
        }
    }

    fn pem(&self) -> String {
        self.issuer.pem()
    }

    /// A leaf certificate for 127.0.0.1 / localhost (PEM certificate, PEM key).
    fn leaf(&self, cn: &str, expired: bool) -> (String, String) {
        let mut p =
            CertificateParams::new(vec!["127.0.0.1".to_string(), "localhost".to_string()]).unwrap();
        p.distinguished_name.push(DnType::CommonName, cn);
        if expired {
            p.not_before = rcgen::date_time_ymd(2020, 1, 1);
            p.not_after = rcgen::date_time_ymd(2021, 1, 1);
        }
        let key = KeyPair::generate().unwrap();
        let cert = p.signed_by(&key, &self.issuer).unwrap();
        (cert.pem(), key.serialize_pem())
    }
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A server with TLS from `cert`/`key` (and client certificates from `client_ca`).
async fn tls_server(
    dir: &Path,
    cert: &Path,
    key: &Path,
    client_ca: Option<&Path>,
) -> loopd::server::RunningServer {
    let mut c = common::config(&dir.join("data"));
    c.server.tls.cert = cert.to_path_buf();
    c.server.tls.key = key.to_path_buf();
    c.server.tls.client_ca = client_ca.map(Path::to_path_buf).unwrap_or_default();
    c.server.tls.reload_secs = 1;
    loopd::server::start(&c).await.expect("TLS server starts")
}

fn args(ca: Option<&Path>, client: Option<(&Path, &Path)>) -> ConnectArgs {
    ConnectArgs {
        token: None,
        ca_cert: ca.map(Path::to_path_buf),
        client_cert: client.map(|c| c.0.to_path_buf()),
        client_key: client.map(|c| c.1.to_path_buf()),
    }
}

/// Connects with `loopd-client`'s link and lists sessions.
async fn try_call(addr: std::net::SocketAddr, a: &ConnectArgs) -> Result<(), String> {
    let target = Target::new(&format!("https://{addr}"), a).map_err(|e| e.to_string())?;
    let mut c = link::connect(&target, Duration::from_millis(300))
        .await
        .map_err(|e| e.to_string())?;
    c.list_sessions(pb::ListSessionsRequest::default())
        .await
        .map(|_| ())
        .map_err(|s| s.to_string())
}

#[allow(deprecated)]
fn client_config(ca_pem: &str) -> Arc<rustls::ClientConfig> {
    use rustls::pki_types::CertificateDer;
    use rustls::pki_types::pem::PemObject;
    let mut roots = rustls::RootCertStore::empty();
    for c in CertificateDer::pem_slice_iter(ca_pem.as_bytes()) {
        roots.add(c.unwrap()).unwrap();
    }
    let mut cfg = rustls::ClientConfig::builder_with_provider(Arc::new(
        rustls::crypto::ring::default_provider(),
    ))
    .with_safe_default_protocol_versions()
    .unwrap()
    .with_root_certificates(roots)
    .with_no_client_auth();
    cfg.alpn_protocols = vec![b"http/1.1".to_vec()];
    Arc::new(cfg)
}

/// `GET path` over HTTPS, trusting `ca_pem`; the status line.
async fn https_get(addr: std::net::SocketAddr, ca_pem: &str, path: &str) -> Result<String, String> {
    let tcp = tokio::net::TcpStream::connect(addr)
        .await
        .map_err(|e| e.to_string())?;
    let name = rustls::pki_types::ServerName::try_from("127.0.0.1").unwrap();
    let mut tls = tokio_rustls::TlsConnector::from(client_config(ca_pem))
        .connect(name, tcp)
        .await
        .map_err(|e| e.to_string())?;
    tls.write_all(
        format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").as_bytes(),
    )
    .await
    .map_err(|e| e.to_string())?;
    let mut out = String::new();
    tls.read_to_string(&mut out)
        .await
        .map_err(|e| e.to_string())?;
    Ok(out.lines().next().unwrap_or_default().to_string())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_the_client_and_https_and_refuses_a_wrong_ca() {
    let dir = tempfile::tempdir().unwrap();
    let (ca, other) = (Ca::new("loopd test CA"), Ca::new("someone else"));
    let (cert, key) = ca.leaf("loopd", false);
    let cert = write(dir.path(), "server.pem", &cert);
    let key = write(dir.path(), "server.key", &key);
    let ca_file = write(dir.path(), "ca.pem", &ca.pem());
    let other_file = write(dir.path(), "other.pem", &other.pem());
    let server = tls_server(dir.path(), &cert, &key, None).await;

    try_call(server.grpc_addr, &args(Some(&ca_file), None))
        .await
        .expect("the client reaches a TLS server");
    let wrong = try_call(server.grpc_addr, &args(Some(&other_file), None)).await;
    assert!(
        wrong.is_err(),
        "a server certificate from another CA must be refused"
    );
    // No --ca-cert for an https:// URL: a clear error, not a silent plaintext connection.
    let e = try_call(server.grpc_addr, &args(None, None))
        .await
        .unwrap_err();
    assert!(e.contains("--ca-cert"), "{e}");
    // Plaintext against the TLS port fails.
    let mut plain = common::grpc_try(server.grpc_addr).await;
    assert!(
        plain.is_none() || {
            let c = plain.as_mut().unwrap();
            c.list_sessions(pb::ListSessionsRequest::default())
                .await
                .is_err()
        }
    );

    assert_eq!(
        https_get(server.http_addr, &ca.pem(), "/healthz")
            .await
            .unwrap(),
        "HTTP/1.1 200 OK"
    );
    assert!(
        https_get(server.http_addr, &other.pem(), "/healthz")
            .await
            .is_err()
    );
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_expired_server_certificate_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let ca = Ca::new("loopd test CA");
    let (cert, key) = ca.leaf("loopd", true);
    let cert = write(dir.path(), "server.pem", &cert);
    let key = write(dir.path(), "server.key", &key);
    let ca_file = write(dir.path(), "ca.pem", &ca.pem());
    let server = tls_server(dir.path(), &cert, &key, None).await;
    let e = try_call(server.grpc_addr, &args(Some(&ca_file), None))
        .await
        .unwrap_err();
    assert!(e.contains("cannot reach"), "{e}");
    let e = https_get(server.http_addr, &ca.pem(), "/healthz")
        .await
        .unwrap_err();
    assert!(e.to_lowercase().contains("expired"), "{e}");
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_needs_a_client_certificate_from_the_client_ca() {
    let dir = tempfile::tempdir().unwrap();
    let (ca, clients, strangers) = (
        Ca::new("server CA"),
        Ca::new("robot CA"),
        Ca::new("stranger CA"),
    );
    let (cert, key) = ca.leaf("loopd", false);
    let cert = write(dir.path(), "server.pem", &cert);
    let key = write(dir.path(), "server.key", &key);
    let ca_file = write(dir.path(), "ca.pem", &ca.pem());
    let clients_file = write(dir.path(), "clients.pem", &clients.pem());
    let (rc, rk) = clients.leaf("robot-1", false);
    let (rc, rk) = (
        write(dir.path(), "robot.pem", &rc),
        write(dir.path(), "robot.key", &rk),
    );
    let (sc, sk) = strangers.leaf("stranger", false);
    let (sc, sk) = (
        write(dir.path(), "stranger.pem", &sc),
        write(dir.path(), "stranger.key", &sk),
    );
    let server = tls_server(dir.path(), &cert, &key, Some(&clients_file)).await;

    try_call(server.grpc_addr, &args(Some(&ca_file), Some((&rc, &rk))))
        .await
        .expect("a client certificate from the client CA is accepted");
    assert!(
        try_call(server.grpc_addr, &args(Some(&ca_file), None))
            .await
            .is_err(),
        "no client certificate must be refused"
    );
    assert!(
        try_call(server.grpc_addr, &args(Some(&ca_file), Some((&sc, &sk))))
            .await
            .is_err(),
        "a client certificate from another CA must be refused"
    );
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_new_certificate_is_served_without_dropping_an_open_stream() {
    let dir = tempfile::tempdir().unwrap();
    let (old_ca, new_ca) = (Ca::new("old CA"), Ca::new("new CA"));
    let (cert, key) = old_ca.leaf("loopd", false);
    let cert_file = write(dir.path(), "server.pem", &cert);
    let key_file = write(dir.path(), "server.key", &key);
    let old_file = write(dir.path(), "old.pem", &old_ca.pem());
    let new_file = write(dir.path(), "new.pem", &new_ca.pem());
    let server = tls_server(dir.path(), &cert_file, &key_file, None).await;

    let target = Target::new(
        &format!("https://{}", server.grpc_addr),
        &args(Some(&old_file), None),
    )
    .unwrap();
    let mut client = link::connect(&target, Duration::from_secs(2))
        .await
        .unwrap();
    let session = client
        .create_session(pb::CreateSessionRequest {
            name: "reload".into(),
            intrinsics: Some(common::tum_intrinsics()),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .id;
    let frames = common::tum_frames(2);
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut inbound = client
        .stream_keyframes(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    let send = |f: &common::Frame| pb::StreamKeyframesRequest {
        item: Some(pb::stream_keyframes_request::Item::Keyframe(
            common::keyframe(&session, f),
        )),
    };
    let ack = |m: Option<pb::StreamKeyframesResponse>| match m.and_then(|m| m.event) {
        Some(pb::stream_keyframes_response::Event::Ack(a)) => a.keyframe_id,
        other => panic!("expected an Ack, got {other:?}"),
    };
    tx.send(send(&frames[0])).await.unwrap();
    assert_eq!(ack(inbound.message().await.unwrap()), frames[0].index);

    // Replace the files: a certificate from another CA.
    let (cert, key) = new_ca.leaf("loopd", false);
    std::fs::write(&key_file, key).unwrap();
    std::fs::write(&cert_file, cert).unwrap();
    let mut reloaded = false;
    for _ in 0..50 {
        if try_call(server.grpc_addr, &args(Some(&new_file), None))
            .await
            .is_ok()
        {
            reloaded = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    assert!(reloaded, "the new certificate was not served within 10 s");
    assert!(
        try_call(server.grpc_addr, &args(Some(&old_file), None))
            .await
            .is_err(),
        "new connections must get the new certificate"
    );
    // The stream opened before the reload still works.
    tx.send(send(&frames[1])).await.unwrap();
    assert_eq!(ack(inbound.message().await.unwrap()), frames[1].index);
    drop(tx);
    server.shutdown().await;
}
