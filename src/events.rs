//! Fan-out of loop and trajectory events to every stream attached to a session.

use std::collections::HashMap;
use std::sync::Mutex;

use tokio::sync::broadcast;

use crate::domain::Event;
use crate::sync::lock;

/// Capacity of a session's event channel; a stream that falls this far behind misses events and
/// is told to re-read the trajectory (a `TrajectoryUpdate` always carries the whole trajectory).
const CHANNEL_CAPACITY: usize = 64;

/// Per-session broadcast channels.
#[derive(Default)]
pub struct EventHub {
    channels: Mutex<HashMap<String, broadcast::Sender<Event>>>,
}

impl EventHub {
    /// Subscribes to a session's events.
    pub fn subscribe(&self, session_id: &str) -> broadcast::Receiver<Event> {
        let mut map = lock(&self.channels);
        map.entry(session_id.to_string())
            .or_insert_with(|| broadcast::channel(CHANNEL_CAPACITY).0)
            .subscribe()
    }

    /// Sends an event to the session's subscribers; returns how many received it.
    pub fn publish(&self, session_id: &str, event: Event) -> usize {
        let map = lock(&self.channels);
        map.get(session_id)
            .map(|tx| tx.send(event).unwrap_or(0))
            .unwrap_or(0)
    }

    /// Drops the channel of a deleted session.
    pub fn remove(&self, session_id: &str) {
        lock(&self.channels).remove(session_id);
    }
}
