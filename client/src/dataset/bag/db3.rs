//! ROS 2 bags in the sqlite3 storage (`*.db3`): tables `topics(id, name, type,
//! serialization_format, …)` and `messages(id, topic_id, timestamp, data)`, read with rusqlite
//! (read-only); messages are addressed by their row id.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;

use rusqlite::{Connection, OpenFlags};

use super::msgs::Encoding;
use super::{Entry, MessageRef, ScanSink};

pub(super) struct Db3 {
    conn: Mutex<Connection>,
}

fn err(e: impl std::fmt::Display) -> String {
    format!("not a readable rosbag2 sqlite3 file: {e}")
}

impl Db3 {
    pub(super) fn open(path: &Path, sink: &mut ScanSink) -> Result<Self, String> {
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(err)?;
        let mut topic_of: HashMap<i64, usize> = HashMap::new();
        {
            let mut st = conn
                .prepare("SELECT id, name, type, serialization_format FROM topics ORDER BY id")
                .map_err(err)?;
            let rows = st
                .query_map([], |r| {
                    Ok((
                        r.get::<_, i64>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, String>(2)?,
                        r.get::<_, String>(3)?,
                    ))
                })
                .map_err(err)?;
            for row in rows {
                let (id, name, ty, format) = row.map_err(err)?;
                let t = sink.topic(&name, &ty, &format, Encoding::from_name(&format));
                topic_of.insert(id, t);
            }
        }
        {
            // Only the start of each message is read at scan time unless the sink keeps it:
            // enough for a header (stamp and a frame name of up to ~480 bytes).
            let mut st = conn
                .prepare(
                    "SELECT id, topic_id, timestamp, substr(data, 1, 512), length(data) \
                     FROM messages ORDER BY timestamp, id",
                )
                .map_err(err)?;
            let mut rows = st.query([]).map_err(err)?;
            let mut full = conn
                .prepare("SELECT data FROM messages WHERE id = ?1")
                .map_err(err)?;
            while let Some(r) = rows.next().map_err(err)? {
                let id: i64 = r.get(0).map_err(err)?;
                let topic_id: i64 = r.get(1).map_err(err)?;
                let time: i64 = r.get(2).map_err(err)?;
                let head: Vec<u8> = r.get(3).map_err(err)?;
                let len: i64 = r.get(4).map_err(err)?;
                let topic = *topic_of.get(&topic_id).ok_or_else(|| {
                    format!("message {id} on topic id {topic_id}, not in `topics`")
                })?;
                let entry = Entry::new(topic, time.max(0) as u64, MessageRef::Row(id));
                if sink.wants_payload(topic) && (head.len() as i64) < len {
                    let data: Vec<u8> = full.query_row([id], |r| r.get(0)).map_err(err)?;
                    sink.message(entry, &data);
                } else {
                    sink.message(entry, &head);
                }
            }
        }
        Ok(Self {
            conn: Mutex::new(conn),
        })
    }

    pub(super) fn read(&self, at: MessageRef) -> Result<Vec<u8>, String> {
        let MessageRef::Row(id) = at else {
            return Err("not a row reference".into());
        };
        let conn = self
            .conn
            .lock()
            .map_err(|_| "bag reader poisoned".to_string())?;
        conn.query_row("SELECT data FROM messages WHERE id = ?1", [id], |r| {
            r.get(0)
        })
        .map_err(err)
    }
}
