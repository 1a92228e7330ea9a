//! The pipeline worker: describes keyframes, queries them for loops and verifies candidates.
//! One thread; every step ends in one committed transaction.

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::time::Instant;

use loopd_features::{
    DescriptorEncoding, FeatureSet, LightGlue, LightGlueConfig, MatchInput, RgbF32,
};
use loopd_geometry::SE3;
use loopd_geometry::triangulate::Pinhole;

use super::candidates::{AcceptedLoop, Candidate, SelectionParams, suppressed};
use super::place::{PlaceDescriptor, PlaceIndex, PlaceKey};
use super::threshold::Verdict;
use super::verify::{
    HostDepth, LiftedPoints, PairMatcher, SparseDepthUse, Triplet, VerifyParams, lift, median,
    two_view_fallback, verify_lifted,
};
use super::{SelectionState, Shared, convert, lock, session_graph_inputs};
use crate::domain::{Depth, DepthPoint, Event, Intrinsics, LoopRecord, PlaceHit, PlaceQuery};
use crate::error::{Error, Result};
use crate::store::{QueryRow, QueuedKeyframe};

/// State shared with request threads (place queries): the map indices.
#[derive(Default)]
pub(crate) struct WorkerState {
    indices: HashMap<String, PlaceIndex>,
}

impl WorkerState {
    pub(crate) fn forget(&mut self, _session_id: &str) {
        // A deleted session's descriptors are dropped with its map's index, rebuilt on next use.
        self.indices.clear();
    }
}

#[derive(Clone)]
struct SessionInfo {
    map: String,
    intrinsics: Intrinsics,
}

/// A keyframe's features with its lifted 3-D points.
struct Lifted {
    features: Arc<FeatureSet>,
    points: LiftedPoints,
    camera: Pinhole,
    /// The points came from the client's depth image, not from triangulation.
    from_client_depth: bool,
}

const FEATURE_CACHE: usize = 48;

/// Caches of the worker thread (or of one place query).
#[derive(Default)]
struct Local {
    sessions: HashMap<String, SessionInfo>,
    ids: HashMap<String, Vec<u64>>,
    features: HashMap<(String, u64), Arc<FeatureSet>>,
    feature_order: VecDeque<(String, u64)>,
    lifted: HashMap<(String, u64), Arc<Lifted>>,
    lifted_order: VecDeque<(String, u64)>,
    odometry: HashMap<String, Vec<loopd_geometry::Sim3>>,
    selection: HashMap<String, SelectionState>,
    accepted: HashMap<String, Vec<AcceptedLoop>>,
}

struct Glue<'a> {
    glue: &'a LightGlue,
    config: LightGlueConfig,
    shared: &'a Shared,
}

impl PairMatcher for Glue<'_> {
    fn pairs(&self, a: MatchInput<'_>, b: MatchInput<'_>) -> Result<Vec<[u32; 2]>> {
        let t = Instant::now();
        let m = self
            .glue
            .match_features(a, b, &self.config)
            .map_err(|e| Error::Internal(format!("LightGlue: {e}")))?;
        self.shared.observe("lightglue", t.elapsed().as_secs_f64());
        Ok(m.pairs)
    }
}

fn models(sh: &Shared) -> Result<&super::Models> {
    sh.models.as_ref().ok_or_else(|| {
        Error::FailedPrecondition(
            "loop detection is off ([pipeline] backend = none): configure a backend".into(),
        )
    })
}

/// The worker loop.
pub(crate) fn run(sh: &Shared) {
    let mut local = Local::default();
    loop {
        let sid = {
            let mut q = lock(&sh.queues);
            loop {
                if sh.stopping() {
                    return;
                }
                if let Some(s) = q.sessions.pop_front() {
                    q.queued.remove(&s);
                    q.busy.insert(s.clone());
                    break s;
                }
                q = sh
                    .wake
                    .wait_timeout(q, std::time::Duration::from_secs(1))
                    .map(|r| r.0)
                    .unwrap_or_else(|p| p.into_inner().0);
            }
        };
        let more = match step(sh, &mut local, &sid) {
            Ok(more) => more,
            Err(Error::NotFound { .. }) => false,
            Err(e) => {
                tracing::error!(session = %sid, error = %e, "pipeline step failed");
                false
            }
        };
        let mut q = lock(&sh.queues);
        q.busy.remove(&sid);
        if more && q.queued.insert(sid.clone()) {
            q.sessions.push_back(sid);
        }
    }
}

