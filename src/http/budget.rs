//! The memory budget over request bodies (`--max-queued-bytes`, SPEC §5 limits).
//!
//! The bounded queues bound how many jobs wait, not how many bytes they hold: 32 queued
//! jobs × a 64 MiB body limit would be 2 GiB of bodies alone. [`ByteBudget`] counts the bytes
//! of every work request that has been admitted and has not finished yet, across all pools;
//! a request that would take the total past the budget is answered 503 + `Retry-After` at
//! once, before its body is read, and counted as
//! `aquadepth_rejections_total{pool="http",reason="memory_budget"}`.
//!
//! A request's size is its `Content-Length`. A chunked body (no length) reserves the whole
//! body limit, since its size is unknown until it has been read: the budget is an upper bound
//! on memory, never an estimate. Frames of a `/stream` connection are admitted one by one, each
//! with its own size, while they wait or are in work (`http::stream`). One request larger than the whole budget is
//! admitted when nothing else holds the budget (so a budget below the body limit never locks
//! a large, valid upload out for ever); it is still bounded by the body limit.
//!
//! A refused body is still read and thrown away, so that the 503 reaches a client that is
//! still writing (`http::linger`, which does this for every early answer).

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use axum::extract::{Request, State};
use axum::http::header;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::problem::Problem;
use super::state::AppState;
use crate::ErrorKind;

/// Gauge: bytes of bodies admitted and not yet finished.
pub const HELD_BYTES: &str = "aquadepth_held_body_bytes";

/// Bytes held by admitted requests, against a fixed limit.
#[derive(Debug)]
pub struct ByteBudget {
    limit: usize,
    held: AtomicUsize,
}

impl ByteBudget {
    pub fn new(limit: usize) -> Arc<ByteBudget> {
        Arc::new(ByteBudget {
            limit,
            held: AtomicUsize::new(0),
        })
    }

    pub fn limit(&self) -> usize {
        self.limit
    }

    /// Bytes held right now.
    pub fn held(&self) -> usize {
        self.held.load(Ordering::Acquire)
    }

    /// Why `bytes` more do not fit now, for a 503's detail (`what`: "request", "frame").
    pub fn refusal(&self, bytes: usize, what: &str) -> String {
        format!(
            "the server holds {} of its {}-byte budget for request bodies (--max-queued-bytes); \
             this {bytes}-byte {what} does not fit now: retry shortly",
            self.held(),
            self.limit
        )
    }

    /// Take `bytes` from the budget, or `None` when that would exceed it (an empty budget
    /// always admits one request, whatever its size).
    pub fn try_acquire(self: &Arc<Self>, bytes: usize) -> Option<BudgetPermit> {
        self.held
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |held| {
                let total = held.checked_add(bytes)?;
                (held == 0 || total <= self.limit).then_some(total)
            })
            .ok()?;
        metrics::gauge!(HELD_BYTES).increment(bytes as f64);
        Some(BudgetPermit {
            budget: self.clone(),
            bytes,
        })
    }
}

/// Bytes taken from a [`ByteBudget`], given back when dropped.
#[derive(Debug)]
pub struct BudgetPermit {
    budget: Arc<ByteBudget>,
    bytes: usize,
}

impl Drop for BudgetPermit {
    fn drop(&mut self) {
        self.budget.held.fetch_sub(self.bytes, Ordering::AcqRel);
        metrics::gauge!(HELD_BYTES).decrement(self.bytes as f64);
    }
}

/// The bytes a request will hold: its `Content-Length`; the whole body limit for a chunked
/// body (or an unreadable length); nothing for a request without a body (the `/stream`
/// handshake, whose frames are admitted one by one instead).
pub fn request_bytes(req: &Request, max_body: usize) -> usize {
    let headers = req.headers();
    match headers.get(header::CONTENT_LENGTH) {
        Some(v) => v
            .to_str()
            .ok()
            .and_then(|v| v.trim().parse::<usize>().ok())
            .map_or(max_body, |n| n.min(max_body)),
        None if headers.contains_key(header::TRANSFER_ENCODING) => max_body,
        None => 0,
    }
}

/// Route middleware of the work endpoints: admit the request against the budget (503 +
/// `Retry-After` at once when it does not fit) and hold its bytes until its response is
/// ready.
pub async fn admit_body(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let budget = state.budget();
    let bytes = request_bytes(&req, state.config().max_body_bytes);
    let Some(permit) = budget.try_acquire(bytes) else {
        metrics::counter!("aquadepth_rejections_total", "pool" => "http", "reason" => "memory_budget")
            .increment(1);
        return Problem::from_kind(ErrorKind::Overloaded, budget.refusal(bytes, "request"))
            .into_response();
    };
    let res = next.run(req).await;
    drop(permit);
    res
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permits_add_up_to_the_limit_and_give_back_on_drop() {
        let b = ByteBudget::new(100);
        let a = b.try_acquire(60).expect("fits");
        assert_eq!(b.held(), 60);
        assert!(b.try_acquire(41).is_none(), "60 + 41 > 100");
        let c = b.try_acquire(40).expect("60 + 40 = 100 fits");
        assert_eq!(b.held(), 100);
        drop(a);
        assert_eq!(b.held(), 40);
        drop(c);
        assert_eq!(b.held(), 0);
    }

    #[test]
    fn an_empty_budget_admits_one_oversized_request() {
        let b = ByteBudget::new(10);
        let big = b.try_acquire(1000).expect("nothing else holds the budget");
        assert!(b.try_acquire(1).is_none());
        drop(big);
        assert!(b.try_acquire(1).is_some());
    }

    #[test]
    fn size_is_content_length_capped_by_the_body_limit_else_the_limit() {
        let with = |v: &str| {
            Request::builder()
                .header(header::CONTENT_LENGTH, v)
                .body(axum::body::Body::empty())
                .unwrap()
        };
        assert_eq!(request_bytes(&with("1234"), 1 << 20), 1234);
        assert_eq!(request_bytes(&with("99999999"), 1000), 1000);
        assert_eq!(request_bytes(&with("junk"), 1000), 1000);
        let chunked = Request::builder()
            .header(header::TRANSFER_ENCODING, "chunked")
            .body(axum::body::Body::empty())
            .unwrap();
        assert_eq!(request_bytes(&chunked, 777), 777);
        let bodiless = Request::builder().body(axum::body::Body::empty()).unwrap();
        assert_eq!(request_bytes(&bodiless, 777), 0);
    }
}
