//! A keyframe stream that survives dropped links: bounded in-flight window, acknowledgement
//! tracking, reconnect and resend, for keyframes and for batches of pose updates.
//!
//! A pose batch names keyframes sent earlier, so it is held back until every keyframe it names
//! is acknowledged (the server answers a batch naming an unknown keyframe with NOT_FOUND and
//! stores none of it); poses of keyframes the server refused are dropped from it. After a
//! reconnect the unacknowledged keyframes are resent first, then the unacknowledged batches.

use std::collections::BTreeMap;
use std::time::Duration;

use loopd_proto::v1 as pb;
use pb::stream_keyframes_request::Item;
use pb::stream_keyframes_response::Event;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

use super::{LinkError, connect};

/// What the link sends.
#[derive(Debug, Clone)]
pub enum Outgoing {
    /// A new keyframe.
    Keyframe(pb::Keyframe),
    /// New poses of keyframes sent before (its `batch_id` unique and at least 1).
    Poses(pb::PoseBatch),
}

/// What the link reports to its user.
#[derive(Debug, Clone)]
pub enum LinkEvent {
    /// A keyframe is durable on the server.
    Acked {
        /// The keyframe.
        keyframe_id: u64,
        /// It had been stored before (a resend after a reconnect).
        duplicate: bool,
    },
    /// The server refused a keyframe; it is not retried.
    Rejected {
        /// The keyframe.
        keyframe_id: u64,
        /// gRPC code.
        code: i32,
        /// The server's explanation.
        message: String,
    },
    /// The server refused a pose batch (none of it was stored); it is not retried.
    PosesRejected {
        /// The batch.
        batch_id: u64,
        /// gRPC code.
        code: i32,
        /// The server's explanation.
        message: String,
    },
    /// A loop was accepted.
    LoopClosed(pb::LoopClosed),
    /// A new trajectory revision.
    TrajectoryUpdate(pb::Trajectory),
    /// The link dropped and is being re-established; `unacknowledged` keyframes will be resent.
    Reconnecting {
        /// Why the link dropped.
        reason: String,
        /// Keyframes waiting for an acknowledgement.
        unacknowledged: usize,
    },
}

/// Link settings.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// Session the keyframes belong to.
    pub session_id: String,
    /// Most keyframes sent but not yet acknowledged.
    pub max_in_flight: usize,
    /// Give up when the server stays unreachable this long.
    pub reconnect_deadline: Duration,
}

/// Totals at the end of a run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Keyframes acknowledged (first time or duplicate).
    pub acknowledged: u64,
    /// Of them, acknowledged as duplicates of a stored keyframe.
    pub duplicates: u64,
    /// Keyframes refused.
    pub rejected: u64,
    /// Reconnections.
    pub reconnects: u64,
    /// Refusals by the server's rate limit (each keyframe was resent after the hint).
    pub rate_limited: u64,
    /// Pose batches acknowledged.
    pub pose_batches: u64,
    /// Pose batches refused.
    pub pose_batches_rejected: u64,
}

/// Pose batches not yet acknowledged: held until the keyframes they name are, then in flight.
#[derive(Debug, Default)]
struct Batches {
    /// Waiting for keyframes, in the order they came.
    held: std::collections::VecDeque<pb::PoseBatch>,
    /// Sent, by batch id.
    in_flight: BTreeMap<u64, pb::PoseBatch>,
    /// Keyframes the server refused: they will never be stored.
    refused: std::collections::HashSet<u64>,
}

impl Batches {
    fn is_empty(&self) -> bool {
        self.held.is_empty() && self.in_flight.is_empty()
    }

    /// The held batches, from the front, that name no pending keyframe: they move to in flight
    /// (without the poses of refused keyframes; a batch left empty is dropped) and are returned.
    fn release(&mut self, pending: &BTreeMap<u64, pb::Keyframe>) -> Vec<pb::PoseBatch> {
        let mut out = Vec::new();
        while let Some(b) = self.held.front() {
            if b.poses.iter().any(|p| pending.contains_key(&p.keyframe_id)) {
                break;
            }
            let mut b = self.held.pop_front().expect("front exists");
            b.poses.retain(|p| !self.refused.contains(&p.keyframe_id));
            if b.poses.is_empty() {
                continue;
            }
            self.in_flight.insert(b.batch_id, b.clone());
            out.push(b);
        }
        out
    }
}

fn keyframe_request(kf: pb::Keyframe) -> pb::StreamKeyframesRequest {
    pb::StreamKeyframesRequest {
        item: Some(Item::Keyframe(kf)),
    }
}

