//! The `StreamKeyframes` handler: one task per stream that stores each incoming message in order,
//! answers it with `Ack` (after the commit) or `Rejected`, and forwards the loop and trajectory
//! events of every session the stream has named.

use std::collections::HashSet;
use std::sync::Arc;

use futures::StreamExt;
use loopd_proto::v1 as pb;
use tokio::sync::{mpsc, watch};
use tokio_stream::StreamMap;
use tokio_stream::wrappers::{BroadcastStream, ReceiverStream, errors::BroadcastStreamRecvError};
use tonic::{Status, Streaming};

use super::convert;
use super::status::code;
use crate::auth::Principal;
use crate::domain::Event;
use crate::error::Error;
use crate::service::{Service, StreamSlot};

use pb::stream_keyframes_request::Item;
use pb::stream_keyframes_response::Event as Out;

type Reply = Result<pb::StreamKeyframesResponse, Status>;

/// Starts the stream's task and returns the outgoing half.
pub fn spawn(
    service: Arc<Service>,
    who: Principal,
    slot: StreamSlot,
    inbound: Streaming<pb::StreamKeyframesRequest>,
    shutdown: watch::Receiver<bool>,
) -> ReceiverStream<Reply> {
    let (tx, rx) = mpsc::channel(64);
    tokio::spawn(async move {
        run(service, who, inbound, shutdown, tx).await;
        drop(slot);
    });
    ReceiverStream::new(rx)
}

fn reply(event: Out) -> Reply {
    Ok(pb::StreamKeyframesResponse { event: Some(event) })
}

fn rejected(session_id: &str, keyframe_id: u64, e: &Error) -> Reply {
    rejected_batch(session_id, keyframe_id, 0, e)
}

fn rejected_batch(session_id: &str, keyframe_id: u64, pose_batch_id: u64, e: &Error) -> Reply {
    reply(Out::Rejected(pb::Rejected {
        pose_batch_id,
        session_id: session_id.to_string(),
        keyframe_id,
        code: code(e) as i32,
        message: e.to_string(),
        retry_after_ms: match e {
            Error::RateLimited { retry_after_ms, .. } => *retry_after_ms,
            _ => 0,
        },
    }))
}

fn event_out(e: Event) -> Out {
    match e {
        Event::LoopClosed(l) => Out::LoopClosed(convert::loop_closed_out(&l)),
        Event::TrajectoryUpdated(t) => Out::TrajectoryUpdate(pb::TrajectoryUpdate {
            trajectory: Some(convert::trajectory_out(&t)),
        }),
    }
}

async fn run(
    service: Arc<Service>,
    who: Principal,
    mut inbound: Streaming<pb::StreamKeyframesRequest>,
    mut shutdown: watch::Receiver<bool>,
    tx: mpsc::Sender<Reply>,
) {
    service.metrics().streams_active.inc();
    let mut attached: HashSet<String> = HashSet::new();
    let mut events: StreamMap<String, BroadcastStream<Event>> = StreamMap::new();
    // The stream's token is re-checked when one is revoked and every few seconds (revoked
    // offline, or expired): a stream of a token that is no longer valid ends UNAUTHENTICATED.
    let mut revocations = service.revocations();
    let mut recheck = tokio::time::interval(std::time::Duration::from_secs(
        crate::service::STREAM_TOKEN_CHECK_SECS,
    ));
    recheck.reset();
    loop {
        tokio::select! {
            biased;
            _ = shutdown.changed() => {
                let _ = tx.send(Err(Status::unavailable("the server is shutting down; reconnect and resend unacknowledged keyframes"))).await;
                break;
            }
            check = async {
                tokio::select! {
                    r = revocations.changed() => if r.is_err() { std::future::pending::<()>().await },
                    _ = recheck.tick() => {}
                }
            } => {
                let () = check;
                if let Err(e) = service.still_valid(&who).await {
                    tracing::info!(token = who.label(), error = %e, "ending a stream whose token is no longer valid");
                    let _ = tx.send(Err(super::status::status(e))).await;
                    break;
                }
            }
            msg = inbound.message() => {
                let msg = match msg {
                    Ok(Some(m)) => m,
                    Ok(None) => break,
                    Err(status) => {
                        // A decoding failure (for example a message over the size limit) ends the
                        // stream with the status that names it.
                        tracing::debug!(%status, "keyframe stream ended with an error");
                        let _ = tx.send(Err(status)).await;
                        break;
                    }
                };
                let Some(item) = msg.item else {
                    let e = Error::invalid("item", "is required: send a keyframe, pose_update, pose_batch or attach");
                    if tx.send(rejected("", 0, &e)).await.is_err() { break; }
                    continue;
                };
                let (session_id, answer) = handle(&service, &who, item).await;
                if !session_id.is_empty()
                    && !attached.contains(&session_id)
                    && let Ok(rx) = service.subscribe(&who, &session_id).await
                {
                    attached.insert(session_id.clone());
                    events.insert(session_id.clone(), BroadcastStream::new(rx));
                    // A (re)connecting client gets the latest revision once it attaches.
                    if let Ok(t) = service.trajectory(&who, &session_id).await
                        && t.revision > 0
                        && tx.send(reply(event_out(Event::TrajectoryUpdated(t)))).await.is_err()
                    {
                        break;
                    }
                }
                if let Some(answer) = answer
                    && tx.send(answer).await.is_err()
                {
                    break;
                }
            }
            Some((session_id, ev)) = events.next(), if !events.is_empty() => {
                let out = match ev {
                    Ok(ev) => event_out(ev),
                    Err(BroadcastStreamRecvError::Lagged(n)) => {
                        tracing::warn!(session = %session_id, missed = n, "stream lagged behind its events; sending the trajectory");
                        match service.trajectory(&who, &session_id).await {
                            Ok(t) => event_out(Event::TrajectoryUpdated(t)),
                            Err(_) => continue,
                        }
                    }
                };
                if tx.send(reply(out)).await.is_err() { break; }
            }
        }
    }
    service.metrics().streams_active.dec();
}

