//! Weighted Levenberg–Marquardt on a pose graph over a Lie group `G` of dimension `D` (Sim(3),
//! D = 7, or SE(3), D = 6) with a sparse Cholesky solve (faer).
//!
//! For fixed edge weights `w_e` it minimises `Σ_e w_e·r_eᵀΩ_e r_e` over right perturbations of
//! nodes 1..n (node 0 fixed). The normal equations `H·δ = −g` with
//! `H = Σ w·JᵀΩJ`, `g = Σ w·JᵀΩr` are assembled block-wise into the lower triangle of a sparse
//! matrix; Marquardt damping `H_kk ← (1 + λ)·H_kk` is applied to the diagonal.
//!
//! The block-sparse pattern, where every edge's blocks land in the value array, and the symbolic
//! Cholesky factorisation (AMD ordering, supernodal) are computed once per graph ([`Pattern`])
//! and reused by every LM iteration of every annealing stage: an edge whose weight is 0 keeps its
//! (zero) block, so the pattern never changes.
//!
//! Edge Jacobians for `r = Log(z⁻¹·T_i⁻¹·T_j)`, `T ← T·Exp(δ)`:
//! `∂r/∂δ_j = J_r⁻¹(r)`, `∂r/∂δ_i = −J_r⁻¹(r)·Ad((T_i⁻¹T_j)⁻¹)`, with `J_r⁻¹` from
//! [`JrInverse`] (closed form in production, see `Sim3::right_jacobian_inverse`).

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::prelude::*;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::sparse::linalg::{SupernodalThreshold, amd};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, Par, Side};

use nalgebra::{SMatrix, SVector};
use rayon::prelude::*;

use super::RelativeEdge;
use crate::error::GeometryError;
use crate::lie::LieGroup;

/// Evaluates `J_r(r)⁻¹` of a residual; `None` where it is singular.
pub(crate) type JrInverse<const D: usize> = fn(&SVector<f64, D>) -> Option<SMatrix<f64, D, D>>;

/// Residual `Log(z⁻¹·T_i⁻¹·T_j)` without Jacobians.
pub(crate) fn residual<G: LieGroup<D>, const D: usize>(
    poses: &[G],
    e: &RelativeEdge<G, D>,
) -> SVector<f64, D> {
    e.i_from_j
        .inverse()
        .compose(&poses[e.i].inverse().compose(&poses[e.j]))
        .log()
}

/// `rᵀΩr` of every edge (in parallel: each value is computed alone, so the result does not
/// depend on the thread count).
pub(crate) fn chi2_all<G: LieGroup<D>, const D: usize>(
    poses: &[G],
    edges: &[RelativeEdge<G, D>],
) -> Vec<f64> {
    edges
        .par_iter()
        .with_min_len(PAR_MIN_EDGES)
        .map(|e| {
            let r = residual(poses, e);
            (r.transpose() * e.information * r)[(0, 0)]
        })
        .collect()
}

/// Fewest edges (or nodes) a parallel task takes: below this, rayon's overhead exceeds the
/// work.
const PAR_MIN_EDGES: usize = 512;

/// Edges linearised per parallel batch before their terms are added into `H` and `g` (bounds
/// the memory of the per-edge terms, ~1.3 KB each for Sim(3)).
const LINEARIZE_BATCH: usize = 8192;

fn weighted_cost(chi2: &[f64], weights: &[f64]) -> f64 {
    chi2.iter().zip(weights).map(|(c, w)| c * w).sum()
}

