//! Shared helpers of the integration tests: fixtures, weights, images.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use loopd_features::{Device, Disk, LightGlue, ModelsDir};
use serde_json::Value;

/// Repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .expect("repo root")
}

/// Whether missing weights/data must fail the test (CI sets `LOOPD_REQUIRE_WEIGHTS=1`).
pub fn required() -> bool {
    std::env::var_os("LOOPD_REQUIRE_WEIGHTS").is_some_and(|v| !v.is_empty() && v != "0")
}

/// Skip (return None with a message) or fail, depending on `LOOPD_REQUIRE_WEIGHTS`.
pub fn unavailable<T>(what: &str) -> Option<T> {
    if required() {
        panic!("{what} (LOOPD_REQUIRE_WEIGHTS is set, so this is an error)");
    }
    eprintln!(
        "SKIPPED: {what}. Run tools/fetch-models.sh; set LOOPD_REQUIRE_WEIGHTS=1 to make this an error."
    );
    None
}

pub struct Models {
    pub disk: Disk,
    pub glue: LightGlue,
}

/// The CPU models, loaded once per test binary.
pub fn models() -> Option<&'static Models> {
    static MODELS: OnceLock<Result<Models, String>> = OnceLock::new();
    let m = MODELS.get_or_init(|| {
        let dir = ModelsDir::resolve(None);
        let device = Device::flex();
        let disk = Disk::from_models_dir(&dir, &device).map_err(|e| e.to_string())?;
        let glue = LightGlue::from_models_dir(&dir, &device).map_err(|e| e.to_string())?;
        Ok(Models { disk, glue })
    });
    match m {
        Ok(m) => Some(m),
        Err(e) => unavailable(&format!("weights not available: {e}")),
    }
}

/// One fixture pair folder.
pub struct Fixture {
    pub name: String,
    pub dir: PathBuf,
    pub meta: Value,
}

pub fn fixture_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/disk_lightglue")
}

pub fn fixture(name: &str) -> Fixture {
    let dir = fixture_root().join(name);
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("meta.json")).expect("meta.json"))
            .expect("meta.json parses");
    Fixture {
        name: name.to_string(),
        dir,
        meta,
    }
}

impl Fixture {
    fn array_bytes(&self, key: &str) -> (Vec<u8>, Vec<usize>, String) {
        let a = &self.meta["arrays"][key];
        let file = a["file"].as_str().expect("file");
        let shape = a["shape"]
            .as_array()
            .expect("shape")
            .iter()
            .map(|v| v.as_u64().expect("dim") as usize)
            .collect();
        let bytes = std::fs::read(self.dir.join(file)).expect("fixture array");
        (
            bytes,
            shape,
            a["dtype"].as_str().expect("dtype").to_string(),
        )
    }

    /// An array as f32 (from float32, float16, uint16 or uint8), with its shape.
    pub fn array(&self, key: &str) -> (Vec<f32>, Vec<usize>) {
        let (b, shape, dtype) = self.array_bytes(key);
        let v: Vec<f32> = match dtype.as_str() {
            "float32" => b
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            "float16" => b
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            "uint16" => b
                .chunks_exact(2)
                .map(|c| f32::from(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
            "uint8" => b.iter().map(|&x| f32::from(x)).collect(),
            other => panic!("dtype {other}"),
        };
        assert_eq!(v.len(), shape.iter().product::<usize>(), "{key}");
        (v, shape)
    }

    pub fn keypoints(&self, key: &str) -> Vec<[f32; 2]> {
        let (v, _) = self.array(key);
        v.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
    }

    pub fn image_size(&self, k: usize) -> (u32, u32) {
        let im = &self.meta["images"][k];
        (
            im["width"].as_u64().expect("w") as u32,
            im["height"].as_u64().expect("h") as u32,
        )
    }

    /// The image file of side `k` (the shared data folder next to the repository).
    pub fn image_path(&self, k: usize) -> PathBuf {
        let rel = self.meta["images"][k]["path"].as_str().expect("path");
        repo_root().parent().expect("parent of repo").join(rel)
    }
}

/// All fixture pair names.
pub fn pair_names() -> Vec<String> {
    let index: Value = serde_json::from_str(
        &std::fs::read_to_string(fixture_root().join("index.json")).expect("index.json"),
    )
    .expect("json");
    index["pairs"]
        .as_array()
        .expect("pairs")
        .iter()
        .map(|v| v.as_str().expect("name").to_string())
        .collect()
}
