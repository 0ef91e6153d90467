//! The body deadline: an upload must keep moving (docs/http.md, "Slow and stalled clients").
//!
//! A request body must be complete by `start + body_timeout + received / body_min_rate`
//! (Apache's `mod_reqtimeout` rule: each `body_min_rate` bytes that arrive buy one more
//! second), and may never go `body_timeout` without a byte. With the defaults (20 s,
//! 32 KiB/s) any link faster than 256 kbit/s never meets the deadline however large the
//! body, a 2 Mbit/s tether (250 kB/s) sends a 25 MB 4K PNG in 100 s of the 783 s the rule
//! allows, and a client that announces 64 MiB and sends a byte a second is answered after
//! 20 s.
//!
//! Past the deadline the request is answered `408` with `Connection: close` at once: the
//! handler's future is dropped, and with it the body, its memory-budget reservation and
//! anything it had queued. The event is counted as
//! `aquadepth_connection_timeouts_total{kind="body"}`. Requests without a body, and bodies
//! already read to their end, are not timed.

use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::body::{Body, Bytes};
use axum::extract::{Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use http_body::{Body as HttpBody, Frame, SizeHint};

use super::conn::{Limits, TIMEOUTS};
use super::problem::Problem;
use super::state::AppState;

/// Marks a response to a stalled body, so that [`super::linger`] does not wait on the rest.
#[derive(Debug, Clone, Copy)]
pub struct Stalled;

/// How much of a body has arrived, and when.
#[derive(Debug)]
struct Progress {
    start: Instant,
    received: AtomicU64,
    last: Mutex<Instant>,
    done: AtomicBool,
}

impl Progress {
    /// When the body must be complete, from what has arrived so far.
    fn deadline(&self, limits: &Limits) -> Instant {
        let received = self.received.load(Ordering::Acquire);
        let bought = Duration::from_secs_f64(received as f64 / limits.body_min_rate as f64);
        let rate = self.start + limits.body_timeout + bought;
        let gap = *self.last.lock().unwrap_or_else(PoisonError::into_inner) + limits.body_timeout;
        rate.min(gap)
    }
}

/// The request body, recording its progress.
struct Watched {
    inner: Body,
    progress: Arc<Progress>,
}

impl HttpBody for Watched {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        let res = Pin::new(&mut self.inner).poll_frame(cx);
        match &res {
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(data) = frame.data_ref() {
                    self.progress
                        .received
                        .fetch_add(data.len() as u64, Ordering::AcqRel);
                    *self
                        .progress
                        .last
                        .lock()
                        .unwrap_or_else(PoisonError::into_inner) = Instant::now();
                }
                if self.inner.is_end_stream() {
                    self.progress.done.store(true, Ordering::Release);
                }
            }
            Poll::Ready(_) => self.progress.done.store(true, Ordering::Release),
            Poll::Pending => {}
        }
        res
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// Middleware: answer 408 when the request body stops keeping up (module docs).
pub async fn body_deadline(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let (parts, body) = req.into_parts();
    if body.is_end_stream() {
        return next.run(Request::from_parts(parts, body)).await;
    }
    let limits = *state.conn_limits();
    let now = Instant::now();
    let progress = Arc::new(Progress {
        start: now,
        received: AtomicU64::new(0),
        last: Mutex::new(now),
        done: AtomicBool::new(false),
    });
    let watched = Body::new(Watched {
        inner: body,
        progress: progress.clone(),
    });
    let work = next.run(Request::from_parts(parts, watched));
    let watch = async {
        loop {
            if progress.done.load(Ordering::Acquire) {
                return std::future::pending::<()>().await;
            }
            let deadline = progress.deadline(&limits);
            if Instant::now() >= deadline {
                return;
            }
            // Woken at the deadline the progress so far gives; more bytes move it on.
            tokio::time::sleep_until(tokio::time::Instant::from_std(deadline)).await;
        }
    };
    tokio::select! {
        res = work => res,
        () = watch => {
            metrics::counter!(TIMEOUTS, "kind" => "body").increment(1);
            let received = progress.received.load(Ordering::Acquire);
            let detail = format!(
                "the request body stalled: {received} bytes in {:.1} s, below the minimum of \
                 {} bytes/s after a {} s allowance, or no byte for {} s (--body-min-rate, \
                 --body-timeout-s)",
                progress.start.elapsed().as_secs_f64(),
                limits.body_min_rate,
                limits.body_timeout.as_secs_f64(),
                limits.body_timeout.as_secs_f64(),
            );
            let mut res = Problem::new(StatusCode::REQUEST_TIMEOUT, "body-timeout", detail)
                .into_response();
            res.headers_mut()
                .insert(header::CONNECTION, HeaderValue::from_static("close"));
            res.extensions_mut().insert(Stalled);
            res
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_min_rate_of_bytes_buys_a_second_and_a_gap_is_capped() {
        let limits = Limits {
            header_timeout: Duration::from_secs(10),
            idle_timeout: Duration::from_secs(60),
            send_timeout: Duration::from_secs(30),
            body_timeout: Duration::from_secs(20),
            body_min_rate: 32 * 1024,
            max_connections: 100,
        };
        let start = Instant::now();
        let p = Progress {
            start,
            received: AtomicU64::new(0),
            last: Mutex::new(start),
            done: AtomicBool::new(false),
        };
        assert_eq!(p.deadline(&limits), start + Duration::from_secs(20));
        // 25 MB at 250 kB/s (a 2 Mbit/s tether) after 100 s: the rate rule gives 783 s.
        p.received.store(25_000_000, Ordering::Release);
        *p.last.lock().unwrap() = start + Duration::from_secs(100);
        let d = p.deadline(&limits);
        // ...but the gap rule: 20 s after the last byte.
        assert_eq!(d, start + Duration::from_secs(120));
        *p.last.lock().unwrap() = start + Duration::from_secs(800);
        let rate = start + Duration::from_secs(20) + Duration::from_secs_f64(25e6 / 32768.0);
        assert_eq!(p.deadline(&limits), rate);
    }
}
