//! Keyframe ingest throughput over loopback gRPC: 640×480 JPEG keyframes (TUM fr1_rpy frames),
//! 1 and 8 concurrent streams, each keyframe acknowledged only after its commit (WAL,
//! synchronous=FULL), and the process's peak memory.
//!
//! Run: `cargo bench -p loopd --bench ingest` (LOOPD_SHARED may point at the shared folder; the
//! number of keyframes per stream is `LOOPD_BENCH_KEYFRAMES`, default 200).

use std::time::Instant;

use loopd_proto::v1 as pb;
use loopd_proto::v1::loop_closure_client::LoopClosureClient;
use pb::stream_keyframes_request::Item;
use pb::stream_keyframes_response::Event;
use tokio_stream::StreamExt;

#[path = "support/frames.rs"]
mod frames;

fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

async fn one_stream(
    addr: std::net::SocketAddr,
    session: String,
    frames: std::sync::Arc<Vec<(f64, Vec<u8>)>>,
    n: usize,
) -> usize {
    let mut client = LoopClosureClient::connect(format!("http://{addr}"))
        .await
        .expect("connect");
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
                        ty: 0.0,
                        tz: 0.0,
                        qx: 0.0,
                        qy: 0.0,
                        qz: 0.0,
                        qw: 1.0,
                    }),
                    depth: None,
                    applied_revision: 0,
                })),
            }
        })
        .collect();
    let mut r = client
        .stream_keyframes(tokio_stream::iter(msgs))
        .await
        .expect("stream")
        .into_inner();
    let mut acked = 0;
    while let Some(Ok(m)) = r.next().await {
        if let Some(Event::Ack(_)) = m.event {
            acked += 1;
            if acked == n {
                break;
            }
        }
    }
    acked
}

fn main() {
    let n: usize = std::env::var("LOOPD_BENCH_KEYFRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let frames = frames::tum_jpegs(100);
    let mean_kib =
        frames.iter().map(|f| f.1.len()).sum::<usize>() as f64 / frames.len() as f64 / 1024.0;
    let frames = std::sync::Arc::new(frames);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    println!(
        "keyframe ingest over loopback gRPC: 640x480 JPEG ({mean_kib:.0} KiB mean), {n} keyframes per stream"
    );
    println!(
        "| streams | keyframes | seconds | keyframes/s | MiB/s | peak RSS (MiB, server + clients) |"
    );
    println!("|---|---|---|---|---|---|");
    for streams in [1usize, 8] {
        let dir = tempfile::tempdir().unwrap();
        rt.block_on(async {
            let mut config = loopd::config::Config::defaults().unwrap();
            config.server.grpc_addr = "127.0.0.1:0".parse().unwrap();
            config.server.http_addr = "127.0.0.1:0".parse().unwrap();
            config.server.data_dir = dir.path().to_path_buf();
            let server = loopd::server::start(&config).await.unwrap();
            let mut client = LoopClosureClient::connect(format!("http://{}", server.grpc_addr))
                .await
                .unwrap();
            let mut sessions = Vec::new();
            for s in 0..streams {
                let k = frames::intrinsics();
                let r = pb::CreateSessionRequest {
                    name: format!("bench-{s}"),
                    intrinsics: Some(k),
                    map: String::new(),
                    odometry_noise: None,
                    ..Default::default()
                };
                sessions.push(client.create_session(r).await.unwrap().into_inner().id);
            }
            let t = Instant::now();
            let tasks: Vec<_> = sessions
                .into_iter()
                .map(|s| tokio::spawn(one_stream(server.grpc_addr, s, frames.clone(), n)))
                .collect();
            let mut total = 0;
            for task in tasks {
                total += task.await.unwrap();
            }
            let secs = t.elapsed().as_secs_f64();
            println!(
                "| {streams} | {total} | {secs:.2} | {:.0} | {:.1} | {:.0} |",
                total as f64 / secs,
                total as f64 * mean_kib / 1024.0 / secs,
                peak_rss_mib()
            );
            server.shutdown().await;
        });
    }
}
