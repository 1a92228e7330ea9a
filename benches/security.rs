//! The cost of security: keyframe ingest over loopback gRPC in plaintext without tokens against
//! TLS 1.3 (rustls, ring) with a robot token (verified when the stream opens), same process, same keyframes,
//! rounds interleaved so that the machine's drift hits both alike. Prints the ratio of medians.
//!
//! Run: `cargo bench -p loopd --bench security` (LOOPD_SHARED may point at the shared folder;
//! `LOOPD_BENCH_KEYFRAMES` keyframes per round, default 150; `LOOPD_BENCH_ROUNDS`, default 3).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use loopd::auth::{NewToken, Role};
use loopd_client::link::{self, ConnectArgs, Target};
use loopd_proto::v1 as pb;
use pb::stream_keyframes_request::Item;
use pb::stream_keyframes_response::Event;
use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair};
use tokio_stream::StreamExt;

#[path = "support/frames.rs"]
mod frames;

/// A CA and a server certificate for 127.0.0.1, written to `dir`: (ca, cert, key).
fn pki(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
    p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca = CertifiedIssuer::self_signed(p, KeyPair::generate().unwrap()).unwrap();
    let leaf = CertificateParams::new(vec!["127.0.0.1".to_string()]).unwrap();
    let key = KeyPair::generate().unwrap();
    let cert = leaf.signed_by(&key, &ca).unwrap();
    let paths = (
        dir.join("ca.pem"),
        dir.join("cert.pem"),
        dir.join("key.pem"),
    );
    std::fs::write(&paths.0, ca.pem()).unwrap();
    std::fs::write(&paths.1, cert.pem()).unwrap();
    std::fs::write(&paths.2, key.serialize_pem()).unwrap();
    paths
}

/// One round: a fresh server, one session, `n` keyframes on one stream; keyframes per second.
async fn round(secure: bool, frames: &[(f64, Vec<u8>)], n: usize) -> f64 {
    let dir = tempfile::tempdir().unwrap();
    let mut config = loopd::config::Config::defaults().unwrap();
    config.server.grpc_addr = "127.0.0.1:0".parse().unwrap();
    config.server.http_addr = "127.0.0.1:0".parse().unwrap();
    config.server.data_dir = dir.path().join("data");
    config.pipeline.backend = loopd::config::Backend::None;
    config.server.limits.keyframes_per_second = 0;
    let mut args = ConnectArgs::default();
    if secure {
        let (ca, cert, key) = pki(dir.path());
        config.server.tls.cert = cert;
        config.server.tls.key = key;
        let store = loopd::store::Store::open(&config.server.data_dir).unwrap();
        let t = loopd::service::issue_token(
            &store,
            NewToken {
                name: "bench".into(),
                role: Role::Robot,
                maps: vec!["bench".into()],
                expires_at: None,
            },
        )
        .unwrap();
        args.token = Some(t.token);
        args.ca_cert = Some(ca);
    }
    let server = loopd::server::start(&config).await.unwrap();
    let scheme = if secure { "https" } else { "http" };
    let target = Target::new(&format!("{scheme}://{}", server.grpc_addr), &args).unwrap();
    let mut client = link::connect(&target, Duration::from_secs(5))
        .await
        .unwrap();
    let session = client
        .create_session(pb::CreateSessionRequest {
            name: "bench".into(),
            intrinsics: Some(frames::intrinsics()),
            map: "bench".into(),
            odometry_noise: None,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .id;
    let msgs: Vec<_> = (0..n)
        .map(|i| {
            let (t, jpeg) = &frames[i % frames.len()];
            pb::StreamKeyframesRequest {
                item: Some(Item::Keyframe(pb::Keyframe {
                    session_id: session.clone(),
                    keyframe_id: i as u64,
                    timestamp: *t + i as f64,
                    image: jpeg.clone(),
                    world_from_camera: Some(pb::Pose {
                        tx: i as f64,
                        qw: 1.0,
                        ..Default::default()
                    }),
                    depth: None,
                    applied_revision: 0,
                })),
            }
        })
        .collect();
    let t = Instant::now();
    let mut r = client
        .stream_keyframes(tokio_stream::iter(msgs))
        .await
        .unwrap()
        .into_inner();
    let mut acked = 0;
    while let Some(Ok(m)) = r.next().await {
        match m.event {
            Some(Event::Ack(_)) => {
                acked += 1;
                if acked == n {
                    break;
                }
            }
            Some(Event::Rejected(e)) => panic!("keyframe refused: {}", e.message),
            _ => {}
        }
    }
    let rate = n as f64 / t.elapsed().as_secs_f64();
    drop(r);
    server.shutdown().await;
    rate
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let n = frames::env("LOOPD_BENCH_KEYFRAMES", 150);
    let rounds = frames::env("LOOPD_BENCH_ROUNDS", 3);
    let frames = frames::tum_jpegs(50);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    let (mut plain, mut secure) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        plain.push(rt.block_on(round(false, &frames, n)));
        secure.push(rt.block_on(round(true, &frames, n)));
    }
    let (p, s) = (median(plain.clone()), median(secure.clone()));
    println!(
        "keyframe ingest, one stream, {n} TUM 640x480 JPEG keyframes per round, {rounds} rounds"
    );
    println!("| link | keyframes/s (median) | rounds |");
    println!("|---|---|---|");
    println!("| plaintext, no token | {p:.0} | {plain:.0?} |");
    println!("| TLS 1.3 + robot token | {s:.0} | {secure:.0?} |");
    println!("TLS + token / plaintext throughput: {:.3}", s / p);
}