/// Lower-triangle CSC pattern of `H` (D×D blocks over the free nodes 1..n, renumbered by a
/// fill-reducing ordering), where each edge's off-diagonal block goes, and the symbolic
/// Cholesky factorisation.
///
/// The free nodes are put in approximate-minimum-degree order of the node graph once, so the
/// matrix is assembled already permuted and the numeric factorisation needs no permutation pass.
/// Column `Db + c` (block column `b` in that order) holds first the diagonal block's rows
/// `Db + c .. Db + D`, then, for every block `h > b` joined to `b` by an edge (ascending), the D
/// rows `Dh .. Dh + D`.
pub(crate) struct Pattern {
    /// Block size D.
    d: usize,
    symbolic: SymbolicSparseColMat<usize>,
    llt: SymbolicCholesky<usize>,
    n_free: usize,
    /// Block position of free node `b` (node `b + 1`) in the ordered matrix.
    pos: Vec<usize>,
    /// Per edge: `(lo, k, i_is_hi)` — its off-diagonal block is the `k`-th below block `lo`'s
    /// diagonal, and node `i` is the block row (`hi`) when `i_is_hi`.
    edge_block: Vec<Option<(usize, usize, bool)>>,
    /// Scratch for the numeric factorisation and the solves.
    stack: MemBuffer,
    /// Values of `L`.
    l_values: Vec<f64>,
}

/// Approximate-minimum-degree order of the free nodes: `pos[b]` is the new index of node `b + 1`.
fn block_order(n_free: usize, pairs: &[(usize, usize)]) -> Result<Vec<usize>, GeometryError> {
    let mut adj: Vec<Vec<usize>> = vec![Vec::new(); n_free];
    for &(i, j) in pairs {
        if let Some((hi, lo)) = off_block(i, j) {
            adj[lo].push(hi);
        }
    }
    let mut col_ptr = Vec::with_capacity(n_free + 1);
    let mut row_idx = Vec::new();
    col_ptr.push(0);
    for (b, a) in adj.iter_mut().enumerate() {
        a.sort_unstable();
        a.dedup();
        row_idx.push(b);
        row_idx.extend_from_slice(a);
        col_ptr.push(row_idx.len());
    }
    let nnz = row_idx.len();
    let graph = SymbolicSparseColMat::new_checked(n_free, n_free, col_ptr, None, row_idx);
    let (mut fwd, mut inv) = (vec![0usize; n_free], vec![0usize; n_free]);
    let mut mem = MemBuffer::try_new(amd::order_maybe_unsorted_scratch::<usize>(n_free, nnz))
        .map_err(|e| GeometryError::Solver(format!("ordering workspace: {e:?}")))?;
    amd::order_maybe_unsorted(
        &mut fwd,
        &mut inv,
        graph.rb(),
        amd::Control::default(),
        MemStack::new(&mut mem),
    )
    .map_err(|e| GeometryError::Solver(format!("ordering: {e:?}")))?;
    Ok(inv)
}

