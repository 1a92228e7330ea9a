//! Exact top-k retrieval by dot product over stored global descriptors.
//!
//! * [`FlatIndex`]: every stored descriptor is scored against the query as a blocked matrix
//!   product `S = X_block · Qᵀ` (faer GEMM per block of rows, blocks spread over rayon threads),
//!   so the answer is *exact* (no approximation beyond the storage precision).
//! * Storage in `f32`, `f16` or int8 codes with a scale per row ([`Precision`]); scores are
//!   always accumulated in `f32`, of the values as stored.
//! * [`Scan::Int8Bounded`]: the scan reads int8 codes and a per-row error bound, and rescores in
//!   `f32` only the rows that can still be in the top `k`: the same exact answer from a quarter
//!   (of `f32`) or half (of `f16`) of the bytes, prefetched ahead of the arithmetic.
//! * The scanned buffers ask the kernel for transparent huge pages, so a scan streams memory
//!   without a page boundary every 4 KiB (`pages`).
//! * Every descriptor belongs to a `(id, group)` pair: `id` is the caller's keyframe id, `group`
//!   a session or map. A [`QueryFilter`] excludes temporal neighbours (id ranges, optionally only
//!   within one group), whole groups, or anything a predicate rejects.
//! * The index is bound to one [`DescriptorSettings`] (model id, dimension, whitening); adding or
//!   querying with a different [`SettingsId`] is refused with [`IndexError::SettingsMismatch`].
//! * [`PcaWhitening`]: PCA-whitening to a lower dimension, fitted on a training set.
//! * [`vpr`]: ground truth and recall@k for visual place recognition benchmarks.

mod codes;
mod error;
mod filter;
mod index;
mod pages;
mod pca;
mod settings;
mod storage;
mod topk;
pub mod vpr;

pub use error::IndexError;
pub use filter::{ExcludeRange, QueryFilter};
pub use index::{FlatIndex, Scan, SearchOptions};
pub use pages::advise_huge_pages;
pub use pca::{PcaWhitening, WhiteningConfig};
pub use settings::{DescriptorSettings, Precision, SettingsId};
pub use topk::Hit;
