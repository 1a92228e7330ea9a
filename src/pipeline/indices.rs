//! The maps' place indices: loaded from the store's descriptors on first use, then kept up to
//! date as keyframes are described.

use super::context::Context;
use super::place::{PlaceDescriptor, PlaceKey, PlaceMatch};
use crate::error::Result;
use crate::sync::lock;

/// Loads the index of `map` from the store unless it is loaded.
pub(crate) fn ensure(ctx: &Context, map: &str) -> Result<()> {
    let m = ctx.models()?;
    let mut indices = lock(&ctx.indices);
    if indices.contains_key(map) {
        return Ok(());
    }
    let mut index = m.place.new_index(
        ctx.config.index_scan.into(),
        ctx.config.index_precision.into(),
    );
    for d in ctx.store.map_descriptors(map, &ctx.model_id())? {
        index.add(
            PlaceKey {
                session_id: d.session_id,
                keyframe_id: d.keyframe_id,
                ordinal: d.ordinal,
            },
            &PlaceDescriptor::from_bytes(&d.dtype, &d.data)?,
        )?;
    }
    tracing::info!(map = %map, descriptors = index.len(), "place index loaded");
    indices.insert(map.to_string(), index);
    Ok(())
}

/// Adds a described keyframe to its map's index, if that is loaded.
pub(crate) fn add(ctx: &Context, map: &str, key: PlaceKey, d: &PlaceDescriptor) -> Result<()> {
    match lock(&ctx.indices).get_mut(map) {
        Some(index) => index.add(key, d),
        None => Ok(()),
    }
}

/// The `k` keyframes of `map` most similar to `d` that `keep` accepts (loads the index).
pub(crate) fn search(
    ctx: &Context,
    map: &str,
    d: &PlaceDescriptor,
    k: usize,
    keep: &(dyn Fn(&PlaceKey) -> bool + Sync),
) -> Result<Vec<PlaceMatch>> {
    ensure(ctx, map)?;
    match lock(&ctx.indices).get(map) {
        Some(index) => index.search(d, k, keep),
        None => Ok(Vec::new()),
    }
}
