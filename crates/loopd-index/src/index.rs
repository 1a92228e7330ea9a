//! The flat (exhaustive) index: exact top-k by dot product.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use crate::codes::{Int8Codes, QueryCode, dot_f32};
use crate::storage::Rows;
use crate::topk::TopK;
use crate::{DescriptorSettings, Hit, IndexError, Precision, QueryFilter, SettingsId};

/// Tuning of the blocked scan.
#[derive(Debug, Clone, Copy)]
pub struct SearchOptions {
    /// Target size in bytes of one block of rows converted to `f32` (the unit of work of one
    /// thread). Default 512 KiB: fits L2 next to the score block.
    pub block_bytes: usize,
    /// Use the rayon pool (`true`, default) or the calling thread only.
    pub parallel: bool,
}

impl Default for SearchOptions {
    fn default() -> Self {
        Self {
            block_bytes: 512 * 1024,
            parallel: true,
        }
    }
}

/// How a search reads the stored rows. Both are exact: they return the top `k` of the `f32`
/// dot products of the stored values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Scan {
    /// Every row scored in `f32` (a blocked GEMM over the stored values).
    #[default]
    Full,
    /// Every row scored from int8 codes with a per-row error bound; only the rows whose upper
    /// bound reaches the `k`-th best lower bound are rescored in `f32` (see `codes`). Reads one
    /// byte per component instead of two or four, and holds `dim + 12` bytes more per
    /// descriptor ([`Precision::Int8`] rows are their own codes: nothing more). Rescored scores
    /// are plain 8-lane `f32` dot products, so they can differ from [`Scan::Full`]'s GEMM scores
    /// in the last bits.
    Int8Bounded,
}

/// Exact dot-product index over descriptors of one [`DescriptorSettings`].
///
/// Score of stored row `x` for query `q` is `⟨x, q⟩ = Σ_d x_d q_d`, accumulated in `f32` (for
/// L2-normalised descriptors this is the cosine similarity). Results are sorted by score
/// descending, ties by id ascending.
pub struct FlatIndex {
    settings: DescriptorSettings,
    settings_id: SettingsId,
    rows: Rows,
    scan: Scan,
    /// Int8 codes of every row when the scan is [`Scan::Int8Bounded`] and the rows are stored
    /// in `f32` or `f16` (int8 rows are scanned where they are).
    codes: Option<Int8Codes>,
    ids: Vec<u64>,
    groups: Vec<u32>,
    options: SearchOptions,
}

impl FlatIndex {
    /// An empty index for descriptors made with `settings`, stored in `precision`.
    pub fn new(settings: DescriptorSettings, precision: Precision) -> Self {
        let settings_id = settings.id();
        let dim = settings.dim;
        Self {
            settings,
            settings_id,
            rows: Rows::new(precision, dim),
            scan: Scan::Full,
            codes: None,
            ids: Vec::new(),
            groups: Vec::new(),
            options: SearchOptions::default(),
        }
    }

    pub fn with_options(mut self, options: SearchOptions) -> Self {
        self.options = options;
        self
    }

    /// Chooses how searches scan the rows; [`Scan::Int8Bounded`] quantises the rows already
    /// stored and every row added later.
    pub fn with_scan(mut self, scan: Scan) -> Self {
        self.scan = scan;
        self.codes = match scan {
            Scan::Int8Bounded if self.rows.codes().is_none() => {
                let mut codes = Int8Codes::default();
                codes.reserve(self.len(), self.settings.dim);
                self.append_codes(&mut codes, 0, self.len());
                Some(codes)
            }
            _ => None,
        };
        self
    }

    pub fn scan(&self) -> Scan {
        self.scan
    }

    /// The codes an [`Scan::Int8Bounded`] search reads: its own, or the int8 rows themselves.
    fn scan_codes(&self) -> Option<&Int8Codes> {
        match self.scan {
            Scan::Full => None,
            Scan::Int8Bounded => self.codes.as_ref().or(self.rows.codes()),
        }
    }

