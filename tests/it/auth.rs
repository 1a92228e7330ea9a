//! The authorisation matrix: every rpc of `loopd.v1.LoopClosure` and `loopd.v1.Admin` (read from
//! the descriptor set the server registers for reflection) and every HTTP route (`ROUTES`, which
//! `http_contract` checks against `openapi.json`), called by each kind of caller. A new rpc or
//! route without a rule here fails the test.
//!
//! The expected answers are written from the rules in README's Security section, independently of
//! `loopd::auth::policy`: a caller without usable credentials gets UNAUTHENTICATED / 401; a valid
//! token whose role may not act PERMISSION_DENIED / 403; a session or map outside the token's
//! scope NOT_FOUND / 404, answered exactly as for an id that never existed (checked by comparing
//! with a never-created id), and no response of such a caller names the other map's session ids
//! or names.

use std::collections::{BTreeSet, HashMap};

use loopd::auth::{BearerToken, NewToken, Role, TokenRecord};
use loopd::store::{Store, unix_now};
use loopd_proto::v1 as pb;
use loopd_proto::v1::admin_client::AdminClient;
use loopd_proto::v1::loop_closure_client::LoopClosureClient;
use prost::Message;
use tonic::Code;
use tonic::transport::Channel;

use crate::common;
use crate::http_client::Client as Http;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
enum Caller {
    NoToken,
    Malformed,
    Revoked,
    Expired,
    /// A viewer limited to map `lab`.
    Viewer,
    /// A robot of map `yard`: `lab` must not exist for it.
    OtherRobot,
    /// A robot of map `lab`.
    Robot,
    Admin,
}

const CALLERS: [Caller; 8] = [
    Caller::NoToken,
    Caller::Malformed,
    Caller::Revoked,
    Caller::Expired,
    Caller::Viewer,
    Caller::OtherRobot,
    Caller::Robot,
    Caller::Admin,
];

/// What an endpoint does, for the rule it must follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rule {
    /// Answers everyone (health, the API description, `/metrics` unless protected).
    Open,
    /// Reads one session or map of `lab`.
    Read,
    /// Lists sessions: allowed to every valid token, filtered to what it may see.
    List,
    /// Creates a session in `lab`.
    Create,
    /// Stores keyframes or poses in a `lab` session.
    Write,
    /// Runs a place query in `lab`.
    Query,
    /// Deletes a `lab` session.
    Delete,
    /// Token management.
    Admin,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Expect {
    Allowed,
    Unauthenticated,
    Denied,
    /// NOT_FOUND, indistinguishable from an id that does not exist.
    Hidden,
}

fn expected(rule: Rule, caller: Caller) -> Expect {
    use Caller::*;
    use Expect::*;
    if rule == Rule::Open {
        return Allowed;
    }
    match caller {
        NoToken | Malformed | Revoked | Expired => Unauthenticated,
        Admin => Allowed,
        Robot => match rule {
            Rule::Delete | Rule::Admin => Denied,
            _ => Allowed,
        },
        Viewer => match rule {
            Rule::Read | Rule::List => Allowed,
            _ => Denied,
        },
        OtherRobot => match rule {
            Rule::List => Allowed,
            Rule::Create | Rule::Admin => Denied,
            _ => Hidden,
        },
    }
}

fn rpc_rule(name: &str) -> Option<Rule> {
    Some(match name {
        "CreateSession" => Rule::Create,
        "GetSession" | "GetTrajectory" | "ListKeyframes" | "GetKeyframeImage" | "ListLoops"
        | "GetThreshold" | "GetPipelineStatus" | "GetMap" => Rule::Read,
        "ListSessions" => Rule::List,
        "DeleteSession" => Rule::Delete,
        "StreamKeyframes" | "AddKeyframe" => Rule::Write,
        "QueryPlace" => Rule::Query,
        "CreateToken" | "ListTokens" | "RevokeToken" => Rule::Admin,
        "ListMaps" => Rule::List,
        "CreateMap" => Rule::Create,
        "UpdateMap" | "DeleteMap" | "MergeMaps" | "MoveSession" => Rule::Delete,
        _ => return None,
    })
}

