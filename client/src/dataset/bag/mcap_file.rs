//! MCAP files (plain, or a ROS 2 bag's storage) through the `mcap` crate: the summary section's
//! chunk indexes locate the chunks, messages are addressed by (chunk, ordinal in the chunk).
//! Channels with `message_encoding` `cdr` (ROS 2) or `ros1` are decoded; others are listed.

use std::collections::HashMap;
use std::path::Path;

use super::msgs::Encoding;
use super::{ChunkCache, ChunkMessage, MessageRef, ScanSink};

pub(super) struct McapFile {
    map: memmap2::Mmap,
    summary: mcap::Summary,
    cache: ChunkCache,
}

fn err(e: impl std::fmt::Display) -> String {
    format!("not a readable MCAP file: {e}")
}

impl McapFile {
    pub(super) fn open(path: &Path, sink: &mut ScanSink) -> Result<Self, String> {
        let file = std::fs::File::open(path).map_err(|e| e.to_string())?;
        // SAFETY: the file is opened read-only and only read; loopd-client documents that a bag
        // must not be modified while it is read (as every mmap-based bag reader requires).
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| e.to_string())?;
        let summary = mcap::Summary::read(&map).map_err(err)?.ok_or_else(|| {
            "the MCAP file has no summary section (it was not closed cleanly); rewrite it with \
             `mcap recover IN -o OUT` (the mcap CLI)"
                .to_string()
        })?;
        if summary.chunk_indexes.is_empty()
            && summary.stats.as_ref().is_some_and(|s| s.message_count > 0)
        {
            return Err(
                "the MCAP file's messages are not in indexed chunks; rewrite it with \
                        `mcap recover IN -o OUT` (the mcap CLI)"
                    .into(),
            );
        }
        let mut channel_topic: HashMap<u16, usize> = HashMap::new();
        let mut ids: Vec<_> = summary.channels.keys().copied().collect();
        ids.sort_unstable();
        for id in ids {
            let ch = &summary.channels[&id];
            let schema = ch.schema.as_ref().map_or("", |s| s.name.as_str());
            let t = sink.topic(
                &ch.topic,
                schema,
                &ch.message_encoding,
                Encoding::from_name(&ch.message_encoding),
            );
            channel_topic.insert(id, t);
        }
        let me = Self {
            map,
            summary,
            cache: ChunkCache::default(),
        };
        for k in 0..me.summary.chunk_indexes.len() {
            me.cache.with(
                k as u32,
                || me.decompress(k as u32),
                |messages| {
                    sink.chunk(k as u32, messages, |channel| {
                        channel_topic
                            .get(&(channel as u16))
                            .copied()
                            .ok_or_else(|| format!("message on unknown channel {channel}"))
                    })
                },
            )?;
        }
        Ok(me)
    }

    fn decompress(&self, k: u32) -> Result<Vec<ChunkMessage>, String> {
        let index = self
            .summary
            .chunk_indexes
            .get(k as usize)
            .ok_or_else(|| format!("no chunk {k}"))?;
        let mut out = Vec::new();
        for m in self.summary.stream_chunk(&self.map, index).map_err(err)? {
            let m = m.map_err(err)?;
            out.push((u32::from(m.channel.id), m.log_time, m.data.into_owned()));
        }
        Ok(out)
    }

    pub(super) fn read(&self, at: MessageRef) -> Result<Vec<u8>, String> {
        let MessageRef::Chunk { chunk, ordinal } = at else {
            return Err("not a chunk reference".into());
        };
        self.cache.with(
            chunk,
            || self.decompress(chunk),
            |m| {
                m.get(ordinal as usize)
                    .map(|(_, _, d)| d.clone())
                    .ok_or_else(|| format!("chunk {chunk} has no message {ordinal}"))
            },
        )
    }
}
