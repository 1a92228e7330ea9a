//! HTTP/JSON adapter (axum) over the service layer, for curl and dashboards.
//!
//! Routes are listed in [`ROUTES`] and documented in `openapi.json` (served at
//! `/v1/openapi.json`); a test checks that the two agree.

mod status;
pub mod types;

use std::sync::Arc;
use std::time::Instant;

use axum::extract::rejection::QueryRejection;
use axum::extract::{DefaultBodyLimit, FromRequestParts, MatchedPath, Path, Query, Request, State};
use axum::http::request::Parts;
use axum::http::{HeaderMap, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::Deserialize;

use base64::Engine;

use crate::auth::{NewToken, Principal};
use crate::domain::{Depth, KeyframeInput, MapUpdate, NewMap, NewSession, PlaceQuery};
use crate::error::Error;
use crate::service::Service;
pub use status::{ApiError, status_code};

/// The OpenAPI 3 document of this API.
pub const OPENAPI_JSON: &str = include_str!("openapi.json");

/// Every route: (method, path in OpenAPI syntax).
pub const ROUTES: &[(&str, &str)] = &[
    ("get", "/healthz"),
    ("get", "/livez"),
    ("get", "/readyz"),
    ("get", "/metrics"),
    ("get", "/v1/openapi.json"),
    ("get", "/v1/sessions"),
    ("post", "/v1/sessions"),
    ("get", "/v1/sessions/{id}"),
    ("delete", "/v1/sessions/{id}"),
    ("get", "/v1/sessions/{id}/keyframes"),
    ("post", "/v1/sessions/{id}/keyframes"),
    ("get", "/v1/sessions/{id}/keyframes/{kf}/image"),
    ("get", "/v1/sessions/{id}/trajectory"),
    ("get", "/v1/sessions/{id}/loops"),
    ("get", "/v1/sessions/{id}/threshold"),
    ("get", "/v1/sessions/{id}/pipeline"),
    ("post", "/v1/sessions/{id}/move"),
    ("get", "/v1/maps"),
    ("post", "/v1/maps"),
    ("get", "/v1/maps/{id}"),
    ("patch", "/v1/maps/{id}"),
    ("delete", "/v1/maps/{id}"),
    ("post", "/v1/maps/{id}/merge"),
    ("post", "/v1/query"),
    ("get", "/v1/tokens"),
    ("post", "/v1/tokens"),
    ("delete", "/v1/tokens/{id}"),
];

/// Routes that answer without a token (liveness, readiness, the API description).
pub const OPEN_ROUTES: &[(&str, &str)] = &[
    ("get", "/healthz"),
    ("get", "/livez"),
    ("get", "/readyz"),
    ("get", "/v1/openapi.json"),
];

/// Options of the HTTP adapter.
#[derive(Debug, Clone, Copy)]
pub struct HttpOptions {
    /// Largest accepted body, bytes.
    pub max_body_bytes: usize,
    /// Whether `/metrics` needs a token (admin or unscoped viewer).
    pub protect_metrics: bool,
    /// Deadline of a request (zero: none).
    pub request_timeout: std::time::Duration,
}

#[derive(Clone)]
struct AppState {
    service: Arc<Service>,
    options: HttpOptions,
}

impl std::ops::Deref for AppState {
    type Target = Service;

    fn deref(&self) -> &Service {
        &self.service
    }
}

/// The caller of a request, from its `Authorization` header (checked by the service).
struct Caller(Principal);

impl FromRequestParts<AppState> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        Ok(Caller(authenticate(state, &parts.headers).await?))
    }
}

async fn authenticate(state: &AppState, headers: &HeaderMap) -> Result<Principal, Error> {
    let value = match headers.get(header::AUTHORIZATION) {
        None => None,
        Some(v) => Some(v.to_str().map_err(|_| {
            Error::Unauthenticated(
                "the Authorization header must be ASCII: `Bearer <token>`".into(),
            )
        })?),
    };
    state.service.authenticate(value).await
}

type ApiResult<T> = Result<T, ApiError>;

