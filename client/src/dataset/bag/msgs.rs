//! The ROS messages loopd-client reads from bags, decoded with serde from either wire encoding:
//! ROS 1 serialisation (`roslibrust_serde_rosmsg`) or ROS 2's CDR (`cdr`, with its 4-byte
//! encapsulation header). Only the fields used are declared: each struct is a prefix of the
//! message, so trailing fields (covariances, twists, binning) are never read.
//!
//! ROS 1 and ROS 2 differ here only in `std_msgs/Header` (ROS 1 has `seq`, and its stamp is
//! `time` = two unsigned 32-bit words; ROS 2's is `builtin_interfaces/Time`, a signed `sec`) —
//! hence the header type parameter.

use serde::Deserialize;
use serde::de::DeserializeOwned;
use serde_bytes::ByteBuf;

/// How a topic's messages are serialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// ROS 1 serialisation (ROS 1 bags; MCAP `message_encoding = "ros1"`).
    Ros1,
    /// OMG CDR with an encapsulation header (ROS 2 bags; MCAP `message_encoding = "cdr"`).
    Cdr,
}

impl Encoding {
    /// The MCAP / rosbag2 name of an encoding, `None` for one loopd cannot decode.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "ros1" => Some(Self::Ros1),
            "cdr" => Some(Self::Cdr),
            _ => None,
        }
    }
}

/// Decoding failed: the bytes do not hold the declared message type.
#[derive(Debug, thiserror::Error)]
#[error("cannot decode {type_name} ({encoding:?}): {message}")]
pub struct DecodeError {
    pub type_name: &'static str,
    pub encoding: Encoding,
    pub message: String,
}

#[derive(Deserialize)]
struct Ros1Header {
    _seq: u32,
    secs: u32,
    nsecs: u32,
    frame_id: String,
}

#[derive(Deserialize)]
struct Ros2Header {
    sec: i32,
    nanosec: u32,
    frame_id: String,
}

/// `std_msgs/Header` in either encoding: the stamp in nanoseconds since the epoch, the frame.
trait HeaderLike: DeserializeOwned {
    fn into_header(self) -> Header;
}

impl HeaderLike for Ros1Header {
    fn into_header(self) -> Header {
        Header {
            sec: i64::from(self.secs),
            nanosec: self.nsecs,
            frame_id: self.frame_id,
        }
    }
}

impl HeaderLike for Ros2Header {
    fn into_header(self) -> Header {
        Header {
            sec: i64::from(self.sec),
            nanosec: self.nanosec,
            frame_id: self.frame_id,
        }
    }
}

/// A message header: stamp = `sec` seconds + `nanosec` nanoseconds since the epoch.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    pub sec: i64,
    pub nanosec: u32,
    pub frame_id: String,
}

impl Header {
    /// The stamp in seconds, the double nearest to its exact decimal value (so that it equals
    /// the same instant parsed from a text file such as TUM's `rgb.txt`).
    pub fn seconds(&self) -> f64 {
        stamp_seconds(self.sec, self.nanosec)
    }
}

/// `sec + nanosec·1e-9` rounded once, through its decimal form.
pub fn stamp_seconds(sec: i64, nanosec: u32) -> f64 {
    let text = if sec < 0 && nanosec > 0 {
        // -1 s + 0.25 s = -0.75 s
        let total = i128::from(sec) * 1_000_000_000 + i128::from(nanosec);
        format!(
            "-{}.{:09}",
            (-total) / 1_000_000_000,
            (-total) % 1_000_000_000
        )
    } else {
        format!("{sec}.{nanosec:09}")
    };
    text.parse().unwrap_or(f64::NAN)
}

#[derive(Deserialize)]
struct ImageWire<H> {
    header: H,
    height: u32,
    width: u32,
    encoding: String,
    is_bigendian: u8,
    step: u32,
    data: ByteBuf,
}

/// `sensor_msgs/Image`.
#[derive(Debug, Clone)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    /// `rgb8`, `bgr8`, `mono8`, `16UC1`, … (`sensor_msgs/image_encodings.h`).
    pub encoding: String,
    pub is_bigendian: bool,
    /// Bytes per row, at least `width × bytes per pixel`.
    pub step: u32,
    pub data: Vec<u8>,
}