fn session_info(sh: &Shared, local: &mut Local, sid: &str) -> Result<SessionInfo> {
    if let Some(i) = local.sessions.get(sid) {
        return Ok(i.clone());
    }
    let s = sh.store.session(sid)?.ok_or_else(|| Error::NotFound {
        kind: "session",
        id: sid.to_string(),
    })?;
    let info = SessionInfo {
        map: s.map,
        intrinsics: s.intrinsics,
    };
    local.sessions.insert(sid.to_string(), info.clone());
    Ok(info)
}

/// One step: describe up to a few keyframes, then query the ones that are ready. Returns whether
/// more work is left.
fn step(sh: &Shared, local: &mut Local, sid: &str) -> Result<bool> {
    const BATCH: u32 = 4;
    let info = session_info(sh, local, sid)?;
    let model = sh.model_id();
    let ids = sh.store.undescribed(sid, &model, BATCH)?;
    for id in &ids {
        if sh.stopping() {
            return Ok(false);
        }
        describe(sh, local, &info, sid, *id)?;
    }
    let mut more = ids.len() == BATCH as usize;
    let (queue, n) = sh.store.unqueried(sid, &model)?;
    let delay = sh.config.query_delay;
    // Keyframes are described in order, so the described ones are a prefix. A query keyframe is
    // lifted (and the lift cached) with the DISK features of its next `neighbours` keyframes:
    // while description lags behind the stream, query it only once they are described, or it
    // would be lifted without them and what is verified would depend on the lag. When every
    // stored keyframe is described, the neighbours that exist are.
    let described = match sh.store.undescribed(sid, &model, 1)?.first() {
        Some(&id) => Some(ordinal_of(sh, local, sid, id)?),
        None => None,
    };
    let span = sh.config.verification.neighbours.max(1);
    let mut done = 0;
    for q in queue {
        let waits_for_neighbours = described.is_some_and(|d| q.ordinal + span >= d);
        if q.ordinal + delay >= n || waits_for_neighbours || sh.stopping() {
            break;
        }
        query(sh, local, &info, sid, &q)?;
        done += 1;
        if done >= BATCH {
            more = true;
            break;
        }
    }
    Ok(more)
}

fn ensure_index(sh: &Shared, map: &str) -> Result<()> {
    let m = models(sh)?;
    let mut ws = lock(&sh.worker_state);
    if ws.indices.contains_key(map) {
        return Ok(());
    }
    let mut index = m.place.new_index(
        sh.config.index_scan.into(),
        sh.config.index_precision.into(),
    );
    for d in sh.store.map_descriptors(map, &sh.model_id())? {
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
    ws.indices.insert(map.to_string(), index);
    Ok(())
}

fn ids_of<'a>(sh: &Shared, local: &'a mut Local, sid: &str, need: u64) -> Result<&'a [u64]> {
    let stale = local
        .ids
        .get(sid)
        .is_none_or(|v| v.binary_search(&need).is_err());
    if stale {
        local
            .ids
            .insert(sid.to_string(), sh.store.keyframe_ids(sid)?);
    }
    Ok(local.ids.get(sid).map(|v| v.as_slice()).unwrap_or(&[]))
}

fn ordinal_of(sh: &Shared, local: &mut Local, sid: &str, id: u64) -> Result<usize> {
    ids_of(sh, local, sid, id)?
        .binary_search(&id)
        .map_err(|_| Error::NotFound {
            kind: "keyframe",
            id: format!("{sid}/{id}"),
        })
}

fn decode(bytes: &[u8]) -> Result<image::DynamicImage> {
    image::load_from_memory(bytes)
        .map_err(|e| Error::invalid("image", format!("cannot be decoded: {e}")))
}

