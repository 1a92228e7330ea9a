//! Pyramidal inverse-compositional Lucas–Kanade for one patch, with a geometric affine prior.
//!
//! The template is a (2R+1)² patch of the source frame around its centre `c_s`, sampled at every
//! pyramid level. The warp into the target is `W(o; c) = c + A·o` for template offsets `o`
//! (level pixels), where the 2×2 `A` is the local affine map of the source→target reprojection
//! (predicted from the current poses and depth and kept fixed), and the centre `c` is refined.
//! Inverse compositional step (Baker & Matthews 2004, §3.2): with the template gradient ∇T and
//! the fixed Gauss–Newton matrix H = Σ ∇T ∇Tᵀ, each iteration computes
//! Δ = H⁻¹ Σ ∇T(o)·(I(W(o; c)) − T(o)) and updates c ← c − A·Δ. Intensities are mean-subtracted
//! (bias invariance). Iterations run coarse to fine.

use super::image::{Pyramid, from_level, to_level};

/// A patch template at every pyramid level: mean-subtracted intensities, gradients and H⁻¹.
#[derive(Debug, Clone)]
pub struct Template {
    /// Per level: values, gx, gy (each (2R+1)²) and the inverse 2×2 Hessian (row-major).
    levels: Vec<TemplateLevel>,
    radius: usize,
}

#[derive(Debug, Clone)]
struct TemplateLevel {
    val: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
    /// Σ gx, Σ gy, Σ gx·val, Σ gy·val, Σ val²: the constant parts of the one-pass residual sums.
    sums: [f32; 5],
    h_inv: [f32; 4],
    ok: bool,
}

/// Result of tracking one patch.
#[derive(Debug, Clone, Copy)]
pub struct Track {
    /// Position of the patch centre in the target (full-res px).
    pub pos: [f32; 2],
    /// RMS of the mean-subtracted photometric residual at level 0 (grey levels).
    pub rms: f32,
}

impl Template {
    /// Sample the template of a patch centred at `c` (full-res px) of pyramid `pyr`.
    pub fn new(pyr: &Pyramid, c: [f32; 2], radius: usize) -> Self {
        Self::with_levels(pyr, c, radius, usize::MAX)
    }

    /// As [`Template::new`] for the finest `n_levels` levels only.
    pub fn with_levels(pyr: &Pyramid, c: [f32; 2], radius: usize, n_levels: usize) -> Self {
        let n = 2 * radius + 1;
        let r = radius as f32;
        let levels = pyr
            .levels
            .iter()
            .take(n_levels)
            .enumerate()
            .map(|(l, img)| {
                let (cx, cy) = (to_level(c[0], l), to_level(c[1], l));
                // One clamped sample per pixel of the (n+2)² grid around the patch; the central
                // differences then read the grid (the same sample positions as sampling x ± 1).
                let g = n + 2;
                let mut grid = Vec::with_capacity(g * g);
                for j in 0..g {
                    let y = cy + j as f32 - r - 1.0;
                    for i in 0..g {
                        grid.push(img.sample(cx + i as f32 - r - 1.0, y));
                    }
                }
                let mut val = Vec::with_capacity(n * n);
                let mut gx = Vec::with_capacity(n * n);
                let mut gy = Vec::with_capacity(n * n);
                for j in 1..=n {
                    for i in 1..=n {
                        let k = j * g + i;
                        val.push(grid[k]);
                        gx.push(0.5 * (grid[k + 1] - grid[k - 1]));
                        gy.push(0.5 * (grid[k + g] - grid[k - g]));
                    }
                }
                let mean = val.iter().sum::<f32>() / val.len() as f32;
                val.iter_mut().for_each(|v| *v -= mean);
                let (mut a, mut b, mut d) = (0.0f32, 0.0f32, 0.0f32);
                let mut sums = [0.0f32; 5];
                for k in 0..val.len() {
                    a += gx[k] * gx[k];
                    b += gx[k] * gy[k];
                    d += gy[k] * gy[k];
                    sums[0] += gx[k];
                    sums[1] += gy[k];
                    sums[2] += gx[k] * val[k];
                    sums[3] += gy[k] * val[k];
                    sums[4] += val[k] * val[k];
                }
                let det = a * d - b * b;
                let ok = det > 1e-3 * (a + d).powi(2).max(1e-6)
                    && a + d > 1.0
                    && img.inside(cx, cy, r + 1.0);
                let h_inv = if ok {
                    [d / det, -b / det, -b / det, a / det]
                } else {
                    [0.0; 4]
                };
                TemplateLevel {
                    val,
                    gx,
                    gy,
                    sums,
                    h_inv,
                    ok,
                }
            })
            .collect();
        Self { levels, radius }
    }

