//! Admission limits: per-token token buckets (GCRA, the `governor` crate) on keyframes and place
//! queries, caps on open streams per token and in total, and a bounded queue in front of the
//! place-query networks.
//!
//! Rate limits apply to tokens only: an open loopback server (no tokens) has one user, and its
//! own benchmarks stream as fast as the host allows. The stream cap and the place-query slots
//! apply to every caller. A refused request carries a retry hint; nothing is parked forever.

use std::collections::HashMap;
use std::num::NonZeroU32;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use governor::clock::{Clock, DefaultClock};
use governor::{DefaultKeyedRateLimiter, Quota, RateLimiter};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use crate::auth::Principal;
use crate::config::LimitsConfig;
use crate::error::{Error, Result};
use crate::sync::lock;

/// A per-token bucket of `rate` per second holding `burst`; `None` when `rate` is 0.
fn bucket(rate: u32, burst: u32) -> Option<DefaultKeyedRateLimiter<String>> {
    let rate = NonZeroU32::new(rate)?;
    let burst = NonZeroU32::new(burst.max(1)).unwrap_or(rate);
    Some(RateLimiter::keyed(
        Quota::per_second(rate).allow_burst(burst),
    ))
}

fn ms(d: Duration) -> u64 {
    (d.as_millis() as u64).max(1)
}

/// The limits of one server.
pub struct Limits {
    keyframes: Option<DefaultKeyedRateLimiter<String>>,
    queries: Option<DefaultKeyedRateLimiter<String>>,
    max_streams_per_token: usize,
    max_streams: usize,
    streams: Arc<Mutex<HashMap<String, usize>>>,
    slots: Arc<Semaphore>,
    concurrency: usize,
    queue: usize,
    waiting: AtomicUsize,
    running: Arc<AtomicUsize>,
    peak: Arc<AtomicUsize>,
}

/// An open stream, counted until dropped.
pub struct StreamSlot {
    key: String,
    streams: Arc<Mutex<HashMap<String, usize>>>,
}

impl Drop for StreamSlot {
    fn drop(&mut self) {
        let mut s = lock(&self.streams);
        if let Some(n) = s.get_mut(&self.key) {
            *n -= 1;
            if *n == 0 {
                s.remove(&self.key);
            }
        }
    }
}

/// A running place query, holding one of the network slots.
pub struct PlaceSlot {
    _permit: OwnedSemaphorePermit,
    running: Arc<AtomicUsize>,
}

impl Drop for PlaceSlot {
    fn drop(&mut self) {
        self.running.fetch_sub(1, Ordering::SeqCst);
    }
}

impl Limits {
    /// The limits of `c`; `cores` sizes the place-query slots when `c` leaves them at 0.
    pub fn new(c: &LimitsConfig, cores: usize) -> Self {
        let concurrency = if c.place_query_concurrency == 0 {
            (cores / 2).max(1)
        } else {
            c.place_query_concurrency
        };
        Limits {
            keyframes: bucket(c.keyframes_per_second, c.keyframe_burst),
            queries: bucket(c.place_queries_per_second, c.place_query_burst),
            max_streams_per_token: c.max_streams_per_token,
            max_streams: c.max_streams,
            streams: Arc::default(),
            slots: Arc::new(Semaphore::new(concurrency)),
            concurrency,
            queue: c.place_query_queue,
            waiting: AtomicUsize::new(0),
            running: Arc::default(),
            peak: Arc::default(),
        }
    }

    /// Limits that admit everything (the library's `Service::new`).
    pub fn unlimited() -> Self {
        Limits::new(
            &LimitsConfig {
                keyframes_per_second: 0,
                keyframe_burst: 0,
                place_queries_per_second: 0,
                place_query_burst: 0,
                max_streams_per_token: usize::MAX,
                max_streams: usize::MAX,
                place_query_concurrency: Semaphore::MAX_PERMITS,
                place_query_queue: usize::MAX,
                request_timeout_secs: 0,
            },
            1,
        )
    }

    fn check(
        limiter: &Option<DefaultKeyedRateLimiter<String>>,
        who: &Principal,
        what: &str,
    ) -> Result<()> {
        let (Some(l), Principal::Token(t)) = (limiter, who) else {
            return Ok(());
        };
        l.check_key(&t.id).map_err(|not_until| Error::RateLimited {
            reason: format!("{what} of token {} over its rate", t.id),
            retry_after_ms: ms(not_until.wait_time_from(DefaultClock::default().now())),
        })
    }

    /// Admits one keyframe (or pose update) of `who`.
    pub fn keyframe(&self, who: &Principal) -> Result<()> {
        Self::check(&self.keyframes, who, "keyframes")
    }

    /// Admits one stream of `who`; the slot is released when dropped.
    pub fn open_stream(&self, who: &Principal) -> Result<StreamSlot> {
        let key = who.label().to_string();
        let mut s = lock(&self.streams);
        let total: usize = s.values().sum();
        let mine = s.get(&key).copied().unwrap_or(0);
        let refuse = |reason: String| Error::RateLimited {
            reason,
            retry_after_ms: 1000,
        };
        if total >= self.max_streams {
            return Err(refuse(format!(
                "the server holds its maximum of {} open streams",
                self.max_streams
            )));
        }
        if matches!(who, Principal::Token(_)) && mine >= self.max_streams_per_token {
            return Err(refuse(format!(
                "token {key} holds its maximum of {} open streams; close one",
                self.max_streams_per_token
            )));
        }
        *s.entry(key.clone()).or_insert(0) += 1;
        Ok(StreamSlot {
            key,
            streams: self.streams.clone(),
        })
    }