impl Pattern {
    /// The pattern of a graph of `n_nodes` nodes with D×D blocks and edges between the node
    /// pairs `(i, j)`.
    pub(crate) fn new(
        d: usize,
        n_nodes: usize,
        pairs: &[(usize, usize)],
    ) -> Result<Self, GeometryError> {
        let n_free = n_nodes.saturating_sub(1);
        let dim = d * n_free;
        let pos = block_order(n_free, pairs)?;
        // Ordered block indices (hi, lo) of an edge's off-diagonal block, and whether i is hi.
        let ordered = |&(i, j): &(usize, usize)| {
            off_block(i, j).map(|_| {
                let (a, b) = (pos[i - 1], pos[j - 1]);
                if a > b { (a, b, true) } else { (b, a, false) }
            })
        };
        let mut below: Vec<Vec<usize>> = vec![Vec::new(); n_free];
        for e in pairs {
            if let Some((hi, lo, _)) = ordered(e) {
                below[lo].push(hi);
            }
        }
        for b in &mut below {
            b.sort_unstable();
            b.dedup();
        }
        let edge_block = pairs
            .iter()
            .map(|e| {
                ordered(e).map(|(hi, lo, i_is_hi)| {
                    // `hi` is in `below[lo]` by construction.
                    (lo, below[lo].partition_point(|&h| h < hi), i_is_hi)
                })
            })
            .collect();
        let nnz = n_free * d * (d + 1) / 2 + d * d * below.iter().map(Vec::len).sum::<usize>();
        let mut col_ptr = Vec::with_capacity(dim + 1);
        let mut row_idx = Vec::with_capacity(nnz);
        col_ptr.push(0);
        for (b, hs) in below.iter().enumerate() {
            for c in 0..d {
                row_idx.extend(d * b + c..d * b + d);
                for &h in hs {
                    row_idx.extend(d * h..d * h + d);
                }
                col_ptr.push(row_idx.len());
            }
        }
        let symbolic = SymbolicSparseColMat::new_checked(dim, dim, col_ptr, None, row_idx);
        // faer's symbolic factorisation without reordering reads the upper triangle whatever the
        // side, so it gets the transposed pattern.
        let mut above: Vec<Vec<usize>> = vec![Vec::new(); n_free];
        for (lo, hs) in below.iter().enumerate() {
            for &h in hs {
                above[h].push(lo); // ascending in lo
            }
        }
        let mut up_ptr = Vec::with_capacity(dim + 1);
        let mut up_idx = Vec::with_capacity(nnz);
        up_ptr.push(0);
        for (b, ls) in above.iter().enumerate() {
            for c in 0..d {
                for &l in ls {
                    up_idx.extend(d * l..d * l + d);
                }
                up_idx.extend(d * b..=d * b + c);
                up_ptr.push(up_idx.len());
            }
        }
        let upper = SymbolicSparseColMat::new_checked(dim, dim, up_ptr, None, up_idx);
        // 6×6 and 7×7 blocks make dense supernodes: the supernodal factorisation is several times faster
        // than faer's automatic (simplicial) choice on pose graphs.
        let params = CholeskySymbolicParams {
            supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
            ..Default::default()
        };
        let llt = factorize_symbolic_cholesky(
            upper.rb(),
            Side::Upper,
            SymmetricOrdering::Identity,
            params,
        )
        .map_err(|e| GeometryError::Solver(format!("symbolic Cholesky: {e:?}")))?;
        let par = PAR;
        let req = llt
            .factorize_numeric_llt_scratch::<f64>(par, Default::default())
            .or(llt.solve_in_place_scratch::<f64>(1, par));
        let stack = MemBuffer::try_new(req)
            .map_err(|e| GeometryError::Solver(format!("workspace: {e:?}")))?;
        let l_values = vec![0.0; llt.len_val()];
        Ok(Self {
            d,
            symbolic,
            llt,
            n_free,
            pos,
            edge_block,
            stack,
            l_values,
        })
    }

    /// Position in the value array of entry `(r, c)` of the diagonal block at ordered block
    /// index `b` (`r ≥ c`).
    fn diag_pos(&self, b: usize, r: usize, c: usize) -> usize {
        self.symbolic.col_ptr()[self.d * b + c] + (r - c)
    }

    /// Position of entry `(r, c)` of the `k`-th off-diagonal block below block `lo`.
    fn off_pos(&self, lo: usize, k: usize, r: usize, c: usize) -> usize {
        let d = self.d;
        self.symbolic.col_ptr()[d * lo + c] + (d - c) + d * k + r
    }
}

/// Sequential factorisation: faster than faer's thread pool on these small supernodes (measured
/// on 3k-node graphs), and the result does not depend on the thread count.
const PAR: Par = Par::Seq;

/// Free-node block indices `(hi, lo)` of the off-diagonal block of an edge between nodes `i` and
/// `j`, if both nodes are free.
fn off_block(i: usize, j: usize) -> Option<(usize, usize)> {
    if i == 0 || j == 0 {
        return None;
    }
    let (a, b) = (i - 1, j - 1);
    Some(if a > b { (a, b) } else { (b, a) })
}

/// Linear system at the current poses, in the ordered block numbering: lower-triangle values of
/// `H` (undamped) and `g`.
#[derive(Default)]
struct System {
    h: Vec<f64>,
    grad: Vec<f64>,
}

fn add_diag<const D: usize>(pat: &Pattern, h: &mut [f64], b: usize, blk: &SMatrix<f64, D, D>) {
    for c in 0..D {
        let p0 = pat.diag_pos(b, c, c);
        for r in c..D {
            h[p0 + r - c] += blk[(r, c)];
        }
    }
}

