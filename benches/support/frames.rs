//! What the benches share: TUM fr1_rpy's 640×480 JPEG frames from the shared data folder, their
//! intrinsics, and numeric settings from the environment.

use std::path::PathBuf;

/// `$LOOPD_SHARED/data`, or `shared/data` beside the repository (walking up).
pub fn shared_data() -> PathBuf {
    if let Ok(s) = std::env::var("LOOPD_SHARED") {
        return PathBuf::from(s).join("data");
    }
    let mut dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    loop {
        if dir.join("shared/data").is_dir() {
            return dir.join("shared/data");
        }
        assert!(dir.pop(), "shared data not found; set LOOPD_SHARED");
    }
}

/// The first `n` frames of fr1_rpy in time order: (timestamp from the file name, JPEG bytes).
pub fn tum_jpegs(n: usize) -> Vec<(f64, Vec<u8>)> {
    let root = shared_data().join("tum_fr1_rpy/rgb");
    let mut files: Vec<_> = std::fs::read_dir(&root)
        .expect("tum_fr1_rpy/rgb")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    files.sort();
    files
        .iter()
        .take(n)
        .map(|p| {
            let t = p
                .file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.parse().ok())
                .unwrap_or(0.0);
            (t, std::fs::read(p).expect("frame"))
        })
        .collect()
}

/// The intrinsics the benches declare for fr1_rpy's 640×480 frames (no distortion).
#[allow(dead_code)]
pub fn intrinsics() -> loopd_proto::v1::CameraIntrinsics {
    loopd_proto::v1::CameraIntrinsics {
        fx: 517.3,
        fy: 516.5,
        cx: 318.6,
        cy: 255.3,
        distortion: vec![],
        width: 640,
        height: 480,
    }
}

/// The number in environment variable `name`, or `default`.
#[allow(dead_code)]
pub fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}
