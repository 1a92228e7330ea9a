//! DISK's 5×5 "same" convolution by Winograd's minimal filtering F(2×2, 5×5) on the host.
//!
//! **Math** (Lavin & Gray 2016). Per output tile of 2×2 and its 6×6 input window `d`
//! (in the zero-padded map), per input channel `c` and output channel `o`:
//! `Y = Aᵀ [ Σ_c (G g_{o,c} Gᵀ) ⊙ (Bᵀ d_c B) ] A`, with `g_{o,c}` the 5×5 kernel. It computes
//! the same correlation as the direct form, `Y[i, j] = Σ_{k,l} g[k, l] d[i + k, j + l]`, with
//! 36 multiplications per tile and channel pair instead of 100 (2.8× fewer), at the cost of
//! transforms that are linear in the input and output sizes. The 36 element-wise products,
//! summed over `c`, are 36 GEMMs `M_ξ = U_ξ V_ξ` (`U_ξ`: `O × C`, `V_ξ`: `C × tiles`).
//!
//! **Matrices.** Modified Toom–Cook with the points `0, 1, −1, 2, −2, ∞`: `Aᵀ` (2×6) and `G`
//! (6×5) evaluate polynomials at the points (`G` scaled by `1/Π_{l≠j}(p_j − p_l)`), and `Bᵀ`
//! (6×6) is solved at start-up, in f64, from the identity itself (the linear system
//! `Σ_j Aᵀ[i, j] G[j, k] Bᵀ[j, l] = [l = i + k]` has an exact solution for these points).
//!
//! **Precision.** The transforms' coefficients are small integers and halves, so the f32
//! result differs from the direct one by a few units of roundoff of the terms' magnitude
//! (checked in the tests, and end to end by the DISK parity tests against PyTorch).
//!
//! **Threads.** As in `conv_cpu`: output channels are split across rayon's threads, each
//! transforming the input itself (cheaper than sharing it across threads on 2 cores).

// Small fixed-size matrix arithmetic: the indices are the formulas' own.
#![allow(clippy::needless_range_loop)]

use faer::{Accum, MatMut, MatRef, Par};

use super::conv_cpu::{K, PaddedInput, by_output_channels};

/// Output tile size.
const M: usize = 2;
/// Input window size `M + K − 1`.
const A: usize = M + K - 1;
/// Element-wise products per tile.
const XI: usize = A * A;
/// Tiles per GEMM block.
const BLOCK_TILES: usize = 128;

/// `Aᵀ` (M × A), `G` (A × K) and `Bᵀ` (A × A) of F(2, 5), row-major.
#[derive(Debug, Clone)]
struct Transforms {
    at: [[f32; A]; M],
    g: [[f64; K]; A],
    bt: [[f32; A]; A],
}

impl Transforms {
    fn new() -> Self {
        let p = [0.0f64, 1.0, -1.0, 2.0, -2.0];
        let mut at = [[0.0f64; A]; M];
        let mut g = [[0.0f64; K]; A];
        for (j, &pj) in p.iter().enumerate() {
            let f: f64 = p
                .iter()
                .enumerate()
                .filter(|&(l, _)| l != j)
                .map(|(_, &pl)| pj - pl)
                .product();
            for (i, row) in at.iter_mut().enumerate() {
                row[j] = pj.powi(i as i32);
            }
            for (k, v) in g[j].iter_mut().enumerate() {
                *v = pj.powi(k as i32) / f;
            }
        }
        at[M - 1][A - 1] = 1.0;
        g[A - 1][K - 1] = 1.0;
        // Bᵀ column l from the normal equations of Σ_j Aᵀ[i,j] G[j,k] Bᵀ[j,l] = [l = i + k].
        let mut bt = [[0.0f64; A]; A];
        for l in 0..A {
            let mut mtm = [[0.0f64; A]; A];
            let mut mty = [0.0f64; A];
            for i in 0..M {
                for k in 0..K {
                    let row: Vec<f64> = (0..A).map(|j| at[i][j] * g[j][k]).collect();
                    let y = if l == i + k { 1.0 } else { 0.0 };
                    for a in 0..A {
                        mty[a] += row[a] * y;
                        for b in 0..A {
                            mtm[a][b] += row[a] * row[b];
                        }
                    }
                }
            }
            let col = solve(mtm, mty);
            for j in 0..A {
                bt[j][l] = col[j];
            }
        }
        let to32 = |v: f64| v as f32;
        Self {
            at: at.map(|r| r.map(to32)),
            g,
            bt: bt.map(|r| r.map(to32)),
        }
    }
}