/// The router, with the body limit applied.
pub fn router(service: Arc<Service>, options: HttpOptions) -> Router {
    let state = AppState { service, options };
    Router::new()
        .route("/healthz", get(readyz))
        .route("/livez", get(livez))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/v1/openapi.json", get(openapi))
        .route("/v1/sessions", get(list_sessions).post(create_session))
        .route("/v1/sessions/{id}", get(get_session).delete(delete_session))
        .route(
            "/v1/sessions/{id}/keyframes",
            get(list_keyframes).post(add_keyframe),
        )
        .route(
            "/v1/sessions/{id}/keyframes/{kf}/image",
            get(keyframe_image),
        )
        .route("/v1/sessions/{id}/trajectory", get(trajectory))
        .route("/v1/sessions/{id}/loops", get(loops))
        .route("/v1/sessions/{id}/threshold", get(threshold))
        .route("/v1/sessions/{id}/pipeline", get(pipeline_status))
        .route("/v1/sessions/{id}/move", axum::routing::post(move_session))
        .route("/v1/maps", get(list_maps).post(create_map))
        .route("/v1/maps/{id}/merge", axum::routing::post(merge_maps))
        .route(
            "/v1/maps/{id}",
            get(map).patch(update_map).delete(delete_map),
        )
        .route("/v1/query", axum::routing::post(query_place))
        .route("/v1/tokens", get(list_tokens).post(create_token))
        .route("/v1/tokens/{id}", axum::routing::delete(revoke_token))
        .layer(middleware::from_fn_with_state(state.clone(), observe))
        .layer(DefaultBodyLimit::max(options.max_body_bytes))
        .with_state(state)
}

async fn observe(State(service): State<AppState>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string());
    let method = req.method().clone();
    let t = Instant::now();
    let deadline = service.options.request_timeout;
    let resp = if deadline.is_zero() {
        next.run(req).await
    } else {
        match tokio::time::timeout(deadline, next.run(req)).await {
            Ok(r) => r,
            Err(_) => ApiError(Error::Unavailable(format!(
                "the request took longer than the server's deadline of {} s; retry, or raise \
                 [server.limits] request_timeout_secs",
                deadline.as_secs()
            )))
            .into_response(),
        }
    };
    let name = format!("{method} {}", route.as_deref().unwrap_or("unmatched"));
    service
        .metrics()
        .observe("http", &name, t.elapsed().as_secs_f64());
    resp
}

/// The process runs and answers.
async fn livez() -> &'static str {
    "ok\n"
}

/// Ready for traffic: not shutting down and the store commits (probed every few seconds).
async fn readyz(State(s): State<AppState>) -> Response {
    match s.not_ready() {
        None => "ok\n".into_response(),
        Some(why) => (
            StatusCode::SERVICE_UNAVAILABLE,
            format!("not ready: {why}\n"),
        )
            .into_response(),
    }
}

async fn metrics(State(service): State<AppState>, headers: HeaderMap) -> ApiResult<Response> {
    if service.options.protect_metrics {
        let who = authenticate(&service, &headers).await?;
        service.authorize_server_read(&who, "/metrics")?;
    }
    Ok((
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        service.render_metrics().await?,
    )
        .into_response())
}

async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/json")], OPENAPI_JSON).into_response()
}

#[derive(Deserialize)]
struct MapQuery {
    map: Option<String>,
}

/// Query parameters that do not parse: a 400 naming them, in the API's JSON error form.
fn query_error(e: QueryRejection) -> Error {
    Error::invalid("query", e.body_text())
}

async fn list_sessions(
    State(s): State<AppState>,
    Caller(who): Caller,
    q: Result<Query<MapQuery>, QueryRejection>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(query_error)?;
    let sessions = s
        .list_sessions(&who, q.map.filter(|m| !m.is_empty()))
        .await?;
    Ok(Json(types::SessionList {
        sessions: sessions.iter().map(Into::into).collect(),
    })
    .into_response())
}

async fn create_session(
    State(s): State<AppState>,
    Caller(who): Caller,
    body: Result<Json<types::CreateSession>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(b) = body.map_err(json_error)?;
    let session = s
        .create_session(
            &who,
            NewSession {
                name: b.name,
                intrinsics: b.intrinsics.into(),
                map: b.map,
                odometry_noise: b.odometry_noise.map(Into::into),
                anchor: crate::validate::session_anchor(
                    b.map_from_session.map(|s| crate::domain::Sim3Pose {
                        pose: s.pose.into(),
                        scale: s.scale,
                    }),
                    b.reference_session_id,
                )?,
            },
        )
        .await?;
    Ok((StatusCode::CREATED, Json(types::Session::from(&session))).into_response())
}

async fn get_session(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    Ok(Json(types::Session::from(&s.get_session(&who, &id).await?)).into_response())
}

