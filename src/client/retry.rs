//! What the client retries and how long it waits: 503 after `Retry-After` (never sooner) or
//! a jittered exponential backoff, 504 and connection failures a few times, 4xx never. Two
//! limits shared by every request of one [`super::Client`] keep a busy server from seeing a
//! retry storm: a run-wide retry budget, and an adaptive concurrency limit that gives up one
//! request slot per 503 and wins it back after a run of successes (additive increase,
//! decrease per rejection), so the client settles at what the server's queue admits.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Duration;

use tokio::sync::{Semaphore, SemaphorePermit};

/// Longest `Retry-After` honoured as given; a larger value is capped (a robot that waits an
/// hour because of one bad header loses the dive).
pub const MAX_RETRY_AFTER: Duration = Duration::from_secs(60);

/// Retry settings.
#[derive(Debug, Clone)]
pub struct RetryPolicy {
    /// Retries of one request answered 503 (queue full, draining, models loading).
    pub max_overload_retries: u32,
    /// Retries of one request after a 504 or a connection-level failure (refused, reset,
    /// timed out). Every endpoint is a pure function of its input, so a retry is safe.
    pub max_transient_retries: u32,
    /// First backoff; it doubles per retry up to `max_delay`, with jitter in [½, 1]×.
    pub base_delay: Duration,
    pub max_delay: Duration,
    /// Retries allowed in total across every request of the client; `None` = no limit.
    pub budget: Option<u64>,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        RetryPolicy {
            max_overload_retries: 8,
            max_transient_retries: 3,
            base_delay: Duration::from_millis(250),
            max_delay: Duration::from_secs(10),
            budget: None,
        }
    }
}

impl RetryPolicy {
    /// The backoff before retry number `attempt` (1 = the first retry).
    pub fn backoff(&self, attempt: u32) -> Duration {
        let exp = self
            .base_delay
            .saturating_mul(1u32 << attempt.saturating_sub(1).min(20));
        exp.min(self.max_delay).mul_f64(0.5 + 0.5 * fastrand::f64())
    }

    /// The wait before retrying a 503: at least `Retry-After` (plus up to 20 % of it, so that
    /// clients told the same second do not all come back in it), at least the backoff.
    pub fn overload_delay(&self, attempt: u32, retry_after: Option<Duration>) -> Duration {
        let backoff = self.backoff(attempt);
        match retry_after {
            Some(ra) => {
                let ra = ra.min(MAX_RETRY_AFTER);
                (ra + ra.mul_f64(0.2 * fastrand::f64())).max(backoff)
            }
            None => backoff,
        }
    }
}

/// `Retry-After` in seconds (the HTTP-date form is not used by aquadepth and is ignored).
pub fn parse_retry_after(value: Option<&str>) -> Option<Duration> {
    value?.trim().parse::<u64>().ok().map(Duration::from_secs)
}

/// Counters of one client, shared by all its requests.
#[derive(Debug, Default)]
pub struct Stats {
    requests: AtomicU64,
    retries: AtomicU64,
}

impl Stats {
    /// Requests sent (first attempts and retries).
    pub fn requests(&self) -> u64 {
        self.requests.load(Ordering::Relaxed)
    }
    /// Retries sent.
    pub fn retries(&self) -> u64 {
        self.retries.load(Ordering::Relaxed)
    }
    pub(crate) fn sent(&self) {
        self.requests.fetch_add(1, Ordering::Relaxed);
    }
    /// Take one retry from the budget; false when it is spent.
    pub(crate) fn take_retry(&self, budget: Option<u64>) -> bool {
        match budget {
            None => {
                self.retries.fetch_add(1, Ordering::Relaxed);
                true
            }
            Some(b) => self
                .retries
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |r| {
                    (r < b).then_some(r + 1)
                })
                .is_ok(),
        }
    }
}

/// The adaptive concurrency limit: a fair (FIFO) semaphore whose size moves between 1 and
/// `max`. A request answered 503 gives its slot up for good (while more than one is left), so
/// a retry waits behind the requests already admitted instead of racing them for the queue.
#[derive(Debug)]
pub struct Limiter {
    sem: Semaphore,
    limit: AtomicUsize,
    max: usize,
    successes: AtomicUsize,
}

impl Limiter {
    pub fn new(max: usize) -> Limiter {
        let max = max.max(1);
        Limiter {
            sem: Semaphore::new(max),
            limit: AtomicUsize::new(max),
            max,
            successes: AtomicUsize::new(0),
        }
    }

    /// The current number of slots.
    pub fn limit(&self) -> usize {
        self.limit.load(Ordering::Relaxed)
    }

    pub async fn acquire(&self) -> SemaphorePermit<'_> {
        self.sem
            .acquire()
            .await
            .expect("the semaphore is never closed")
    }

    /// After a success: one slot more once `2 × limit` requests in a row have succeeded.
    pub fn on_success(&self) {
        let n = self.successes.fetch_add(1, Ordering::Relaxed) + 1;
        let limit = self.limit();
        if limit < self.max
            && n >= 2 * limit
            && self
                .limit
                .compare_exchange(limit, limit + 1, Ordering::Relaxed, Ordering::Relaxed)
                .is_ok()
        {
            self.successes.store(0, Ordering::Relaxed);
            self.sem.add_permits(1);
        }
    }

    /// After a 503: this request's slot is given up unless it is the last one.
    pub fn on_overload(&self, permit: SemaphorePermit<'_>) {
        self.successes.store(0, Ordering::Relaxed);
        if self
            .limit
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |l| {
                (l > 1).then_some(l - 1)
            })
            .is_ok()
        {
            permit.forget();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_with_jitter_and_is_capped() {
        let p = RetryPolicy::default();
        for attempt in 1..=12 {
            let full = (p.base_delay * (1 << (attempt - 1))).min(p.max_delay);
            let d = p.backoff(attempt);
            assert!(d >= full / 2 && d <= full, "attempt {attempt}: {d:?}");
        }
    }

    #[test]
    fn overload_delay_never_undercuts_retry_after() {
        let p = RetryPolicy::default();
        for _ in 0..100 {
            let d = p.overload_delay(1, Some(Duration::from_secs(2)));
            assert!(d >= Duration::from_secs(2) && d <= Duration::from_millis(2400));
        }
        let d = p.overload_delay(1, Some(Duration::from_secs(3600)));
        assert!(d <= MAX_RETRY_AFTER.mul_f64(1.2));
        assert_eq!(parse_retry_after(Some(" 3 ")), Some(Duration::from_secs(3)));
        assert_eq!(
            parse_retry_after(Some("Wed, 21 Oct 2015 07:28:00 GMT")),
            None
        );
    }

    #[test]
    fn the_budget_caps_retries() {
        let s = Stats::default();
        assert!(s.take_retry(Some(2)) && s.take_retry(Some(2)));
        assert!(!s.take_retry(Some(2)));
        assert_eq!(s.retries(), 2);
    }

    #[tokio::test]
    async fn the_limit_shrinks_per_503_and_grows_back_after_successes() {
        let l = Limiter::new(4);
        for expected in [3, 2, 1, 1] {
            let p = l.acquire().await;
            l.on_overload(p);
            assert_eq!(l.limit(), expected);
        }
        assert_eq!(l.sem.available_permits(), 1);
        for _ in 0..2 {
            let _p = l.acquire().await;
            l.on_success();
        }
        assert_eq!(l.limit(), 2);
        assert_eq!(l.sem.available_permits(), 2);
    }
}