fn route_rule(method: &str, path: &str) -> Option<Rule> {
    Some(match (method, path) {
        ("get", "/healthz")
        | ("get", "/livez")
        | ("get", "/readyz")
        | ("get", "/v1/openapi.json")
        | ("get", "/metrics") => Rule::Open,
        ("get", "/v1/sessions") => Rule::List,
        ("post", "/v1/sessions") => Rule::Create,
        ("delete", "/v1/sessions/{id}") => Rule::Delete,
        ("post", "/v1/sessions/{id}/keyframes") => Rule::Write,
        ("post", "/v1/query") => Rule::Query,
        ("get", "/v1/tokens") | ("post", "/v1/tokens") | ("delete", "/v1/tokens/{id}") => {
            Rule::Admin
        }
        ("get", "/v1/maps") => Rule::List,
        ("post", "/v1/maps") => Rule::Create,
        ("patch", "/v1/maps/{id}")
        | ("delete", "/v1/maps/{id}")
        | ("post", "/v1/maps/{id}/merge")
        | ("post", "/v1/sessions/{id}/move") => Rule::Delete,
        ("get", p) if p.starts_with("/v1/sessions/{id}") || p == "/v1/maps/{id}" => Rule::Read,
        _ => return None,
    })
}

/// The rpcs of the loopd services, from the descriptor set served by reflection.
fn rpcs() -> BTreeSet<String> {
    let fds = prost_types::FileDescriptorSet::decode(loopd_proto::FILE_DESCRIPTOR_SET).unwrap();
    fds.file
        .iter()
        .flat_map(|f| f.service.iter())
        .flat_map(|s| s.method.iter().map(|m| m.name().to_string()))
        .collect()
}

/// Test data: two maps with one session each, and one token of each kind.
struct World {
    server: loopd::server::RunningServer,
    tokens: HashMap<Caller, Option<String>>,
    /// The `lab` session every call targets.
    lab: String,
    /// Its (secret) name, which must never reach a caller who may not see `lab`.
    lab_name: String,
    yard: String,
    /// A session id that was never created.
    ghost: String,
    kf: pb::Keyframe,
    _dir: tempfile::TempDir,
}

fn token_of(store: &Store, role: Role, maps: &[&str]) -> String {
    loopd::service::issue_token(
        store,
        NewToken {
            name: format!("{role}-{}", maps.join("-")),
            role,
            maps: maps.iter().map(|m| m.to_string()).collect(),
            expires_at: None,
        },
    )
    .unwrap()
    .token
}