/// Gaussian elimination with partial pivoting (the 6×6 normal equations above).
fn solve(mut a: [[f64; A]; A], mut b: [f64; A]) -> [f64; A] {
    for col in 0..A {
        let piv = (col..A)
            .max_by(|&r, &s| a[r][col].abs().total_cmp(&a[s][col].abs()))
            .unwrap_or(col);
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..A {
            let f = a[r][col] / a[col][col];
            for c in col..A {
                a[r][c] -= f * a[col][c];
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0f64; A];
    for r in (0..A).rev() {
        let s: f64 = (r + 1..A).map(|c| a[r][c] * x[c]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    // Snap to the exact small rationals the solution consists of (integers for these points),
    // removing the elimination's roundoff; anything else is kept as solved.
    x.map(|v| {
        let r = (v * 4.0).round() / 4.0;
        if (r - v).abs() < 1e-9 { r } else { v }
    })
}

/// One 5×5 convolution's weights in the Winograd domain.
#[derive(Debug, Clone)]
pub(crate) struct WinogradConv {
    t: Transforms,
    /// `u[ξ·O·C + o·C + c] = (G g_{o,c} Gᵀ)[ξ]`.
    u: Vec<f32>,
    bias: Vec<f32>,
    c_in: usize,
    c_out: usize,
}

impl WinogradConv {
    /// From PyTorch's `[out, in, 5, 5]` weight and `[out]` bias.
    pub(crate) fn new(weight: &[f32], bias: &[f32], c_in: usize, c_out: usize) -> Self {
        let t = Transforms::new();
        let mut u = vec![0.0f32; XI * c_out * c_in];
        for o in 0..c_out {
            for c in 0..c_in {
                let w = &weight[(o * c_in + c) * K * K..][..K * K];
                // G g (A × K), then (G g) Gᵀ (A × A), in f64.
                let mut gg = [[0.0f64; K]; A];
                for (a, row) in gg.iter_mut().enumerate() {
                    for (l, v) in row.iter_mut().enumerate() {
                        *v = (0..K).map(|k| t.g[a][k] * f64::from(w[k * K + l])).sum();
                    }
                }
                for a in 0..A {
                    for b in 0..A {
                        let v: f64 = (0..K).map(|l| gg[a][l] * t.g[b][l]).sum();
                        u[(a * A + b) * c_out * c_in + o * c_in + c] = v as f32;
                    }
                }
            }
        }
        Self {
            t,
            u,
            bias: bias.to_vec(),
            c_in,
            c_out,
        }
    }

    /// `input` (H, W even) → `[c_out, h, w]` row-major.
    pub(crate) fn forward(&self, input: &PaddedInput) -> Vec<f32> {
        let (h, w) = input.size();
        assert!(
            h % M == 0 && w % M == 0,
            "Winograd tiles need even map sizes"
        );
        assert_eq!(input.channels(), self.c_in, "conv input channels");
        let (c_in, c_out) = (self.c_in, self.c_out);
        by_output_channels(c_out, h * w, |o0, out| {
            let m = out.len() / (h * w);
            let mut v = vec![0.0f32; XI * c_in * BLOCK_TILES];
            let mut prod = vec![0.0f32; XI * m * BLOCK_TILES];
            let (tiles_y, tiles_x) = (h / M, w / M);
            for ty in 0..tiles_y {
                let mut tx0 = 0;
                while tx0 < tiles_x {
                    let nt = BLOCK_TILES.min(tiles_x - tx0);
                    let v = &mut v[..];
                    pulp::Arch::new().dispatch(InputTransform {
                        conv: self,
                        input,
                        tile: (ty, tx0, nt),
                        v,
                    });
                    for xi in 0..XI {
                        let lhs = MatRef::from_row_major_slice(
                            &self.u[xi * c_out * c_in + o0 * c_in..][..m * c_in],
                            m,
                            c_in,
                        );
                        let rhs = MatRef::from_row_major_slice(
                            &v[xi * c_in * nt..][..c_in * nt],
                            c_in,
                            nt,
                        );
                        let dst = MatMut::from_row_major_slice_mut(
                            &mut prod[xi * m * nt..][..m * nt],
                            m,
                            nt,
                        );
                        faer::linalg::matmul::matmul(dst, Accum::Replace, lhs, rhs, 1.0, Par::Seq);
                    }
                    pulp::Arch::new().dispatch(OutputTransform {
                        conv: self,
                        prod: &prod,
                        shape: (m, nt, o0),
                        tile: (ty, tx0),
                        size: (h, w),
                        out: &mut *out,
                    });
                    tx0 += nt;
                }
            }
        })
    }

    /// `v[ξ][c][t] = (Bᵀ d_{c,t} B)[ξ]` for the tiles `tx0..tx0 + nt` of tile row `ty`.
    #[inline(always)]
    fn input_transform(
        &self,
        input: &PaddedInput,
        ty: usize,
        tx0: usize,
        nt: usize,
        v: &mut [f32],
    ) {
        let bt = &self.t.bt;
        let (wp, plane) = (input.wp(), input.plane());
        let mut d = vec![0.0f32; A * A * nt];
        let mut z = vec![0.0f32; A * A * nt];
        let (mut even, mut odd) = (vec![0.0f32; nt + A / M], vec![0.0f32; nt + A / M]);
        for c in 0..self.c_in {
            let zp = &input.data()[c * plane..];
            // d[a][b][t] = window value (a, b) of tile t = row[2t + b]: the row's even and odd
            // samples, deinterleaved once, give every b as a contiguous run.
            for a in 0..A {
                let row = &zp[(M * ty + a) * wp + M * tx0..][..M * (nt + A / M)];
                for (k, pair) in row.chunks_exact(M).enumerate() {
                    even[k] = pair[0];
                    odd[k] = pair[1];
                }
                for b in 0..A {
                    let src = if b % 2 == 0 { &even } else { &odd };
                    d[(a * A + b) * nt..][..nt].copy_from_slice(&src[b / 2..b / 2 + nt]);
                }
            }
            // z[a'][b][t] = Σ_a Bᵀ[a'][a] d[a][b][t].
            z.fill(0.0);
            for a2 in 0..A {
                for a in 0..A {
                    let f = bt[a2][a];
                    if f == 0.0 {
                        continue;
                    }
                    for b in 0..A {
                        let (src, dst) = (&d[(a * A + b) * nt..][..nt], (a2 * A + b) * nt);
                        for (x, &s) in z[dst..dst + nt].iter_mut().zip(src) {
                            *x += f * s;
                        }
                    }
                }
            }
            // v[(a', b')][c][t] = Σ_b z[a'][b][t] Bᵀ[b'][b].
            for a2 in 0..A {
                for b2 in 0..A {
                    let dst = &mut v[((a2 * A + b2) * self.c_in + c) * nt..][..nt];
                    dst.fill(0.0);
                    for b in 0..A {
                        let f = bt[b2][b];
                        if f == 0.0 {
                            continue;
                        }
                        for (x, &s) in dst.iter_mut().zip(&z[(a2 * A + b) * nt..][..nt]) {
                            *x += f * s;
                        }
                    }
                }
            }
        }
    }

    /// `out[o][2ty + i][2(tx0 + t) + j] = b[o] + (Aᵀ M_{o,t} A)[i][j]`.
    #[inline(always)]
    fn output_transform(
        &self,
        prod: &[f32],
        (m, nt): (usize, usize),
        o0: usize,
        (ty, tx0): (usize, usize),
        (h, w): (usize, usize),
        out: &mut [f32],
    ) {
        let at = &self.t.at;
        let mut s = vec![0.0f32; M * A * nt];
        let mut y = [vec![0.0f32; nt], vec![0.0f32; nt]];
        for o in 0..m {
            // s[i][b][t] = Σ_a Aᵀ[i][a] M[(a, b)][o][t].
            s.fill(0.0);
            for i in 0..M {
                for a in 0..A {
                    let f = at[i][a];
                    if f == 0.0 {
                        continue;
                    }
                    for b in 0..A {
                        let src = &prod[((a * A + b) * m + o) * nt..][..nt];
                        for (x, &p) in s[(i * A + b) * nt..][..nt].iter_mut().zip(src) {
                            *x += f * p;
                        }
                    }
                }
            }
            let bias = self.bias[o0 + o];
            for i in 0..M {
                for (j, y) in y.iter_mut().enumerate() {
                    y.fill(bias);
                    for b in 0..A {
                        let f = at[j][b];
                        if f == 0.0 {
                            continue;
                        }
                        for (x, &p) in y.iter_mut().zip(&s[(i * A + b) * nt..][..nt]) {
                            *x += f * p;
                        }
                    }
                }
                let row = &mut out[(o * h + M * ty + i) * w + M * tx0..][..M * nt];
                for ((pair, &y0), &y1) in row.chunks_exact_mut(M).zip(&y[0]).zip(&y[1]) {
                    pair[0] = y0;
                    pair[1] = y1;
                }
            }
        }
    }
}

/// The transforms run under `pulp::Arch::dispatch`, which compiles them (inlined into
/// `with_simd`) with the host's widest SIMD; the loops over tiles then vectorise.
struct InputTransform<'a> {
    conv: &'a WinogradConv,
    input: &'a PaddedInput,
    tile: (usize, usize, usize),
    v: &'a mut [f32],
}

impl pulp::WithSimd for InputTransform<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let (ty, tx0, nt) = self.tile;
        self.conv.input_transform(self.input, ty, tx0, nt, self.v);
    }
}

struct OutputTransform<'a> {
    conv: &'a WinogradConv,
    prod: &'a [f32],
    shape: (usize, usize, usize),
    tile: (usize, usize),
    size: (usize, usize),
    out: &'a mut [f32],
}

