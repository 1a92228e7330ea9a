//! ROS 1 bags (format 2.0, `#ROSBAG V2.0`) through the `rosbag` crate: chunks (uncompressed,
//! bz2 or lz4) located by the index section's chunk-info records, messages addressed by
//! (chunk, ordinal among the chunk's message records).

use std::collections::HashMap;
use std::path::Path;

use rosbag::{ChunkRecord, IndexRecord, MessageRecord, RosBag};

use super::msgs::Encoding;
use super::{ChunkCache, ChunkMessage, MessageRef, ScanSink};

pub(super) struct Ros1Bag {
    bag: RosBag,
    /// File offsets of the chunk records, in file order.
    chunk_pos: Vec<u64>,
    /// Connection id → topic index of the sink.
    conn_topic: HashMap<u32, usize>,
    cache: ChunkCache,
}

fn err(e: impl std::fmt::Display) -> String {
    format!("not a readable ROS 1 bag: {e}")
}

impl Ros1Bag {
    pub(super) fn open(path: &Path, sink: &mut ScanSink) -> Result<Self, String> {
        check_index_position(path)?;
        let bag = RosBag::new(path).map_err(err)?;
        let mut chunk_pos = Vec::new();
        let mut conn_topic = HashMap::new();
        for rec in bag.index_records() {
            match rec.map_err(err)? {
                IndexRecord::ChunkInfo(info) => chunk_pos.push(info.chunk_pos),
                IndexRecord::Connection(c) => {
                    let t = sink.topic(c.topic, c.tp, "ros1", Some(Encoding::Ros1));
                    conn_topic.insert(c.id, t);
                }
                IndexRecord::IndexData(_) => {}
            }
        }
        if chunk_pos.is_empty() && bag.get_chunk_count() > 0 {
            return Err(
                "the bag has no index (it was not closed cleanly); reindex it with \
                        `rosbag reindex`"
                    .into(),
            );
        }
        chunk_pos.sort_unstable();
        let me = Self {
            bag,
            chunk_pos,
            conn_topic,
            cache: ChunkCache::default(),
        };
        for k in 0..me.chunk_pos.len() {
            me.with_chunk(k as u32, |messages| {
                sink.chunk(k as u32, messages, |conn| {
                    me.conn_topic.get(&conn).copied().ok_or_else(|| {
                        format!("message on connection {conn}, which the index does not list")
                    })
                })
            })?;
        }
        Ok(me)
    }

    fn decompress(&self, k: u32) -> Result<Vec<ChunkMessage>, String> {
        let pos = *self
            .chunk_pos
            .get(k as usize)
            .ok_or_else(|| format!("no chunk {k}"))?;
        let mut it = self.bag.chunk_records();
        it.seek(pos).map_err(err)?;
        let Some(rec) = it.next() else {
            return Err(format!(
                "chunk {k} at byte {pos} is past the end of the file"
            ));
        };
        let ChunkRecord::Chunk(chunk) = rec.map_err(err)? else {
            return Err(format!("byte {pos} does not start a chunk record"));
        };
        let mut out = Vec::new();
        for m in chunk.messages() {
            if let MessageRecord::MessageData(d) = m.map_err(err)? {
                out.push((d.conn_id, d.time, d.data.to_vec()));
            }
        }
        Ok(out)
    }

    fn with_chunk<T>(
        &self,
        k: u32,
        f: impl FnOnce(&[ChunkMessage]) -> Result<T, String>,
    ) -> Result<T, String> {
        self.cache.with(k, || self.decompress(k), f)
    }

    pub(super) fn read(&self, at: MessageRef) -> Result<Vec<u8>, String> {
        let MessageRef::Chunk { chunk, ordinal } = at else {
            return Err("not a chunk reference".into());
        };
        self.with_chunk(chunk, |m| {
            m.get(ordinal as usize)
                .map(|(_, _, d)| d.clone())
                .ok_or_else(|| format!("chunk {chunk} has no message {ordinal}"))
        })
    }
}

/// The `rosbag` crate slices the file at the bag header's `index_pos` without a bounds check
/// (it panics on a truncated file): read that field first and refuse a position past the end.
///
/// Layout (ROS bag format 2.0): `#ROSBAG V2.0\n`, then the bag header record: u32 header length,
/// fields of u32 length + `name=value`, where `index_pos` is a little-endian u64.
fn check_index_position(path: &Path) -> Result<(), String> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let len = f.metadata().map_err(|e| e.to_string())?.len();
    let mut head = vec![0u8; 4096.min(len as usize)];
    f.read_exact(&mut head).map_err(|e| e.to_string())?;
    let magic = b"#ROSBAG V2.0\n";
    if !head.starts_with(magic) {
        return Err(
            "not a ROS 1 bag (no `#ROSBAG V2.0` line); ROS 2 bags are folders or .db3 / \
                    .mcap files"
                .into(),
        );
    }
    let u32_at = |i: usize| {
        head.get(i..i + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    };
    let start = magic.len();
    let header_len = u32_at(start).ok_or("truncated bag header")?;
    let mut i = start + 4;
    let end = (start + 4 + header_len).min(head.len());
    while i + 4 <= end {
        let n = u32_at(i).ok_or("truncated bag header")?;
        let field = head.get(i + 4..i + 4 + n).ok_or("truncated bag header")?;
        if let Some(v) = field.strip_prefix(b"index_pos=") {
            let pos = u64::from_le_bytes(v.try_into().map_err(|_| "bad index_pos field")?);
            if pos == 0 || pos > len {
                return Err(format!(
                    "the bag is truncated or was not closed (its index is at byte {pos}, the file \
                     has {len}); `rosbag reindex` repairs an unclosed bag"
                ));
            }
            return Ok(());
        }
        i += 4 + n;
    }
    Err("the bag header has no index_pos field".into())
}
