//! gRPC adapter: `loopd.v1.LoopClosure` over the service layer.

pub mod admin;
pub mod convert;
pub mod status;
mod stream;

use std::sync::Arc;
use std::time::Instant;

use loopd_proto::v1 as pb;
use loopd_proto::v1::loop_closure_server::{LoopClosure, LoopClosureServer};
use tokio::sync::watch;
use tonic::{Request, Response, Status, Streaming};

use crate::auth::Principal;
use crate::service::Service;
use status::status;

/// The tonic service.
#[derive(Clone)]
pub struct GrpcApi {
    service: Arc<Service>,
    shutdown: watch::Receiver<bool>,
}

impl GrpcApi {
    /// An adapter over `service`; open streams end when `shutdown` turns true.
    pub fn new(service: Arc<Service>, shutdown: watch::Receiver<bool>) -> Self {
        GrpcApi { service, shutdown }
    }

    /// The tonic server with the message-size limit applied to requests.
    pub fn into_server(self, max_message_bytes: usize) -> LoopClosureServer<Self> {
        LoopClosureServer::new(self)
            .max_decoding_message_size(max_message_bytes)
            .max_encoding_message_size(max_message_bytes.saturating_mul(4))
    }

    /// The caller of `req`, from its `authorization` metadata.
    async fn caller<T>(&self, req: &Request<T>) -> Result<Principal, Status> {
        let value = match req.metadata().get("authorization") {
            None => None,
            Some(v) => Some(v.to_str().map_err(|_| {
                Status::unauthenticated(
                    "the authorization metadata must be ASCII: `Bearer <token>`",
                )
            })?),
        };
        self.service.authenticate(value).await.map_err(status)
    }

    fn timed<T>(
        &self,
        method: &str,
        start: Instant,
        r: crate::error::Result<T>,
    ) -> Result<Response<T>, Status> {
        self.service
            .metrics()
            .observe("grpc", method, start.elapsed().as_secs_f64());
        r.map(Response::new).map_err(status)
    }
}

type EventStream = std::pin::Pin<
    Box<dyn futures::Stream<Item = Result<pb::StreamKeyframesResponse, Status>> + Send>,
>;

