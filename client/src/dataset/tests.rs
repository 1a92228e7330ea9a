//! Dataset reader tests: the real TUM fr1/rpy copy in the shared folder, and small synthetic
//! EuRoC / KITTI / folder layouts written to a temporary directory.

use super::*;
use std::fs;

/// The shared data folder: `$LOOPD_SHARED/data`, else the first `shared/data` found walking up
/// from this crate's manifest directory.
pub(crate) fn shared_data() -> PathBuf {
    if let Ok(s) = std::env::var("LOOPD_SHARED") {
        return PathBuf::from(s).join("data");
    }
    let mut dir = Some(Path::new(env!("CARGO_MANIFEST_DIR")));
    while let Some(d) = dir {
        let c = d.join("shared/data");
        if c.is_dir() {
            return c;
        }
        dir = d.parent();
    }
    panic!(
        "shared/data not found above {}; set LOOPD_SHARED",
        env!("CARGO_MANIFEST_DIR")
    );
}

fn write_png(path: &Path, w: u32, h: u32) {
    let img = image::GrayImage::from_fn(w, h, |x, y| image::Luma([((x * 7 + y * 3) % 256) as u8]));
    img.save(path).unwrap();
}

#[test]
fn tum_fr1_rpy_opens_with_its_calibration() {
    let root = shared_data().join("tum_fr1_rpy");
    let ds = open(&root, None).unwrap();
    assert_eq!(ds.kind, DatasetKind::Tum);
    assert_eq!(ds.frames.len(), 723);
    assert_eq!(ds.frames[0].timestamp_s, 1305031229.528748);
    assert!(
        ds.frames[0]
            .image_path()
            .unwrap()
            .ends_with("rgb/1305031229.528748.jpg")
    );
    assert_eq!((ds.camera.width, ds.camera.height), (640, 480));
    assert_eq!(ds.camera.fx, 517.306408);
    assert_eq!(ds.camera.cy, 255.313989);
    assert_eq!(
        ds.camera.distortion,
        vec![0.262383, -0.953104, -0.005358, 0.002628, 1.163314]
    );
    let img = ds.load_gray(&ds.frames[722]).unwrap();
    assert_eq!(img.dimensions(), (640, 480));
}

#[test]
fn tum_calib_override_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let calib = dir.path().join("tum1.txt");
    fs::write(
        &calib,
        "517.3 516.5 318.6 255.3 0.2624 -0.9531 -0.0054 0.0026 1.1633\n",
    )
    .unwrap();
    let ds = open(&shared_data().join("tum_fr1_rpy"), Some(&calib)).unwrap();
    assert_eq!(ds.camera.fx, 517.3);
    assert_eq!(ds.camera.distortion.len(), 5);
    assert_eq!(ds.camera.width, 640);
}

#[test]
fn groundtruth_reads_as_tum_trajectory_and_round_trips() {
    let gt = read_tum_trajectory(&shared_data().join("tum_fr1_rpy/groundtruth.txt")).unwrap();
    assert_eq!(gt.len(), 2742);
    let (t, p) = &gt[0];
    assert_eq!(*t, 1305031225.9334);
    assert!((p.translation.vector - nalgebra::Vector3::new(1.3357, 0.6698, 1.6180)).norm() < 1e-12);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t.txt");
    write_tum_trajectory(&out, &gt[..50]).unwrap();
    let back = read_tum_trajectory(&out).unwrap();
    for ((ta, pa), (tb, pb)) in gt[..50].iter().zip(&back) {
        assert_eq!(ta, tb);
        assert!((pa.translation.vector - pb.translation.vector).norm() < 1e-8);
        assert!(pa.rotation.angle_to(&pb.rotation) < 1e-8);
    }
}

#[test]
fn trajectory_errors_name_line() {
    let p = Path::new("x.txt");
    let e = trajectory::parse_tum_trajectory("1 0 0 0 0 0 0 2\n", p).unwrap_err();
    assert!(
        e.to_string().contains("x.txt:1") && e.to_string().contains("quaternion norm"),
        "{e}"
    );
    let e = trajectory::parse_tum_trajectory("# c\n1 0 0 0 0 0 1\n", p).unwrap_err();
    assert!(
        e.to_string().contains("x.txt:2") && e.to_string().contains("7 values"),
        "{e}"
    );
}

fn make_euroc(root: &Path, n: usize) -> PathBuf {
    let cam0 = root.join("mav0/cam0");
    fs::create_dir_all(cam0.join("data")).unwrap();
    let mut csv = String::from("#timestamp [ns],filename\n");
    for i in 0..n {
        let ns = 1403636579763555584u64 + i as u64 * 50_000_000;
        write_png(&cam0.join(format!("data/{ns}.png")), 752, 480);
        csv.push_str(&format!("{ns},{ns}.png\n"));
    }
    fs::write(cam0.join("data.csv"), csv).unwrap();
    fs::write(
        cam0.join("sensor.yaml"),
        "sensor_type: camera\ncamera_model: pinhole\nintrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv\n\
         distortion_model: radial-tangential\ndistortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n\
         resolution: [752, 480]\n",
    )
    .unwrap();
    cam0
}

