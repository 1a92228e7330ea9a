//! One work queue: keys (sessions, maps) waiting for a worker, each queued at most once, and
//! the keys a worker holds. A key pushed while a worker holds it runs again afterwards; two
//! workers never hold the same key.

use std::collections::{HashSet, VecDeque};
use std::hash::Hash;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::Duration;

use crate::sync::lock;

struct State<K> {
    order: VecDeque<K>,
    queued: HashSet<K>,
    busy: HashSet<K>,
}

/// A FIFO of distinct keys with blocking take.
pub struct WorkQueue<K> {
    state: Mutex<State<K>>,
    wake: Condvar,
}

impl<K: Eq + Hash + Clone> Default for WorkQueue<K> {
    fn default() -> Self {
        Self {
            state: Mutex::new(State {
                order: VecDeque::new(),
                queued: HashSet::new(),
                busy: HashSet::new(),
            }),
            wake: Condvar::new(),
        }
    }
}

impl<K: Eq + Hash + Clone> WorkQueue<K> {
    /// Queues `key` unless it is queued already, and wakes the workers.
    pub fn push(&self, key: &K) {
        let mut s = lock(&self.state);
        if s.queued.insert(key.clone()) {
            s.order.push_back(key.clone());
        }
        drop(s);
        self.wake.notify_all();
    }

    /// Waits for the next key that no worker holds and takes it (until [`Self::done`]); `None`
    /// once `stop` is set (checked at least once a second).
    pub fn take(&self, stop: &AtomicBool) -> Option<K> {
        let mut s = lock(&self.state);
        loop {
            if stop.load(Ordering::SeqCst) {
                return None;
            }
            let free = s.order.iter().position(|k| !s.busy.contains(k));
            if let Some(i) = free {
                let k = s.order.remove(i).expect("position is in range");
                s.queued.remove(&k);
                s.busy.insert(k.clone());
                return Some(k);
            }
            s = self
                .wake
                .wait_timeout(s, Duration::from_secs(1))
                .map(|r| r.0)
                .unwrap_or_else(|p| p.into_inner().0);
        }
    }

    /// The worker holding `key` is done; with `again` the key is queued once more.
    pub fn done(&self, key: &K, again: bool) {
        let mut s = lock(&self.state);
        s.busy.remove(key);
        if again && s.queued.insert(key.clone()) {
            s.order.push_back(key.clone());
        }
        drop(s);
        self.wake.notify_all();
    }

    /// Whether `key` is queued or held by a worker.
    pub fn is_pending(&self, key: &K) -> bool {
        let s = lock(&self.state);
        s.queued.contains(key) || s.busy.contains(key)
    }

    /// Wakes every waiting worker (to see a stop).
    pub fn wake_all(&self) {
        self.wake.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_queued_once_taken_in_order_and_requeued_on_request() {
        let q = WorkQueue::<&str>::default();
        let stop = AtomicBool::new(false);
        q.push(&"a");
        q.push(&"b");
        q.push(&"a");
        assert_eq!(q.take(&stop), Some("a"));
        // Pushed while held: queued, but not handed out while a worker holds it.
        q.push(&"a");
        assert_eq!(q.take(&stop), Some("b"));
        assert!(q.is_pending(&"a"));
        q.done(&"a", false);
        assert_eq!(q.take(&stop), Some("a"));
        q.done(&"a", true);
        q.done(&"b", false);
        assert_eq!(q.take(&stop), Some("a"));
        q.done(&"a", false);
        assert!(!q.is_pending(&"a") && !q.is_pending(&"b"));
        stop.store(true, Ordering::SeqCst);
        assert_eq!(q.take(&stop), None);
    }
}