    /// Admits a place query of `who`: its rate, then a network slot, waiting in a queue of
    /// bounded length; a caller beyond the queue is refused at once.
    pub async fn place_query(&self, who: &Principal) -> Result<PlaceSlot> {
        Self::check(&self.queries, who, "place queries")?;
        let permit = match self.slots.clone().try_acquire_owned() {
            Ok(p) => p,
            Err(_) => {
                if self.waiting.fetch_add(1, Ordering::SeqCst) >= self.queue {
                    self.waiting.fetch_sub(1, Ordering::SeqCst);
                    return Err(Error::RateLimited {
                        reason: format!(
                            "{} place queries run and {} wait, the configured maximum",
                            self.concurrency, self.queue
                        ),
                        retry_after_ms: 500,
                    });
                }
                let p = self.slots.clone().acquire_owned().await;
                self.waiting.fetch_sub(1, Ordering::SeqCst);
                p.map_err(|_| Error::Unavailable("the server is shutting down".into()))?
            }
        };
        let now = self.running.fetch_add(1, Ordering::SeqCst) + 1;
        self.peak.fetch_max(now, Ordering::SeqCst);
        Ok(PlaceSlot {
            _permit: permit,
            running: self.running.clone(),
        })
    }

    /// Place queries running now, waiting now, and the most that ever ran at once.
    pub fn place_queries(&self) -> (usize, usize, usize) {
        (
            self.running.load(Ordering::SeqCst),
            self.waiting.load(Ordering::SeqCst),
            self.peak.load(Ordering::SeqCst),
        )
    }

    /// Open streams in total.
    pub fn open_streams(&self) -> usize {
        lock(&self.streams).values().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::{Role, TokenRecord};

    fn config() -> LimitsConfig {
        LimitsConfig {
            keyframes_per_second: 10,
            keyframe_burst: 5,
            place_queries_per_second: 0,
            place_query_burst: 0,
            max_streams_per_token: 2,
            max_streams: 3,
            place_query_concurrency: 2,
            place_query_queue: 8,
            request_timeout_secs: 0,
        }
    }

    fn token(id: &str) -> Principal {
        Principal::Token(TokenRecord {
            id: id.into(),
            name: id.into(),
            role: Role::Robot,
            maps: vec!["m".into()],
            created_at: 0.0,
            expires_at: None,
            revoked_at: None,
        })
    }

    #[test]
    fn a_token_gets_its_burst_then_a_retry_hint_and_others_are_unaffected() {
        let l = Limits::new(&config(), 2);
        let (a, b) = (token("a"), token("b"));
        for _ in 0..5 {
            l.keyframe(&a).unwrap();
        }
        match l.keyframe(&a) {
            // 10 per second: the next cell is due within 100 ms.
            Err(Error::RateLimited { retry_after_ms, .. }) => {
                assert!((1..=100).contains(&retry_after_ms), "{retry_after_ms}")
            }
            other => panic!("expected a rate limit, got {other:?}"),
        }
        l.keyframe(&b).unwrap();
        for _ in 0..100 {
            l.keyframe(&Principal::Open).unwrap();
        }
    }

    #[test]
    fn streams_are_capped_per_token_and_in_total_and_released_on_drop() {
        let l = Limits::new(&config(), 2);
        let (a, b) = (token("a"), token("b"));
        let s1 = l.open_stream(&a).unwrap();
        let _s2 = l.open_stream(&a).unwrap();
        assert!(l.open_stream(&a).is_err(), "a third stream of one token");
        let _s3 = l.open_stream(&b).unwrap();
        assert!(l.open_stream(&b).is_err(), "a fourth stream in total");
        drop(s1);
        assert_eq!(l.open_streams(), 2);
        let _s4 = l.open_stream(&b).unwrap();
    }

    /// 64 callers at once on 2 slots and a queue of 8: never more than 2 run, 8 wait and run
    /// later, the other 54 are refused at once with a retry hint.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn place_queries_never_exceed_their_slots_and_the_queue_is_bounded() {
        let l = Arc::new(Limits::new(&config(), 2));
        let mut tasks = Vec::new();
        for i in 0..64 {
            let l = l.clone();
            tasks.push(tokio::spawn(async move {
                let who = token(&format!("t{i}"));
                match l.place_query(&who).await {
                    Ok(slot) => {
                        tokio::time::sleep(Duration::from_millis(300)).await;
                        drop(slot);
                        true
                    }
                    Err(Error::RateLimited { .. }) => false,
                    Err(e) => panic!("{e}"),
                }
            }));
        }
        let mut ran = 0;
        for t in tasks {
            ran += usize::from(t.await.unwrap());
        }
        let (running, waiting, peak) = l.place_queries();
        assert_eq!((running, waiting), (0, 0));
        assert_eq!(peak, 2);
        assert_eq!(ran, 10, "2 running + 8 queued");
    }
}
