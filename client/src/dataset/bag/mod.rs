//! Robot recordings as datasets: ROS 1 bags (`.bag`), ROS 2 bags (a folder with
//! `metadata.yaml` and one `.db3` or `.mcap` storage file, or that file itself) and plain MCAP
//! files. Containers are read by maintained crates (`rosbag`, `rusqlite`, `mcap`), messages
//! decoded by serde codecs (`roslibrust_serde_rosmsg`, `cdr`) in [`msgs`].
//!
//! [`Bag::open`] scans the file once: every message's topic, log time and address; the header
//! (capture stamp) of every image message; the whole payload of the small messages a dataset
//! needs (camera info, poses, transforms). Image payloads are read again on demand through a
//! one-chunk cache, so streaming a bag in order decompresses each chunk about once more.
//! The file must not change while it is read.

mod db3;
mod mcap_file;
pub mod msgs;
pub mod pixels;
mod ros1;
pub mod select;
#[cfg(test)]
pub(crate) mod tests;

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use msgs::{Encoding, Header};

/// Which container a bag was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Container {
    /// ROS 1 bag format 2.0.
    Ros1,
    /// rosbag2 sqlite3 storage.
    Ros2Sqlite,
    /// MCAP (rosbag2 mcap storage or a plain MCAP file).
    Mcap,
}

/// The kind of a message type, as far as loopd-client reads it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageKind {
    Image,
    CompressedImage,
    CameraInfo,
    PoseStamped,
    Odometry,
    Tf,
    /// Listed by `topics`, never read.
    Other,
}

impl MessageKind {
    /// From a ROS 1 (`sensor_msgs/Image`) or ROS 2 (`sensor_msgs/msg/Image`) type name.
    pub fn of(type_name: &str) -> Self {
        match normalise_type(type_name).as_str() {
            "sensor_msgs/Image" => Self::Image,
            "sensor_msgs/CompressedImage" => Self::CompressedImage,
            "sensor_msgs/CameraInfo" => Self::CameraInfo,
            "geometry_msgs/PoseStamped" => Self::PoseStamped,
            "nav_msgs/Odometry" => Self::Odometry,
            "tf2_msgs/TFMessage" | "tf/tfMessage" => Self::Tf,
            _ => Self::Other,
        }
    }

    fn has_header(self) -> bool {
        matches!(
            self,
            Self::Image
                | Self::CompressedImage
                | Self::CameraInfo
                | Self::PoseStamped
                | Self::Odometry
        )
    }

    /// Small messages kept whole by the scan.
    fn kept(self) -> bool {
        matches!(
            self,
            Self::CameraInfo | Self::PoseStamped | Self::Odometry | Self::Tf
        )
    }
}

/// `pkg/msg/Name` → `pkg/Name`.
pub fn normalise_type(type_name: &str) -> String {
    match type_name.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, "msg", name] => format!("{pkg}/{name}"),
        _ => type_name.to_string(),
    }
}

/// One topic of a bag.
#[derive(Debug, Clone)]
pub struct TopicInfo {
    pub name: String,
    /// As the container names it (`sensor_msgs/msg/Image` in ROS 2).
    pub type_name: String,
    pub kind: MessageKind,
    /// The container's serialisation name (`ros1`, `cdr`, `protobuf`, …).
    pub encoding_name: String,
    /// `None` when loopd-client cannot decode it.
    pub encoding: Option<Encoding>,
    pub count: usize,
}

/// Where a message's bytes are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageRef {
    /// The `ordinal`-th message record of chunk `chunk` (ROS 1, MCAP).
    Chunk { chunk: u32, ordinal: u32 },
    /// A row of rosbag2's `messages` table.
    Row(i64),
}

/// One message of the scan.
#[derive(Debug, Clone)]
pub struct Entry {
    /// Index into [`Bag::topics`].
    pub topic: usize,
    /// When the recorder logged it, ns since the epoch.
    pub log_time_ns: u64,
    pub at: MessageRef,
    /// Its header, for message types that start with one.
    pub header: Option<Result<Header, String>>,
    /// The whole message, for the small types a dataset reads at once.
    pub payload: Option<Vec<u8>>,
}

impl Entry {
    fn new(topic: usize, log_time_ns: u64, at: MessageRef) -> Self {
        Self {
            topic,
            log_time_ns,
            at,
            header: None,
            payload: None,
        }
    }
}

/// Collects topics and entries while a container is scanned.
#[derive(Default)]
struct ScanSink {
    topics: Vec<TopicInfo>,
    entries: Vec<Entry>,
}

impl ScanSink {
    /// The index of topic `name` (one topic may have several connections).
    fn topic(
        &mut self,
        name: &str,
        type_name: &str,
        encoding_name: &str,
        encoding: Option<Encoding>,
    ) -> usize {
        if let Some(i) = self.topics.iter().position(|t| t.name == name) {
            return i;
        }
        self.topics.push(TopicInfo {
            name: name.to_string(),
            type_name: type_name.to_string(),
            kind: MessageKind::of(type_name),
            encoding_name: encoding_name.to_string(),
            encoding,
            count: 0,
        });
        self.topics.len() - 1
    }

    fn wants_payload(&self, topic: usize) -> bool {
        let t = &self.topics[topic];
        t.encoding.is_some() && t.kind.kept()
    }

    /// Every message of decompressed chunk `k`; `topic_of` maps a connection or channel id to
    /// its topic index.
    fn chunk(
        &mut self,
        k: u32,
        messages: &[ChunkMessage],
        topic_of: impl Fn(u32) -> Result<usize, String>,
    ) -> Result<(), String> {
        for (ordinal, (id, time, data)) in messages.iter().enumerate() {
            let at = MessageRef::Chunk {
                chunk: k,
                ordinal: ordinal as u32,
            };
            self.message(Entry::new(topic_of(*id)?, *time, at), data);
        }
        Ok(())
    }

