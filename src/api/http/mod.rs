//! HTTP/JSON adapter (axum) over the service layer, for curl and dashboards.
//!
//! Routes are listed in [`ROUTES`] and documented in `openapi.json` (served at
//! `/v1/openapi.json`); a test checks that the two agree.

mod status;
pub mod types;

use std::sync::Arc;
use std::time::Instant;

use axum::extract::{DefaultBodyLimit, MatchedPath, Path, Query, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::Deserialize;

use base64::Engine;

use crate::domain::{Depth, KeyframeInput, NewSession, PlaceQuery};
use crate::error::Error;
use crate::service::Service;
pub use status::{ApiError, status_code};

/// The OpenAPI 3 document of this API.
pub const OPENAPI_JSON: &str = include_str!("openapi.json");

/// Every route: (method, path in OpenAPI syntax).
pub const ROUTES: &[(&str, &str)] = &[
    ("get", "/healthz"),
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
    ("get", "/v1/maps/{id}"),
    ("post", "/v1/query"),
];

type AppState = Arc<Service>;
type ApiResult<T> = Result<T, ApiError>;

/// The router, with the body limit applied.
pub fn router(service: Arc<Service>, max_body_bytes: usize) -> Router {
    Router::new()
        .route("/healthz", get(healthz))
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
        .route("/v1/maps/{id}", get(map))
        .route("/v1/query", axum::routing::post(query_place))
        .layer(middleware::from_fn_with_state(service.clone(), observe))
        .layer(DefaultBodyLimit::max(max_body_bytes))
        .with_state(service)
}

async fn observe(State(service): State<AppState>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string());
    let method = req.method().clone();
    let t = Instant::now();
    let resp = next.run(req).await;
    let name = format!("{method} {}", route.as_deref().unwrap_or("unmatched"));
    service
        .metrics()
        .observe("http", &name, t.elapsed().as_secs_f64());
    resp
}

async fn healthz() -> &'static str {
    "ok\n"
}

async fn metrics(State(service): State<AppState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        service.metrics().render(),
    )
        .into_response()
}

async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/json")], OPENAPI_JSON).into_response()
}

#[derive(Deserialize)]
struct MapQuery {
    map: Option<String>,
}

async fn list_sessions(
    State(s): State<AppState>,
    Query(q): Query<MapQuery>,
) -> ApiResult<Response> {
    let sessions = s.list_sessions(q.map.filter(|m| !m.is_empty())).await?;
    Ok(Json(types::SessionList {
        sessions: sessions.iter().map(Into::into).collect(),
    })
    .into_response())
}

async fn create_session(
    State(s): State<AppState>,
    body: Result<Json<types::CreateSession>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(b) = body.map_err(json_error)?;
    let session = s
        .create_session(NewSession {
            name: b.name,
            intrinsics: b.intrinsics.into(),
            map: b.map,
            odometry_noise: b.odometry_noise.map(Into::into),
        })
        .await?;
    Ok((StatusCode::CREATED, Json(types::Session::from(&session))).into_response())
}

async fn get_session(State(s): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(types::Session::from(&s.get_session(&id).await?)).into_response())
}

async fn delete_session(State(s): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    let n = s.delete_session(&id).await?;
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
    Path(id): Path<String>,
    Query(q): Query<PageQuery>,
) -> ApiResult<Response> {
    let keyframes = s.keyframes(&id, q.after, q.limit.unwrap_or(0)).await?;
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
    Path(id): Path<String>,
    body: Result<Json<types::AddKeyframe>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(b) = body.map_err(json_error)?;
    let image = base64::engine::general_purpose::STANDARD
        .decode(b.image_base64.as_bytes())
        .map_err(|e| Error::invalid("image_base64", format!("is not valid base64: {e}")))?;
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
    let ack = s.add_keyframe(kf).await?;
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
    kf.parse().map_err(|_| {
        Error::invalid(
            "kf",
            format!("`{kf}` is not a keyframe id (an unsigned integer)"),
        )
    })
}

async fn keyframe_image(
    State(s): State<AppState>,
    Path((id, kf)): Path<(String, String)>,
) -> ApiResult<Response> {
    let (format, bytes) = s.keyframe_image(&id, parse_kf(&kf)?).await?;
    Ok(([(header::CONTENT_TYPE, format.mime())], bytes).into_response())
}

#[derive(Deserialize)]
struct FormatQuery {
    format: Option<String>,
}

async fn trajectory(
    State(s): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<FormatQuery>,
) -> ApiResult<Response> {
    let format = q.format.unwrap_or_else(|| "json".into());
    if format != "json" && format != "tum" {
        return Err(
            Error::invalid("format", format!("must be `json` or `tum`, got `{format}`")).into(),
        );
    }
    let t = s.trajectory(&id).await?;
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

async fn loops(State(s): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    let loops = s.loops(&id).await?;
    Ok(Json(types::LoopList {
        session_id: id,
        loops: loops.iter().map(Into::into).collect(),
    })
    .into_response())
}

async fn threshold(State(s): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    let t = s.threshold(&id).await?;
    Ok(Json(types::ThresholdState::new(&id, &t)).into_response())
}

async fn pipeline_status(State(s): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(types::PipelineStatus::from(&s.pipeline_status(&id).await?)).into_response())
}

async fn map(State(s): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(types::Map::from(&s.map(&id).await?)).into_response())
}

async fn query_place(
    State(s): State<AppState>,
    body: Result<Json<types::QueryPlace>, axum::extract::rejection::JsonRejection>,
) -> ApiResult<Response> {
    let Json(b) = body.map_err(json_error)?;
    let image = base64::engine::general_purpose::STANDARD
        .decode(b.image_base64.as_bytes())
        .map_err(|e| Error::invalid("image_base64", format!("is not valid base64: {e}")))?;
    let hits = s
        .query_place(PlaceQuery {
            map: b.map,
            image,
            intrinsics: b.intrinsics.map(Into::into),
            top_k: b.top_k,
            verify: b.verify,
            depth: b.sparse_depth.into_iter().map(Into::into).collect(),
        })
        .await?;
    Ok(Json(types::PlaceHits {
        hits: hits.iter().map(Into::into).collect(),
    })
    .into_response())
}