async fn world() -> World {
    let dir = tempfile::tempdir().unwrap();
    let mut tokens = HashMap::new();
    {
        let store = Store::open(dir.path()).unwrap();
        tokens.insert(Caller::NoToken, None);
        tokens.insert(
            Caller::Malformed,
            Some("loopd_0123_not-a-token".to_string()),
        );
        let revoked = token_of(&store, Role::Robot, &["lab"]);
        let id = BearerToken::parse(&revoked).unwrap().id;
        loopd::service::revoke_token(&store, &id).unwrap();
        tokens.insert(Caller::Revoked, Some(revoked));
        // Expired a minute ago (the service refuses to create one in the past).
        let b = BearerToken::generate();
        store
            .insert_token(
                &TokenRecord {
                    id: b.id.clone(),
                    name: "expired".into(),
                    role: Role::Admin,
                    maps: vec![],
                    created_at: unix_now() - 120.0,
                    expires_at: Some(unix_now() - 60.0),
                    revoked_at: None,
                },
                &b.secret_digest(),
            )
            .unwrap();
        tokens.insert(Caller::Expired, Some(b.expose()));
        tokens.insert(
            Caller::Viewer,
            Some(token_of(&store, Role::Viewer, &["lab"])),
        );
        tokens.insert(
            Caller::OtherRobot,
            Some(token_of(&store, Role::Robot, &["yard"])),
        );
        tokens.insert(Caller::Robot, Some(token_of(&store, Role::Robot, &["lab"])));
        tokens.insert(Caller::Admin, Some(token_of(&store, Role::Admin, &[])));
    }
    let server = common::start(dir.path()).await;
    let mut admin = client(&server, tokens[&Caller::Admin].as_deref()).await;
    let lab_name = "lab-secret-session-name".to_string();
    let lab = create(&mut admin, &lab_name, "lab").await.unwrap().id;
    let yard = create(&mut admin, "yard-session", "yard").await.unwrap().id;
    let frame = &common::tum_frames(1)[0];
    let kf = common::keyframe(&lab, frame);
    admin
        .add_keyframe(with_token(kf.clone(), tokens[&Caller::Admin].as_deref()))
        .await
        .unwrap();
    World {
        server,
        tokens,
        lab,
        lab_name,
        yard,
        ghost: "0123456789abcdef0123456789abcdef".into(),
        kf,
        _dir: dir,
    }
}

fn with_token<T>(msg: T, token: Option<&str>) -> tonic::Request<T> {
    let mut r = tonic::Request::new(msg);
    if let Some(t) = token {
        r.metadata_mut()
            .insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    r
}

async fn client(server: &loopd::server::RunningServer, _t: Option<&str>) -> Admin {
    Admin {
        api: common::grpc(server.grpc_addr).await,
        admin: AdminClient::connect(format!("http://{}", server.grpc_addr))
            .await
            .unwrap(),
        token: _t.map(str::to_string),
    }
}

/// Both gRPC clients with one token.
struct Admin {
    api: LoopClosureClient<Channel>,
    admin: AdminClient<Channel>,
    token: Option<String>,
}

impl std::ops::Deref for Admin {
    type Target = LoopClosureClient<Channel>;
    fn deref(&self) -> &Self::Target {
        &self.api
    }
}
impl std::ops::DerefMut for Admin {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.api
    }
}

async fn create(c: &mut Admin, name: &str, map: &str) -> Result<pb::Session, tonic::Status> {
    let req = pb::CreateSessionRequest {
        name: name.into(),
        intrinsics: Some(common::tum_intrinsics()),
        map: map.into(),
        odometry_noise: None,
        ..Default::default()
    };
    let t = c.token.clone();
    c.api
        .create_session(with_token(req, t.as_deref()))
        .await
        .map(|r| r.into_inner())
}

/// An answer, as text for the leak checks.
#[derive(Debug)]
struct Outcome {
    code: Code,
    text: String,
}

fn outcome<T: std::fmt::Debug>(r: Result<tonic::Response<T>, tonic::Status>) -> Outcome {
    match r {
        Ok(v) => Outcome {
            code: Code::Ok,
            text: format!("{:?}", v.into_inner()),
        },
        Err(s) => Outcome {
            code: s.code(),
            text: s.message().to_string(),
        },
    }
}

fn classify(code: Code) -> Expect {
    match code {
        Code::Unauthenticated => Expect::Unauthenticated,
        Code::PermissionDenied => Expect::Denied,
        Code::NotFound => Expect::Hidden,
        _ => Expect::Allowed,
    }
}

