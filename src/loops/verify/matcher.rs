//! The matcher verification calls: LightGlue in the server, a stand-in in tests.

use loopd_features::MatchInput;

use crate::error::Result;

/// Matches two feature sets: `(index in a, index in b)` pairs.
pub trait PairMatcher {
    /// Runs the matcher.
    fn pairs(&self, a: MatchInput<'_>, b: MatchInput<'_>) -> Result<Vec<[u32; 2]>>;
}
