//! Shared helpers of the integration tests: fixtures, weights, images.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use loopd_features::{Device, Disk, LightGlue, MatchInput, ModelsDir, RgbF32, XFeat};
use serde_json::Value;
use sha2::{Digest, Sha256};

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

pub struct XFeatModels {
    pub xfeat: XFeat,
    pub glue: LightGlue,
}

/// XFeat and LighterGlue on the CPU, loaded once per test binary.
pub fn xfeat_models() -> Option<&'static XFeatModels> {
    static MODELS: OnceLock<Result<XFeatModels, String>> = OnceLock::new();
    let m = MODELS.get_or_init(|| {
        let dir = ModelsDir::resolve(None);
        let device = Device::flex();
        let xfeat = XFeat::from_models_dir(&dir, &device).map_err(|e| e.to_string())?;
        let glue =
            LightGlue::lighterglue_from_models_dir(&dir, &device).map_err(|e| e.to_string())?;
        Ok(XFeatModels { xfeat, glue })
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

/// The DISK + LightGlue fixtures.
pub const DISK_LIGHTGLUE: &str = "disk_lightglue";
/// The XFeat + LighterGlue fixtures.
pub const XFEAT_LIGHTERGLUE: &str = "xfeat_lighterglue";

pub fn fixture_root() -> PathBuf {
    fixture_set(DISK_LIGHTGLUE)
}

/// The folder of one fixture set.
pub fn fixture_set(set: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(set)
}

pub fn fixture(name: &str) -> Fixture {
    fixture_in(DISK_LIGHTGLUE, name)
}

/// Pair `name` of fixture set `set`.
pub fn fixture_in(set: &str, name: &str) -> Fixture {
    let dir = fixture_set(set).join(name);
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

    /// The reference's matches `(i, j) → score`.
    pub fn reference_matches(&self) -> HashMap<(u32, u32), f32> {
        let (pairs, _) = self.array("matches");
        let (scores, _) = self.array("match_scores");
        pairs
            .chunks_exact(2)
            .map(|c| (c[0] as u32, c[1] as u32))
            .zip(scores.iter().copied())
            .collect()
    }

    /// Of the pairs `ours` (with their scores), how many the reference has, and the largest
    /// score difference among those.
    pub fn common_matches(&self, ours: &[[u32; 2]], scores: &[f32]) -> (usize, f32) {
        let reference = self.reference_matches();
        let mut common = 0usize;
        let mut max_err = 0.0f32;
        for (p, s) in ours.iter().zip(scores) {
            if let Some(rs) = reference.get(&(p[0], p[1])) {
                common += 1;
                max_err = max_err.max((s - rs).abs());
            }
        }
        (common, max_err)
    }

    /// The fixture's keypoints, descriptors and image sizes of both images, the matcher's input.
    pub fn match_pair(&self) -> MatchPair {
        let side = |k: usize| {
            (
                self.keypoints(&format!("keypoints{k}")),
                self.array(&format!("descriptors{k}")).0,
                self.image_size(k),
            )
        };
        MatchPair([side(0), side(1)])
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

    /// Image `k` decoded by loopd, and whether its pixels are the ones the fixture was made from
    /// (their SHA-256 in `meta.json`); `None` (or a failure, see [`unavailable`]) without the
    /// shared data.
    pub fn decoded_image(&self, k: usize) -> Option<(RgbF32, bool)> {
        let path = self.image_path(k);
        let Ok(img) = loopd_features::image_input::open_rgb8(&path) else {
            return unavailable(&format!(
                "image {} not found (the shared data folder)",
                path.display()
            ));
        };
        let sha = hex::encode(Sha256::digest(img.as_raw()));
        let same = self.meta["images"][k]["rgb_sha256"].as_str() == Some(sha.as_str());
        Some((RgbF32::from_rgb8(&img), same))
    }

    /// The image file of side `k` (the shared data folder next to the repository).
    pub fn image_path(&self, k: usize) -> PathBuf {
        let rel = self.meta["images"][k]["path"].as_str().expect("path");
        repo_root().parent().expect("parent of repo").join(rel)
    }
}

/// Both images' keypoints, descriptors and sizes (see [`Fixture::match_pair`]).
pub struct MatchPair([Side; 2]);

/// One image's keypoints, descriptors and `(width, height)`.
type Side = (Vec<[f32; 2]>, Vec<f32>, (u32, u32));

impl MatchPair {
    /// The matcher's two inputs.
    pub fn inputs(&self) -> (MatchInput<'_>, MatchInput<'_>) {
        fn input(side: &Side) -> MatchInput<'_> {
            MatchInput {
                keypoints: &side.0,
                descriptors: &side.1,
                image_size: side.2,
            }
        }
        (input(&self.0[0]), input(&self.0[1]))
    }
}

/// All fixture pair names.
pub fn pair_names() -> Vec<String> {
    pair_names_in(DISK_LIGHTGLUE)
}

/// All pair names of fixture set `set`.
pub fn pair_names_in(set: &str) -> Vec<String> {
    let index: Value = serde_json::from_str(
        &std::fs::read_to_string(fixture_set(set).join("index.json")).expect("index.json"),
    )
    .expect("json");
    index["pairs"]
        .as_array()
        .expect("pairs")
        .iter()
        .map(|v| v.as_str().expect("name").to_string())
        .collect()
}