/// Calls rpc `name` as `token` against session `session` (of map `map`).
async fn call_rpc(w: &World, name: &str, token: Option<&str>, session: &str, map: &str) -> Outcome {
    let mut c = client(&w.server, token).await;
    macro_rules! t {
        ($m:expr) => {
            with_token($m, token)
        };
    }
    let admin_token = w.tokens[&Caller::Admin].as_deref();
    let sid = session.to_string();
    match name {
        "CreateSession" => {
            let req = pb::CreateSessionRequest {
                name: "new".into(),
                intrinsics: Some(common::tum_intrinsics()),
                map: map.into(),
                odometry_noise: None,
                ..Default::default()
            };
            outcome(c.api.create_session(t!(req)).await)
        }
        "GetSession" => outcome(
            c.api
                .get_session(t!(pb::GetSessionRequest { session_id: sid }))
                .await,
        ),
        "ListSessions" => outcome(
            c.api
                .list_sessions(t!(pb::ListSessionsRequest::default()))
                .await,
        ),
        "DeleteSession" => outcome(
            c.api
                .delete_session(t!(pb::DeleteSessionRequest { session_id: sid }))
                .await,
        ),
        "AddKeyframe" => {
            let mut kf = w.kf.clone();
            kf.session_id = sid;
            outcome(c.api.add_keyframe(t!(kf)).await)
        }
        "StreamKeyframes" => {
            let mut kf = w.kf.clone();
            kf.session_id = sid;
            let msg = pb::StreamKeyframesRequest {
                item: Some(pb::stream_keyframes_request::Item::Keyframe(kf)),
            };
            match c
                .api
                .stream_keyframes(t!(tokio_stream::iter(vec![msg])))
                .await
            {
                Err(s) => outcome::<()>(Err(s)),
                Ok(resp) => {
                    use pb::stream_keyframes_response::Event;
                    let mut inbound = resp.into_inner();
                    loop {
                        let m = inbound.message().await;
                        match m {
                            Ok(Some(pb::StreamKeyframesResponse {
                                event: Some(Event::Ack(a)),
                            })) => {
                                break Outcome {
                                    code: Code::Ok,
                                    text: format!("{a:?}"),
                                };
                            }
                            Ok(Some(pb::StreamKeyframesResponse {
                                event: Some(Event::Rejected(r)),
                            })) => {
                                break Outcome {
                                    code: Code::from_i32(r.code),
                                    text: r.message,
                                };
                            }
                            Ok(Some(_)) => continue,
                            Ok(None) => panic!("stream ended without an answer"),
                            Err(s) => break outcome::<()>(Err(s)),
                        }
                    }
                }
            }
        }
        "GetTrajectory" => outcome(
            c.api
                .get_trajectory(t!(pb::GetTrajectoryRequest { session_id: sid }))
                .await,
        ),
        "ListKeyframes" => outcome(
            c.api
                .list_keyframes(t!(pb::ListKeyframesRequest {
                    session_id: sid,
                    ..Default::default()
                }))
                .await,
        ),
        "GetKeyframeImage" => outcome(
            c.api
                .get_keyframe_image(t!(pb::GetKeyframeImageRequest {
                    session_id: sid,
                    keyframe_id: w.kf.keyframe_id,
                }))
                .await
                .map(|r| r.map(|i| i.data.len())),
        ),
        "ListLoops" => outcome(
            c.api
                .list_loops(t!(pb::ListLoopsRequest { session_id: sid }))
                .await,
        ),
        "GetThreshold" => outcome(
            c.api
                .get_threshold(t!(pb::GetThresholdRequest { session_id: sid }))
                .await,
        ),
        "GetPipelineStatus" => outcome(
            c.api
                .get_pipeline_status(t!(pb::GetPipelineStatusRequest { session_id: sid }))
                .await,
        ),
        "GetMap" => outcome(
            c.api
                .get_map(t!(pb::GetMapRequest { map: map.into() }))
                .await,
        ),
        "QueryPlace" => outcome(
            c.api
                .query_place(t!(pb::QueryPlaceRequest {
                    map: map.into(),
                    image: w.kf.image.clone(),
                    ..Default::default()
                }))
                .await,
        ),
        "CreateToken" => outcome(
            c.admin
                .create_token(t!(viewer_token("made")))
                .await
                .map(|r| r.map(|c| c.token)),
        ),
        "ListTokens" => outcome(c.admin.list_tokens(t!(pb::ListTokensRequest {})).await),
        "RevokeToken" => {
            // A throwaway token to revoke, made by the admin.
            let made = c
                .admin
                .create_token(with_token(viewer_token("to-revoke"), admin_token))
                .await
                .unwrap()
                .into_inner();
            let id = made.token.unwrap().id;
            outcome(
                c.admin
                    .revoke_token(t!(pb::RevokeTokenRequest { id }))
                    .await,
            )
        }
        "ListMaps" => outcome(c.api.list_maps(t!(pb::ListMapsRequest {})).await),
        // Exists already: an allowed caller gets ALREADY_EXISTS (not a refusal).
        "CreateMap" => outcome(
            c.api
                .create_map(t!(pb::CreateMapRequest {
                    name: map.into(),
                    ..Default::default()
                }))
                .await,
        ),
        "UpdateMap" => outcome(
            c.api
                .update_map(t!(pb::UpdateMapRequest {
                    map: map.into(),
                    replace_metadata: true,
                    ..Default::default()
                }))
                .await,
        ),
        // An allowed call (handed a scratch session) deletes or merges a scratch map, not lab.
        "DeleteMap" => {
            let target = scratch_map(w, session, map).await;
            outcome(
                c.api
                    .delete_map(t!(pb::DeleteMapRequest {
                        map: target,
                        vacuum: false,
                    }))
                    .await,
            )
        }
        "MergeMaps" => {
            let from = scratch_map(w, session, "yard").await;
            outcome(
                c.api
                    .merge_maps(t!(pb::MergeMapsRequest {
                        map: map.into(),
                        from,
                    }))
                    .await,
            )
        }
        "MoveSession" => outcome(
            c.api
                .move_session(t!(pb::MoveSessionRequest {
                    session_id: sid,
                    map: "moved".into(),
                }))
                .await,
        ),
        other => panic!("no call written for rpc {other}"),
    }
}