async fn delete_session(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let n = s.delete_session(&who, &id).await?;
    Ok(Json(types::Deleted {
        deleted_keyframes: n,
    })
    .into_response())
}

#[derive(Deserialize)]
struct PageQuery {
    after: Option<u64>,
    limit: Option<u32>,
}

async fn list_keyframes(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
    q: Result<Query<PageQuery>, QueryRejection>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(query_error)?;
    if let Some(a) = q.after {
        json_int("after", a)?;
    }
    let keyframes = s
        .keyframes(&who, &id, q.after, q.limit.unwrap_or(0))
        .await?;
    Ok(Json(types::KeyframeList {
        session_id: id,
        keyframes: keyframes.iter().map(Into::into).collect(),
    })
    .into_response())
}

/// A JSON body that could not be read: over the size limit, or malformed.
fn json_error(e: axum::extract::rejection::JsonRejection) -> Error {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        Error::ResourceExhausted(format!(
            "request body over the configured limit: {}",
            e.body_text()
        ))
    } else {
        Error::invalid("body", e.body_text())
    }
}

async fn add_keyframe(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
    body: Result<Json<types::AddKeyframe>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(b) = body.map_err(json_error)?;
    let image = base64::engine::general_purpose::STANDARD
        .decode(b.image_base64.as_bytes())
        .map_err(|e| Error::invalid("image_base64", format!("is not valid base64: {e}")))?;
    json_int("keyframe_id", b.keyframe_id)?;
    json_int("applied_revision", b.applied_revision)?;
    let kf = KeyframeInput {
        session_id: id.clone(),
        keyframe_id: b.keyframe_id,
        timestamp: b.timestamp,
        image,
        world_from_camera: b.world_from_camera.into(),
        depth: b
            .sparse_depth
            .map(|p| Depth::Sparse(p.into_iter().map(Into::into).collect()))
            .unwrap_or(Depth::None),
        applied_revision: b.applied_revision,
    };
    let ack = s.add_keyframe(&who, kf).await?;
    let status = if ack.duplicate {
        StatusCode::OK
    } else {
        StatusCode::CREATED
    };
    let body = types::KeyframeAck {
        session_id: id,
        keyframe_id: ack.keyframe_id,
        duplicate: ack.duplicate,
    };
    Ok((status, Json(body)).into_response())
}

fn parse_kf(kf: &str) -> Result<u64, Error> {
    let v = kf.parse().map_err(|_| {
        Error::invalid(
            "kf",
            format!("`{kf}` is not a keyframe id (an unsigned integer)"),
        )
    })?;
    json_int("kf", v)
}

/// The largest integer a JSON number (an IEEE double) holds exactly: 2^53 − 1.
const JSON_MAX_INT: u64 = (1 << 53) - 1;

/// Ids and counters of the HTTP API stay within [`JSON_MAX_INT`], as its document says: larger ones
/// would reach most JSON clients rounded. (gRPC carries the whole u64 range.)
fn json_int(field: &str, v: u64) -> Result<u64, Error> {
    if v > JSON_MAX_INT {
        Err(Error::invalid(
            field,
            format!(
                "{v} is above 2^53 - 1, the largest integer JSON numbers hold exactly; use the gRPC API"
            ),
        ))
    } else {
        Ok(v)
    }
}

async fn keyframe_image(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path((id, kf)): Path<(String, String)>,
) -> ApiResult<Response> {
    let (format, bytes) = s.keyframe_image(&who, &id, parse_kf(&kf)?).await?;
    Ok(([(header::CONTENT_TYPE, format.mime())], bytes).into_response())
}

#[derive(Deserialize)]
struct FormatQuery {
    format: Option<String>,
}