fn describe(sh: &Shared, local: &mut Local, info: &SessionInfo, sid: &str, id: u64) -> Result<()> {
    let m = models(sh)?;
    let Some((_, bytes, _)) = sh.store.keyframe_payload(sid, id)? else {
        return Ok(());
    };
    let img = decode(&bytes)?;
    // DISK runs once per keyframe: a keyframe described again for another place model (a new
    // vocabulary or whitening, another dense backend) reuses its stored local features.
    let fbytes = match sh.store.local_features(sid, id, &m.local_model_id)? {
        Some(bytes) => bytes,
        None => {
            let t = Instant::now();
            let f = extract(sh, m, &img, &info.intrinsics)?;
            sh.observe("disk", t.elapsed().as_secs_f64());
            f.to_bytes(DescriptorEncoding::F16)
                .map_err(|e| Error::Internal(format!("features: {e}")))?
        }
    };
    // What is stored (f16-rounded) is what every later step uses, so a restart sees the same.
    let f = FeatureSet::from_bytes(&fbytes).map_err(|e| Error::Internal(e.to_string()))?;
    let t = Instant::now();
    let d = m.place.describe(&img, &f)?;
    sh.observe("describe", t.elapsed().as_secs_f64());
    ensure_index(sh, &info.map)?;
    let descriptor = d.to_bytes();
    sh.store.put_features(
        sid,
        id,
        &crate::store::KeyframeFeatures {
            model_id: &sh.model_id(),
            dtype: d.dtype(),
            dim: d.dim(),
            descriptor: &descriptor,
            local_model_id: &m.local_model_id,
            local: &fbytes,
        },
    )?;
    let ordinal = ordinal_of(sh, local, sid, id)?;
    if let Some(index) = lock(&sh.worker_state).indices.get_mut(&info.map) {
        index.add(
            PlaceKey {
                session_id: sid.to_string(),
                keyframe_id: id,
                ordinal,
            },
            &d,
        )?;
    }
    cache_features(local, sid, id, Arc::new(f));
    {
        let mut b = lock(&sh.backlog);
        if let Some(n) = b.get_mut(sid) {
            *n = n.saturating_sub(1);
        }
    }
    sh.room.notify_waiters();
    sh.metrics.keyframes_described.inc();
    Ok(())
}

/// DISK features of an image in full-resolution, *undistorted* pixels (see
/// `VerifyParams::disk_max_side` and [`super::verify::undistort_pixel`]): every later step
/// (LightGlue, triangulation, RANSAC) then works with the ideal pinhole camera `fx fy cx cy`.
fn extract(
    sh: &Shared,
    m: &super::Models,
    img: &image::DynamicImage,
    k: &Intrinsics,
) -> Result<FeatureSet> {
    let rgb = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    let max_side = sh.config.verification.disk_max_side;
    let small = if max_side > 0 && w.max(h) > max_side {
        let (nw, nh) = if w >= h {
            (
                max_side,
                ((h as u64 * max_side as u64) / w as u64).max(1) as u32,
            )
        } else {
            (
                ((w as u64 * max_side as u64) / h as u64).max(1) as u32,
                max_side,
            )
        };
        Some(image::imageops::resize(
            &rgb,
            nw,
            nh,
            image::imageops::FilterType::Triangle,
        ))
    } else {
        None
    };
    let input = small.as_ref().unwrap_or(&rgb);
    let mut f = m
        .disk
        .extract(&RgbF32::from_rgb8(input), &m.disk_config)
        .map_err(|e| Error::Internal(format!("DISK: {e}")))?;
    if small.is_some() {
        let (sx, sy) = (
            w as f32 / input.width() as f32,
            h as f32 / input.height() as f32,
        );
        // Pixel centres: x_full + 0.5 = (x_small + 0.5)·s.
        for k in &mut f.keypoints {
            k[0] = (k[0] + 0.5) * sx - 0.5;
            k[1] = (k[1] + 0.5) * sy - 0.5;
        }
        f.image_width = w;
        f.image_height = h;
    }
    for p in &mut f.keypoints {
        let (u, v) = undistorted(k, p[0] as f64, p[1] as f64);
        *p = [u as f32, v as f32];
    }
    Ok(f)
}