    /// Quantises stored rows `start..start+count` (the stored values, so `f16` rounding
    /// included) into `codes`, in chunks of 4096 rows. No exact reservation here: rows added one
    /// at a time grow the codes geometrically ([`FlatIndex::reserve`] reserves a known size).
    fn append_codes(&self, codes: &mut Int8Codes, start: usize, count: usize) {
        let dim = self.settings.dim;
        let mut scratch = Vec::new();
        let mut done = 0;
        while done < count {
            let m = (count - done).min(4096);
            let x = self.rows.block(dim, start + done, m, &mut scratch);
            codes.extend(dim, x);
            done += m;
        }
    }

    pub fn settings(&self) -> &DescriptorSettings {
        &self.settings
    }

    /// The id a query must present.
    pub fn settings_id(&self) -> &SettingsId {
        &self.settings_id
    }

    pub fn dim(&self) -> usize {
        self.settings.dim
    }

    pub fn precision(&self) -> Precision {
        self.rows.precision()
    }

    pub fn len(&self) -> usize {
        self.ids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Reserves room for `additional` more descriptors (avoids regrowth copies when the final
    /// size is known).
    pub fn reserve(&mut self, additional: usize) {
        self.rows.reserve(additional, self.settings.dim);
        if let Some(codes) = &mut self.codes {
            codes.reserve(additional, self.settings.dim);
        }
        self.ids.reserve_exact(additional);
        self.groups.reserve_exact(additional);
    }

    /// Bytes held per stored descriptor: values (for [`Precision::Int8`] with 12 bytes of
    /// scale, norm and error) plus 12 bytes of id and group, plus `dim + 12` bytes of int8
    /// codes, scale, norm and error with [`Scan::Int8Bounded`] over `f32` or `f16` rows.
    pub fn bytes_per_descriptor(&self) -> usize {
        let codes = if self.codes.is_some() {
            self.settings.dim + 12
        } else {
            0
        };
        self.rows.bytes_per_row(self.settings.dim) + 8 + 4 + codes
    }

    /// Total heap bytes held (capacity, not length).
    pub fn heap_bytes(&self) -> usize {
        self.rows.bytes()
            + self.codes.as_ref().map_or(0, Int8Codes::bytes)
            + self.ids.capacity() * 8
            + self.groups.capacity() * 4
    }

    fn check_settings(&self, got: &SettingsId) -> Result<(), IndexError> {
        if *got != self.settings_id {
            return Err(IndexError::SettingsMismatch {
                expected: self.settings_id.0.clone(),
                got: got.0.clone(),
            });
        }
        Ok(())
    }

    fn check_values(&self, what: &'static str, values: &[f32], n: usize) -> Result<(), IndexError> {
        let expected = n * self.settings.dim;
        if values.len() != expected {
            return Err(IndexError::DimensionMismatch {
                what,
                expected,
                got: values.len(),
            });
        }
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(IndexError::NonFinite { what, index });
        }
        Ok(())
    }

    /// Appends one descriptor made with `settings`.
    pub fn add(
        &mut self,
        settings: &SettingsId,
        id: u64,
        group: u32,
        descriptor: &[f32],
    ) -> Result<(), IndexError> {
        self.add_batch(settings, &[id], &[group], descriptor)
    }

    /// Appends `ids.len()` descriptors (row-major in `descriptors`).
    pub fn add_batch(
        &mut self,
        settings: &SettingsId,
        ids: &[u64],
        groups: &[u32],
        descriptors: &[f32],
    ) -> Result<(), IndexError> {
        self.check_settings(settings)?;
        if groups.len() != ids.len() {
            return Err(IndexError::DimensionMismatch {
                what: "groups",
                expected: ids.len(),
                got: groups.len(),
            });
        }
        self.check_values("descriptors", descriptors, ids.len())?;
        let start = self.len();
        self.rows.extend(descriptors);
        self.ids.extend_from_slice(ids);
        self.groups.extend_from_slice(groups);
        if let Some(mut codes) = self.codes.take() {
            self.append_codes(&mut codes, start, ids.len());
            debug_assert_eq!(codes.len(), self.len());
            self.codes = Some(codes);
        }
        Ok(())
    }

    /// Top-`k` stored descriptors for one query that `filter` keeps.
    pub fn search(
        &self,
        settings: &SettingsId,
        query: &[f32],
        k: usize,
        filter: &QueryFilter<'_>,
    ) -> Result<Vec<Hit>, IndexError> {
        // One query of exactly `dim` values: a longer slice would be read as a batch.
        self.check_settings(settings)?;
        if query.len() != self.settings.dim {
            return Err(IndexError::DimensionMismatch {
                what: "query",
                expected: self.settings.dim,
                got: query.len(),
            });
        }
        let mut all = self.search_batch(settings, query, k, std::slice::from_ref(filter))?;
        Ok(all.pop().unwrap_or_default())
    }

    /// Top-`k` for each of `queries.len() / dim` queries (row-major). `filters` holds either one
    /// filter for every query, or one per query.
    pub fn search_batch(
        &self,
        settings: &SettingsId,
        queries: &[f32],
        k: usize,
        filters: &[QueryFilter<'_>],
    ) -> Result<Vec<Vec<Hit>>, IndexError> {
        self.check_settings(settings)?;
        if k == 0 {
            return Err(IndexError::ZeroK);
        }
        let dim = self.settings.dim;
        if dim == 0 || !queries.len().is_multiple_of(dim) {
            return Err(IndexError::DimensionMismatch {
                what: "queries (length must be a multiple of dim)",
                expected: dim,
                got: queries.len(),
            });
        }
        let nq = queries.len() / dim;
        self.check_values("queries", queries, nq)?;
        if filters.len() != 1 && filters.len() != nq {
            return Err(IndexError::DimensionMismatch {
                what: "filters (1 or one per query)",
                expected: nq,
                got: filters.len(),
            });
        }
        if nq == 0 {
            return Ok(Vec::new());
        }
        let filter_of = |q: usize| {
            if filters.len() == 1 {
                &filters[0]
            } else {
                &filters[q]
            }
        };
        if let Some(codes) = self.scan_codes() {
            return Ok(self.search_int8(codes, queries, k, &filter_of));
        }

        let n = self.len();
        let block_rows = (self.options.block_bytes / (4 * dim)).clamp(16, 8192);
        let nblocks = n.div_ceil(block_rows);
        // Qᵀ as a dim × nq view of the row-major queries.
        let q_t = MatRef::from_row_major_slice(queries, nq, dim).transpose();

        let scan_block = |mut acc: (Vec<TopK>, Vec<f32>, Vec<f32>), b: usize| {
            let (tops, scratch, scores) = &mut acc;
            let start = b * block_rows;
            let count = block_rows.min(n - start);
            let x = self.rows.block(dim, start, count, scratch);
            scores.resize(count * nq, 0.0);
            // scores (count × nq, column-major) = X_block · Qᵀ
            let xm = MatRef::from_row_major_slice(x, count, dim);
            let s = MatMut::from_column_major_slice_mut(&mut scores[..], count, nq);
            matmul(s, Accum::Replace, xm, q_t, 1.0f32, Par::Seq);
            for (q, top) in tops.iter_mut().enumerate() {
                let f = filter_of(q);
                let trivial = f.is_trivial();
                let col = &scores[q * count..(q + 1) * count];
                for (r, &score) in col.iter().enumerate() {
                    if score < top.threshold() {
                        continue;
                    }
                    let row = start + r;
                    let (id, group) = (self.ids[row], self.groups[row]);
                    if trivial || f.keeps(id, group) {
                        top.push(Hit { id, group, score });
                    }
                }
            }
            acc
        };
        let init = || (vec![TopK::new(k); nq], Vec::new(), Vec::new());
        let merge = |a: Vec<TopK>, b: Vec<TopK>| {
            a.into_iter()
                .zip(b)
                .map(|(x, y)| x.merge(y))
                .collect::<Vec<_>>()
        };
        let tops = if self.options.parallel && nblocks > 1 {
            (0..nblocks)
                .into_par_iter()
                .fold(init, scan_block)
                .map(|acc| acc.0)
                .reduce(|| vec![TopK::new(k); nq], merge)
        } else {
            (0..nblocks).fold(init(), scan_block).0
        };
        Ok(tops.into_iter().map(TopK::into_sorted).collect())
    }

    /// [`Scan::Int8Bounded`]: a parallel pass over the codes keeps, per query, the `k` best
    /// lower bounds `â − e` and every row whose upper bound `â + e` reaches the running `k`-th
    /// lower bound; the rows still reaching the final `k`-th lower bound are rescored in `f32`.
    /// A row of the `f32` top `k` has `f32 score ≥ k-th best score ≥ k-th best lower bound`, so
    /// it is always rescored: the answer equals the exhaustive `f32` answer.
    fn search_int8<'f>(
        &self,
        codes: &Int8Codes,
        queries: &[f32],
        k: usize,
        filter_of: &(dyn Fn(usize) -> &'f QueryFilter<'f> + Sync),
    ) -> Vec<Vec<Hit>> {
        let dim = self.settings.dim;
        let nq = queries.len() / dim;
        let qcodes: Vec<QueryCode> = queries.chunks(dim).map(QueryCode::new).collect();
        let n = self.len();
        let block_rows = (self.options.block_bytes / dim.max(1)).clamp(16, 1 << 16);
        let nblocks = n.div_ceil(block_rows);

        // Per query: the k best lower bounds (rows as ids) and the candidates (row, upper).
        // The scratch holds one block's code dot products.
        type Acc = (Vec<(TopK, Vec<(u32, f32)>)>, Vec<i32>);
        let scan_block = |mut acc: Acc, b: usize| {
            let start = b * block_rows;
            let end = (start + block_rows).min(n);
            let (per_query, dots) = &mut acc;
            for (q, (lower, cands)) in per_query.iter_mut().enumerate() {
                let f = filter_of(q);
                let trivial = f.is_trivial();
                let qc = &qcodes[q];
                qc.dots(codes, dim, start, end, dots);
                for (r, &dot) in (start..end).zip(dots.iter()) {
                    let (approx, bound) = qc.estimate_from(dot, codes.meta(r));
                    if approx + bound < lower.threshold() {
                        continue;
                    }
                    if !trivial && !f.keeps(self.ids[r], self.groups[r]) {
                        continue;
                    }
                    lower.push(Hit {
                        id: r as u64,
                        group: 0,
                        score: approx - bound,
                    });
                    cands.push((r as u32, approx + bound));
                }
            }
            acc
        };
        let init = || -> Acc {
            (
                (0..nq).map(|_| (TopK::new(k), Vec::new())).collect(),
                Vec::new(),
            )
        };
        let merge = |a: Acc, b: Acc| -> Acc {
            let merged =
                a.0.into_iter()
                    .zip(b.0)
                    .map(|((la, mut ca), (lb, cb))| {
                        ca.extend(cb);
                        (la.merge(lb), ca)
                    })
                    .collect();
            (merged, a.1)
        };
        let scanned = if self.options.parallel && nblocks > 1 {
            (0..nblocks)
                .into_par_iter()
                .fold(init, scan_block)
                .reduce(init, merge)
                .0
        } else {
            (0..nblocks).fold(init(), scan_block).0
        };

        scanned
            .into_iter()
            .zip(queries.chunks(dim))
            .map(|((lower, cands), q)| {
                let cut = lower.threshold();
                // The scratch holds an f16 or int8 row widened to f32.
                let rescore = |(mut top, mut scratch): (TopK, Vec<f32>),
                               &(r, upper): &(u32, f32)| {
                    if upper >= cut {
                        let r = r as usize;
                        let x = self.rows.block(dim, r, 1, &mut scratch);
                        top.push(Hit {
                            id: self.ids[r],
                            group: self.groups[r],
                            score: dot_f32(x, q),
                        });
                    }
                    (top, scratch)
                };
                let init = || (TopK::new(k), Vec::new());
                let top = if self.options.parallel && cands.len() > 4096 {
                    cands
                        .par_iter()
                        .fold(init, rescore)
                        .map(|(top, _)| top)
                        .reduce(|| TopK::new(k), TopK::merge)
                } else {
                    cands.iter().fold(init(), rescore).0
                };
                top.into_sorted()
            })
            .collect()
    }
}