fn batch_request(b: pb::PoseBatch) -> pb::StreamKeyframesRequest {
    pb::StreamKeyframesRequest {
        item: Some(Item::PoseBatch(b)),
    }
}

/// Sends every keyframe and pose batch from `input` until it closes and each is answered,
/// reporting to `events`. Returns when all are acknowledged or refused.
pub async fn run(
    endpoint: super::Target,
    config: LinkConfig,
    mut input: mpsc::Receiver<Outgoing>,
    events: mpsc::Sender<LinkEvent>,
) -> Result<LinkStats, LinkError> {
    let mut pending: BTreeMap<u64, pb::Keyframe> = BTreeMap::new();
    let mut batches = Batches::default();
    let mut stats = LinkStats::default();
    let mut input_open = true;
    let mut first = true;
    loop {
        if !first {
            stats.reconnects += 1;
        }
        first = false;
        let mut client = connect(&endpoint, config.reconnect_deadline).await?;
        let (req_tx, req_rx) =
            mpsc::channel::<pb::StreamKeyframesRequest>(config.max_in_flight + 2);
        let attach = Item::Attach(pb::Attach {
            session_id: config.session_id.clone(),
        });
        let _ = req_tx
            .send(pb::StreamKeyframesRequest { item: Some(attach) })
            .await;
        for kf in pending.values() {
            let _ = req_tx.send(keyframe_request(kf.clone())).await;
        }
        for b in batches.in_flight.values() {
            let _ = req_tx.send(batch_request(b.clone())).await;
        }
        let mut responses = match client.stream_keyframes(ReceiverStream::new(req_rx)).await {
            Ok(r) => r.into_inner(),
            Err(status) => {
                let _ = events
                    .send(LinkEvent::Reconnecting {
                        reason: status.to_string(),
                        unacknowledged: pending.len(),
                    })
                    .await;
                tokio::time::sleep(Duration::from_millis(200)).await;
                continue;
            }
        };
        let mut req_tx = Some(req_tx);
        let reason = loop {
            if !input_open && pending.is_empty() && batches.is_empty() {
                // Everything answered: close our half and finish.
                drop(req_tx.take());
                return Ok(stats);
            }
            tokio::select! {
                out = input.recv(), if input_open && pending.len() < config.max_in_flight => {
                    let requests = match out {
                        None => {
                            input_open = false;
                            Vec::new()
                        }
                        Some(Outgoing::Keyframe(kf)) => {
                            pending.insert(kf.keyframe_id, kf.clone());
                            vec![keyframe_request(kf)]
                        }
                        Some(Outgoing::Poses(b)) => {
                            batches.held.push_back(b);
                            batches.release(&pending).into_iter().map(batch_request).collect()
                        }
                    };
                    if let Some(tx) = &req_tx {
                        let mut closed = false;
                        for r in requests {
                            closed |= tx.send(r).await.is_err();
                        }
                        if closed {
                            break "the request stream closed".to_string();
                        }
                    }
                },
                msg = responses.message() => match msg {
                    Ok(Some(r)) => match r.event {
                        Some(Event::Ack(a)) if !a.pose_update && pending.remove(&a.keyframe_id).is_some() => {
                            stats.acknowledged += 1;
                            stats.duplicates += u64::from(a.duplicate);
                            let _ = events.send(LinkEvent::Acked { keyframe_id: a.keyframe_id, duplicate: a.duplicate }).await;
                            if send_released(&req_tx, &mut batches, &pending).await.is_err() {
                                break "the request stream closed".to_string();
                            }
                        }
                        Some(Event::Ack(a)) if a.pose_batch_id > 0 && batches.in_flight.remove(&a.pose_batch_id).is_some() => {
                            stats.pose_batches += 1;
                        }
                        Some(Event::Ack(_)) => {}
                        Some(Event::Rejected(r)) if r.pose_batch_id > 0 && batches.in_flight.contains_key(&r.pose_batch_id) => {
                            if r.code == tonic::Code::ResourceExhausted as i32 {
                                stats.rate_limited += 1;
                                if let (Some(tx), Some(b)) = (&req_tx, batches.in_flight.get(&r.pose_batch_id)) {
                                    let (tx, b) = (tx.clone(), b.clone());
                                    let wait = Duration::from_millis(r.retry_after_ms.clamp(10, 10_000));
                                    tokio::spawn(async move {
                                        tokio::time::sleep(wait).await;
                                        let _ = tx.send(batch_request(b)).await;
                                    });
                                }
                            } else if r.code != tonic::Code::Unavailable as i32 {
                                batches.in_flight.remove(&r.pose_batch_id);
                                stats.pose_batches_rejected += 1;
                                let _ = events.send(LinkEvent::PosesRejected { batch_id: r.pose_batch_id, code: r.code, message: r.message }).await;
                            }
                        }
                        // Over a rate limit: keep it and resend once the server's hint has passed.
                        Some(Event::Rejected(r)) if r.code == tonic::Code::ResourceExhausted as i32 && pending.contains_key(&r.keyframe_id) => {
                            stats.rate_limited += 1;
                            if let (Some(tx), Some(kf)) = (&req_tx, pending.get(&r.keyframe_id)) {
                                let (tx, kf) = (tx.clone(), kf.clone());
                                let wait = Duration::from_millis(r.retry_after_ms.clamp(10, 10_000));
                                tracing::debug!(keyframe = r.keyframe_id, wait_ms = wait.as_millis() as u64, "rate limited; resending later");
                                tokio::spawn(async move {
                                    tokio::time::sleep(wait).await;
                                    let _ = tx.send(keyframe_request(kf)).await;
                                });
                            }
                        }
                        // UNAVAILABLE means the server is going down: keep it and resend later.
                        Some(Event::Rejected(r)) if r.code != tonic::Code::Unavailable as i32 && pending.remove(&r.keyframe_id).is_some() => {
                            stats.rejected += 1;
                            batches.refused.insert(r.keyframe_id);
                            let _ = events.send(LinkEvent::Rejected { keyframe_id: r.keyframe_id, code: r.code, message: r.message }).await;
                            if send_released(&req_tx, &mut batches, &pending).await.is_err() {
                                break "the request stream closed".to_string();
                            }
                        }
                        Some(Event::Rejected(_)) => {}
                        Some(Event::LoopClosed(l)) => { let _ = events.send(LinkEvent::LoopClosed(l)).await; }
                        Some(Event::TrajectoryUpdate(t)) => {
                            if let Some(t) = t.trajectory { let _ = events.send(LinkEvent::TrajectoryUpdate(t)).await; }
                        }
                        None => {}
                    },
                    Ok(None) => break "the server closed the stream".to_string(),
                    Err(status) => {
                        if status.code() != tonic::Code::Unavailable && status.code() != tonic::Code::Unknown
                            && status.code() != tonic::Code::Cancelled && status.code() != tonic::Code::Internal {
                            // A definite refusal of the stream (e.g. a message over the size limit).
                            return Err(LinkError::Refused { call: "StreamKeyframes", status });
                        }
                        break status.to_string();
                    }
                },
            }
        };
        tracing::warn!(%reason, unacknowledged = pending.len(), "link dropped; reconnecting");
        let _ = events
            .send(LinkEvent::Reconnecting {
                reason,
                unacknowledged: pending.len(),
            })
            .await;
    }
}