/// An image pixel of camera `k` as the ideal pinhole camera `fx fy cx cy` sees it (unchanged
/// without distortion): the frame every keypoint is stored in.
fn undistorted(k: &Intrinsics, u: f64, v: f64) -> (f64, f64) {
    if k.distortion.is_empty() {
        (u, v)
    } else {
        super::verify::undistort_pixel(k.fx, k.fy, k.cx, k.cy, &k.distortion, u, v)
    }
}

/// Sparse depth points as `(u, v, 1/z)` in undistorted pixels: clients send image pixels, and
/// keypoints are undistorted (see `extract`).
fn undistorted_points<'a>(
    k: &Intrinsics,
    points: impl Iterator<Item = &'a DepthPoint>,
) -> Vec<[f64; 3]> {
    points
        .map(|q| {
            let (u, v) = undistorted(k, q.u as f64, q.v as f64);
            [u, v, q.inverse_depth as f64]
        })
        .collect()
}

fn cache_features(local: &mut Local, sid: &str, id: u64, f: Arc<FeatureSet>) {
    let key = (sid.to_string(), id);
    if local.features.insert(key.clone(), f).is_none() {
        local.feature_order.push_back(key);
    }
    while local.feature_order.len() > FEATURE_CACHE {
        if let Some(k) = local.feature_order.pop_front() {
            local.features.remove(&k);
        }
    }
}

fn features(sh: &Shared, local: &mut Local, sid: &str, id: u64) -> Result<Option<Arc<FeatureSet>>> {
    if let Some(f) = local.features.get(&(sid.to_string(), id)) {
        return Ok(Some(f.clone()));
    }
    let m = models(sh)?;
    let Some(bytes) = sh.store.local_features(sid, id, &m.local_model_id)? else {
        return Ok(None);
    };
    let f = Arc::new(FeatureSet::from_bytes(&bytes).map_err(|e| Error::Storage(e.to_string()))?);
    cache_features(local, sid, id, f.clone());
    Ok(Some(f))
}

fn selection<'a>(sh: &Shared, local: &'a mut Local, sid: &str) -> Result<&'a mut SelectionState> {
    if !local.selection.contains_key(sid) {
        let s = sh.selection_state(sid)?;
        local.selection.insert(sid.to_string(), s);
    }
    Ok(local.selection.get_mut(sid).expect("inserted above"))
}

fn accepted_loops(sh: &Shared, local: &mut Local, map: &str) -> Result<Vec<AcceptedLoop>> {
    if let Some(a) = local.accepted.get(map) {
        return Ok(a.clone());
    }
    let mut out = Vec::new();
    for l in sh.store.map_loops(map, &["accepted", "downweighted"])? {
        let qo = ordinal_of(sh, local, &l.session_id, l.query_keyframe_id);
        let mo = ordinal_of(sh, local, &l.match_session_id, l.match_keyframe_id);
        if let (Ok(qo), Ok(mo)) = (qo, mo) {
            out.push(AcceptedLoop {
                query_session: l.session_id.clone(),
                query_ordinal: qo,
                match_session: l.match_session_id.clone(),
                match_ordinal: mo,
            });
        }
    }
    local.accepted.insert(map.to_string(), out.clone());
    Ok(out)
}

fn selection_params(sh: &Shared) -> SelectionParams {
    SelectionParams {
        temporal_exclusion: sh.config.temporal_exclusion,
        consecutive_hits: sh.config.consecutive_hits,
        suppression_radius: sh.config.suppression_radius,
        consistency_window: sh.config.consistency_window,
    }
}

