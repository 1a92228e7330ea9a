//! The subcommands of `loopd-client` that talk to a server.

pub mod run;
pub mod stream;

use loopd_proto::v1 as pb;
use loopd_proto::v1::loop_closure_client::LoopClosureClient;
use tonic::transport::Channel;

use crate::dataset::CameraCalibration;
use crate::link::LinkError;

/// Creates a session for images of `camera` (in map `map`, or a new one) and prints its id.
pub async fn create_session(
    client: &mut LoopClosureClient<Channel>,
    camera: &CameraCalibration,
    name: String,
    map: Option<String>,
) -> Result<pb::Session, LinkError> {
    let req = pb::CreateSessionRequest {
        name,
        intrinsics: Some(pb::CameraIntrinsics {
            fx: camera.fx,
            fy: camera.fy,
            cx: camera.cx,
            cy: camera.cy,
            distortion: camera.distortion.clone(),
            width: camera.width,
            height: camera.height,
        }),
        map: map.unwrap_or_default(),
    };
    let s = client
        .create_session(req)
        .await
        .map_err(LinkError::refused("CreateSession"))?
        .into_inner();
    eprintln!("session {} (map {})", s.id, s.map);
    Ok(s)
}

/// The session's latest trajectory revision (`GetTrajectory`).
pub async fn fetch_trajectory(
    client: &mut LoopClosureClient<Channel>,
    session_id: &str,
) -> Result<pb::Trajectory, LinkError> {
    Ok(client
        .get_trajectory(pb::GetTrajectoryRequest {
            session_id: session_id.to_string(),
        })
        .await
        .map_err(LinkError::refused("GetTrajectory"))?
        .into_inner())
}
