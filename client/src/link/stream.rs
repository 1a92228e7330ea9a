//! A keyframe stream that survives dropped links: bounded in-flight window, acknowledgement
//! tracking, reconnect and resend.

use std::collections::BTreeMap;
use std::time::Duration;

use loopd_proto::v1 as pb;
use pb::stream_keyframes_request::Item;
use pb::stream_keyframes_response::Event;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

use super::{LinkError, connect};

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
}

/// Sends every keyframe from `input` until it closes and every keyframe is answered, reporting to
/// `events`. Returns when all are acknowledged or refused.
pub async fn run(
    endpoint: super::Target,
    config: LinkConfig,
    mut input: mpsc::Receiver<pb::Keyframe>,
    events: mpsc::Sender<LinkEvent>,
) -> Result<LinkStats, LinkError> {
    let mut pending: BTreeMap<u64, pb::Keyframe> = BTreeMap::new();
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
            let _ = req_tx
                .send(pb::StreamKeyframesRequest {
                    item: Some(Item::Keyframe(kf.clone())),
                })
                .await;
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
            if !input_open && pending.is_empty() {
                // Everything answered: close our half and finish.
                drop(req_tx.take());
                return Ok(stats);
            }
            tokio::select! {
                kf = input.recv(), if input_open && pending.len() < config.max_in_flight => match kf {
                    None => input_open = false,
                    Some(kf) => {
                        pending.insert(kf.keyframe_id, kf.clone());
                        if let Some(tx) = &req_tx
                            && tx.send(pb::StreamKeyframesRequest { item: Some(Item::Keyframe(kf)) }).await.is_err()
                        {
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
                        }
                        Some(Event::Ack(_)) => {}
                        // Over a rate limit: keep it and resend once the server's hint has passed.
                        Some(Event::Rejected(r)) if r.code == tonic::Code::ResourceExhausted as i32 && pending.contains_key(&r.keyframe_id) => {
                            stats.rate_limited += 1;
                            if let (Some(tx), Some(kf)) = (&req_tx, pending.get(&r.keyframe_id)) {
                                let (tx, kf) = (tx.clone(), kf.clone());
                                let wait = Duration::from_millis(r.retry_after_ms.clamp(10, 10_000));
                                tracing::debug!(keyframe = r.keyframe_id, wait_ms = wait.as_millis() as u64, "rate limited; resending later");
                                tokio::spawn(async move {
                                    tokio::time::sleep(wait).await;
                                    let _ = tx.send(pb::StreamKeyframesRequest { item: Some(Item::Keyframe(kf)) }).await;
                                });
                            }
                        }
                        // UNAVAILABLE means the server is going down: keep it and resend later.
                        Some(Event::Rejected(r)) if r.code != tonic::Code::Unavailable as i32 && pending.remove(&r.keyframe_id).is_some() => {
                            stats.rejected += 1;
                            let _ = events.send(LinkEvent::Rejected { keyframe_id: r.keyframe_id, code: r.code, message: r.message }).await;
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