fn query(
    sh: &Shared,
    local: &mut Local,
    info: &SessionInfo,
    sid: &str,
    q: &QueuedKeyframe,
) -> Result<()> {
    let model = sh.model_id();
    let Some((dtype, bytes)) = sh.store.descriptor(sid, q.keyframe_id, &model)? else {
        return Ok(());
    };
    let d = PlaceDescriptor::from_bytes(&dtype, &bytes)?;
    let accepted = accepted_loops(sh, local, &info.map)?;
    let params = selection_params(sh);
    ensure_index(sh, &info.map)?;
    let t = Instant::now();
    let excl = params.temporal_exclusion;
    let keep = |k: &PlaceKey| {
        if k.session_id == sid {
            k.ordinal + excl <= q.ordinal
        } else {
            true
        }
    };
    let hits = {
        let ws = lock(&sh.worker_state);
        match ws.indices.get(&info.map) {
            Some(index) => index.search(&d, sh.config.top_k.max(1), &keep)?,
            None => Vec::new(),
        }
    };
    sh.observe("retrieve", t.elapsed().as_secs_f64());
    let best = hits
        .into_iter()
        .map(|h| Candidate {
            session_id: h.key.session_id,
            keyframe_id: h.key.keyframe_id,
            ordinal: h.key.ordinal,
            score: h.score,
        })
        .find(|c| !suppressed(sid, q.ordinal, c, &accepted, params.suppression_radius));
    let mut state = selection(sh, local, sid)?.clone();
    let mut row = QueryRow {
        session_id: sid.to_string(),
        keyframe_id: q.keyframe_id,
        model_id: model.clone(),
        candidate: None,
        score: None,
        threshold: None,
        decision: String::new(),
    };
    let mut new_loop = None;
    match best {
        None => {
            state.streak.miss();
            row.decision = "no-candidate".into();
        }
        Some(c) => {
            row.candidate = Some((c.session_id.clone(), c.keyframe_id));
            row.score = Some(c.score);
            match state.threshold.observe(q.keyframe_id, c.score) {
                Verdict::Bootstrapping => {
                    state.streak.miss();
                    row.decision = "bootstrap".into();
                }
                Verdict::Below { threshold } => {
                    state.streak.miss();
                    row.threshold = Some(threshold);
                    row.decision = "below-threshold".into();
                }
                Verdict::Pass { threshold } => {
                    row.threshold = Some(threshold);
                    match state.streak.pass(q.ordinal, q.keyframe_id, c, &params) {
                        None => row.decision = "streak".into(),
                        Some((qo, qid, cand)) => {
                            row.decision = "attempted".into();
                            new_loop = Some(verify_pair(sh, local, sid, qo, qid, &cand)?);
                        }
                    }
                }
            }
        }
    }
    let json = serde_json::to_string(&state).map_err(|e| Error::Internal(e.to_string()))?;
    let loop_id = sh.store.record_query(&row, &json, new_loop.as_ref())?;
    local.selection.insert(sid.to_string(), state);
    sh.metrics.keyframes_queried.inc();
    if let (Some(mut l), Some(id)) = (new_loop, loop_id) {
        l.id = id;
        sh.metrics.count_loop(&l.status);
        if l.status == "accepted" {
            local.accepted.remove(&info.map);
            tracing::info!(
                session = %sid, query = l.query_keyframe_id, matched = %l.match_session_id,
                match_keyframe = l.match_keyframe_id, inliers = l.inliers, similarity = l.similarity,
                "loop accepted"
            );
            if l.match_session_id != l.session_id {
                sh.events
                    .publish(&l.match_session_id, Event::LoopClosed(l.clone()));
            }
            sh.events
                .publish(&l.session_id.clone(), Event::LoopClosed(l));
            sh.request_optimisation(&info.map);
        } else if l.status == "place" {
            tracing::info!(
                session = %sid, query = l.query_keyframe_id, matched = %l.match_session_id,
                match_keyframe = l.match_keyframe_id, inliers = l.inliers, similarity = l.similarity,
                "place recognised (two-view check; no metric transform, not in the pose graph)"
            );
        } else {
            tracing::debug!(session = %sid, query = l.query_keyframe_id, reason = %l.reason, "loop rejected");
        }
    }
    Ok(())
}

fn pinhole(k: &Intrinsics) -> Pinhole {
    Pinhole {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
    }
}