#[derive(Deserialize)]
struct CompressedImageWire<H> {
    header: H,
    format: String,
    data: ByteBuf,
}

/// `sensor_msgs/CompressedImage`: `data` is a whole JPEG or PNG file.
#[derive(Debug, Clone)]
pub struct CompressedImage {
    pub header: Header,
    /// `jpeg`, `png`, or image_transport's `rgb8; jpeg compressed bgr8`.
    pub format: String,
    pub data: Vec<u8>,
}

#[derive(Deserialize)]
struct CameraInfoWire<H> {
    header: H,
    height: u32,
    width: u32,
    distortion_model: String,
    d: Vec<f64>,
    k: [f64; 9],
}

/// `sensor_msgs/CameraInfo`, up to the intrinsic matrix (R, P, binning and ROI are not read).
#[derive(Debug, Clone)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, `equidistant`, or empty.
    pub distortion_model: String,
    pub d: Vec<f64>,
    /// Row-major 3×3 intrinsic matrix of the raw (distorted) image.
    pub k: [f64; 9],
}

#[derive(Deserialize, Clone, Copy, Debug)]
struct Vec3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Deserialize, Clone, Copy, Debug)]
struct Quat {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Deserialize)]
struct PoseStampedWire<H> {
    header: H,
    position: Vec3,
    orientation: Quat,
}

#[derive(Deserialize)]
struct OdometryWire<H> {
    header: H,
    child_frame_id: String,
    position: Vec3,
    orientation: Quat,
}

#[derive(Deserialize)]
struct TransformStampedWire<H> {
    header: H,
    child_frame_id: String,
    translation: Vec3,
    rotation: Quat,
}

#[derive(Deserialize)]
struct TfMessageWire<H> {
    transforms: Vec<TransformStampedWire<H>>,
}

/// A stamped rigid transform `parent_from_child` (translation in metres, unit quaternion).
#[derive(Debug, Clone)]
pub struct StampedTransform {
    pub header: Header,
    /// The parent frame is `header.frame_id`; this is the child's.
    pub child_frame_id: String,
    pub parent_from_child: nalgebra::Isometry3<f64>,
}

fn isometry(t: Vec3, q: Quat) -> nalgebra::Isometry3<f64> {
    nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(t.x, t.y, t.z),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z)),
    )
}

fn decode_raw<T: DeserializeOwned>(
    encoding: Encoding,
    bytes: &[u8],
    type_name: &'static str,
) -> Result<T, DecodeError> {
    let err = |message: String| DecodeError {
        type_name,
        encoding,
        message,
    };
    match encoding {
        Encoding::Ros1 => {
            let len = u32::try_from(bytes.len()).map_err(|_| err("longer than 4 GiB".into()))?;
            // A prefix of the message is declared: read what the struct holds, ignore the rest.
            let mut de = roslibrust_serde_rosmsg::de::Deserializer::new(bytes, len);
            T::deserialize(&mut de).map_err(|e| err(e.to_string()))
        }
        Encoding::Cdr => {
            if bytes.len() < 4 || bytes[0] != 0 || bytes[1] > 1 {
                return Err(err(
                    "no CDR encapsulation header (expected 00 00 or 00 01)".into()
                ));
            }
            cdr::deserialize(bytes).map_err(|e| err(e.to_string()))
        }
    }
}

/// Decodes `$bytes` as `$wire<H>` with the header type of the encoding, then converts it with
/// the generic `$conv`.
macro_rules! by_encoding {
    ($encoding:expr, $bytes:expr, $name:expr, $wire:ident, $conv:ident) => {
        match $encoding {
            Encoding::Ros1 => decode_raw::<$wire<Ros1Header>>($encoding, $bytes, $name).map($conv),
            Encoding::Cdr => decode_raw::<$wire<Ros2Header>>($encoding, $bytes, $name).map($conv),
        }
    };
}

