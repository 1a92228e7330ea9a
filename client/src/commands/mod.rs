//! The subcommands of `loopd-client` that talk to a server, and `topics`.

pub mod run;
pub mod stream;
pub mod topics;

use loopd_proto::v1 as pb;

use crate::dataset::CameraCalibration;
use crate::link::LinkError;

/// Creates a session for images of `camera` (in map `map`, or a new one) and prints its id.
pub async fn create_session(
    client: &mut crate::link::Client,
    camera: &CameraCalibration,
    name: String,
    map: Option<String>,
    odometry_noise: Option<pb::OdometryNoise>,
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
        odometry_noise,
        ..Default::default()
    };
    let s = client
        .create_session(req)
        .await
        .map_err(LinkError::refused("CreateSession"))?
        .into_inner();
    eprintln!("session {} (map {})", s.id, s.map);
    Ok(s)
}

/// The value of `--odometry-noise` (`None`: declare nothing).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseArg(pub Option<pb::OdometryNoise>);

/// Parses `--odometry-noise`: `T,R,S` (translation σ in median keyframe steps, rotation σ in
/// radians, log-scale σ, all > 0) or `server` (declare nothing: the server's default applies).
pub fn parse_odometry_noise(s: &str) -> Result<NoiseArg, String> {
    if s.trim() == "server" {
        return Ok(NoiseArg(None));
    }
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{s:?}: {e}; expected T,R,S (e.g. 1.3,0.025,0.01) or `server`"))?;
    match v[..] {
        [t, r, l] if [t, r, l].iter().all(|x| x.is_finite() && *x > 0.0) => {
            Ok(NoiseArg(Some(pb::OdometryNoise {
                translation: t,
                rotation_rad: r,
                log_scale: l,
            })))
        }
        _ => Err(format!(
            "{s:?}: expected three finite numbers > 0, T,R,S (e.g. 1.3,0.025,0.01), or `server`"
        )),
    }
}

/// The session's latest trajectory revision (`GetTrajectory`).
pub async fn fetch_trajectory(
    client: &mut crate::link::Client,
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

/// A `world_from_camera` pose as the wire's `Pose` (TUM's quaternion order).
pub(crate) fn pose_to_wire(p: &nalgebra::Isometry3<f64>) -> loopd_proto::v1::Pose {
    let q = p.rotation.quaternion();
    let t = p.translation.vector;
    loopd_proto::v1::Pose {
        tx: t.x,
        ty: t.y,
        tz: t.z,
        qx: q.i,
        qy: q.j,
        qz: q.k,
        qw: q.w,
    }
}
