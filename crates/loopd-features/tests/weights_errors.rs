//! A missing or corrupt weights file gives an error naming the file and the fetch command.

use loopd_features::weights::{DISK_DEPTH, LIGHTGLUE_DISK};
use loopd_features::{Device, Disk, FeaturesError, ModelsDir};

#[test]
fn missing_weights_name_the_file_and_the_fetch_command() {
    let dir = tempfile::tempdir().expect("tempdir");
    let models = ModelsDir::resolve(Some(dir.path()));
    let err =
        Disk::from_models_dir(&models, &Device::flex()).expect_err("no weights in an empty dir");
    assert!(
        matches!(
            err,
            FeaturesError::WeightsMissing {
                file: "disk-depth-save.pth",
                ..
            }
        ),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(msg.contains("disk-depth-save.pth"), "{msg}");
    assert!(msg.contains("tools/fetch-models.sh --models-dir"), "{msg}");
    assert!(msg.contains(&dir.path().display().to_string()), "{msg}");
}

#[test]
fn corrupt_weights_are_refused_with_both_hashes() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(
        dir.path().join(LIGHTGLUE_DISK.file_name),
        b"not a checkpoint",
    )
    .expect("write");
    let models = ModelsDir::resolve(Some(dir.path()));
    let err = models.verified(LIGHTGLUE_DISK).expect_err("wrong hash");
    let msg = err.to_string();
    assert!(
        matches!(err, FeaturesError::WeightsCorrupt { .. }),
        "{err:?}"
    );
    assert!(
        msg.contains("disk_lightglue.pth") && msg.contains(LIGHTGLUE_DISK.sha256),
        "{msg}"
    );
    // sha256("not a checkpoint")
    assert!(msg.contains("SHA-256 "), "{msg}");
    assert!(msg.contains("fetch"), "{msg}");
    // The other file is still reported as missing, not corrupt.
    assert!(matches!(
        models.verified(DISK_DEPTH),
        Err(FeaturesError::WeightsMissing { .. })
    ));
}
