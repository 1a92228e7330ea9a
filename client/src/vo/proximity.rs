//! Proximity loop closure: DPV-SLAM's mechanism (Lipson, Teed, Deng 2024, §3.2;
//! `princeton-vl/DPVO` `dpvo/patchgraph.py` `edges_loop` and `dpvo.py`'s global optimisation).
//!
//! When the camera comes back to where it was, by the odometry's own poses and depths, the patches
//! of the old keyframes are measured in the new frames and one bundle adjustment runs over every
//! keyframe, with every edge measured so far. That repairs drift and scale inside the odometry,
//! before any image retrieval.
//!
//! Every [`ProximityConfig::every`] frames, with n keyframes in the graph and l = n − removal
//! window (the newest keyframe whose patches are out of the local window):
//!
//! 1. **Pairs.** For each old keyframe i ∈ [l − max_age, l) and new frame j ∈ [n − every,
//!    n − keyframe_index), DPVO's flow magnitude of i's patches in j by the current poses and
//!    depths, f(i, j) = mean over patches k of 0.5·|π(T_j T_i⁻¹ X_k) − x_k| + 0.5·|π(t_ji + X_k) −
//!    x_k| (full-res px), over the patches in front of j (z > 0.2), when at least `min_visible`
//!    of them are. Pairs with f < `max_flow_px` are taken lowest flow first, one per (i ± 1,
//!    j ± 1) neighbourhood, at most `max_pairs`.
//! 2. **Edges.** Every patch of i is tracked into j by Lucas–Kanade from its reprojection, from
//!    the coarsest pyramid level, with the forward–backward check against i's image (kept as
//!    8-bit grey while it can be paired); with `both_ways` (not in DPV-SLAM), j's patches are
//!    tracked into i as well. A pair with fewer than `min_tracked` tracked patches is dropped.
//! 3. **Global bundle adjustment.** [`super::ba::solve`] over all keyframe poses (the first one
//!    fixed) and all patch depths, with the edges of the local window, every edge that left it
//!    (DPV-SLAM's inactive factors) and the new loop edges, which stay for later adjustments.
//!
//! Unlike DPV-SLAM, whose learned update re-weights every edge at each iteration, the loop edges
//! here keep the photometric weight of their Lucas–Kanade track; the Huber kernel of the solver
//! bounds what a wrong track can do.

use std::collections::HashMap;
use std::time::Instant;

use super::image::{ImageF32, Pyramid};
use super::odometry::{Edge, Odometry};

/// A keyframe's prepared image as 8-bit grey (a quarter of the f32 image's memory), rebuilt into a
/// pyramid when the keyframe is paired.
#[derive(Debug, Clone)]
pub struct Archive {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

impl Archive {
    /// Rounds `img` (grey levels 0–255) to 8 bits.
    pub fn from_image(img: &ImageF32) -> Self {
        Self {
            width: img.width,
            height: img.height,
            data: img
                .data
                .iter()
                .map(|v| v.round().clamp(0.0, 255.0) as u8)
                .collect(),
        }
    }

    /// The pyramid of the archived image.
    pub fn pyramid(&self, levels: usize) -> Pyramid {
        Pyramid::build(
            ImageF32 {
                width: self.width,
                height: self.height,
                data: self.data.iter().map(|&v| v as f32).collect(),
            },
            levels,
        )
    }
}

/// What the proximity loop closure did over a run.
#[derive(Debug, Clone, Copy, Default)]
pub struct ProximityStats {
    /// Attempts (one every `every` keyframes after initialisation).
    pub attempts: usize,
    /// (old, new) keyframe pairs kept, summed over attempts.
    pub pairs: usize,
    /// Loop edges added.
    pub edges: usize,
    /// Global bundle adjustments run.
    pub global_adjustments: usize,
    /// Wall time of the attempts (pairing, tracking and adjustment), seconds.
    pub seconds: f64,
}

impl Odometry {
    /// What the proximity loop closure did so far.
    pub fn proximity_stats(&self) -> ProximityStats {
        self.proximity_stats
    }

    /// DPVO's `flow_mag` (β = 0.5) of keyframe i's patches in keyframe j, full-res px; `None`
    /// when fewer than `min_visible` of them lie in front of j.
    pub(crate) fn proximity_flow(&self, i: usize, j: usize) -> Option<f64> {
        let (mut sum, mut visible) = (0.0, 0usize);
        for (f, z) in self.patch_flows(i, j) {
            if z > 0.2 && f.is_finite() {
                sum += f;
                visible += 1;
            }
        }
        let need =
            (self.cfg.proximity.min_visible * self.kfs[i].patches.len() as f64).ceil() as usize;
        (visible > 0 && visible >= need).then(|| sum / visible as f64)
    }

