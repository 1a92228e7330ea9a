//! The patch graph and the tracking loop (DPVO's `dpvo.py` with a classical correspondence step).
//!
//! Keyframes live in a growing list (graph index = position); poses are `camera_from_world`.
//! Each new frame: predict its pose (damped constant velocity), select M patches with one inverse
//! depth each, add edges (forward: patches of keyframes [n−13, n−1) → new frame; backward: new
//! patches → keyframes [n−13, n−1)), measure each edge by Lucas–Kanade with a forward–backward
//! check, run one update (two Gauss–Newton iterations over the last 10 poses and all depths), then
//! DPVO's keyframe removal and removal-window pruning. Before initialisation (8 accepted
//! frames) frames with a median flow under 8 px are dropped; at 8 frames, 12 updates run.

use loopd_geometry::{Pinhole, SE3};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::ba::{self, BaEdge, BaOptions, BaPatch};
use super::config::VoConfig;
use super::image::{ImageF32, Pyramid};
use super::lk::{Template, inverse2};
use super::motion;
use super::patches;
use super::projection::{project, ray, transform};
use super::rotation_prior;

/// A patch is reprojected into another frame (as a starting point for Lucas–Kanade) only when
/// it lands at least this far in front of that camera (odometry units).
const MIN_REPROJECTED_Z: f64 = 0.2;

/// A patch of a keyframe: centre pixel (prepared image, full-res px) and inverse depth.
#[derive(Debug, Clone)]
pub(crate) struct Patch {
    pub uv: [f32; 2],
    pub ray: Vector3<f64>,
    pub inv_depth: f64,
    pub template: Option<Template>,
}

#[derive(Debug, Clone)]
pub(crate) struct Keyframe {
    /// Caller's frame id (index in the input sequence).
    pub frame_id: usize,
    pub timestamp_s: f64,
    pub camera_from_world: SE3,
    pub pyramid: Option<Pyramid>,
    /// The prepared image, kept (as 8-bit grey) after `pyramid` is released while the proximity
    /// loop closure may still pair this keyframe.
    pub archive: Option<super::proximity::Archive>,
    pub patches: Vec<Patch>,
    pub exported: bool,
}

/// A measured edge: patch `patch` of keyframe `source` seen in keyframe `target` at `uv`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Edge {
    pub source: usize,
    pub patch: usize,
    pub target: usize,
    pub uv: [f64; 2],
    pub weight: f64,
}

/// A frame removed from the graph (dropped at init or removed as a keyframe): its pose is
/// `ref_from_world`'s relative motion `frame_from_ref` applied to its reference frame's pose.
///
/// A removed keyframe also keeps its motion relative to the keyframe that followed it
/// (`next`, unlike DPVO, which keeps the previous one only): the bundle adjustment goes on moving
/// both neighbours after the removal, and a pose chained from one side alone jumps where the
/// next keyframe starts. [`Odometry::trajectory`] blends the two chained poses by time.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Delta {
    pub ref_frame_id: usize,
    pub frame_from_ref: SE3,
    /// The following keyframe's frame id, this frame's motion relative to it, and the blend
    /// weight α = (t − t_ref)/(t_next − t_ref) of the pose chained from it.
    pub next: Option<(usize, SE3, f64)>,
}

/// A keyframe that left the optimisation window (its pose no longer changes by odometry).
#[derive(Debug, Clone)]
pub struct StableKeyframe {
    /// Index of the frame in the input sequence.
    pub frame_id: usize,
    pub timestamp_s: f64,
    pub world_from_camera: SE3,
    /// Patch centres in the *prepared* (undistorted, cropped) image, full-res px, with their
    /// inverse depths (1/m in the odometry's arbitrary scale).
    pub patches_uvd: Vec<[f64; 3]>,
}

/// What happened to a frame passed to [`Odometry::track`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameOutcome {
    /// Added as a keyframe (possibly removed later).
    Keyframe,
    /// Dropped before initialisation (too little motion).
    Dropped,
}

