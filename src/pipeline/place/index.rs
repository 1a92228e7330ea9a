//! The descriptors of one map, searchable: exact dot-product search in `loopd-index` for dense
//! descriptors, DBoW2's inverted file for bags of words.

use loopd_bovw::BowDatabase;
use loopd_index::{FlatIndex, QueryFilter, SettingsId};

use super::descriptor::PlaceDescriptor;
use crate::error::{Error, Result};

/// Where an indexed descriptor comes from.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct PlaceKey {
    /// Session id.
    pub session_id: String,
    /// Keyframe id.
    pub keyframe_id: u64,
    /// Ordinal of the keyframe in its session.
    pub ordinal: usize,
}

/// A retrieved keyframe with its similarity.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaceMatch {
    /// The keyframe.
    pub key: PlaceKey,
    /// Cosine similarity (dense) or DBoW2 L1 score (bovw).
    pub score: f64,
}

/// The descriptors of one map, searchable.
pub enum PlaceIndex {
    /// Exact dot-product search.
    Dense {
        /// The vectors.
        index: Box<FlatIndex>,
        /// Settings id the index is bound to.
        settings: SettingsId,
        /// Entry `i` of the index.
        entries: Vec<PlaceKey>,
    },
    /// Inverted file.
    Bow {
        /// The database.
        db: BowDatabase,
        /// Entry `i` of the database.
        entries: Vec<PlaceKey>,
    },
}

impl PlaceIndex {
    /// Number of descriptors.
    pub fn len(&self) -> usize {
        match self {
            PlaceIndex::Dense { entries, .. } | PlaceIndex::Bow { entries, .. } => entries.len(),
        }
    }

    /// No descriptor yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Adds a descriptor.
    pub fn add(&mut self, key: PlaceKey, d: &PlaceDescriptor) -> Result<()> {
        match (self, d) {
            (
                PlaceIndex::Dense {
                    index,
                    settings,
                    entries,
                },
                PlaceDescriptor::Dense(v),
            ) => {
                index.add(settings, entries.len() as u64, 0, v)?;
                entries.push(key);
                Ok(())
            }
            (PlaceIndex::Bow { db, entries }, PlaceDescriptor::Bow(b)) => {
                db.add(b);
                entries.push(key);
                Ok(())
            }
            _ => Err(Error::Internal(
                "descriptor kind does not match the index".into(),
            )),
        }
    }

    /// The `k` most similar keyframes that `keep` accepts, best first.
    pub fn search(
        &self,
        d: &PlaceDescriptor,
        k: usize,
        keep: &(dyn Fn(&PlaceKey) -> bool + Sync),
    ) -> Result<Vec<PlaceMatch>> {
        if k == 0 || self.is_empty() {
            return Ok(Vec::new());
        }
        match (self, d) {
            (
                PlaceIndex::Dense {
                    index,
                    settings,
                    entries,
                },
                PlaceDescriptor::Dense(v),
            ) => {
                let pred = |id: u64, _g: u32| entries.get(id as usize).is_some_and(keep);
                let filter = QueryFilter::none().with_predicate(&pred);
                let hits = index.search(settings, v, k, &filter)?;
                Ok(hits
                    .into_iter()
                    .map(|h| PlaceMatch {
                        key: entries[h.id as usize].clone(),
                        score: h.score as f64,
                    })
                    .collect())
            }
            (PlaceIndex::Bow { db, entries }, PlaceDescriptor::Bow(b)) => Ok(db
                .query(b, k, |e| entries.get(e).is_some_and(keep))
                .into_iter()
                .map(|h| PlaceMatch {
                    key: entries[h.entry].clone(),
                    score: h.score,
                })
                .collect()),
            _ => Err(Error::Internal(
                "descriptor kind does not match the index".into(),
            )),
        }
    }
}