/// For a destructive map call: a fresh empty map made by the admin when the call is expected to
/// succeed (`session` is a scratch session, neither lab's nor the ghost), else `map`.
async fn scratch_map(w: &World, session: &str, map: &str) -> String {
    if session == w.lab || session == w.ghost {
        return map.to_string();
    }
    let mut admin = client(&w.server, w.tokens[&Caller::Admin].as_deref()).await;
    let name = format!("scratch-{session}");
    let t = admin.token.clone();
    admin
        .api
        .create_map(with_token(
            pb::CreateMapRequest {
                name: name.clone(),
                ..Default::default()
            },
            t.as_deref(),
        ))
        .await
        .unwrap();
    name
}

/// A request for an unscoped viewer token.
fn viewer_token(name: &str) -> pb::CreateTokenRequest {
    pb::CreateTokenRequest {
        name: name.into(),
        role: pb::Role::Viewer as i32,
        maps: vec![],
        expires_at: None,
    }
}

/// A fresh `lab` session for calls that delete their target.
async fn scratch_session(w: &World) -> String {
    let mut admin = client(&w.server, w.tokens[&Caller::Admin].as_deref()).await;
    create(&mut admin, "scratch", "lab").await.unwrap().id
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_rpc_answers_each_caller_as_its_rule_says() {
    let w = world().await;
    let names = rpcs();
    let unruled: Vec<&String> = names.iter().filter(|n| rpc_rule(n).is_none()).collect();
    assert!(
        unruled.is_empty(),
        "rpcs without an authorisation rule in this test: {unruled:?}"
    );
    assert!(names.len() >= 17, "{names:?}");
    let mut checked = 0;
    for name in &names {
        let rule = rpc_rule(name).unwrap();
        for caller in CALLERS {
            let token = w.tokens[&caller].as_deref();
            let want = expected(rule, caller);
            let target = if rule == Rule::Delete && want == Expect::Allowed {
                scratch_session(&w).await
            } else {
                w.lab.clone()
            };
            let got = call_rpc(&w, name, token, &target, "lab").await;
            assert_eq!(
                classify(got.code),
                want,
                "{name} as {caller:?}: {:?} {}",
                got.code,
                got.text
            );
            if caller == Caller::OtherRobot {
                if want == Expect::Hidden {
                    let ghost = call_rpc(&w, name, token, &w.ghost, "ghost-map").await;
                    assert_eq!(
                        got.code, ghost.code,
                        "{name}: lab vs a map that never existed"
                    );
                    assert_eq!(
                        got.text.replace(&w.lab, "ID").replace("lab", "MAP"),
                        ghost
                            .text
                            .replace(&w.ghost, "ID")
                            .replace("ghost-map", "MAP"),
                        "{name}: the answer about lab differs from one about nothing"
                    );
                } else {
                    assert!(
                        !got.text.contains(&w.lab) && !got.text.contains(&w.lab_name),
                        "{name} as the other map's robot leaks lab: {}",
                        got.text
                    );
                }
            }
            checked += 1;
        }
    }
    // Listings hold only what the token may see.
    let list = |c: Caller| {
        let w = &w;
        async move {
            let mut cl = client(&w.server, None).await;
            cl.api
                .list_sessions(with_token(
                    pb::ListSessionsRequest::default(),
                    w.tokens[&c].as_deref(),
                ))
                .await
                .unwrap()
                .into_inner()
                .sessions
                .into_iter()
                .map(|s| s.map)
                .collect::<BTreeSet<_>>()
        }
    };
    assert_eq!(
        list(Caller::OtherRobot).await,
        BTreeSet::from(["yard".to_string()])
    );
    assert_eq!(
        list(Caller::Viewer).await,
        BTreeSet::from(["lab".to_string()])
    );
    // (MoveSession moved a scratch session into `moved`.)
    assert_eq!(
        list(Caller::Admin).await,
        BTreeSet::from(["lab".to_string(), "moved".to_string(), "yard".to_string()])
    );
    assert!(!w.yard.is_empty());
    eprintln!("{checked} rpc × caller cells checked");
    w.server.shutdown().await;
}

/// Calls HTTP route `(method, path)` as `token` against session `session` of map `map`.
async fn call_route(
    w: &World,
    method: &str,
    path: &str,
    token: Option<&str>,
    session: &str,
    map: &str,
) -> (u16, String) {
    let http = Http::new();
    let base = format!("http://{}", w.server.http_addr);
    let mut url_path = path.replace("{kf}", &w.kf.keyframe_id.to_string());
    let admin_token = w.tokens[&Caller::Admin].as_deref();
    let destructive = matches!(
        (method, path),
        ("delete", "/v1/maps/{id}") | ("post", "/v1/maps/{id}/merge")
    );
    let scratch = if destructive {
        scratch_map(w, session, if method == "delete" { map } else { "yard" }).await
    } else {
        String::new()
    };
    if (method, path) == ("delete", "/v1/maps/{id}") {
        url_path = url_path.replace("{id}", &scratch);
    } else if path.starts_with("/v1/maps/") {
        url_path = url_path.replace("{id}", map);
    } else if path.starts_with("/v1/tokens/") {
        // A throwaway token to revoke, made by the admin.
        let made: serde_json::Value = http
            .post(format!("{base}/v1/tokens"))
            .header("authorization", &format!("Bearer {}", admin_token.unwrap()))
            .json(&serde_json::json!({"name": "to-revoke", "role": "viewer"}))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        url_path = url_path.replace("{id}", made["token"]["id"].as_str().unwrap());
    } else {
        url_path = url_path.replace("{id}", session);
    }
    let url = format!("{base}{url_path}");
    use base64::Engine;
    let image = base64::engine::general_purpose::STANDARD.encode(&w.kf.image);
    let p = w.kf.world_from_camera.unwrap();
    let body = match (method, path) {
        ("post", "/v1/sessions") => Some(serde_json::json!({
            "name": "new", "map": map,
            "intrinsics": {"fx": 517.3, "fy": 516.5, "cx": 318.6, "cy": 255.3, "distortion": [], "width": 640, "height": 480},
        })),
        ("post", "/v1/sessions/{id}/keyframes") => Some(serde_json::json!({
            "keyframe_id": w.kf.keyframe_id, "timestamp": w.kf.timestamp, "image_base64": image,
            "world_from_camera": {"translation": [p.tx, p.ty, p.tz], "rotation_xyzw": [p.qx, p.qy, p.qz, p.qw]},
        })),
        ("post", "/v1/query") => Some(serde_json::json!({"map": map, "image_base64": image})),
        ("post", "/v1/tokens") => Some(serde_json::json!({"name": "made", "role": "viewer"})),
        ("post", "/v1/maps") => Some(serde_json::json!({"name": map})),
        ("patch", "/v1/maps/{id}") => Some(serde_json::json!({"metadata": {}})),
        ("post", "/v1/maps/{id}/merge") => Some(serde_json::json!({"from": scratch})),
        ("post", "/v1/sessions/{id}/move") => Some(serde_json::json!({"map": "moved"})),
        _ => None,
    };
    let mut req = match method {
        "get" => http.get(&url),
        "post" => http.post(&url),
        "delete" => http.delete(&url),
        "patch" => http.patch(&url),
        m => panic!("no client for method {m}"),
    };
    if let Some(b) = &body {
        req = req.json(b);
    }
    if let Some(t) = token {
        req = req.header("authorization", &format!("Bearer {t}"));
    }
    let r = req.send().await.unwrap();
    let status = r.status().as_u16();
    (status, r.text().await.unwrap_or_default())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_answers_each_caller_as_its_rule_says() {
    let w = world().await;
    let unruled: Vec<_> = loopd::api::http::ROUTES
        .iter()
        .filter(|(m, p)| route_rule(m, p).is_none())
        .collect();
    assert!(
        unruled.is_empty(),
        "routes without an authorisation rule in this test: {unruled:?}"
    );
    for (method, path) in loopd::api::http::ROUTES {
        let rule = route_rule(method, path).unwrap();
        for caller in CALLERS {
            let token = w.tokens[&caller].as_deref();
            let want = expected(rule, caller);
            let target = if rule == Rule::Delete && want == Expect::Allowed {
                scratch_session(&w).await
            } else {
                w.lab.clone()
            };
            let (status, text) = call_route(&w, method, path, token, &target, "lab").await;
            let got = match status {
                401 => Expect::Unauthenticated,
                403 => Expect::Denied,
                404 => Expect::Hidden,
                _ => Expect::Allowed,
            };
            assert_eq!(got, want, "{method} {path} as {caller:?}: {status} {text}");
            if caller == Caller::OtherRobot && rule != Rule::Open {
                if want == Expect::Hidden {
                    let (gs, gt) = call_route(&w, method, path, token, &w.ghost, "ghost-map").await;
                    assert_eq!(status, gs, "{method} {path}: lab vs nothing");
                    assert_eq!(
                        text.replace(&w.lab, "ID").replace("lab", "MAP"),
                        gt.replace(&w.ghost, "ID").replace("ghost-map", "MAP"),
                        "{method} {path}: the answer about lab differs from one about nothing"
                    );
                } else {
                    assert!(
                        !text.contains(&w.lab) && !text.contains(&w.lab_name),
                        "{method} {path} as the other map's robot leaks lab: {text}"
                    );
                }
            }
            if want == Expect::Unauthenticated {
                assert!(text.contains("unauthenticated"), "{text}");
            }
        }
    }
    w.server.shutdown().await;
}

/// An open `StreamKeyframes` of a token that an admin revokes ends at once with UNAUTHENTICATED
/// (naming the revocation), without the client sending anything; a stream of another token stays
/// open and still has its keyframes acknowledged.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn revoking_a_token_ends_its_open_streams_and_only_those() {
    use pb::stream_keyframes_request::Item;
    use pb::stream_keyframes_response::Event;
    use tokio_stream::StreamExt;
    let dir = tempfile::tempdir().unwrap();
    let (robot, other, admin_token) = {
        let store = Store::open(dir.path()).unwrap();
        (
            token_of(&store, Role::Robot, &["lab"]),
            token_of(&store, Role::Robot, &["lab"]),
            token_of(&store, Role::Admin, &[]),
        )
    };
    let server = common::start(dir.path()).await;
    let mut admin = client(&server, Some(&admin_token)).await;
    let session = admin
        .api
        .create_session(with_token(
            pb::CreateSessionRequest {
                name: "revoked-stream".into(),
                map: "lab".into(),
                intrinsics: Some(common::tum_intrinsics()),
                ..Default::default()
            },
            Some(&robot),
        ))
        .await
        .unwrap()
        .into_inner()
        .id;
    let frames = common::tum_frames(2);
    // Each robot opens a stream and sends one keyframe; the requests stay open.
    let open = |token: String, frame: common::Frame| {
        let mut api = admin.api.clone();
        let session = session.clone();
        async move {
            let (tx, rx) = tokio::sync::mpsc::channel(4);
            tx.send(pb::StreamKeyframesRequest {
                item: Some(Item::Keyframe(common::keyframe(&session, &frame))),
            })
            .await
            .unwrap();
            let mut r = api
                .stream_keyframes(with_token(
                    tokio_stream::wrappers::ReceiverStream::new(rx),
                    Some(&token),
                ))
                .await
                .unwrap()
                .into_inner();
            match r.next().await {
                Some(Ok(pb::StreamKeyframesResponse {
                    event: Some(Event::Ack(_)),
                })) => {}
                other => panic!("expected an ack, got {other:?}"),
            }
            (tx, r)
        }
    };
    let (_keep_robot, mut robot_stream) = open(robot.clone(), frames[0].clone()).await;
    let (other_tx, mut other_stream) = open(other.clone(), frames[1].clone()).await;
    let id = BearerToken::parse(&robot).unwrap().id;
    admin
        .admin
        .revoke_token(with_token(
            pb::RevokeTokenRequest { id: id.clone() },
            Some(&admin_token),
        ))
        .await
        .unwrap();
    let ended = tokio::time::timeout(std::time::Duration::from_secs(5), async {
        loop {
            match robot_stream.next().await {
                Some(Ok(_)) => continue,
                other => break other,
            }
        }
    })
    .await
    .expect("the revoked token's stream did not end within 5 s");
    match ended {
        Some(Err(s)) => {
            assert_eq!(s.code(), Code::Unauthenticated, "{s:?}");
            assert!(
                s.message().contains("revoked") && s.message().contains(&id),
                "{s:?}"
            );
        }
        other => panic!("expected UNAUTHENTICATED, got {other:?}"),
    }
    // The other robot's stream is untouched: a pose update on it is acknowledged.
    other_tx
        .send(pb::StreamKeyframesRequest {
            item: Some(Item::PoseUpdate(pb::PoseUpdate {
                session_id: session.clone(),
                keyframe_id: frames[1].index,
                world_from_camera: Some(frames[1].pose),
                ..Default::default()
            })),
        })
        .await
        .unwrap();
    match other_stream.next().await {
        Some(Ok(pb::StreamKeyframesResponse {
            event: Some(Event::Ack(a)),
        })) => assert!(a.pose_update),
        other => panic!("the other token's stream: {other:?}"),
    }
    server.shutdown().await;
}