/// Handles one message; returns the session it names and the answer to send (none for `Attach`).
async fn handle(service: &Service, who: &Principal, item: Item) -> (String, Option<Reply>) {
    match item {
        Item::Keyframe(k) => {
            let sid = k.session_id.clone();
            let kid = k.keyframe_id;
            let result = match convert::keyframe(k) {
                Ok(kf) => service.add_keyframe(who, kf).await,
                Err(e) => {
                    service.metrics().keyframes_received.inc();
                    service.metrics().reject(e.kind_label());
                    Err(e)
                }
            };
            match result {
                Ok(ack) => (
                    sid.clone(),
                    Some(reply(Out::Ack(convert::ack_out(&sid, &ack, false)))),
                ),
                Err(e) => {
                    tracing::info!(session = %sid, keyframe = kid, error = %e, "keyframe rejected");
                    let attach = if matches!(
                        e,
                        Error::NotFound {
                            kind: "session",
                            ..
                        }
                    ) {
                        String::new()
                    } else {
                        sid.clone()
                    };
                    (attach, Some(rejected(&sid, kid, &e)))
                }
            }
        }
        Item::PoseUpdate(u) => {
            let sid = u.session_id.clone();
            let kid = u.keyframe_id;
            let result = match convert::pose_update(u, "pose_update") {
                Ok(u) => service.update_pose(who, &sid, u).await,
                Err(e) => Err(e),
            };
            match result {
                Ok(ack) => (
                    sid.clone(),
                    Some(reply(Out::Ack(convert::ack_out(&sid, &ack, true)))),
                ),
                Err(e) => (String::new(), Some(rejected(&sid, kid, &e))),
            }
        }
        Item::PoseBatch(b) => {
            let (sid, batch_id) = (b.session_id.clone(), b.batch_id);
            let result = match convert::pose_batch(b) {
                Ok(poses) => service.update_poses(who, &sid, poses, "pose_batch").await,
                Err(e) => Err(e),
            };
            match result {
                Ok(()) => (
                    sid.clone(),
                    Some(reply(Out::Ack(pb::Ack {
                        session_id: sid,
                        keyframe_id: 0,
                        duplicate: false,
                        pose_update: true,
                        pose_batch_id: batch_id,
                    }))),
                ),
                Err(e) => (String::new(), Some(rejected_batch(&sid, 0, batch_id, &e))),
            }
        }
        Item::Attach(a) => match service.subscribe(who, &a.session_id).await {
            Ok(_) => (a.session_id, None),
            Err(e) => (String::new(), Some(rejected(&a.session_id, 0, &e))),
        },
    }
}