/// A keyframe's stored depth as verification uses it (`p.sparse_depth` decides what sparse
/// points do). Only `points` uses their positions, which are undistorted (clients send image
/// pixels; keypoints are undistorted).
fn host_depth(depth: Depth, k: &Intrinsics, p: &VerifyParams) -> Result<HostDepth> {
    Ok(match depth {
        Depth::None => HostDepth::None,
        Depth::Sparse(points) => {
            let positive = || points.iter().filter(|q| q.inverse_depth > 0.0);
            match (
                median(positive().map(|q| q.inverse_depth as f64).collect()),
                p.sparse_depth,
            ) {
                (None, _) => HostDepth::None,
                (Some(m), SparseDepthUse::Seed) => HostDepth::SparseMedianInverse(m),
                (Some(m), SparseDepthUse::Scale) => HostDepth::SparseScale(m),
                (Some(_), SparseDepthUse::Points) => HostDepth::SparsePoints {
                    points: undistorted_points(k, positive()),
                    radius_px: p.sparse_radius_px,
                },
            }
        }
        Depth::Image { png, scale } => {
            let img = image::load_from_memory(&png)
                .map_err(|e| Error::Storage(format!("stored depth image: {e}")))?
                .to_luma16();
            let (w, h) = img.dimensions();
            HostDepth::Dense {
                width: w as usize,
                height: h as usize,
                depth: img
                    .pixels()
                    .map(|p| (p.0[0] as f64 / scale) as f32)
                    .collect(),
                distortion: k.distortion.clone(),
            }
        }
    })
}

/// Lifts keyframe `ordinal` of session `sid` to 3-D with its neighbours (cached).
/// The keyframes that triangulate keyframe `ordinal` of `sid` (`ids`: the session's keyframe
/// ids), with their poses in its camera frame, chained from the odometry relatives
/// `rel[k] = k_from_(k+1)`: up to `neighbours` keyframes on each side (the triplet k−1, k, k+1
/// when it is 1). Keyframes without local features yet are left out.
fn triangulation_neighbours(
    sh: &Shared,
    local: &mut Local,
    sid: &str,
    ids: &[u64],
    ordinal: usize,
) -> Result<Vec<(Arc<FeatureSet>, SE3)>> {
    let rel = match local.odometry.get(sid) {
        Some(r) if r.len() + 1 >= ids.len() => r.clone(),
        _ => {
            let (_, rel, _, _) = session_graph_inputs(&sh.store, sid)?;
            local.odometry.insert(sid.to_string(), rel.clone());
            rel
        }
    };
    let span = sh.config.verification.neighbours.max(1);
    let mut out = Vec::new();
    let mut host_from = SE3::identity();
    for k in (ordinal.saturating_sub(span)..ordinal).rev() {
        let Some(r) = rel.get(k) else { break };
        // host_from_k = host_from_(k+1) · (k+1)_from_k.
        host_from = host_from.compose(&r.inverse().to_se3());
        if let Some(f) = features(sh, local, sid, ids[k])? {
            out.push((f, host_from));
        }
    }
    let mut host_from = SE3::identity();
    for (k, &kf) in ids.iter().enumerate().skip(ordinal + 1).take(span) {
        let Some(r) = rel.get(k - 1) else { break };
        // host_from_k = host_from_(k−1) · (k−1)_from_k.
        host_from = host_from.compose(&r.to_se3());
        if let Some(f) = features(sh, local, sid, kf)? {
            out.push((f, host_from));
        }
    }
    Ok(out)
}