impl pulp::WithSimd for OutputTransform<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let (m, nt, o0) = self.shape;
        self.conv
            .output_transform(self.prod, (m, nt), o0, self.tile, self.size, self.out);
    }
}

#[cfg(test)]
mod tests {
    use super::super::conv_cpu::HostConv;
    use super::*;

    /// The solved `Bᵀ` satisfies the 1-D identity exactly: F(2, 5) equals correlation.
    #[test]
    fn one_dimensional_identity_holds() {
        let t = Transforms::new();
        let d = [0.3f64, -1.2, 2.5, 0.7, -0.4, 1.9];
        let g = [0.5f64, -0.25, 1.5, 2.0, -1.0];
        let gg: Vec<f64> = (0..A)
            .map(|j| (0..K).map(|k| t.g[j][k] * g[k]).sum())
            .collect();
        let bd: Vec<f64> = (0..A)
            .map(|j| (0..A).map(|l| f64::from(t.bt[j][l]) * d[l]).sum())
            .collect();
        for i in 0..M {
            let y: f64 = (0..A).map(|j| f64::from(t.at[i][j]) * gg[j] * bd[j]).sum();
            let want: f64 = (0..K).map(|k| g[k] * d[i + k]).sum();
            assert!((y - want).abs() < 1e-12, "output {i}: {y} vs {want}");
        }
    }

