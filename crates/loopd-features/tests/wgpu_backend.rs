//! The wgpu backend gives the CPU backend's outputs: DISK and LightGlue at 320×240, XFeat and
//! LighterGlue at 320×256.
//! Built only with `--features wgpu`; skipped with a message when no wgpu adapter exists
//! (set `LOOPD_REQUIRE_WGPU=1` to make that an error), e.g. lavapipe from `mesa-vulkan-drivers`.
#![cfg(feature = "wgpu")]

mod common;

use loopd_features::{Device, Disk, DiskConfig, LightGlue, LightGlueConfig, ModelsDir, RgbF32};

fn crop(img: &RgbF32, w: usize, h: usize) -> RgbF32 {
    let mut chw = Vec::with_capacity(3 * w * h);
    for c in 0..3 {
        for y in 0..h {
            let row = c * img.width * img.height + y * img.width;
            chw.extend_from_slice(&img.chw[row..row + w]);
        }
    }
    RgbF32 {
        width: w,
        height: h,
        chw,
    }
}

/// The wgpu device if an adapter answers; `None` (skipped with a message) otherwise, a failure
/// with `LOOPD_REQUIRE_WGPU` set.
fn wgpu_device() -> Option<Device> {
    let probe = std::panic::catch_unwind(|| {
        let t =
            burn::tensor::Tensor::<1>::from_floats([1.0, 2.0], &Device::wgpu(Default::default()));
        t.sum().into_scalar::<f32>()
    });
    if probe.is_err() {
        if std::env::var_os("LOOPD_REQUIRE_WGPU").is_some() {
            panic!("no wgpu adapter");
        }
        eprintln!("SKIPPED: no wgpu adapter (install mesa-vulkan-drivers for lavapipe)");
        return None;
    }
    Some(Device::wgpu(Default::default()))
}

#[test]
fn wgpu_matches_cpu_at_320x240() {
    let Some(gpu) = wgpu_device() else {
        return;
    };
    let Some(cpu_models) = common::models() else {
        return;
    };
    let dir = ModelsDir::resolve(None);
    let disk = Disk::from_models_dir(&dir, &gpu).expect("DISK on wgpu");
    let glue = LightGlue::from_models_dir(&dir, &gpu).expect("LightGlue on wgpu");
    let fx = common::fixture("gp_day_left_day_right");
    let (a, b) = (
        RgbF32::open(&fx.image_path(0)).expect("image"),
        RgbF32::open(&fx.image_path(1)).expect("image"),
    );
    let (a, b) = (crop(&a, 320, 240), crop(&b, 320, 240));
    let cfg = DiskConfig {
        max_keypoints: Some(512),
        ..Default::default()
    };
    let (ha_cpu, ha_gpu) = (
        cpu_models.disk.heatmap(&a).expect("cpu"),
        disk.heatmap(&a).expect("gpu"),
    );
    let rel = |x: &[f32], y: &[f32]| {
        x.iter()
            .zip(y)
            .map(|(a, b)| (a - b).abs() / a.abs().max(1.0))
            .fold(0.0f32, f32::max)
    };
    // burn's own CPU operations, for scale: the CPU device's host kernels and burn-flex differ
    // only by f32 summation order.
    let ha_flex = cpu_models
        .disk
        .clone()
        .with_burn_conv()
        .heatmap(&a)
        .expect("cpu, burn ops");
    let (err_gpu, err_flex) = (rel(&ha_cpu, &ha_gpu), rel(&ha_cpu, &ha_flex));
    eprintln!(
        "heatmap max rel err: wgpu vs cpu {err_gpu:.2e}, burn-flex ops vs cpu host kernels {err_flex:.2e}, wgpu vs burn-flex {:.2e}",
        rel(&ha_flex, &ha_gpu)
    );
    // wgpu reduces the instance-norm statistics and the convolutions in another order; the
    // parity standard of the issue is on what DISK outputs (keypoints, then matches) below.
    assert!(err_gpu < 1e-3, "heatmap differs by {err_gpu}");
    let (fa_c, fb_c) = (
        cpu_models.disk.extract(&a, &cfg).expect("cpu"),
        cpu_models.disk.extract(&b, &cfg).expect("cpu"),
    );
    let (fa_g, fb_g) = (
        disk.extract(&a, &cfg).expect("gpu"),
        disk.extract(&b, &cfg).expect("gpu"),
    );
    for (c, g) in [(&fa_c, &fa_g), (&fb_c, &fb_g)] {
        let common = c
            .keypoints
            .iter()
            .filter(|k| g.keypoints.contains(k))
            .count();
        eprintln!("keypoints: {common} of {} shared", c.keypoints.len());
        assert!(common as f64 >= 0.99 * c.keypoints.len() as f64);
    }
    let m_c = cpu_models
        .glue
        .match_features((&fa_c).into(), (&fb_c).into(), &LightGlueConfig::default())
        .expect("cpu");
    let m_g = glue
        .match_features((&fa_g).into(), (&fb_g).into(), &LightGlueConfig::default())
        .expect("gpu");
    eprintln!(
        "wgpu: {} matches, cpu: {} matches, layers {} / {}",
        m_g.pairs.len(),
        m_c.pairs.len(),
        m_g.layers_run,
        m_c.layers_run
    );
    assert_eq!(m_c.layers_run, m_g.layers_run);
    let common = m_g.pairs.iter().filter(|p| m_c.pairs.contains(p)).count();
    assert!(common as f64 >= 0.98 * m_c.pairs.len().max(m_g.pairs.len()) as f64);
}