/// Decodes a `sensor_msgs/Image`.
pub fn image(encoding: Encoding, bytes: &[u8]) -> Result<Image, DecodeError> {
    fn conv<H: HeaderLike>(w: ImageWire<H>) -> Image {
        Image {
            header: w.header.into_header(),
            height: w.height,
            width: w.width,
            encoding: w.encoding,
            is_bigendian: w.is_bigendian != 0,
            step: w.step,
            data: w.data.into_vec(),
        }
    }
    by_encoding!(encoding, bytes, "sensor_msgs/Image", ImageWire, conv)
}

#[derive(Deserialize)]
struct HeaderOnly<H> {
    header: H,
}

/// Decodes only the header of any message that starts with one (`Image`, `CompressedImage`,
/// `CameraInfo`, `PoseStamped`, `Odometry`).
pub fn header(encoding: Encoding, bytes: &[u8]) -> Result<Header, DecodeError> {
    fn conv<H: HeaderLike>(w: HeaderOnly<H>) -> Header {
        w.header.into_header()
    }
    by_encoding!(encoding, bytes, "std_msgs/Header", HeaderOnly, conv)
}

/// Decodes a `sensor_msgs/CompressedImage`.
pub fn compressed_image(encoding: Encoding, bytes: &[u8]) -> Result<CompressedImage, DecodeError> {
    fn conv<H: HeaderLike>(w: CompressedImageWire<H>) -> CompressedImage {
        CompressedImage {
            header: w.header.into_header(),
            format: w.format,
            data: w.data.into_vec(),
        }
    }
    by_encoding!(
        encoding,
        bytes,
        "sensor_msgs/CompressedImage",
        CompressedImageWire,
        conv
    )
}

/// Decodes a `sensor_msgs/CameraInfo`.
pub fn camera_info(encoding: Encoding, bytes: &[u8]) -> Result<CameraInfo, DecodeError> {
    fn conv<H: HeaderLike>(w: CameraInfoWire<H>) -> CameraInfo {
        CameraInfo {
            header: w.header.into_header(),
            height: w.height,
            width: w.width,
            distortion_model: w.distortion_model,
            d: w.d,
            k: w.k,
        }
    }
    by_encoding!(
        encoding,
        bytes,
        "sensor_msgs/CameraInfo",
        CameraInfoWire,
        conv
    )
}

/// Decodes a `geometry_msgs/PoseStamped` as `header.frame_id ← pose`.
pub fn pose_stamped(
    encoding: Encoding,
    bytes: &[u8],
) -> Result<(Header, nalgebra::Isometry3<f64>), DecodeError> {
    fn conv<H: HeaderLike>(w: PoseStampedWire<H>) -> (Header, nalgebra::Isometry3<f64>) {
        (w.header.into_header(), isometry(w.position, w.orientation))
    }
    by_encoding!(
        encoding,
        bytes,
        "geometry_msgs/PoseStamped",
        PoseStampedWire,
        conv
    )
}

/// Decodes a `nav_msgs/Odometry`'s pose as a transform `header.frame_id ← child_frame_id`.
pub fn odometry(encoding: Encoding, bytes: &[u8]) -> Result<StampedTransform, DecodeError> {
    fn conv<H: HeaderLike>(w: OdometryWire<H>) -> StampedTransform {
        StampedTransform {
            header: w.header.into_header(),
            child_frame_id: w.child_frame_id,
            parent_from_child: isometry(w.position, w.orientation),
        }
    }
    by_encoding!(encoding, bytes, "nav_msgs/Odometry", OdometryWire, conv)
}

/// Decodes a `tf2_msgs/TFMessage` (also `tf/tfMessage` in ROS 1).
pub fn tf_message(encoding: Encoding, bytes: &[u8]) -> Result<Vec<StampedTransform>, DecodeError> {
    fn conv<H: HeaderLike>(w: TfMessageWire<H>) -> Vec<StampedTransform> {
        w.transforms
            .into_iter()
            .map(|t| StampedTransform {
                header: t.header.into_header(),
                child_frame_id: t.child_frame_id,
                parent_from_child: isometry(t.translation, t.rotation),
            })
            .collect()
    }
    by_encoding!(encoding, bytes, "tf2_msgs/TFMessage", TfMessageWire, conv)
}