#[test]
fn euroc_layout_is_detected_and_parsed() {
    let dir = tempfile::tempdir().unwrap();
    make_euroc(dir.path(), 3);
    for root in [dir.path().to_path_buf(), dir.path().join("mav0")] {
        let ds = open(&root, None).unwrap();
        assert_eq!(ds.kind, DatasetKind::Euroc);
        assert_eq!(ds.frames.len(), 3);
        assert!((ds.frames[1].timestamp_s - 1_403_636_579.813_555_5).abs() < 1e-6);
        assert_eq!(ds.camera.fx, 458.654);
        assert_eq!(
            ds.camera.distortion,
            vec![-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
        );
        assert_eq!((ds.camera.width, ds.camera.height), (752, 480));
    }
}

#[test]
fn euroc_missing_frame_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let cam0 = make_euroc(dir.path(), 3);
    let victim = cam0.join("data/1403636579813555584.png");
    fs::remove_file(&victim).unwrap();
    let e = open(dir.path(), None).unwrap_err();
    assert!(
        matches!(e, DatasetError::MissingFrame { index: 1, .. }),
        "{e}"
    );
    assert!(
        e.to_string().contains("1403636579813555584.png") && e.to_string().contains("data.csv"),
        "{e}"
    );
}

fn make_kitti(root: &Path, n: usize) {
    fs::create_dir_all(root.join("image_0")).unwrap();
    let mut times = String::new();
    for i in 0..n {
        write_png(&root.join(format!("image_0/{i:06}.png")), 124, 37);
        times.push_str(&format!("{:e}\n", i as f64 * 0.1036));
    }
    fs::write(root.join("times.txt"), times).unwrap();
    fs::write(
        root.join("calib.txt"),
        "P0: 7.188560e+02 0.000000e+00 6.071928e+02 0.000000e+00 0.000000e+00 7.188560e+02 1.852157e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n\
         P1: 7.188560e+02 0.000000e+00 6.071928e+02 -3.861448e+02 0.000000e+00 7.188560e+02 1.852157e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n",
    )
    .unwrap();
}

#[test]
fn kitti_layout_uses_p0() {
    let dir = tempfile::tempdir().unwrap();
    make_kitti(dir.path(), 4);
    let ds = open(dir.path(), None).unwrap();
    assert_eq!(ds.kind, DatasetKind::Kitti);
    assert_eq!(ds.frames.len(), 4);
    assert!((ds.frames[3].timestamp_s - 0.3108).abs() < 1e-12);
    assert_eq!(
        (ds.camera.fx, ds.camera.fy, ds.camera.cx, ds.camera.cy),
        (718.856, 718.856, 607.1928, 185.2157)
    );
    assert!(ds.camera.distortion.is_empty());
    assert_eq!((ds.camera.width, ds.camera.height), (124, 37));
}

#[test]
fn kitti_bad_calib_is_named() {
    let dir = tempfile::tempdir().unwrap();
    make_kitti(dir.path(), 2);
    fs::write(dir.path().join("calib.txt"), "P0: 1 2 3\n").unwrap();
    let e = open(dir.path(), None).unwrap_err();
    assert!(
        e.to_string().contains("calib.txt:1") && e.to_string().contains("expected 12"),
        "{e}"
    );
}

#[test]
fn folder_with_intrinsics_and_numeric_stems() {
    let dir = tempfile::tempdir().unwrap();
    for s in ["0.5", "1.0", "10.25"] {
        write_png(&dir.path().join(format!("{s}.png")), 40, 30);
    }
    fs::write(dir.path().join("intrinsics.txt"), "50 51 20 15\n").unwrap();
    let ds = open(dir.path(), None).unwrap();
    assert_eq!(ds.kind, DatasetKind::Folder);
    // Sorted by name: "0.5" < "1.0" < "10.25".
    let ts: Vec<f64> = ds.frames.iter().map(|f| f.timestamp_s).collect();
    assert_eq!(ts, vec![0.5, 1.0, 10.25]);
    assert_eq!(
        ds.camera,
        CameraCalibration::pinhole(50.0, 51.0, 20.0, 15.0, 40, 30)
    );
}

#[test]
fn folder_without_intrinsics_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("a.png"), 8, 8);
    let e = open(dir.path(), None).unwrap_err();
    assert!(e.to_string().contains("intrinsics.txt"), "{e}");
}

#[test]
fn wrong_layout_and_wrong_calibration_and_corrupt_frame() {
    let dir = tempfile::tempdir().unwrap();
    fs::write(dir.path().join("notes.md"), "hello").unwrap();
    let e = open(dir.path(), None).unwrap_err();
    assert!(
        matches!(e, DatasetError::WrongLayout { .. }) && e.to_string().contains("rgb.txt"),
        "{e}"
    );

    let calib = dir.path().join("calib.yaml");
    fs::write(&calib, "517.3 516.5 318.6\n").unwrap();
    let e = open(&shared_data().join("tum_fr1_rpy"), Some(&calib)).unwrap_err();
    assert!(
        e.to_string().contains("calib.yaml") && e.to_string().contains("3 numbers"),
        "{e}"
    );
    fs::write(&calib, "fx: -3\nfy: 1\ncx: 1\ncy: 1\n").unwrap();
    let e = open(&shared_data().join("tum_fr1_rpy"), Some(&calib)).unwrap_err();
    assert!(e.to_string().contains("fx = -3"), "{e}");

    let img_dir = dir.path().join("imgs");
    fs::create_dir(&img_dir).unwrap();
    write_png(&img_dir.join("000.png"), 16, 16);
    fs::write(img_dir.join("001.png"), b"\x89PNG garbage").unwrap();
    fs::write(img_dir.join("camera.txt"), "10 10 8 8").unwrap();
    let ds = open(&img_dir, None).unwrap();
    assert_eq!(ds.frames[1].timestamp_s, 1.0);
    let e = ds.load_image(&ds.frames[1]).unwrap_err();
    assert!(
        matches!(e, DatasetError::Image { .. }) && e.to_string().contains("001.png"),
        "{e}"
    );
}
