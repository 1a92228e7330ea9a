//! LightGlue as the verification's [`PairMatcher`], timed into the stage metrics.

use std::time::Instant;

use loopd_features::MatchInput;

use super::context::Context;
use crate::error::Result;
use crate::loops::verify::PairMatcher;

/// The models' LightGlue with its settings.
pub(crate) struct Glue<'a> {
    ctx: &'a Context,
}

impl<'a> Glue<'a> {
    /// The matcher of `ctx`'s models (loop detection is on).
    pub fn new(ctx: &'a Context) -> Self {
        Self { ctx }
    }
}

impl PairMatcher for Glue<'_> {
    fn pairs(&self, a: MatchInput<'_>, b: MatchInput<'_>) -> Result<Vec<[u32; 2]>> {
        let m = self.ctx.models()?;
        let t = Instant::now();
        let matches = m.glue.match_features(a, b, &m.glue_config)?;
        self.ctx.observe("lightglue", t.elapsed().as_secs_f64());
        Ok(matches.pairs)
    }
}