/// XFeat and LighterGlue on wgpu give the CPU host kernels' outputs at 320 × 256 (XFeat's sides
/// are multiples of 32): dense maps within 1e-3, ≥ 99 % of the 256 strongest keypoints shared,
/// ≥ 98 % of matches.
#[test]
fn xfeat_and_lighterglue_on_wgpu_match_the_cpu() {
    let Some(gpu) = wgpu_device() else {
        return;
    };
    let Some(cpu) = common::xfeat_models() else {
        return;
    };
    let dir = ModelsDir::resolve(None);
    let xfeat = loopd_features::XFeat::from_models_dir(&dir, &gpu).expect("XFeat on wgpu");
    let glue = LightGlue::lighterglue_from_models_dir(&dir, &gpu).expect("LighterGlue on wgpu");
    let fx = common::fixture_in(common::XFEAT_LIGHTERGLUE, "tum_rpy_012_073");
    let (a, b) = (
        crop(&RgbF32::open(&fx.image_path(0)).expect("image"), 320, 256),
        crop(&RgbF32::open(&fx.image_path(1)).expect("image"), 320, 256),
    );
    let (dc, dg) = (
        cpu.xfeat.dense(&a).expect("cpu"),
        xfeat.dense(&a).expect("gpu"),
    );
    let rel = |x: &[f32], y: &[f32]| {
        x.iter()
            .zip(y)
            .map(|(a, b)| (a - b).abs() / a.abs().max(1.0))
            .fold(0.0f32, f32::max)
    };
    let errs = [
        rel(&dc.maps.feats, &dg.maps.feats),
        rel(&dc.maps.keypoint_logits, &dg.maps.keypoint_logits),
        rel(&dc.maps.reliability, &dg.maps.reliability),
    ];
    eprintln!("XFeat dense maps, wgpu vs cpu, max rel err (feats, logits, reliability): {errs:?}");
    assert!(errs.iter().all(|&e| e < 1e-3), "{errs:?}");
    // 256 keypoints: LighterGlue on lavapipe (a software rasteriser) takes minutes at 1000+.
    let cfg = loopd_features::DetectorConfig {
        max_keypoints: Some(256),
        ..loopd_features::DetectorConfig::xfeat()
    };
    let (fa_c, fb_c) = (
        cpu.xfeat.extract(&a, &cfg).expect("cpu"),
        cpu.xfeat.extract(&b, &cfg).expect("cpu"),
    );
    let (fa_g, fb_g) = (
        xfeat.extract(&a, &cfg).expect("gpu"),
        xfeat.extract(&b, &cfg).expect("gpu"),
    );
    for (c, g) in [(&fa_c, &fa_g), (&fb_c, &fb_g)] {
        let common = c
            .keypoints
            .iter()
            .filter(|k| g.keypoints.contains(k))
            .count();
        eprintln!("XFeat keypoints: {common} of {} shared", c.keypoints.len());
        assert!(common as f64 >= 0.99 * c.keypoints.len() as f64);
    }
    let config = LightGlueConfig::lighterglue();
    let m_c = cpu
        .glue
        .match_features((&fa_c).into(), (&fb_c).into(), &config)
        .expect("cpu");
    let m_g = glue
        .match_features((&fa_g).into(), (&fb_g).into(), &config)
        .expect("gpu");
    eprintln!(
        "LighterGlue wgpu: {} matches, cpu: {} matches",
        m_g.pairs.len(),
        m_c.pairs.len()
    );
    assert_eq!(m_c.layers_run, m_g.layers_run);
    let common = m_g.pairs.iter().filter(|p| m_c.pairs.contains(p)).count();
    assert!(common as f64 >= 0.98 * m_c.pairs.len().max(m_g.pairs.len()) as f64);
}