/// One edge's terms of the normal equations: `J_iᵀΩJ_i`, `J_jᵀΩJ_j`, the off-diagonal block
/// `J_hiᵀΩJ_lo` (hi, lo as [`Pattern`] orders the two nodes) and `J_iᵀΩr`, `J_jᵀΩr`, with
/// `Ω` scaled by the edge's weight.
struct EdgeTerms<const D: usize> {
    h_ii: SMatrix<f64, D, D>,
    h_jj: SMatrix<f64, D, D>,
    h_off: SMatrix<f64, D, D>,
    g_i: SVector<f64, D>,
    g_j: SVector<f64, D>,
}

fn edge_terms<G: LieGroup<D>, const D: usize>(
    poses: &[G],
    e: &RelativeEdge<G, D>,
    w: f64,
    i_is_hi: bool,
    jr_inverse: JrInverse<D>,
) -> Option<EdgeTerms<D>> {
    let i_from_j = poses[e.i].inverse().compose(&poses[e.j]);
    let r = e.i_from_j.inverse().compose(&i_from_j).log();
    let d_j = jr_inverse(&r)?;
    let d_i = -(d_j * i_from_j.inverse().adjoint());
    let om = e.information * w;
    let (ji_t_om, jj_t_om) = (d_i.transpose() * om, d_j.transpose() * om);
    Some(EdgeTerms {
        h_ii: ji_t_om * d_i,
        h_jj: jj_t_om * d_j,
        h_off: if i_is_hi {
            ji_t_om * d_j
        } else {
            jj_t_om * d_i
        },
        g_i: ji_t_om * r,
        g_j: jj_t_om * r,
    })
}

/// `H` and `g` at `poses`, into `sys` (its buffers reused: at 100 000 nodes they hold 64 MB,
/// and allocating them afresh at every iteration cost page faults). The edges' terms are
/// computed in parallel, batch by batch, and added in edge order, so the sums (and the solve) do
/// not depend on the thread count.
fn linearize<G: LieGroup<D>, const D: usize>(
    pat: &Pattern,
    sys: &mut System,
    poses: &[G],
    edges: &[RelativeEdge<G, D>],
    weights: &[f64],
    jr_inverse: JrInverse<D>,
) -> Result<(), GeometryError> {
    sys.h.clear();
    sys.h.resize(pat.symbolic.compute_nnz(), 0.0);
    sys.grad.clear();
    sys.grad.resize(D * pat.n_free, 0.0);
    let mut terms: Vec<Option<Option<EdgeTerms<D>>>> = Vec::with_capacity(LINEARIZE_BATCH);
    for start in (0..edges.len()).step_by(LINEARIZE_BATCH) {
        let end = (start + LINEARIZE_BATCH).min(edges.len());
        (start..end)
            .into_par_iter()
            .with_min_len(PAR_MIN_EDGES)
            .map(|k| {
                let i_is_hi = pat.edge_block[k].is_some_and(|(_, _, hi)| hi);
                (weights[k] != 0.0)
                    .then(|| edge_terms(poses, &edges[k], weights[k], i_is_hi, jr_inverse))
            })
            .collect_into_vec(&mut terms);
        for (k, t) in (start..end).zip(&terms) {
            let Some(t) = t else {
                continue; // weight 0
            };
            let t = t
                .as_ref()
                .ok_or_else(|| GeometryError::Solver(format!("edge {k}: singular Jacobian")))?;
            let e = &edges[k];
            for (node, h, g) in [(e.i, &t.h_ii, &t.g_i), (e.j, &t.h_jj, &t.g_j)] {
                if node > 0 {
                    let b = pat.pos[node - 1];
                    add_diag(pat, &mut sys.h, b, h);
                    for (s, v) in sys.grad[D * b..D * b + D].iter_mut().zip(g.iter()) {
                        *s += v;
                    }
                }
            }
            if let Some((lo, slot, _)) = pat.edge_block[k] {
                for c in 0..D {
                    let p0 = pat.off_pos(lo, slot, 0, c);
                    for r in 0..D {
                        sys.h[p0 + r] += t.h_off[(r, c)];
                    }
                }
            }
        }
    }
    Ok(())
}