    pub fn n_levels(&self) -> usize {
        self.levels.len()
    }

    /// Track the template into `target`, starting at `init` (full-res px), using warp matrix `a`
    /// (row-major 2×2), from level `start_level` down to 0. Returns `None` when the patch leaves
    /// the image or the system is degenerate.
    pub fn track(
        &self,
        target: &Pyramid,
        init: [f32; 2],
        a: [f32; 4],
        start_level: usize,
    ) -> Option<Track> {
        let n = 2 * self.radius + 1;
        let r = self.radius as f32;
        let top = start_level.min(self.levels.len().min(target.levels.len()) - 1);
        let mut c = init;
        let mut rms = f32::INFINITY;
        if !self.levels[0].ok {
            return None;
        }
        for l in (0..=top).rev() {
            let tl = &self.levels[l];
            if !tl.ok {
                continue;
            }
            let img = &target.levels[l];
            let (mut x, mut y) = (to_level(c[0], l), to_level(c[1], l));
            let (x_start, y_start) = (x, y);
            let margin = r * (a[0].abs() + a[1].abs()).max(a[2].abs() + a[3].abs()) + 1.5;
            let iters = if l == 0 { 5 } else { 4 };
            let tol2 = if l == 0 { 1e-4 } else { 2.5e-3 };
            let mut converged = false;
            let mut left = false;
            for it in 0..=iters {
                if !img.inside(x, y, margin) {
                    if l == 0 {
                        return None;
                    }
                    // Too close to the border at this coarse level: continue at the finer one
                    // from where this level started.
                    left = true;
                    break;
                }
                // One pass over the warped samples e(o) = I(W(o; c)). With m the mean of e and
                // Σ val = 0 (the template is mean-subtracted), the residual r = e − m − val gives
                //   Σ ∇T·r = Σ ∇T·e − m·Σ ∇T − Σ ∇T·val,   Σ r² = Σ e² − N·m² − 2·Σ e·val + Σ val².
                let (mut se, mut see, mut sev, mut segx, mut segy) = (0.0f32, 0.0, 0.0, 0.0, 0.0);
                for j in 0..n {
                    let oy = j as f32 - r;
                    // Row start W(−R, oy); each column step adds the first column of A.
                    let mut px = x - a[0] * r + a[1] * oy;
                    let mut py = y - a[2] * r + a[3] * oy;
                    let row = j * n..(j + 1) * n;
                    for ((&tv, &tgx), &tgy) in tl.val[row.clone()]
                        .iter()
                        .zip(&tl.gx[row.clone()])
                        .zip(&tl.gy[row])
                    {
                        // `inside(x, y, margin)` above keeps every warped sample in the image.
                        let v = img.sample_inside(px, py);
                        se += v;
                        see += v * v;
                        sev += v * tv;
                        segx += v * tgx;
                        segy += v * tgy;
                        px += a[0];
                        py += a[2];
                    }
                }
                let nn = (n * n) as f32;
                let mean = se / nn;
                let [sgx, sgy, sgxv, sgyv, svv] = tl.sums;
                let bx = segx - mean * sgx - sgxv;
                let by = segy - mean * sgy - sgyv;
                let ss = (see - nn * mean * mean - 2.0 * sev + svv).max(0.0);
                rms = (ss / (n * n) as f32).sqrt();
                if it == iters || converged {
                    break;
                }
                let dx = tl.h_inv[0] * bx + tl.h_inv[1] * by;
                let dy = tl.h_inv[2] * bx + tl.h_inv[3] * by;
                let (ux, uy) = (a[0] * dx + a[1] * dy, a[2] * dx + a[3] * dy);
                if !(ux.is_finite() && uy.is_finite()) {
                    return None;
                }
                x -= ux;
                y -= uy;
                // A level may only refine within its patch radius; farther means divergence.
                if (x - x_start).abs() > r + 1.0 || (y - y_start).abs() > r + 1.0 {
                    return None;
                }
                // Converged: one more residual evaluation at the final position gives the rms.
                converged = ux * ux + uy * uy < tol2;
            }
            if !left {
                c = [from_level(x, l), from_level(y, l)];
            }
        }
        rms.is_finite().then_some(Track { pos: c, rms })
    }
}

/// Inverse of a 2×2 row-major matrix, `None` when singular.
pub fn inverse2(a: [f32; 4]) -> Option<[f32; 4]> {
    let det = a[0] * a[3] - a[1] * a[2];
    (det.abs() > 1e-6).then(|| [a[3] / det, -a[1] / det, -a[2] / det, a[0] / det])
}