#[tonic::async_trait]
impl LoopClosure for GrpcApi {
    async fn create_session(
        &self,
        req: Request<pb::CreateSessionRequest>,
    ) -> Result<Response<pb::Session>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = match convert::new_session(req.into_inner()) {
            Ok(n) => self
                .service
                .create_session(&who, n)
                .await
                .map(|s| convert::session_out(&s)),
            Err(e) => Err(e),
        };
        self.timed("CreateSession", t, r)
    }

    async fn get_session(
        &self,
        req: Request<pb::GetSessionRequest>,
    ) -> Result<Response<pb::Session>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = self
            .service
            .get_session(&who, &req.into_inner().session_id)
            .await
            .map(|s| convert::session_out(&s));
        self.timed("GetSession", t, r)
    }

    async fn list_sessions(
        &self,
        req: Request<pb::ListSessionsRequest>,
    ) -> Result<Response<pb::ListSessionsResponse>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let map = req.into_inner().map;
        let r = self
            .service
            .list_sessions(&who, if map.is_empty() { None } else { Some(map) })
            .await
            .map(|v| pb::ListSessionsResponse {
                sessions: v.iter().map(convert::session_out).collect(),
            });
        self.timed("ListSessions", t, r)
    }

    async fn delete_session(
        &self,
        req: Request<pb::DeleteSessionRequest>,
    ) -> Result<Response<pb::DeleteSessionResponse>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = self
            .service
            .delete_session(&who, &req.into_inner().session_id)
            .await
            .map(|n| pb::DeleteSessionResponse {
                deleted_keyframes: n,
            });
        self.timed("DeleteSession", t, r)
    }

    type StreamKeyframesStream = EventStream;

    async fn stream_keyframes(
        &self,
        req: Request<Streaming<pb::StreamKeyframesRequest>>,
    ) -> Result<Response<Self::StreamKeyframesStream>, Status> {
        let who = self.caller(&req).await?;
        let slot = self.service.open_stream(&who).map_err(status)?;
        let out = stream::spawn(
            self.service.clone(),
            who,
            slot,
            req.into_inner(),
            self.shutdown.clone(),
        );
        Ok(Response::new(Box::pin(out)))
    }

    async fn add_keyframe(&self, req: Request<pb::Keyframe>) -> Result<Response<pb::Ack>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = match convert::keyframe(req.into_inner()) {
            Ok(kf) => {
                let sid = kf.session_id.clone();
                self.service
                    .add_keyframe(&who, kf)
                    .await
                    .map(|a| convert::ack_out(&sid, &a, false))
            }
            Err(e) => {
                self.service.metrics().keyframes_received.inc();
                self.service.metrics().reject(e.kind_label());
                Err(e)
            }
        };
        self.timed("AddKeyframe", t, r)
    }

    async fn get_trajectory(
        &self,
        req: Request<pb::GetTrajectoryRequest>,
    ) -> Result<Response<pb::Trajectory>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = self
            .service
            .trajectory(&who, &req.into_inner().session_id)
            .await
            .map(|t| convert::trajectory_out(&t));
        self.timed("GetTrajectory", t, r)
    }

    async fn list_keyframes(
        &self,
        req: Request<pb::ListKeyframesRequest>,
    ) -> Result<Response<pb::ListKeyframesResponse>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let q = req.into_inner();
        let r = self
            .service
            .keyframes(&who, &q.session_id, q.after_keyframe_id, q.limit)
            .await
            .map(|v| pb::ListKeyframesResponse {
                keyframes: v.iter().map(convert::keyframe_info_out).collect(),
            });
        self.timed("ListKeyframes", t, r)
    }

    async fn get_keyframe_image(
        &self,
        req: Request<pb::GetKeyframeImageRequest>,
    ) -> Result<Response<pb::KeyframeImage>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let q = req.into_inner();
        let r = self
            .service
            .keyframe_image(&who, &q.session_id, q.keyframe_id)
            .await
            .map(|(f, data)| pb::KeyframeImage {
                format: f.as_str().to_string(),
                data,
            });
        self.timed("GetKeyframeImage", t, r)
    }

    async fn list_loops(
        &self,
        req: Request<pb::ListLoopsRequest>,
    ) -> Result<Response<pb::ListLoopsResponse>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = self
            .service
            .loops(&who, &req.into_inner().session_id)
            .await
            .map(|v| pb::ListLoopsResponse {
                loops: v.iter().map(convert::loop_out).collect(),
            });
        self.timed("ListLoops", t, r)
    }

    async fn get_threshold(
        &self,
        req: Request<pb::GetThresholdRequest>,
    ) -> Result<Response<pb::ThresholdState>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let sid = req.into_inner().session_id;
        let r = self
            .service
            .threshold(&who, &sid)
            .await
            .map(|t| convert::threshold_out(&sid, &t));
        self.timed("GetThreshold", t, r)
    }

    async fn get_pipeline_status(
        &self,
        req: Request<pb::GetPipelineStatusRequest>,
    ) -> Result<Response<pb::PipelineStatus>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = self
            .service
            .pipeline_status(&who, &req.into_inner().session_id)
            .await
            .map(|s| convert::pipeline_status_out(&s));
        self.timed("GetPipelineStatus", t, r)
    }

    async fn get_map(&self, req: Request<pb::GetMapRequest>) -> Result<Response<pb::Map>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = self
            .service
            .map(&who, &req.into_inner().map)
            .await
            .map(|m| convert::map_out(&m));
        self.timed("GetMap", t, r)
    }

    async fn list_maps(
        &self,
        req: Request<pb::ListMapsRequest>,
    ) -> Result<Response<pb::ListMapsResponse>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = self
            .service
            .list_maps(&who)
            .await
            .map(|v| pb::ListMapsResponse {
                maps: v.iter().map(convert::map_summary_out).collect(),
            });
        self.timed("ListMaps", t, r)
    }

    async fn create_map(
        &self,
        req: Request<pb::CreateMapRequest>,
    ) -> Result<Response<pb::MapSummary>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let q = req.into_inner();
        let r = self
            .service
            .create_map(
                &who,
                crate::domain::NewMap {
                    name: q.name,
                    metadata: q.metadata.into_iter().collect(),
                },
            )
            .await
            .map(|m| convert::map_summary_out(&m));
        self.timed("CreateMap", t, r)
    }

    async fn update_map(
        &self,
        req: Request<pb::UpdateMapRequest>,
    ) -> Result<Response<pb::MapSummary>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let q = req.into_inner();
        let update = crate::domain::MapUpdate {
            name: q.name,
            metadata: q.replace_metadata.then(|| q.metadata.into_iter().collect()),
        };
        let r = self
            .service
            .update_map(&who, &q.map, update)
            .await
            .map(|m| convert::map_summary_out(&m));
        self.timed("UpdateMap", t, r)
    }

    async fn delete_map(
        &self,
        req: Request<pb::DeleteMapRequest>,
    ) -> Result<Response<pb::DeleteMapResponse>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let q = req.into_inner();
        let r = self
            .service
            .delete_map(&who, &q.map, q.vacuum)
            .await
            .map(|d| pb::DeleteMapResponse {
                deleted_sessions: d.sessions,
                deleted_keyframes: d.keyframes,
            });
        self.timed("DeleteMap", t, r)
    }

    async fn merge_maps(
        &self,
        req: Request<pb::MergeMapsRequest>,
    ) -> Result<Response<pb::MapSummary>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let q = req.into_inner();
        let r = self
            .service
            .merge_maps(&who, &q.map, &q.from)
            .await
            .map(|m| convert::map_summary_out(&m));
        self.timed("MergeMaps", t, r)
    }

    async fn move_session(
        &self,
        req: Request<pb::MoveSessionRequest>,
    ) -> Result<Response<pb::MoveSessionResponse>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let q = req.into_inner();
        let r = self
            .service
            .move_session(&who, &q.session_id, &q.map)
            .await
            .map(|m| pb::MoveSessionResponse {
                from_map: m.from_map,
                to_map: m.to_map,
                loops_removed: m.loops_removed,
            });
        self.timed("MoveSession", t, r)
    }

    async fn query_place(
        &self,
        req: Request<pb::QueryPlaceRequest>,
    ) -> Result<Response<pb::QueryPlaceResponse>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = match convert::place_query(req.into_inner()) {
            Ok(q) => self
                .service
                .query_place(&who, q)
                .await
                .map(|h| convert::place_hits_out(&h)),
            Err(e) => Err(e),
        };
        self.timed("QueryPlace", t, r)
    }
}