/// Numeric Cholesky factorisation of `H` damped as `H_jj ← (1 + λ)·H_jj + 1e-12` (Marquardt;
/// λ = 0 factorises `H` itself). `h` holds the undamped lower-triangle values in `symbolic`'s
/// layout, where each column starts with its diagonal entry; `vals` is the scratch they are damped
/// in. Takes the pattern's fields apart so that the factor (borrowing `llt` and `l_values`) leaves
/// the caller free to use another buffer for the solves.
fn factorize<'a>(
    llt: &'a SymbolicCholesky<usize>,
    l_values: &'a mut [f64],
    symbolic: &SymbolicSparseColMat<usize>,
    stack: &mut MemBuffer,
    h: &[f64],
    vals: &mut Vec<f64>,
    lambda: f64,
) -> Result<LltRef<'a, usize, f64>, GeometryError> {
    vals.clear();
    vals.extend_from_slice(h);
    for &p in &symbolic.col_ptr()[..symbolic.ncols()] {
        vals[p] = vals[p] * (1.0 + lambda) + 1e-12;
    }
    let mat = SparseColMatRef::new(symbolic.rb(), vals);
    llt.factorize_numeric_llt::<f64>(
        l_values,
        mat,
        Side::Lower,
        Default::default(),
        PAR,
        MemStack::new(stack),
        Default::default(),
    )
    .map_err(|e| GeometryError::Solver(format!("numeric Cholesky: {e:?}")))
}

fn solve_damped<const D: usize>(
    pat: &mut Pattern,
    sys: &System,
    vals: &mut Vec<f64>,
    lambda: f64,
) -> Result<Vec<SVector<f64, D>>, GeometryError> {
    let llt = factorize(
        &pat.llt,
        &mut pat.l_values,
        &pat.symbolic,
        &mut pat.stack,
        &sys.h,
        vals,
        lambda,
    )?;
    let mut rhs = Mat::<f64>::from_fn(D * pat.n_free, 1, |i, _| -sys.grad[i]);
    llt.solve_in_place_with_conj(Conj::No, rhs.as_mut(), PAR, MemStack::new(&mut pat.stack));
    Ok(pat
        .pos
        .iter()
        .map(|&b| SVector::<f64, D>::from_fn(|r, _| rhs[(D * b + r, 0)]))
        .collect())
}

/// LM settings of one solve.
#[derive(Clone, Copy)]
pub(crate) struct LmSettings<const D: usize> {
    pub(crate) max_iterations: usize,
    pub(crate) initial_lambda: f64,
    pub(crate) relative_tolerance: f64,
    pub(crate) jr_inverse: JrInverse<D>,
}