    fn message(&mut self, mut entry: Entry, data: &[u8]) {
        let t = &mut self.topics[entry.topic];
        t.count += 1;
        if let Some(enc) = t.encoding {
            if t.kind.has_header() {
                entry.header = Some(msgs::header(enc, data).map_err(|e| e.to_string()));
            }
            if t.kind.kept() {
                entry.payload = Some(data.to_vec());
            }
        }
        self.entries.push(entry);
    }
}

/// A message of a decompressed chunk: (channel or connection id, log time ns, bytes).
type ChunkMessage = (u32, u64, Vec<u8>);

/// Decompressed messages of the chunk read last.
#[derive(Default)]
struct ChunkCache(Mutex<Option<(u32, Vec<ChunkMessage>)>>);

impl ChunkCache {
    fn with<T>(
        &self,
        chunk: u32,
        load: impl FnOnce() -> Result<Vec<ChunkMessage>, String>,
        f: impl FnOnce(&[ChunkMessage]) -> Result<T, String>,
    ) -> Result<T, String> {
        let mut slot = self
            .0
            .lock()
            .map_err(|_| "bag reader poisoned".to_string())?;
        if slot.as_ref().is_none_or(|(k, _)| *k != chunk) {
            *slot = Some((chunk, load()?));
        }
        let (_, messages) = slot.as_ref().expect("filled above");
        f(messages)
    }
}

enum Reader {
    Ros1(ros1::Ros1Bag),
    Sqlite(db3::Db3),
    Mcap(mcap_file::McapFile),
}

/// An opened bag: its topics and every message's address, in log-time order.
pub struct Bag {
    /// The storage file read (a ROS 2 bag folder resolves to its `.db3` / `.mcap`).
    pub path: PathBuf,
    pub container: Container,
    pub topics: Vec<TopicInfo>,
    pub entries: Vec<Entry>,
    reader: Reader,
}

impl std::fmt::Debug for Bag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bag")
            .field("path", &self.path)
            .field("container", &self.container)
            .field("topics", &self.topics.len())
            .field("messages", &self.entries.len())
            .finish()
    }
}

/// Why a bag cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct BagError {
    pub path: PathBuf,
    pub message: String,
}

/// Whether `path` looks like a bag: a `.bag`, `.db3` or `.mcap` file, or a folder with a
/// rosbag2 `metadata.yaml`.
pub fn looks_like_bag(path: &Path) -> bool {
    if path.is_dir() {
        return path.join("metadata.yaml").is_file();
    }
    matches!(
        path.extension().and_then(|e| e.to_str()),
        Some("bag" | "db3" | "mcap")
    )
}

/// The storage file of a rosbag2 folder: its only `.db3` or `.mcap` file.
fn storage_file(dir: &Path) -> Result<PathBuf, BagError> {
    let fail = |message: String| BagError {
        path: dir.to_path_buf(),
        message,
    };
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| fail(format!("cannot list: {e}")))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| matches!(p.extension().and_then(|e| e.to_str()), Some("db3" | "mcap")))
        .collect();
    found.sort();
    match found.len() {
        0 => Err(fail(
            "a rosbag2 folder without a .db3 or .mcap storage file".into(),
        )),
        1 => Ok(found.remove(0)),
        n => Err(fail(format!(
            "a split bag ({n} storage files) is not supported; merge it into one file with \
             `ros2 bag convert`, or pass one of its files"
        ))),
    }
}

impl Bag {
    /// Opens and scans a bag (see the module documentation).
    pub fn open(path: &Path) -> Result<Self, BagError> {
        let file = if path.is_dir() {
            storage_file(path)?
        } else {
            path.to_path_buf()
        };
        let fail = |message: String| BagError {
            path: file.clone(),
            message,
        };
        let mut sink = ScanSink::default();
        let ext = file.extension().and_then(|e| e.to_str()).unwrap_or("");
        let (container, reader) = match ext {
            "bag" => (
                Container::Ros1,
                Reader::Ros1(ros1::Ros1Bag::open(&file, &mut sink).map_err(fail)?),
            ),
            "db3" => (
                Container::Ros2Sqlite,
                Reader::Sqlite(db3::Db3::open(&file, &mut sink).map_err(fail)?),
            ),
            "mcap" => (
                Container::Mcap,
                Reader::Mcap(mcap_file::McapFile::open(&file, &mut sink).map_err(fail)?),
            ),
            _ => {
                return Err(fail(
                    "not a bag: expected a .bag (ROS 1), .db3 or .mcap file, or a rosbag2 folder"
                        .into(),
                ));
            }
        };
        let mut entries = sink.entries;
        // Stable: messages logged at the same instant keep their order in the file.
        entries.sort_by_key(|e| e.log_time_ns);
        Ok(Self {
            path: file,
            container,
            topics: sink.topics,
            entries,
            reader,
        })
    }

    /// A message's bytes, as serialised.
    pub fn read(&self, at: MessageRef) -> Result<Vec<u8>, BagError> {
        match &self.reader {
            Reader::Ros1(r) => r.read(at),
            Reader::Sqlite(r) => r.read(at),
            Reader::Mcap(r) => r.read(at),
        }
        .map_err(|message| BagError {
            path: self.path.clone(),
            message,
        })
    }

    /// The topic called `name`.
    pub fn topic(&self, name: &str) -> Option<usize> {
        self.topics.iter().position(|t| t.name == name)
    }

    /// The entries of one topic, in log-time order.
    pub fn entries_of(&self, topic: usize) -> impl Iterator<Item = &Entry> {
        self.entries.iter().filter(move |e| e.topic == topic)
    }
}
