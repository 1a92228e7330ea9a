//! `loopd-client stream` on videos made by `ffmpeg` and on bags written by an independent
//! implementation (PyPI `rosbags`,
//! `tools/bags/make-bags.py`, from TUM fr1_rpy) into a real server: the images the server stores
//! are the source pixels (raw encodings, sent as PNG) or the recorded JPEG bytes
//! (`CompressedImage`), the keyframe stamps are `rgb.txt`'s exactly, the session's intrinsics are
//! `camera.txt`'s, the poses the ground truth's, and depth arrives with its units.
//!
//! Fixtures: `$LOOPD_BAG_FIXTURES` (tools/setup.sh makes them); skipped without, unless
//! `LOOPD_REQUIRE_BAGS=1`.

use std::path::PathBuf;

use loopd_client::commands::stream::{StreamArgs, run_async};
use loopd_client::commands::topics::TopicArgs;

use crate::common::*;

fn fixtures() -> Option<PathBuf> {
    match std::env::var_os("LOOPD_BAG_FIXTURES").map(PathBuf::from) {
        Some(p) if p.join("expected/frames.txt").is_file() => Some(p),
        other => {
            let why = format!("bag fixtures not found ({other:?}): run `. tools/setup.sh`");
            if std::env::var("LOOPD_REQUIRE_BAGS").is_ok_and(|v| v == "1") {
                panic!("{why}");
            }
            eprintln!("skipped: {why}");
            None
        }
    }
}

fn args(
    server: &loopd::server::RunningServer,
    dataset: PathBuf,
    topics: TopicArgs,
    depth: bool,
) -> StreamArgs {
    use clap::Parser;
    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        stream: StreamArgs,
    }
    // The command line's defaults, then the fields under test.
    let mut a = Cli::parse_from([
        "stream",
        "--dataset",
        dataset.to_str().unwrap(),
        "--server",
        &format!("http://{}", server.grpc_addr),
        "--quiet",
    ])
    .stream;
    a.topics = topics;
    a.depth = depth;
    a
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streamed_bags_store_the_source_pixels_stamps_intrinsics_poses_and_depth() {
    let Some(fx) = fixtures() else { return };
    let dir = tempfile::tempdir().unwrap();
    let server = start(dir.path()).await;
    let tum = shared_data().join("tum_fr1_rpy");
    let expected: Vec<(usize, String)> = std::fs::read_to_string(fx.join("expected/frames.txt"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<&str> = l.split_whitespace().collect();
            (v[0].parse().unwrap(), v[3].to_string())
        })
        .collect();
    let rgb_txt: Vec<f64> = std::fs::read_to_string(tum.join("rgb.txt"))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split_whitespace().next().unwrap().parse().unwrap())
        .collect();
    let gt = loopd_client::dataset::read_tum_trajectory(&tum.join("groundtruth.txt")).unwrap();

    let cases = [
        // (bag, image topic, pose topic, tf frames, depth topic)
        (
            "fr1_rpy_db3",
            "/camera/rgb/image_color",
            "/camera/pose",
            None,
            None,
        ),
        (
            "fr1_rpy.bag",
            "/camera/rgb/image_color/compressed",
            "/odom",
            None,
            Some("/camera/depth/image"),
        ),
        (
            "fr1_rpy_mcap",
            "/camera/rgb/image_bgr",
            "/tf",
            Some(("world".to_string(), "camera_rgb_optical_frame".to_string())),
            Some("/camera/depth/image_float"),
        ),
    ];
    let mut client = grpc(server.grpc_addr).await;
    for (bag, image_topic, pose_topic, tf_frames, depth_topic) in cases {
        let topics = TopicArgs {
            image_topic: Some(image_topic.into()),
            pose_topic: Some(pose_topic.into()),
            tf_frames,
            depth_topic: depth_topic.map(Into::into),
            depth_units: 5000.0,
            ..Default::default()
        };
        let mut a = args(&server, fx.join(bag), topics, depth_topic.is_some());
        a.name = Some(bag.into());
        let stats = run_async(a)
            .await
            .unwrap_or_else(|e| panic!("{bag}: {e:#}"));
        assert_eq!(stats.acknowledged as usize, expected.len(), "{bag}");

        let session = list_sessions(&mut client)
            .await
            .into_iter()
            .find(|s| s.name == bag)
            .unwrap();
        let k = session.intrinsics.clone().unwrap();
        assert_eq!(
            (k.fx, k.fy, k.cx, k.cy, k.width, k.height),
            (517.306408, 516.469215, 318.643040, 255.313989, 640, 480),
            "{bag}"
        );
        assert_eq!(
            k.distortion,
            vec![0.262383, -0.953104, -0.005358, 0.002628, 1.163314]
        );
        let snap = snapshot(&mut client, &session.id).await;
        assert_eq!(snap.keyframes.len(), expected.len(), "{bag}");
        for (((id, t, pose, format, _, depth_kind), data), (i, jpeg)) in
            snap.keyframes.iter().zip(&snap.images).zip(&expected)
        {
            assert_eq!(*t, rgb_txt[*i], "{bag} keyframe {id}: stamp");
            if image_topic.ends_with("compressed") {
                assert_eq!(format, "jpeg");
                assert_eq!(data, &std::fs::read(tum.join(jpeg)).unwrap(), "{bag} {id}");
            } else {
                assert_eq!(format, "png");
                let want = std::fs::read(fx.join(format!("expected/{i:04}.rgb"))).unwrap();
                let got = image::load_from_memory(data)
                    .unwrap()
                    .into_rgb8()
                    .into_raw();
                assert!(got == want, "{bag} keyframe {id}: stored pixels differ");
            }
            // The pose sent is the ground-truth sample nearest the frame (all three topics
            // carry the same samples).
            let (_, want) = gt
                .iter()
                .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
                .unwrap();
            let p = pose.as_ref().unwrap();
            assert!(
                (p.tx - want.translation.x).abs() < 1e-12
                    && (p.ty - want.translation.y).abs() < 1e-12
                    && (p.tz - want.translation.z).abs() < 1e-12,
                "{bag} keyframe {id}: pose {p:?} vs {want:?}"
            );
            let want_depth = if depth_topic.is_some() {
                "image"
            } else {
                "none"
            };
            assert_eq!(depth_kind, want_depth, "{bag} keyframe {id}");
        }
    }
    server.shutdown().await;
}