/// Runs LM with fixed weights from `poses`; returns the new poses and the iterations used.
/// `pat` must have been built for these nodes and edges.
pub(crate) fn solve<G: LieGroup<D>, const D: usize>(
    pat: &mut Pattern,
    poses: &[G],
    edges: &[RelativeEdge<G, D>],
    weights: &[f64],
    lm: &LmSettings<D>,
) -> Result<(Vec<G>, usize), GeometryError> {
    let mut x = poses.to_vec();
    if x.len() < 2 {
        return Ok((x, 0));
    }
    let mut vals = Vec::new();
    let mut sys = System::default();
    let mut cand = x.clone();
    let mut cost = weighted_cost(&chi2_all(&x, edges), weights);
    // Below this the poses fit every weighted edge to rounding (e.g. odometry alone on its own
    // chain): there is nothing to reduce, and each damped retry would only cost a factorisation.
    let floor = 1e-15 * edges.len() as f64;
    let mut lambda = lm.initial_lambda;
    let mut it = 0;
    while it < lm.max_iterations && cost > floor {
        it += 1;
        linearize(pat, &mut sys, &x, edges, weights, lm.jr_inverse)?;
        let mut accepted = false;
        for _ in 0..20 {
            let delta = solve_damped::<D>(pat, &sys, &mut vals, lambda)?;
            cand[1..]
                .par_iter_mut()
                .with_min_len(PAR_MIN_EDGES)
                .zip(&x[1..])
                .zip(&delta)
                .for_each(|((c, p), d)| *c = p.compose(&G::exp(d)));
            let new_cost = weighted_cost(&chi2_all(&cand, edges), weights);
            if new_cost.is_finite() && new_cost <= cost {
                let rel = (cost - new_cost) / cost.max(f64::MIN_POSITIVE);
                std::mem::swap(&mut x, &mut cand);
                cost = new_cost;
                lambda = (lambda / 3.0).max(1e-12);
                accepted = true;
                if rel < lm.relative_tolerance {
                    return Ok((x, it));
                }
                break;
            }
            if new_cost.is_finite() && new_cost - cost <= lm.relative_tolerance * cost {
                // Up by no more than the tolerance: the cost is at its minimum to rounding, and
                // more damping would only spend factorisations proving it. (The 1.2 s of a
                // warm-started 10k-node update first blamed on this case was the zero-cost case
                // handled by `floor` above; this one was not seen to matter in the benches.)
                return Ok((x, it));
            }
            lambda *= 4.0;
        }
        if !accepted {
            break; // no decrease possible: converged to numerical precision
        }
    }
    Ok((x, it))
}

/// Gauss–Newton marginal covariances `Σ_k = (H⁻¹)_kk` of the right perturbations `δ_k`
/// (`T_k = T̂_k·Exp(δ_k)`) of `nodes` at `poses`, with `H` the undamped normal matrix of `edges`
/// at `weights` and node 0 fixed (its covariance is zero). Each block is read from the solution
/// of `H·X = E_k` for the D unit columns `E_k` of node k, solved in batches of nodes.
pub(crate) fn marginal_covariances<G: LieGroup<D>, const D: usize>(
    pat: &mut Pattern,
    poses: &[G],
    edges: &[RelativeEdge<G, D>],
    weights: &[f64],
    nodes: &[usize],
    jr_inverse: JrInverse<D>,
) -> Result<Vec<SMatrix<f64, D, D>>, GeometryError> {
    let mut out = vec![SMatrix::<f64, D, D>::zeros(); nodes.len()];
    let free: Vec<(usize, usize)> = nodes
        .iter()
        .enumerate()
        .filter(|&(_, &k)| k > 0)
        .map(|(slot, &k)| (slot, pat.pos[k - 1]))
        .collect();
    if free.is_empty() {
        return Ok(out);
    }
    let mut sys = System::default();
    linearize(pat, &mut sys, poses, edges, weights, jr_inverse)?;
    let dim = D * pat.n_free;
    let mut vals = Vec::new();
    let llt = factorize(
        &pat.llt,
        &mut pat.l_values,
        &pat.symbolic,
        &mut pat.stack,
        &sys.h,
        &mut vals,
        0.0,
    )?;
    const BATCH: usize = 16;
    let mut scratch = MemBuffer::try_new(llt.solve_in_place_scratch::<f64>(D * BATCH, PAR))
        .map_err(|e| GeometryError::Solver(format!("workspace: {e:?}")))?;
    for chunk in free.chunks(BATCH) {
        let mut rhs = Mat::<f64>::zeros(dim, D * chunk.len());
        for (c, &(_, b)) in chunk.iter().enumerate() {
            for r in 0..D {
                rhs[(D * b + r, D * c + r)] = 1.0;
            }
        }
        llt.solve_in_place_with_conj(Conj::No, rhs.as_mut(), PAR, MemStack::new(&mut scratch));
        for (c, &(slot, b)) in chunk.iter().enumerate() {
            out[slot] = SMatrix::<f64, D, D>::from_fn(|r, q| rhs[(D * b + r, D * c + q)]);
        }
    }
    Ok(out)
}
