//! Per-query exclusion of stored descriptors.

use std::ops::Range;

/// Exclude the ids in `ids` (half-open), either in every group or only in `group`.
/// Temporal neighbours of a query keyframe `i` in session `s` are
/// `ExcludeRange { group: Some(s), ids: i-rad .. i+rad+1 }`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExcludeRange {
    pub group: Option<u32>,
    pub ids: Range<u64>,
}

/// Which stored entries a query may return. The default keeps everything.
///
/// An entry `(id, group)` is kept when: it is in no [`ExcludeRange`], its group is not in
/// `exclude_groups`, its group is in `only_groups` when that is set, and `predicate(id, group)`
/// returns `true` when a predicate is set.
#[derive(Default, Clone)]
pub struct QueryFilter<'a> {
    pub exclude_ranges: Vec<ExcludeRange>,
    pub exclude_groups: Vec<u32>,
    pub only_groups: Option<Vec<u32>>,
    pub predicate: Option<&'a (dyn Fn(u64, u32) -> bool + Sync)>,
}

impl std::fmt::Debug for QueryFilter<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QueryFilter")
            .field("exclude_ranges", &self.exclude_ranges)
            .field("exclude_groups", &self.exclude_groups)
            .field("only_groups", &self.only_groups)
            .field("predicate", &self.predicate.map(|_| "<fn>"))
            .finish()
    }
}

impl<'a> QueryFilter<'a> {
    /// Keep everything.
    pub fn none() -> Self {
        Self::default()
    }

    /// Exclude the temporal neighbours `|id − center| ≤ radius` of a query in `group`
    /// (DPV-SLAM's `rad = 50` keyframe test).
    pub fn temporal(group: u32, center: u64, radius: u64) -> Self {
        Self::default().exclude_neighbours(group, center, radius)
    }

    /// Adds a temporal exclusion `|id − center| ≤ radius` within `group`.
    pub fn exclude_neighbours(mut self, group: u32, center: u64, radius: u64) -> Self {
        self.exclude_ranges.push(ExcludeRange {
            group: Some(group),
            ids: center.saturating_sub(radius)..center.saturating_add(radius).saturating_add(1),
        });
        self
    }

    /// Adds a predicate; entries for which it returns `false` are dropped.
    pub fn with_predicate(mut self, predicate: &'a (dyn Fn(u64, u32) -> bool + Sync)) -> Self {
        self.predicate = Some(predicate);
        self
    }

    /// Whether this filter keeps everything (lets the scan skip the test).
    pub fn is_trivial(&self) -> bool {
        self.exclude_ranges.is_empty()
            && self.exclude_groups.is_empty()
            && self.only_groups.is_none()
            && self.predicate.is_none()
    }

    /// Whether the entry `(id, group)` may be returned.
    #[inline]
    pub fn keeps(&self, id: u64, group: u32) -> bool {
        for r in &self.exclude_ranges {
            if r.group.is_none_or(|g| g == group) && r.ids.contains(&id) {
                return false;
            }
        }
        if self.exclude_groups.contains(&group) {
            return false;
        }
        if let Some(only) = &self.only_groups
            && !only.contains(&group)
        {
            return false;
        }
        self.predicate.is_none_or(|p| p(id, group))
    }
}