async fn trajectory(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
    q: Result<Query<FormatQuery>, QueryRejection>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(query_error)?;
    let format = q.format.unwrap_or_else(|| "json".into());
    if format != "json" && format != "tum" {
        return Err(
            Error::invalid("format", format!("must be `json` or `tum`, got `{format}`")).into(),
        );
    }
    let t = s.trajectory(&who, &id).await?;
    Ok(if format == "tum" {
        (
            [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
            t.to_tum(),
        )
            .into_response()
    } else {
        Json(types::Trajectory::from(&t)).into_response()
    })
}

async fn loops(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let loops = s.loops(&who, &id).await?;
    Ok(Json(types::LoopList {
        session_id: id,
        loops: loops.iter().map(Into::into).collect(),
    })
    .into_response())
}

async fn threshold(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let t = s.threshold(&who, &id).await?;
    Ok(Json(types::ThresholdState::new(&id, &t)).into_response())
}

async fn pipeline_status(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    Ok(Json(types::PipelineStatus::from(
        &s.pipeline_status(&who, &id).await?,
    ))
    .into_response())
}

async fn map(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    Ok(Json(types::Map::from(&s.map(&who, &id).await?)).into_response())
}

async fn list_maps(State(s): State<AppState>, Caller(who): Caller) -> ApiResult<Response> {
    let maps = s.list_maps(&who).await?;
    Ok(Json(types::MapList {
        maps: maps.iter().map(Into::into).collect(),
    })
    .into_response())
}

async fn create_map(
    State(s): State<AppState>,
    Caller(who): Caller,
    body: Result<Json<types::CreateMap>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(b) = body.map_err(json_error)?;
    let m = s
        .create_map(
            &who,
            NewMap {
                name: b.name,
                metadata: b.metadata,
            },
        )
        .await?;
    Ok((StatusCode::CREATED, Json(types::MapSummary::from(&m))).into_response())
}

async fn update_map(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
    body: Result<Json<types::UpdateMap>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(b) = body.map_err(json_error)?;
    let m = s
        .update_map(
            &who,
            &id,
            MapUpdate {
                name: b.name,
                metadata: b.metadata,
            },
        )
        .await?;
    Ok(Json(types::MapSummary::from(&m)).into_response())
}

#[derive(Deserialize)]
struct DeleteMapQuery {
    #[serde(default)]
    vacuum: bool,
}

async fn delete_map(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
    q: Result<Query<DeleteMapQuery>, QueryRejection>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(query_error)?;
    let d = s.delete_map(&who, &id, q.vacuum).await?;
    Ok(Json(types::MapDeleted {
        deleted_sessions: d.sessions,
        deleted_keyframes: d.keyframes,
    })
    .into_response())
}

async fn merge_maps(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
    body: Result<Json<types::MergeMaps>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(b) = body.map_err(json_error)?;
    let m = s.merge_maps(&who, &id, &b.from).await?;
    Ok(Json(types::MapSummary::from(&m)).into_response())
}

async fn move_session(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
    body: Result<Json<types::MoveSession>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(b) = body.map_err(json_error)?;
    let m = s.move_session(&who, &id, &b.map).await?;
    Ok(Json(types::SessionMoved {
        from_map: m.from_map,
        to_map: m.to_map,
        loops_removed: m.loops_removed,
    })
    .into_response())
}

async fn query_place(
    State(s): State<AppState>,
    Caller(who): Caller,
    body: Result<Json<types::QueryPlace>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(b) = body.map_err(json_error)?;
    let image = base64::engine::general_purpose::STANDARD
        .decode(b.image_base64.as_bytes())
        .map_err(|e| Error::invalid("image_base64", format!("is not valid base64: {e}")))?;
    let hits = s
        .query_place(
            &who,
            PlaceQuery {
                map: b.map,
                image,
                intrinsics: b.intrinsics.map(Into::into),
                top_k: b.top_k,
                verify: b.verify,
                depth: b.sparse_depth.into_iter().map(Into::into).collect(),
            },
        )
        .await?;
    Ok(Json(types::PlaceHits {
        hits: hits.iter().map(Into::into).collect(),
    })
    .into_response())
}

async fn list_tokens(State(s): State<AppState>, Caller(who): Caller) -> ApiResult<Response> {
    let tokens = s.list_tokens(&who).await?;
    Ok(Json(types::TokenList {
        tokens: tokens.iter().map(Into::into).collect(),
    })
    .into_response())
}

async fn create_token(
    State(s): State<AppState>,
    Caller(who): Caller,
    body: Result<Json<types::CreateToken>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(b) = body.map_err(json_error)?;
    let issued = s
        .create_token(
            &who,
            NewToken {
                name: b.name,
                role: b.role,
                maps: b.maps,
                expires_at: b
                    .expires_in_secs
                    .map(|secs| crate::store::unix_now() + secs),
            },
        )
        .await?;
    Ok((
        StatusCode::CREATED,
        Json(types::CreatedToken {
            token: (&issued.record).into(),
            bearer: issued.token,
        }),
    )
        .into_response())
}

async fn revoke_token(
    State(s): State<AppState>,
    Caller(who): Caller,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let t = s.revoke_token(&who, &id).await?;
    Ok(Json(types::Token::from(&t)).into_response())
}
