//! Bags written by an independent implementation (PyPI `rosbags`, `tools/bags/make-bags.py`)
//! from TUM fr1_rpy, read back: pixels equal to what the writer decoded and stored, stamps equal
//! to `rgb.txt`'s, the calibration equal to `camera.txt`, poses equal to `groundtruth.txt`.
//!
//! The bags are made by `tools/bags/fixtures.sh` (tools/test.sh runs it) into
//! `$LOOPD_BAG_FIXTURES`; without it these tests skip, unless `LOOPD_REQUIRE_BAGS=1`.

use std::path::{Path, PathBuf};

use crate::dataset::tests::shared_data;
use crate::dataset::{self, DatasetKind, OpenOptions};

use super::select::TopicChoice;
use super::{Bag, Container};

/// The fixture folder, `None` (after saying why) when the tests should skip.
pub(crate) fn fixtures() -> Option<PathBuf> {
    match std::env::var_os("LOOPD_BAG_FIXTURES").map(PathBuf::from) {
        Some(p) if p.join("expected/frames.txt").is_file() => Some(p),
        other => {
            let why = format!(
                "bag fixtures not found ({other:?}): run `. tools/setup.sh` (it makes them with \
                 tools/bags/fixtures.sh and sets LOOPD_BAG_FIXTURES)"
            );
            if std::env::var("LOOPD_REQUIRE_BAGS").is_ok_and(|v| v == "1") {
                panic!("{why}");
            }
            eprintln!("skipped: {why}");
            None
        }
    }
}

/// The three containers the fixture script writes.
pub(crate) fn bag_paths(dir: &Path) -> [(Container, PathBuf); 3] {
    [
        (Container::Ros1, dir.join("fr1_rpy.bag")),
        (Container::Ros2Sqlite, dir.join("fr1_rpy_db3")),
        (Container::Mcap, dir.join("fr1_rpy_mcap")),
    ]
}

/// `expected/frames.txt`: (index, sec, nsec, jpeg path relative to the dataset).
pub(crate) fn expected_frames(dir: &Path) -> Vec<(usize, i64, u32, String)> {
    std::fs::read_to_string(dir.join("expected/frames.txt"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<&str> = l.split_whitespace().collect();
            (
                v[0].parse().unwrap(),
                v[1].parse().unwrap(),
                v[2].parse().unwrap(),
                v[3].to_string(),
            )
        })
        .collect()
}