    /// Against the direct (shifted-GEMM) convolution on DISK-like magnitudes, with several
    /// tile blocks per row, a partial last block and an odd channel split.
    #[test]
    fn equals_the_direct_convolution() {
        let (c_in, c_out, h, w) = (6usize, 37usize, 6usize, 2 * BLOCK_TILES + 10);
        let weight: Vec<f32> = (0..c_out * c_in * K * K)
            .map(|i| ((i * 37 % 101) as f32 / 101.0 - 0.5) * 0.2)
            .collect();
        let bias: Vec<f32> = (0..c_out).map(|o| o as f32 * 0.01).collect();
        let input: Vec<f32> = (0..c_in * h * w)
            .map(|i| ((i * 13 % 29) as f32 / 29.0 - 0.5) * 3.0)
            .collect();
        let planes: Vec<&[f32]> = input.chunks(h * w).collect();
        let x = PaddedInput::new(&planes, h, w, None);
        let direct = HostConv::new(&weight, &bias, c_in, c_out).forward(&x);
        let wino = WinogradConv::new(&weight, &bias, c_in, c_out).forward(&x);
        let scale = direct.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        for (k, (a, b)) in wino.iter().zip(&direct).enumerate() {
            assert!(
                (a - b).abs() < 1e-5 * scale,
                "{k}: {a} vs {b} (scale {scale})"
            );
        }
    }
}

#[cfg(test)]
mod timing {
    use super::super::conv_cpu::HostConv;
    use super::*;

    /// Timing of DISK's largest layer (80 → 129 channels at 640×480), direct against Winograd:
    /// `cargo test --release -p loopd-features --lib time_up3 -- --ignored --nocapture`.
    #[test]
    #[ignore = "timing, not a check"]
    fn time_up3() {
        let (c_in, c_out, h, w) = (80usize, 129usize, 480usize, 640usize);
        let weight: Vec<f32> = (0..c_out * c_in * K * K)
            .map(|i| (i % 7) as f32 * 0.01)
            .collect();
        let bias = vec![0.0f32; c_out];
        let input: Vec<f32> = (0..c_in * h * w).map(|i| (i % 11) as f32 * 0.1).collect();
        let planes: Vec<&[f32]> = input.chunks(h * w).collect();
        let x = PaddedInput::new(&planes, h, w, None);
        let d = HostConv::new(&weight, &bias, c_in, c_out);
        let wg = WinogradConv::new(&weight, &bias, c_in, c_out);
        for _ in 0..2 {
            let t = std::time::Instant::now();
            std::hint::black_box(d.forward(&x));
            let t1 = t.elapsed().as_secs_f64();
            std::hint::black_box(wg.forward(&x));
            eprintln!(
                "direct {t1:.3} winograd {:.3}",
                t.elapsed().as_secs_f64() - t1
            );
        }
    }
}