/// Sends the held batches that no pending keyframe blocks any more; `Err` when the stream closed.
async fn send_released(
    req_tx: &Option<mpsc::Sender<pb::StreamKeyframesRequest>>,
    batches: &mut Batches,
    pending: &BTreeMap<u64, pb::Keyframe>,
) -> Result<(), ()> {
    let released = batches.release(pending);
    if let Some(tx) = req_tx {
        for b in released {
            tx.send(batch_request(b)).await.map_err(|_| ())?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(id: u64, keyframes: &[u64]) -> pb::PoseBatch {
        pb::PoseBatch {
            session_id: "s".into(),
            batch_id: id,
            poses: keyframes
                .iter()
                .map(|&k| pb::PoseUpdate {
                    keyframe_id: k,
                    ..Default::default()
                })
                .collect(),
        }
    }

    fn pending(ids: &[u64]) -> BTreeMap<u64, pb::Keyframe> {
        ids.iter().map(|&k| (k, pb::Keyframe::default())).collect()
    }

    /// A batch waits for the keyframes it names, batches leave in order, and poses of refused
    /// keyframes are dropped (a batch left empty with them).
    #[test]
    fn batches_wait_for_their_keyframes_and_keep_their_order() {
        let mut b = Batches::default();
        b.held.push_back(batch(1, &[1, 2, 3]));
        b.held.push_back(batch(2, &[1]));
        assert!(b.release(&pending(&[3, 4])).is_empty());
        b.refused.insert(2);
        let out = b.release(&pending(&[4]));
        let ids: Vec<(u64, Vec<u64>)> = out
            .iter()
            .map(|x| (x.batch_id, x.poses.iter().map(|p| p.keyframe_id).collect()))
            .collect();
        assert_eq!(ids, vec![(1, vec![1, 3]), (2, vec![1])]);
        assert_eq!(b.in_flight.len(), 2);
        b.held.push_back(batch(3, &[2]));
        assert!(b.release(&pending(&[])).is_empty());
        assert!(b.held.is_empty());
    }
}