/// DPVO-style monocular odometry state.
pub struct Odometry {
    pub(crate) cfg: VoConfig,
    pub(crate) k: Pinhole,
    pub(crate) width: usize,
    pub(crate) height: usize,
    pub(crate) kfs: Vec<Keyframe>,
    pub(crate) edges: Vec<Edge>,
    /// Edges out of the local window (pruned by the removal window) and proximity loop edges:
    /// kept for the global bundle adjustment (DPV-SLAM's inactive factors); empty when the
    /// proximity loop closure is off.
    pub(crate) inactive: Vec<Edge>,
    /// Frames tracked since the last proximity attempt.
    pub(crate) since_proximity: usize,
    /// What the proximity loop closure did so far.
    pub(crate) proximity_stats: super::proximity::ProximityStats,
    pub(crate) deltas: std::collections::HashMap<usize, Delta>,
    pub(crate) initialized: bool,
    pub(crate) stable: Vec<StableKeyframe>,
    /// Graph index below which keyframes have no edges any more (BA never touches them).
    pub(crate) first_active: usize,
    rng: ChaCha8Rng,
}

impl Odometry {
    pub fn new(cfg: VoConfig, k: Pinhole, width: usize, height: usize) -> Self {
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        Self {
            cfg,
            k,
            width,
            height,
            kfs: Vec::new(),
            edges: Vec::new(),
            inactive: Vec::new(),
            since_proximity: 0,
            proximity_stats: Default::default(),
            deltas: Default::default(),
            initialized: false,
            stable: Vec::new(),
            first_active: 0,
            rng,
        }
    }

    pub fn is_initialized(&self) -> bool {
        self.initialized
    }

    /// Number of keyframes currently in the graph.
    pub fn n_keyframes(&self) -> usize {
        self.kfs.len()
    }

    /// Number of active edges.
    pub fn n_edges(&self) -> usize {
        self.edges.len()
    }