/// A lossless (FFV1) video made from fr1_rpy by the `ffmpeg` program streams frame-exact: the
/// server stores FFmpeg's own decoding of each source JPEG, stamped with the container's times.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_streamed_lossless_video_stores_each_source_frame_with_its_container_time() {
    use loopd_client::dataset::video::testing::*;
    if !ffmpeg_available() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let server = start(dir.path()).await;
    let tum = shared_data().join("tum_fr1_rpy");
    let ds = loopd_client::dataset::open(&tum, None).unwrap();
    let n = 20;
    let images: Vec<PathBuf> = ds.frames[..n]
        .iter()
        .map(|f| f.image_path().unwrap().to_path_buf())
        .collect();
    let mkv = dir.path().join("fr1_rpy.mkv");
    make_video(&images, 30, &["-c:v", "ffv1", "-pix_fmt", "bgr0"], &mkv);
    let times = ffprobe_frame_times(&mkv);
    assert_eq!(times.len(), n);
    // Poses at the video's clock: the ground truth nearest each source frame.
    let gt = loopd_client::dataset::read_tum_trajectory(&tum.join("groundtruth.txt")).unwrap();
    let poses: Vec<_> = ds.frames[..n]
        .iter()
        .zip(&times)
        .map(|(f, t)| {
            let (_, p) = gt
                .iter()
                .min_by(|a, b| {
                    (a.0 - f.timestamp_s)
                        .abs()
                        .total_cmp(&(b.0 - f.timestamp_s).abs())
                })
                .unwrap();
            (*t, *p)
        })
        .collect();
    let poses_file = dir.path().join("poses.tum");
    loopd_client::dataset::write_tum_trajectory(&poses_file, &poses).unwrap();
    let mut a = args(&server, mkv.clone(), TopicArgs::default(), false);
    a.calib = Some(tum.join("camera.txt"));
    a.poses = Some(poses_file);
    a.name = Some("video".into());
    let stats = run_async(a).await.unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(stats.acknowledged as usize, n);

    let mut client = grpc(server.grpc_addr).await;
    let session = list_sessions(&mut client).await.remove(0);
    let snap = snapshot(&mut client, &session.id).await;
    assert_eq!(snap.keyframes.len(), n);
    for (((id, t, _, format, _, _), data), (image, want_t)) in snap
        .keyframes
        .iter()
        .zip(&snap.images)
        .zip(images.iter().zip(&times))
    {
        assert_eq!(t, want_t, "keyframe {id}: stamp");
        assert_eq!(format, "png");
        let got = image::load_from_memory(data)
            .unwrap()
            .into_rgb8()
            .into_raw();
        assert!(
            got == ffmpeg_rgb(image),
            "keyframe {id}: stored pixels differ"
        );
    }
    server.shutdown().await;
}