fn open(path: &Path, image: &str) -> dataset::Dataset {
    dataset::open_with(
        path,
        &OpenOptions {
            topics: TopicChoice {
                image: Some(image.into()),
                pose: Some("/camera/pose".into()),
                depth: Some("/camera/depth/image".into()),
                ..Default::default()
            },
            poses: true,
            depth: true,
            depth_units_per_metre: Some(5000.0),
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn every_container_and_encoding_reads_back_the_written_pixels_and_stamps() {
    let Some(dir) = fixtures() else { return };
    let tum = dataset::open(&shared_data().join("tum_fr1_rpy"), None).unwrap();
    let expected = expected_frames(&dir);
    for (container, path) in bag_paths(&dir) {
        for topic in [
            "/camera/rgb/image_color",
            "/camera/rgb/image_bgr",
            "/camera/rgb/image_mono",
            "/camera/rgb/image_color/compressed",
        ] {
            let ds = open(&path, topic);
            assert_eq!(ds.kind, DatasetKind::Bag(container));
            assert_eq!(ds.frames.len(), expected.len(), "{container:?} {topic}");
            for (f, (i, sec, nsec, jpeg)) in ds.frames.iter().zip(&expected) {
                // The stamp is exact: the same double as rgb.txt's decimal timestamp.
                assert_eq!(
                    f.timestamp_s, tum.frames[*i].timestamp_s,
                    "{topic} frame {i}"
                );
                assert_eq!(
                    f.timestamp_s,
                    super::msgs::stamp_seconds(*sec, *nsec),
                    "{topic} frame {i}"
                );
                let img = ds.load_image(f).unwrap();
                let sent = ds.encoded_image(f).unwrap();
                let decoded_sent = image::load_from_memory(&sent).unwrap();
                match topic {
                    "/camera/rgb/image_mono" => {
                        let want =
                            std::fs::read(dir.join(format!("expected/{i:04}.gray"))).unwrap();
                        assert_eq!(img.as_luma8().unwrap().as_raw(), &want, "{topic} frame {i}");
                        assert_eq!(decoded_sent.as_luma8().unwrap().as_raw(), &want);
                    }
                    "/camera/rgb/image_color/compressed" => {
                        // The recorded JPEG goes out as it is.
                        let file = shared_data().join("tum_fr1_rpy").join(jpeg);
                        assert_eq!(sent, std::fs::read(file).unwrap(), "{topic} frame {i}");
                    }
                    _ => {
                        let want = std::fs::read(dir.join(format!("expected/{i:04}.rgb"))).unwrap();
                        assert_eq!(img.as_rgb8().unwrap().as_raw(), &want, "{topic} frame {i}");
                        // Raw frames go out as PNG: lossless.
                        assert_eq!(decoded_sent.as_rgb8().unwrap().as_raw(), &want);
                    }
                }
            }
        }
    }
}

#[test]
fn camera_info_gives_camera_txt_and_the_pose_topics_give_the_ground_truth() {
    let Some(dir) = fixtures() else { return };
    let tum = dataset::open(&shared_data().join("tum_fr1_rpy"), None).unwrap();
    let gt =
        dataset::read_tum_trajectory(&shared_data().join("tum_fr1_rpy/groundtruth.txt")).unwrap();
    for (container, path) in bag_paths(&dir) {
        let ds = open(&path, "/camera/rgb/image_color");
        assert_eq!(ds.camera, tum.camera, "{container:?}");
        let bag = Bag::open(&path).unwrap();
        for (pose_topic, tf) in [
            ("/camera/pose", None),
            ("/odom", None),
            (
                "/tf",
                Some(("world".to_string(), "camera_rgb_optical_frame".to_string())),
            ),
        ] {
            let choice = TopicChoice {
                pose: Some(pose_topic.into()),
                tf_frames: tf.clone(),
                ..Default::default()
            };
            let t = super::select::pose_topic(&bag, &choice).unwrap().unwrap();
            let track = super::select::poses(&bag, t, tf.as_ref()).unwrap();
            assert_eq!(track.len(), 87, "{container:?} {pose_topic}");
            for (ts, pose) in &track {
                let (_, want) = gt
                    .iter()
                    .find(|(g, _)| g == ts)
                    .unwrap_or_else(|| panic!("{pose_topic}: no ground truth at {ts}"));
                // groundtruth.txt has 4 decimals; the bag holds the same doubles.
                assert!(
                    (pose.translation.vector - want.translation.vector).norm() < 1e-12
                        && pose.rotation.angle_to(&want.rotation) < 1e-9,
                    "{container:?} {pose_topic} at {ts}"
                );
            }
        }
    }
}

#[test]
fn depth_topics_give_tum_depth_values_in_either_encoding() {
    let Some(dir) = fixtures() else { return };
    let expected = expected_frames(&dir);
    for (container, path) in bag_paths(&dir) {
        for (topic, units) in [
            ("/camera/depth/image", 5000.0),
            ("/camera/depth/image_float", 1.0),
        ] {
            let ds = dataset::open_with(
                &path,
                &OpenOptions {
                    topics: TopicChoice {
                        image: Some("/camera/rgb/image_color".into()),
                        depth: Some(topic.into()),
                        ..Default::default()
                    },
                    depth: true,
                    depth_units_per_metre: Some(units),
                    ..Default::default()
                },
            )
            .unwrap();
            for (f, (i, ..)) in ds.frames.iter().zip(&expected) {
                let (png, scale) = ds.depth_png_near(f.timestamp_s, 0.02).unwrap().unwrap();
                // 16UC1 keeps TUM's units; 32FC1 metres come back as round(d · 5000) = the same.
                assert_eq!(scale, 5000.0, "{container:?} {topic}");
                let got = image::load_from_memory(&png)
                    .unwrap()
                    .into_luma16()
                    .into_raw();
                let want: Vec<u16> = std::fs::read(dir.join(format!("expected/{i:04}.depth")))
                    .unwrap()
                    .chunks_exact(2)
                    .map(|b| u16::from_le_bytes([b[0], b[1]]))
                    .collect();
                assert_eq!(got, want, "{container:?} {topic} frame {i}");
            }
        }
    }
}

#[test]
fn ambiguous_or_missing_topics_are_errors_that_say_what_to_pass() {
    let Some(dir) = fixtures() else { return };
    let path = dir.join("fr1_rpy.bag");
    let e = dataset::open(&path, None).unwrap_err().to_string();
    assert!(
        e.contains("several image topics") && e.contains("--image-topic"),
        "{e}"
    );
    let e = dataset::open_with(
        &path,
        &OpenOptions {
            topics: TopicChoice {
                image: Some("/nope".into()),
                ..Default::default()
            },
            ..Default::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("no topic /nope") && e.contains("loopd-client topics"),
        "{e}"
    );
    let e = dataset::open_with(
        &path,
        &OpenOptions {
            topics: TopicChoice {
                image: Some("/camera/depth/image".into()),
                ..Default::default()
            },
            ..Default::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("depth encoding") && e.contains("--depth-topic"),
        "{e}"
    );
}

#[test]
fn a_truncated_bag_is_an_error_not_a_crash() {
    let Some(dir) = fixtures() else { return };
    let tmp = tempfile::tempdir().unwrap();
    for (name, src) in [
        ("cut.bag", dir.join("fr1_rpy.bag")),
        ("cut.mcap", dir.join("fr1_rpy_mcap/fr1_rpy_mcap.mcap")),
    ] {
        let bytes = std::fs::read(&src).unwrap();
        let cut = tmp.path().join(name);
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let e = Bag::open(&cut).unwrap_err();
        assert_eq!(e.path, cut, "{e}");
        eprintln!("{name}: {e}");
    }
}
