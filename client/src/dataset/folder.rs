//! A plain folder of images (`png`, `jpg`, `jpeg`, sorted by file name) with an intrinsics file
//! (`intrinsics.txt` or `camera.txt`, either calibration format), or a `--calib` override.

use std::path::Path;

use super::calib::{CameraCalibration, read_calibration_file};
use super::{Dataset, DatasetError, DatasetKind, FrameRef};

const IMAGE_EXTS: [&str; 3] = ["png", "jpg", "jpeg"];

pub(super) fn open(
    root: &Path,
    calib: Option<&CameraCalibration>,
) -> Result<Dataset, DatasetError> {
    let entries = std::fs::read_dir(root).map_err(|e| DatasetError::io(root, e))?;
    let mut files = Vec::new();
    for e in entries {
        let e = e.map_err(|e| DatasetError::io(root, e))?;
        let p = e.path();
        let is_img = p
            .extension()
            .and_then(|x| x.to_str())
            .is_some_and(|x| IMAGE_EXTS.contains(&x.to_ascii_lowercase().as_str()));
        if is_img && p.is_file() {
            files.push(p);
        }
    }
    if files.is_empty() {
        return Err(DatasetError::WrongLayout {
            path: root.to_path_buf(),
            message: "no rgb.txt (TUM), mav0/cam0/data.csv (EuRoC), times.txt + image_0|image_2 \
                      (KITTI) or png/jpg images (folder)"
                .into(),
        });
    }
    files.sort();
    let camera = match calib {
        Some(c) => c.clone(),
        None => {
            let found = ["intrinsics.txt", "camera.txt"]
                .iter()
                .map(|n| root.join(n))
                .find(|p| p.is_file());
            match found {
                Some(p) => read_calibration_file(&p)?,
                None => {
                    return Err(DatasetError::WrongLayout {
                        path: root.join("intrinsics.txt"),
                        message: "image folder without intrinsics.txt or camera.txt; add one \
                                  (`fx fy cx cy [k1 k2 p1 p2 [k3]]`) or pass --calib"
                            .into(),
                    });
                }
            }
        }
    };
    let stems: Option<Vec<f64>> = files
        .iter()
        .map(|p| {
            p.file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.parse::<f64>().ok())
        })
        .collect();
    let stems =
        stems.filter(|s| s.windows(2).all(|w| w[1] > w[0]) && s.iter().all(|t| t.is_finite()));
    let frames = files
        .into_iter()
        .enumerate()
        .map(|(index, image_path)| FrameRef {
            index,
            timestamp_s: stems.as_ref().map_or(index as f64, |s| s[index]),
            source: super::FrameSource::File(image_path),
        })
        .collect();
    Ok(Dataset {
        kind: DatasetKind::Folder,
        root: root.to_path_buf(),
        camera,
        frames,
        poses: None,
        bag: None,
        video: None,
        max_frames: None,
    })
}
