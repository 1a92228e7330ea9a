//! Odometry parameters, with DPVO's `config/default.yaml` values as defaults.
//!
//! DPVO measures flow at 1/4 resolution (`RES = 4`); this odometry works on full-resolution
//! images, so every pixel threshold taken from DPVO is multiplied by [`DPVO_RES`].

/// DPVO's feature-map resolution divisor: its pixel quantities are in 1/4-res pixels.
pub const DPVO_RES: f64 = 4.0;

/// Parameters of [`super::Odometry`].
#[derive(Debug, Clone)]
pub struct VoConfig {
    /// Patches per frame (DPVO `PATCHES_PER_FRAME`, default.yaml: 96).
    pub patches_per_frame: usize,
    /// Frames a patch is connected to, forward and backward (DPVO `PATCH_LIFETIME`: 13).
    pub patch_lifetime: usize,
    /// Poses optimised by bundle adjustment (DPVO `OPTIMIZATION_WINDOW`: 10).
    pub optimization_window: usize,
    /// Edges whose patch comes from a keyframe older than this many keyframes are dropped
    /// (DPVO `REMOVAL_WINDOW`: 22).
    pub removal_window: usize,
    /// Keyframe removal threshold in full-resolution pixels: DPVO's `KEYFRAME_THRESH` (15, in
    /// 1/4-res pixels) × 4.
    pub keyframe_thresh_px: f64,
    /// DPVO `KEYFRAME_INDEX` (4): the candidate for removal is keyframe n − 4.
    pub keyframe_index: usize,
    /// Damping of the constant-velocity motion model (DPVO `MOTION_DAMPING`: 0.5).
    pub motion_damping: f64,
    /// Frames accepted before initialisation (DPVO: 8).
    pub init_frames: usize,
    /// Updates run at initialisation and at termination (DPVO: 12).
    pub init_updates: usize,
    /// Before initialisation, a frame whose median flow to the previous one is below this is
    /// dropped (DPVO: 2.0 1/4-res px → 8 full-res px).
    pub init_min_flow_px: f64,
    /// Gauss–Newton iterations per update (DPVO: 2).
    pub ba_iterations: usize,
    /// Lucas–Kanade patch radius in pixels at every pyramid level (7×7 patches).
    pub lk_radius: usize,
    /// Pyramid levels (level 0 = full resolution).
    pub pyramid_levels: usize,
    /// Forward–backward check: an edge is rejected when tracking back lands farther than this from
    /// the patch centre (full-res px).
    pub fb_max_px: f64,
    /// Photometric residual scale σ (grey levels) of the confidence 1 / (1 + (rms/σ)²).
    pub photometric_sigma: f64,
    /// Huber threshold on the reprojection residual (full-res px).
    pub huber_px: f64,
    /// Weight of the bundle adjustment's prior pulling patch inverse depths towards their median
    /// (px² per unit² of inverse depth; 0 = none, as DPVO). Not in DPVO: without it, on TUM
    /// fr1_rpy's rotation-dominated motion, patch depths collapse towards the inverse-depth clamp
    /// (depth 100-700x the truth for ~30 keyframes) and the trajectory's scale with them.
    /// Measured with `tools/bench-vo.sh` (median ATE of 5 seeds, before the rotation prior): 0 → 0.0566 m, 1 → 0.0502,
    /// 10 → 0.0493, 100 → 0.0566, 1000 → 0.0561.
    /// With the rotation prior (`tools/bench-vo.sh --depth-prior-weight W`): 1 → 0.0464, 10 → 0.0432,
    /// 100 → 0.0513.
    pub depth_prior_weight: f64,
    /// Correct each new frame's predicted rotation before its edges are measured
    /// ([`super::rotation_prior`]; not in DPVO).
    pub rotation_prior: bool,
    /// Proximity loop closure (DPV-SLAM's, [`super::proximity`]): patches of keyframes that left
    /// the removal window are measured in new frames that the odometry puts close to them, and a
    /// global bundle adjustment runs over every keyframe.
    pub proximity: ProximityConfig,
    /// Seed for patch selection and initial depths.
    pub seed: u64,
}

/// Parameters of the proximity loop closure, with DPV-SLAM's `config/default.yaml` values where
/// it has them (pixel quantities × [`DPVO_RES`]).
#[derive(Debug, Clone)]
pub struct ProximityConfig {
    /// On or off.
    pub enabled: bool,
    /// Frames tracked between two attempts. DPV-SLAM's `GLOBAL_OPT_FREQ` (15) counts keyframes
    /// of the graph instead; with this odometry, which removes about 6 of 7 frames on TUM
    /// fr1_rpy, that made 7 attempts and a median ATE of 0.0451 m over 5 seeds, against 48
    /// attempts and 0.0352 m for 15 frames (`loopd-client vo`, docs/bench/loop-closure-defaults.md).
    pub every: usize,
    /// An old keyframe i and a new frame j are paired when the mean flow of i's patches into j
    /// (DPVO's `flow_mag`, β = 0.5, by the odometry's poses and depths) is below this, full-res
    /// px. DPV-SLAM's `BACKEND_THRESH` is 64 1/4-res px (256 full-res); on TUM fr1_rpy
    /// (`loopd-client vo`, 5 seeds) 256 px gave a median ATE of 0.0352 m, 512 px 0.0299 m and
    /// 1024 px the same pairs as 512 (the visibility test and `max_pairs` bind first).
    pub max_flow_px: f64,
    /// ... and at least this fraction of i's patches reprojects in front of j and inside its image
    /// (DPV-SLAM: 0.75).
    pub min_visible: f64,
    /// Old keyframes farther back than this many keyframes are not paired, and their images and
    /// patch templates are released (DPV-SLAM `MAX_EDGE_AGE`: 1000).
    pub max_age: usize,
    /// Most pairs per attempt, lowest flow first, one per (i ± 1, j ± 1) neighbourhood
    /// (DPV-SLAM `reduce_edges`: 1000, NMS 1).
    pub max_pairs: usize,
    /// A pair is kept when at least this many of its patches are tracked (forward–backward check
    /// passed).
    pub min_tracked: usize,
    /// Gauss–Newton iterations of the global bundle adjustment.
    pub iterations: usize,
    /// Also track the new frame's patches into the old keyframe (DPV-SLAM: old into new only).
    pub both_ways: bool,
}

impl Default for ProximityConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            every: 15,
            max_flow_px: 128.0 * DPVO_RES,
            min_visible: 0.75,
            max_age: 1000,
            max_pairs: 1000,
            min_tracked: 12,
            iterations: 2,
            both_ways: false,
        }
    }
}

impl Default for VoConfig {
    fn default() -> Self {
        Self {
            patches_per_frame: 96,
            patch_lifetime: 13,
            optimization_window: 10,
            removal_window: 22,
            keyframe_thresh_px: 15.0 * DPVO_RES,
            keyframe_index: 4,
            motion_damping: 0.5,
            init_frames: 8,
            init_updates: 12,
            init_min_flow_px: 2.0 * DPVO_RES,
            ba_iterations: 2,
            lk_radius: 3,
            pyramid_levels: 4,
            fb_max_px: 1.0,
            photometric_sigma: 10.0,
            huber_px: 2.0,
            depth_prior_weight: 10.0,
            rotation_prior: true,
            proximity: ProximityConfig::default(),
            seed: 0,
        }
    }
}
