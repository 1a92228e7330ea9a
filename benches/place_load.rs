//! Place queries under load beside a streaming robot: 64 callers send `QueryPlace` at once, again
//! and again, while another robot streams keyframes one at a time; the robot's acknowledgement
//! latency against the same robot on an idle server, and the most place queries whose networks
//! ran at once against `place_query_concurrency`.
//!
//! Run: `cargo bench -p loopd --bench place_load` (needs the XFeat weights from
//! `tools/fetch-models.sh` and an xfeat-vlad vocabulary, default
//! `~/.cache/loopd/vocab/xfeat-vlad.safetensors` or `$LOOPD_VOCABULARY`; `LOOPD_BENCH_SLOTS`,
//! default 1; `LOOPD_BENCH_KEYFRAMES` streamed per phase, default 40).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use loopd_proto::v1 as pb;
use loopd_proto::v1::loop_closure_client::LoopClosureClient;
use tonic::transport::Channel;

#[path = "support/frames.rs"]
mod frames;

fn keyframe(session: &str, id: u64, f: &(f64, Vec<u8>)) -> pb::Keyframe {
    pb::Keyframe {
        session_id: session.into(),
        keyframe_id: id,
        timestamp: f.0 + id as f64,
        image: f.1.clone(),
        world_from_camera: Some(pb::Pose {
            tx: id as f64 * 0.01,
            qw: 1.0,
            ..Default::default()
        }),
        depth: None,
        applied_revision: 0,
    }
}

async fn session(c: &mut LoopClosureClient<Channel>, map: &str) -> String {
    c.create_session(pb::CreateSessionRequest {
        name: map.into(),
        intrinsics: Some(frames::intrinsics()),
        map: map.into(),
        odometry_noise: None,
        ..Default::default()
    })
    .await
    .unwrap()
    .into_inner()
    .id
}

/// Streams `frames` one by one (each waits for its acknowledgement); the latencies, seconds.
async fn robot(
    c: &mut LoopClosureClient<Channel>,
    session: &str,
    first: u64,
    frames: &[(f64, Vec<u8>)],
) -> Vec<f64> {
    let mut out = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        let t = Instant::now();
        c.add_keyframe(keyframe(session, first + i as u64, f))
            .await
            .unwrap();
        out.push(t.elapsed().as_secs_f64());
    }
    out
}

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    let slots = frames::env("LOOPD_BENCH_SLOTS", 1);
    let n = frames::env("LOOPD_BENCH_KEYFRAMES", 40);
    let vocab = std::env::var("LOOPD_VOCABULARY").unwrap_or_else(|_| {
        format!(
            "{}/.cache/loopd/vocab/xfeat-vlad.safetensors",
            std::env::var("HOME").unwrap()
        )
    });
    let frames = frames::tum_jpegs(60);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let dir = tempfile::tempdir().unwrap();
        let mut config = loopd::config::Config::defaults().unwrap();
        config.server.grpc_addr = "127.0.0.1:0".parse().unwrap();
        config.server.http_addr = "127.0.0.1:0".parse().unwrap();
        config.server.data_dir = dir.path().to_path_buf();
        config.pipeline.backend = loopd::config::Backend::XfeatVlad;
        config.pipeline.features = loopd::config::Features::Xfeat;
        config.pipeline.vocabulary = vocab;
        config.server.limits.place_query_concurrency = slots;
        config.server.limits.place_query_queue = 16;
        let server = loopd::server::start(&config).await.unwrap();
        let mut c = LoopClosureClient::connect(format!("http://{}", server.grpc_addr))
            .await
            .unwrap()
            .max_decoding_message_size(64 << 20);
        // A map to query: 20 keyframes, described by the pipeline before the phases start.
        let lab = session(&mut c, "lab").await;
        robot(&mut c, &lab, 0, &frames[..20]).await;
        for _ in 0..600 {
            let s = c
                .get_pipeline_status(pb::GetPipelineStatusRequest {
                    session_id: lab.clone(),
                })
                .await
                .unwrap()
                .into_inner();
            if s.idle && s.described == 20 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        let yard = session(&mut c, "yard").await;
        let idle = robot(&mut c, &yard, 0, &frames[20..20 + n.min(40)]).await;
        // Let the pipeline finish the robot's keyframes before the loaded phase.
        tokio::time::sleep(Duration::from_secs(5)).await;

        let stop = Arc::new(AtomicBool::new(false));
        let (ok, refused) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
        let mut callers = Vec::new();
        for i in 0..64 {
            let mut q = c.clone();
            let (stop, ok, refused) = (stop.clone(), ok.clone(), refused.clone());
            let image = frames[i % frames.len()].1.clone();
            callers.push(tokio::spawn(async move {
                while !stop.load(Ordering::SeqCst) {
                    let r = q
                        .query_place(pb::QueryPlaceRequest {
                            map: "lab".into(),
                            image: image.clone(),
                            top_k: 3,
                            ..Default::default()
                        })
                        .await;
                    match r {
                        Ok(_) => {
                            ok.fetch_add(1, Ordering::SeqCst);
                        }
                        Err(s) if s.code() == tonic::Code::ResourceExhausted => {
                            refused.fetch_add(1, Ordering::SeqCst);
                            tokio::time::sleep(Duration::from_millis(50)).await;
                        }
                        Err(s) => panic!("place query failed: {s}"),
                    }
                }
            }));
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
        let t = Instant::now();
        let loaded = robot(&mut c, &yard, 1000, &frames[20..20 + n.min(40)]).await;
        let secs = t.elapsed().as_secs_f64();
        stop.store(true, Ordering::SeqCst);
        for h in callers {
            let _ = h.await;
        }
        let (_, _, peak) = server.service.limits().place_queries();
        println!(
            "ingest of one robot beside 64 place-query callers (xfeat-vlad, {slots} place-query slot(s), queue 16), {} keyframes per phase",
            idle.len()
        );
        println!("| phase | ack latency p50 (ms) | p95 (ms) |");
        println!("|---|---|---|");
        println!(
            "| idle server | {:.1} | {:.1} |",
            quantile(&idle, 0.5) * 1e3,
            quantile(&idle, 0.95) * 1e3
        );
        println!(
            "| 64 place-query callers | {:.1} | {:.1} |",
            quantile(&loaded, 0.5) * 1e3,
            quantile(&loaded, 0.95) * 1e3
        );
        println!(
            "loaded / idle: p50 {:.2}, p95 {:.2}; place queries answered {} and refused {} in {secs:.1} s; most running at once {peak} (configured {slots})",
            quantile(&loaded, 0.5) / quantile(&idle, 0.5),
            quantile(&loaded, 0.95) / quantile(&idle, 0.95),
            ok.load(Ordering::SeqCst),
            refused.load(Ordering::SeqCst),
        );
        server.shutdown().await;
    });
}