fn lifted(sh: &Shared, local: &mut Local, sid: &str, ordinal: usize) -> Result<Arc<Lifted>> {
    let m = models(sh)?;
    let ids = match local.ids.get(sid) {
        Some(v) if v.len() > ordinal + 1 => v.clone(),
        _ => {
            let v = sh.store.keyframe_ids(sid)?;
            local.ids.insert(sid.to_string(), v.clone());
            v
        }
    };
    let id = *ids.get(ordinal).ok_or_else(|| Error::NotFound {
        kind: "keyframe",
        id: format!("{sid}/#{ordinal}"),
    })?;
    if let Some(l) = local.lifted.get(&(sid.to_string(), id)) {
        return Ok(l.clone());
    }
    let info = session_info(sh, local, sid)?;
    let host = features(sh, local, sid, id)?
        .ok_or_else(|| Error::Internal(format!("keyframe {sid}/{id} has no local features yet")))?;
    let depth = host_depth(
        sh.store.keyframe_depth(sid, id)?.unwrap_or(Depth::None),
        &info.intrinsics,
        &sh.config.verification,
    )?;
    // A dense depth image lifts the keypoints by itself, as sparse points do with
    // `sparse_depth = "points"`: no neighbour is matched. Otherwise sparse depth seeds (and with
    // "scale" sizes) the triangulation. Only a dense image makes a loop "depth-lifted" (the
    // tighter `loop_sigma`): patch depths are the odometry's own estimates.
    let from_client_depth = matches!(depth, HostDepth::Dense { .. });
    let neighbours = if from_client_depth || matches!(depth, HostDepth::SparsePoints { .. }) {
        Vec::new()
    } else {
        triangulation_neighbours(sh, local, sid, &ids, ordinal)?
    };
    let t = Instant::now();
    let matcher = Glue {
        glue: &m.glue,
        config: m.glue_config,
        shared: sh,
    };
    let camera = pinhole(&info.intrinsics);
    let triplet = Triplet {
        host: &host,
        world_from_host: SE3::identity(),
        neighbours: neighbours.iter().map(|(f, p)| (f.as_ref(), *p)).collect(),
        depth,
        camera,
    };
    let points = lift(&triplet, &matcher, &sh.config.verification)?;
    sh.observe("lift", t.elapsed().as_secs_f64());
    let l = Arc::new(Lifted {
        features: host,
        points,
        camera,
        from_client_depth,
    });
    let key = (sid.to_string(), id);
    local.lifted.insert(key.clone(), l.clone());
    local.lifted_order.push_back(key);
    while local.lifted_order.len() > FEATURE_CACHE {
        if let Some(k) = local.lifted_order.pop_front() {
            local.lifted.remove(&k);
        }
    }
    Ok(l)
}

fn verify_pair(
    sh: &Shared,
    local: &mut Local,
    sid: &str,
    query_ordinal: usize,
    query_id: u64,
    cand: &Candidate,
) -> Result<LoopRecord> {
    let m = models(sh)?;
    let t = Instant::now();
    let qi = lifted(sh, local, sid, query_ordinal)?;
    let mj = lifted(sh, local, &cand.session_id, cand.ordinal)?;
    let matcher = Glue {
        glue: &m.glue,
        config: m.glue_config,
        shared: sh,
    };
    let v = verify_lifted(
        &qi.features,
        &qi.points,
        &mj.features,
        &mj.points,
        (&qi.camera, &mj.camera),
        &matcher,
        &sh.config.verification,
    )?;
    let p = &sh.config.verification;
    // No 3-D geometry to fit a Sim(3) to (no depth, no baseline): the two-view place check.
    let two_view = two_view_fallback(&v, &qi.features, &mj.features, &matcher, p)?;
    sh.observe("verify", t.elapsed().as_secs_f64());
    tracing::debug!(
        session = %sid, query = query_id, matched = cand.keyframe_id, lifted = ?v.lifted,
        pairs = v.pairs, inliers = v.inliers, accepted = v.accepted, two_view = ?two_view,
        "verification"
    );
    let (status, inliers, reason) = match two_view {
        None if v.accepted => ("accepted", v.inliers, v.reason),
        None => ("rejected", v.inliers, v.reason),
        Some(c) if c.accepted => (
            "place",
            c.inliers,
            format!(
                "same place, no metric transform: {}; {}",
                v.reason,
                c.describe(p)
            ),
        ),
        Some(c) => (
            "rejected",
            c.inliers,
            format!("{}; {}", v.reason, c.describe(p)),
        ),
    };
    Ok(LoopRecord {
        id: 0,
        session_id: sid.to_string(),
        query_keyframe_id: query_id,
        match_session_id: cand.session_id.clone(),
        match_keyframe_id: cand.keyframe_id,
        match_from_query: v.match_from_query.as_ref().map(convert::sim3_pose),
        inliers: inliers as u32,
        similarity: cand.score,
        status: status.into(),
        reason,
        depth_lifted: qi.from_client_depth && mj.from_client_depth,
    })
}