    /// `(frame id, world_from_camera)` of every keyframe of the graph, in order.
    pub fn keyframe_poses(&self) -> impl Iterator<Item = (usize, SE3)> + '_ {
        self.kfs
            .iter()
            .map(|k| (k.frame_id, k.camera_from_world.inverse()))
    }

    /// Keyframes that left the optimisation window since the last call.
    pub fn take_stable_keyframes(&mut self) -> Vec<StableKeyframe> {
        std::mem::take(&mut self.stable)
    }

    /// Process one prepared (undistorted, cropped) frame.
    pub fn track(
        &mut self,
        frame_id: usize,
        timestamp_s: f64,
        image: ImageF32,
        valid: &[bool],
    ) -> FrameOutcome {
        let pyr = Pyramid::build(image, self.cfg.pyramid_levels);
        if let Some(last) = self.kfs.last()
            && !self.initialized
            && self.motion_probe(&pyr) < self.cfg.init_min_flow_px
        {
            self.deltas.insert(
                frame_id,
                Delta {
                    ref_frame_id: last.frame_id,
                    frame_from_ref: SE3::identity(),
                    next: None,
                },
            );
            return FrameOutcome::Dropped;
        }
        let n = self.kfs.len();
        let pose = match n {
            0 => SE3::identity(),
            1 => self.kfs[0].camera_from_world,
            _ => {
                let (a, b) = (&self.kfs[n - 1], &self.kfs[n - 2]);
                motion::predict(
                    &a.camera_from_world,
                    a.timestamp_s,
                    &b.camera_from_world,
                    b.timestamp_s,
                    timestamp_s,
                    self.cfg.motion_damping,
                )
            }
        };
        let pose = if self.initialized && self.cfg.rotation_prior {
            self.rotation_prior(pose, &pyr)
        } else {
            pose
        };
        let centres = patches::select(
            &pyr.levels[1.min(pyr.levels.len() - 1)],
            valid,
            self.width,
            self.cfg.patches_per_frame,
            &mut self.rng,
        );
        let depth0 = self.initial_depth();
        let patches = centres
            .into_iter()
            .map(|uv| Patch {
                uv,
                ray: ray(&self.k, uv[0] as f64, uv[1] as f64),
                inv_depth: depth0.unwrap_or_else(|| self.rng.random_range(0.1..1.0)),
                template: Some(Template::new(&pyr, uv, self.cfg.lk_radius)),
            })
            .collect();
        self.kfs.push(Keyframe {
            frame_id,
            timestamp_s,
            camera_from_world: pose,
            pyramid: Some(pyr),
            archive: None,
            patches,
            exported: false,
        });
        self.add_edges();
        let n = self.kfs.len();
        if !self.initialized && n >= self.cfg.init_frames {
            for _ in 0..self.cfg.init_updates {
                self.update();
            }
            self.initialized = true;
        } else if self.initialized {
            self.update();
            self.keyframe_removal();
            self.since_proximity += 1;
            if self.cfg.proximity.enabled && self.since_proximity >= self.cfg.proximity.every {
                self.since_proximity = 0;
                self.proximity_loop_closure();
            }
        }
        self.release_old();
        FrameOutcome::Keyframe
    }

    /// Median flow (full-res px) of the last keyframe's patches tracked into `pyr` from their own
    /// position (DPVO's `motion_probe`).
    fn motion_probe(&self, pyr: &Pyramid) -> f64 {
        let Some(last) = self.kfs.last() else {
            return 0.0;
        };
        let mut flows: Vec<f64> = last
            .patches
            .iter()
            .filter_map(|p| {
                let t = p.template.as_ref()?.track(
                    pyr,
                    p.uv,
                    [1.0, 0.0, 0.0, 1.0],
                    self.cfg.pyramid_levels - 1,
                )?;
                Some((((t.pos[0] - p.uv[0]).powi(2) + (t.pos[1] - p.uv[1]).powi(2)) as f64).sqrt())
            })
            .collect();
        if flows.is_empty() {
            return f64::INFINITY;
        }
        let mid = flows.len() / 2;
        *flows.select_nth_unstable_by(mid, f64::total_cmp).1
    }

    /// The predicted pose corrected by [`rotation_prior`]'s rotation: the last keyframe's patches
    /// are tracked into `pyr` from their predicted pixels, from the coarsest pyramid level down.
    /// The prediction is kept when fewer than 12 tracks (or under a third of those tracked) agree.
    fn rotation_prior(&self, pose: SE3, pyr: &Pyramid) -> SE3 {
        let Some(last) = self.kfs.last() else {
            return pose;
        };
        let t_from_s = pose * last.camera_from_world.inverse();
        let (mut predicted, mut measured) = (Vec::new(), Vec::new());
        for p in &last.patches {
            let Some(template) = p.template.as_ref() else {
                continue;
            };
            let pz = transform(&t_from_s, &p.ray, p.inv_depth);
            if pz.z <= MIN_REPROJECTED_Z {
                continue;
            }
            let c = project(&self.k, &pz);
            let a = self.local_affine(&t_from_s, p, &c);
            let Some(t) = template.track(
                pyr,
                [c.x as f32, c.y as f32],
                a,
                self.cfg.pyramid_levels - 1,
            ) else {
                continue;
            };
            predicted.push(ray(&self.k, c.x, c.y).normalize());
            measured.push(ray(&self.k, t.pos[0] as f64, t.pos[1] as f64).normalize());
        }
        let floor = 2.0 / self.k.fx.max(self.k.fy);
        match rotation_prior::fit_rotation(&predicted, &measured, floor, 3, 12) {
            Some(fit) if 3 * fit.inliers >= predicted.len() => {
                let r = SE3::from_rotation_matrix(&fit.rotation, Vector3::zeros());
                tracing::trace!(
                    inliers = fit.inliers,
                    tracked = predicted.len(),
                    angle_deg = SE3::log(&r).fixed_rows::<3>(3).norm().to_degrees(),
                    "rotation prior"
                );
                r * pose
            }
            _ => pose,
        }
    }

    /// DPVO: after initialisation, the median inverse depth of the last 3 keyframes' patches.
    fn initial_depth(&self) -> Option<f64> {
        if !self.initialized {
            return None;
        }
        let n = self.kfs.len();
        let mut d: Vec<f64> = self.kfs[n.saturating_sub(3)..]
            .iter()
            .flat_map(|k| k.patches.iter().map(|p| p.inv_depth))
            .collect();
        if d.is_empty() {
            return None;
        }
        let mid = d.len() / 2;
        Some(*d.select_nth_unstable_by(mid, f64::total_cmp).1)
    }

    /// Affine map (row-major 2×2) of source pixel offsets to target pixel offsets at a patch,
    /// by finite differences of the reprojection; identity before initialisation.
    fn local_affine(&self, t_from_s: &SE3, p: &Patch, centre: &nalgebra::Vector2<f64>) -> [f32; 4] {
        if !self.initialized {
            return [1.0, 0.0, 0.0, 1.0];
        }
        let (u, v) = (p.uv[0] as f64, p.uv[1] as f64);
        let px = project(
            &self.k,
            &transform(t_from_s, &ray(&self.k, u + 1.0, v), p.inv_depth),
        ) - centre;
        let py = project(
            &self.k,
            &transform(t_from_s, &ray(&self.k, u, v + 1.0), p.inv_depth),
        ) - centre;
        let a = [px.x as f32, py.x as f32, px.y as f32, py.y as f32];
        let det = a[0] * a[3] - a[1] * a[2];
        if det.is_finite() && det > 0.25 && det < 4.0 {
            a
        } else {
            [1.0, 0.0, 0.0, 1.0]
        }
    }

    /// Measure patch `j` of keyframe `s` in keyframe `t`, starting from `guess` (or from the
    /// reprojection once initialised).
    fn measure(&self, s: usize, j: usize, t: usize, guess: Option<[f32; 2]>) -> Option<Edge> {
        let source_pyr = self.kfs[s].pyramid.as_ref()?;
        let target_pyr = self.kfs[t].pyramid.as_ref()?;
        self.measure_with([source_pyr, target_pyr], s, j, t, guess, 2)
    }

    /// [`Self::measure`] with the source and target keyframes' pyramids given (either may have
    /// been rebuilt from its archive) and the pyramid level Lucas–Kanade starts from once
    /// initialised.
    pub(crate) fn measure_with(
        &self,
        [source_pyr, target_pyr]: [&Pyramid; 2],
        s: usize,
        j: usize,
        t: usize,
        guess: Option<[f32; 2]>,
        start_level: usize,
    ) -> Option<Edge> {
        let (src, tgt) = (&self.kfs[s], &self.kfs[t]);
        let p = &src.patches[j];
        let template = p.template.as_ref()?;
        let t_from_s = tgt.camera_from_world * src.camera_from_world.inverse();
        let pz = transform(&t_from_s, &p.ray, p.inv_depth);
        let (init, a, level) = if self.initialized && pz.z > MIN_REPROJECTED_Z {
            let c = project(&self.k, &pz);
            (
                [c.x as f32, c.y as f32],
                self.local_affine(&t_from_s, p, &c),
                start_level.min(self.cfg.pyramid_levels - 1),
            )
        } else {
            (
                guess.unwrap_or(p.uv),
                [1.0, 0.0, 0.0, 1.0],
                self.cfg.pyramid_levels - 1,
            )
        };
        let fwd = template.track(target_pyr, init, a, level)?;
        // Forward–backward: track the target's patch back, starting from the mirrored guess.
        let a_inv = inverse2(a)?;
        let corr = [fwd.pos[0] - init[0], fwd.pos[1] - init[1]];
        // The mirrored start is as far from the answer as the forward start was: small
        // corrections need only the fine levels 0–1.
        let back_level = if corr[0].abs().max(corr[1].abs()) < 5.0 {
            1
        } else {
            level
        };
        let back_template =
            Template::with_levels(target_pyr, fwd.pos, self.cfg.lk_radius, back_level + 1);
        let back_init = [
            p.uv[0] - (a_inv[0] * corr[0] + a_inv[1] * corr[1]),
            p.uv[1] - (a_inv[2] * corr[0] + a_inv[3] * corr[1]),
        ];
        let back = back_template.track(source_pyr, back_init, a_inv, back_level)?;
        let fb = ((back.pos[0] - p.uv[0]).powi(2) + (back.pos[1] - p.uv[1]).powi(2)).sqrt() as f64;
        if fb > self.cfg.fb_max_px {
            return None;
        }
        let rms = fwd.rms as f64 / self.cfg.photometric_sigma;
        Some(Edge {
            source: s,
            patch: j,
            target: t,
            uv: [fwd.pos[0] as f64, fwd.pos[1] as f64],
            weight: 1.0 / (1.0 + rms * rms),
        })
    }

    /// DPVO `__edges_forw` and `__edges_back` (self-edges, which carry no information, skipped).
    fn add_edges(&mut self) {
        let n = self.kfs.len();
        let new = n - 1;
        let lo = n.saturating_sub(self.cfg.patch_lifetime);
        let mut added = Vec::new();
        for s in lo..new {
            for j in 0..self.kfs[s].patches.len() {
                let guess = self
                    .edges
                    .iter()
                    .rev()
                    .find(|e| e.source == s && e.patch == j && e.target + 1 == new)
                    .map(|e| [e.uv[0] as f32, e.uv[1] as f32]);
                added.extend(self.measure(s, j, new, guess));
            }
        }
        for j in 0..self.kfs[new].patches.len() {
            let mut guess = None;
            for t in (lo..new).rev() {
                let e = self.measure(new, j, t, guess);
                guess = e.map(|e| [e.uv[0] as f32, e.uv[1] as f32]);
                added.extend(e);
            }
        }
        self.edges.extend(added);
    }

    /// One DPVO update: two Gauss–Newton iterations of [`ba::solve`].
    pub(crate) fn update(&mut self) {
        let n = self.kfs.len();
        if n < 2 || self.edges.is_empty() {
            return;
        }
        let lo = self.first_active.min(n - 1);
        let t0 = if self.initialized {
            n.saturating_sub(self.cfg.optimization_window)
        } else {
            1
        }
        .max(1)
        .max(lo + 1);
        self.edges.sort_by_key(|e| (e.source, e.patch, e.target));
        let edges = self.ba_edges(
            lo,
            self.edges
                .iter()
                .filter(|e| e.source >= lo && e.target >= lo),
        );
        let stats = self.adjust(lo, t0, &edges, self.cfg.ba_iterations);
        tracing::trace!(
            n,
            edges = edges.len(),
            before = stats.cost_before,
            after = stats.cost_after,
            "update"
        );
    }

    /// `edges` (between keyframes `lo..`, sorted by source and patch) as the solver's edges of
    /// [`Self::adjust`] over `lo..`.
    pub(crate) fn ba_edges<'a>(
        &self,
        lo: usize,
        edges: impl Iterator<Item = &'a Edge>,
    ) -> Vec<BaEdge> {
        let m = self.cfg.patches_per_frame;
        edges
            .filter(|e| e.patch < m)
            .map(|e| BaEdge {
                patch: (e.source - lo) * m + e.patch,
                target: e.target - lo,
                uv: e.uv,
                weight: e.weight,
            })
            .collect()
    }

    /// [`ba::solve`] over keyframes `lo..` (poses below `t0` fixed, `t0 > lo`) and their patch
    /// depths, with `bedges` ([`Self::ba_edges`]), and the result written back.
    pub(crate) fn adjust(
        &mut self,
        lo: usize,
        t0: usize,
        bedges: &[BaEdge],
        iterations: usize,
    ) -> ba::BaStats {
        let n = self.kfs.len();
        let m = self.cfg.patches_per_frame;
        let mut poses: Vec<SE3> = self.kfs[lo..].iter().map(|k| k.camera_from_world).collect();
        let mut bpatches = vec![
            BaPatch {
                source: 0,
                ray: Vector3::z()
            };
            (n - lo) * m
        ];
        let mut depths = vec![1.0; (n - lo) * m];
        for (i, kf) in self.kfs[lo..].iter().enumerate() {
            for (j, p) in kf.patches.iter().enumerate().take(m) {
                bpatches[i * m + j] = BaPatch {
                    source: i,
                    ray: p.ray,
                };
                depths[i * m + j] = p.inv_depth;
            }
        }
        let opts = BaOptions {
            iterations,
            huber_px: self.cfg.huber_px,
            width: self.width as f64,
            height: self.height as f64,
            depth_prior: self.cfg.depth_prior_weight,
        };
        let stats = ba::solve(
            &self.k,
            &opts,
            &mut poses,
            t0 - lo,
            &bpatches,
            &mut depths,
            bedges,
        );
        for (i, kf) in self.kfs[lo..].iter_mut().enumerate() {
            kf.camera_from_world = poses[i];
            for (j, p) in kf.patches.iter_mut().enumerate().take(m) {
                p.inv_depth = depths[i * m + j];
            }
        }
        stats
    }

    /// DPVO `motionmag(i, j)`: mean over patches of i of 0.5·|full flow| + 0.5·|translation-only
    /// flow| into j (full-res px).
    pub(crate) fn motion_magnitude(&self, i: usize, j: usize) -> f64 {
        let mut sum = 0.0;
        let mut cnt = 0usize;
        for (f, _) in self.patch_flows(i, j) {
            if f.is_finite() {
                sum += f;
                cnt += 1;
            }
        }
        if cnt == 0 {
            f64::INFINITY
        } else {
            sum / cnt as f64
        }
    }

    /// Per patch of keyframe i: DPVO's flow into keyframe j, 0.5·|full flow| + 0.5·|translation-only
    /// flow| (full-res px), and the patch's depth z in j.
    pub(crate) fn patch_flows(&self, i: usize, j: usize) -> impl Iterator<Item = (f64, f64)> + '_ {
        let (a, b) = (&self.kfs[i], &self.kfs[j]);
        let j_from_i = b.camera_from_world * a.camera_from_world.inverse();
        let t_only = SE3::from_parts(nalgebra::UnitQuaternion::identity(), j_from_i.translation);
        a.patches.iter().map(move |p| {
            let c0 = nalgebra::Vector2::new(p.uv[0] as f64, p.uv[1] as f64);
            let x = transform(&j_from_i, &p.ray, p.inv_depth);
            let c1 = project(&self.k, &x);
            let c2 = project(&self.k, &transform(&t_only, &p.ray, p.inv_depth));
            (0.5 * (c1 - c0).norm() + 0.5 * (c2 - c0).norm(), x.z)
        })
    }

    /// DPVO `keyframe()`: with i = n−5, j = n−3, remove keyframe k = n−4 when the mean
    /// motion between i and j is below the threshold; then drop edges from patches older than
    /// the removal window, and publish keyframes that left the optimisation window.
    pub(crate) fn keyframe_removal(&mut self) {
        let n = self.kfs.len();
        let ki = self.cfg.keyframe_index;
        if n > ki + 1 {
            let (i, j, k) = (n - ki - 1, n - ki + 1, n - ki);
            let m = 0.5 * (self.motion_magnitude(i, j) + self.motion_magnitude(j, i));
            if m < self.cfg.keyframe_thresh_px && k > 0 && !self.kfs[k].exported {
                self.remove_keyframe(k);
            }
        }
        let n = self.kfs.len();
        let cutoff = n.saturating_sub(self.cfg.removal_window);
        if self.cfg.proximity.enabled {
            self.inactive
                .extend(self.edges.iter().filter(|e| e.source < cutoff).copied());
        }
        self.edges.retain(|e| e.source >= cutoff);
        self.first_active = self
            .edges
            .iter()
            .map(|e| e.source.min(e.target))
            .min()
            .unwrap_or(n.saturating_sub(1));
        self.publish_stable(n.saturating_sub(self.cfg.optimization_window));
    }

    /// Remove keyframe k, keeping its pose relative to keyframes k − 1 and k + 1.
    pub(crate) fn remove_keyframe(&mut self, k: usize) {
        let prev = &self.kfs[k - 1];
        let cur = &self.kfs[k];
        let next = self.kfs.get(k + 1).map(|nx| {
            let span = nx.timestamp_s - prev.timestamp_s;
            let alpha = if span > 0.0 {
                ((cur.timestamp_s - prev.timestamp_s) / span).clamp(0.0, 1.0)
            } else {
                0.5
            };
            (
                nx.frame_id,
                cur.camera_from_world * nx.camera_from_world.inverse(),
                alpha,
            )
        });
        self.deltas.insert(
            cur.frame_id,
            Delta {
                ref_frame_id: prev.frame_id,
                frame_from_ref: cur.camera_from_world * prev.camera_from_world.inverse(),
                next,
            },
        );
        for edges in [&mut self.edges, &mut self.inactive] {
            edges.retain(|e| e.source != k && e.target != k);
            for e in edges.iter_mut() {
                if e.source > k {
                    e.source -= 1;
                }
                if e.target > k {
                    e.target -= 1;
                }
            }
        }
        self.kfs.remove(k);
        self.first_active = self.first_active.min(self.kfs.len().saturating_sub(1));
    }

    /// Move keyframes with graph index < `below` into the stable queue (once).
    fn publish_stable(&mut self, below: usize) {
        let below = below.min(self.kfs.len());
        for kf in self.kfs[..below].iter_mut().filter(|k| !k.exported) {
            kf.exported = true;
            self.stable.push(StableKeyframe {
                frame_id: kf.frame_id,
                timestamp_s: kf.timestamp_s,
                world_from_camera: kf.camera_from_world.inverse(),
                patches_uvd: kf
                    .patches
                    .iter()
                    .map(|p| [p.uv[0] as f64, p.uv[1] as f64, p.inv_depth])
                    .collect(),
            });
        }
    }

    /// Free images and templates no new edge can use: older than the patch lifetime, or, with
    /// the proximity loop closure, older than its `max_age` (until then the image is kept as
    /// 8-bit grey and the templates stay).
    fn release_old(&mut self) {
        let n = self.kfs.len();
        let keep_from = n.saturating_sub(self.cfg.patch_lifetime + 1);
        let proximity = &self.cfg.proximity;
        let archive_from = if proximity.enabled {
            n.saturating_sub(proximity.max_age + self.cfg.removal_window)
        } else {
            keep_from
        };
        for (i, kf) in self.kfs[..keep_from].iter_mut().enumerate() {
            if let Some(pyr) = kf.pyramid.take()
                && i >= archive_from
            {
                kf.archive = Some(super::proximity::Archive::from_image(&pyr.levels[0]));
            }
            if i < archive_from {
                kf.archive = None;
                for p in &mut kf.patches {
                    p.template = None;
                }
            }
        }
    }

    /// DPVO `terminate`: 12 more updates, a last proximity attempt (DPV-SLAM), then every
    /// keyframe is published.
    pub fn finish(&mut self) {
        if self.initialized {
            for _ in 0..self.cfg.init_updates {
                self.update();
            }
            if self.cfg.proximity.enabled {
                self.since_proximity = 0;
                self.proximity_loop_closure();
            }
        }
        let n = self.kfs.len();
        self.publish_stable(n);
    }

    /// `world_from_camera` of every frame seen so far, by frame id: keyframes directly, removed
    /// frames through their relative motions. A removed keyframe's pose is
    /// `A·Exp(α·Log(A⁻¹·B))` (as `camera_from_world`) of the poses A chained from its previous and
    /// B from its following keyframe, α its time between them; with one side only, that side's.
    /// Frames whose chain ends nowhere are left out.
    pub fn trajectory(&self) -> std::collections::BTreeMap<usize, SE3> {
        let mut cw: std::collections::HashMap<usize, SE3> = self
            .kfs
            .iter()
            .map(|k| (k.frame_id, k.camera_from_world))
            .collect();
        let mut ids: Vec<usize> = self.deltas.keys().copied().collect();
        ids.sort_unstable();
        for id in ids {
            self.resolve(id, &mut cw, 0);
        }
        cw.into_iter().map(|(id, p)| (id, p.inverse())).collect()
    }

    /// `camera_from_world` of frame `id`, memoised in `cw`. A delta only refers to frames that
    /// were keyframes when it was made, so they were removed later, if at all: the recursion
    /// follows strictly later removals and ends (`depth` guards against a corrupt state).
    fn resolve(
        &self,
        id: usize,
        cw: &mut std::collections::HashMap<usize, SE3>,
        depth: usize,
    ) -> Option<SE3> {
        if let Some(p) = cw.get(&id) {
            return Some(*p);
        }
        let d = *self.deltas.get(&id)?;
        if depth > self.deltas.len() {
            return None;
        }
        let a = self
            .resolve(d.ref_frame_id, cw, depth + 1)
            .map(|r| d.frame_from_ref * r);
        let b = d.next.and_then(|(nid, frame_from_next, alpha)| {
            self.resolve(nid, cw, depth + 1)
                .map(|r| (frame_from_next * r, alpha))
        });
        let pose = match (a, b) {
            (Some(a), Some((b, alpha))) => a * SE3::exp(&((a.inverse() * b).log() * alpha)),
            (Some(a), None) => a,
            (None, Some((b, _))) => b,
            (None, None) => return None,
        };
        cw.insert(id, pose);
        Some(pose)
    }
}