    /// The (old, new) pairs of step 1 of the module docs, lowest flow first.
    pub(crate) fn proximity_pairs(&self) -> Vec<(usize, usize)> {
        let cfg = &self.cfg.proximity;
        let n = self.kfs.len();
        let l = n.saturating_sub(self.cfg.removal_window);
        let new_lo = n.saturating_sub(cfg.every).max(l);
        let new_hi = n.saturating_sub(self.cfg.keyframe_index);
        let mut cands = Vec::new();
        for j in new_lo..new_hi {
            if self.kfs[j].pyramid.is_none() {
                continue;
            }
            for i in l.saturating_sub(cfg.max_age)..l {
                let old = &self.kfs[i];
                if old.archive.is_none() && old.pyramid.is_none() {
                    continue;
                }
                if let Some(f) = self.proximity_flow(i, j)
                    && f < cfg.max_flow_px
                {
                    cands.push((f, i, j));
                }
            }
        }
        cands.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut taken: Vec<(usize, usize)> = Vec::new();
        for (_, i, j) in cands {
            if taken.len() >= cfg.max_pairs {
                break;
            }
            if !taken
                .iter()
                .any(|&(ti, tj)| ti.abs_diff(i) <= 1 && tj.abs_diff(j) <= 1)
            {
                taken.push((i, j));
            }
        }
        taken
    }

    /// One attempt (module docs): pair, track, and run the global adjustment when edges were
    /// added.
    pub(crate) fn proximity_loop_closure(&mut self) {
        let start = Instant::now();
        self.proximity_stats.attempts += 1;
        let pairs = self.proximity_pairs();
        let top = self.cfg.pyramid_levels - 1;
        let mut pyramids: HashMap<usize, Pyramid> = HashMap::new();
        let mut added: Vec<Edge> = Vec::new();
        let mut kept = 0;
        for &(i, j) in &pairs {
            if self.kfs[i].pyramid.is_none() && !pyramids.contains_key(&i) {
                let Some(archive) = self.kfs[i].archive.as_ref() else {
                    continue;
                };
                pyramids.insert(i, archive.pyramid(self.cfg.pyramid_levels));
            }
            let Some(old) = self.kfs[i].pyramid.as_ref().or(pyramids.get(&i)) else {
                continue;
            };
            let Some(new) = self.kfs[j].pyramid.as_ref() else {
                continue;
            };
            // Old patches in the new frame (DPV-SLAM), and new patches in the old frame.
            let back = if self.cfg.proximity.both_ways {
                self.kfs[j].patches.len()
            } else {
                0
            };
            let edges: Vec<Edge> = (0..self.kfs[i].patches.len())
                .filter_map(|k| self.measure_with([old, new], i, k, j, None, top))
                .chain((0..back).filter_map(|k| self.measure_with([new, old], j, k, i, None, top)))
                .collect();
            if edges.len() >= self.cfg.proximity.min_tracked {
                kept += 1;
                added.extend(edges);
            }
        }
        tracing::debug!(
            keyframes = self.kfs.len(),
            candidates = pairs.len(),
            pairs = kept,
            edges = added.len(),
            "proximity loop closure"
        );
        if !added.is_empty() {
            self.proximity_stats.pairs += kept;
            self.proximity_stats.edges += added.len();
            self.inactive.extend(added);
            self.global_adjustment();
            self.proximity_stats.global_adjustments += 1;
        }
        self.proximity_stats.seconds += start.elapsed().as_secs_f64();
    }

    /// Bundle adjustment over every keyframe (the first fixed) and every patch depth, with the
    /// active and the inactive edges.
    pub(crate) fn global_adjustment(&mut self) {
        let n = self.kfs.len();
        if n < 2 {
            return;
        }
        let mut edges: Vec<&Edge> = self.inactive.iter().chain(&self.edges).collect();
        edges.sort_by_key(|e| (e.source, e.patch, e.target));
        let edges = self.ba_edges(0, edges.into_iter());
        let stats = self.adjust(0, 1, &edges, self.cfg.proximity.iterations);
        tracing::debug!(
            keyframes = n,
            edges = edges.len(),
            before = stats.cost_before,
            after = stats.cost_after,
            "global bundle adjustment"
        );
    }
}