/// A place query: the `top_k` keyframes of the map most similar to the image, optionally
/// verified (the query image is lifted with its sparse depth, keyframes with their neighbours).
pub(crate) fn query_place(sh: &Shared, req: &PlaceQuery) -> Result<Vec<PlaceHit>> {
    let m = models(sh)?;
    if sh.store.sessions(Some(&req.map))?.is_empty() {
        return Err(Error::NotFound {
            kind: "map",
            id: req.map.clone(),
        });
    }
    let img = decode(&req.image)?;
    let no_distortion = Intrinsics {
        fx: 1.0,
        fy: 1.0,
        cx: 0.0,
        cy: 0.0,
        distortion: Vec::new(),
        width: 0,
        height: 0,
    };
    let f = extract(
        sh,
        m,
        &img,
        req.intrinsics.as_ref().unwrap_or(&no_distortion),
    )?;
    let t = Instant::now();
    let d = m.place.describe(&img, &f)?;
    sh.observe("describe", t.elapsed().as_secs_f64());
    ensure_index(sh, &req.map)?;
    let k = if req.top_k == 0 { 5 } else { req.top_k };
    let hits = {
        let ws = lock(&sh.worker_state);
        match ws.indices.get(&req.map) {
            Some(index) => index.search(&d, k, &|_| true)?,
            None => Vec::new(),
        }
    };
    let mut out: Vec<PlaceHit> = hits
        .iter()
        .map(|h| PlaceHit {
            session_id: h.key.session_id.clone(),
            keyframe_id: h.key.keyframe_id,
            score: h.score,
            verified: false,
            same_place: false,
            keyframe_from_query: None,
            inliers: 0,
            reason: String::new(),
        })
        .collect();
    if !req.verify {
        return Ok(out);
    }
    let Some(intr) = &req.intrinsics else {
        return Err(Error::invalid(
            "intrinsics",
            "are required with verify=true (the query image is lifted to 3-D with them)",
        ));
    };
    let depth = HostDepth::SparsePoints {
        points: undistorted_points(intr, req.depth.iter()),
        radius_px: 4.0,
    };
    let matcher = Glue {
        glue: &m.glue,
        config: m.glue_config,
        shared: sh,
    };
    let qpoints = lift(
        &Triplet {
            host: &f,
            world_from_host: SE3::identity(),
            neighbours: Vec::new(),
            depth,
            camera: pinhole(intr),
        },
        &matcher,
        &sh.config.verification,
    )?;
    let mut local = Local::default();
    for (hit, h) in out.iter_mut().zip(&hits) {
        let mj = lifted(sh, &mut local, &h.key.session_id, h.key.ordinal)?;
        let v = verify_lifted(
            &f,
            &qpoints,
            &mj.features,
            &mj.points,
            (&pinhole(intr), &mj.camera),
            &matcher,
            &sh.config.verification,
        )?;
        hit.verified = v.accepted;
        hit.inliers = v.inliers as u32;
        hit.keyframe_from_query = v.match_from_query.as_ref().map(convert::sim3_pose);
        let p = &sh.config.verification;
        let reason = match two_view_fallback(&v, &f, &mj.features, &matcher, p)? {
            Some(c) => {
                hit.same_place = c.accepted;
                hit.inliers = c.inliers as u32;
                format!("{}; {}", v.reason, c.describe(p))
            }
            None => v.reason,
        };
        hit.reason = if req.depth.is_empty() && !v.accepted {
            format!("{reason} (send the query's sparse depth to lift it to 3-D)")
        } else {
            reason
        };
    }
    Ok(out)
}
