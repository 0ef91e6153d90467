//! Lingering close: a request answered before its body was read still has that body read.
//!
//! Many clients write a whole request before they read anything back (Python's
//! `http.client` and `requests`, most hand-written uploaders). When the server answers early —
//! 401 for a wrong key, 413 for a `Content-Length` over the limit, 503 for the memory budget,
//! 400 for a misspelt query parameter, 404 — and then closes the connection while such a
//! client is still writing, the server's kernel answers the incoming bytes with a reset, and
//! the reset destroys the answer before the client reads it: the user sees "broken pipe"
//! instead of the reason.
//!
//! [`linger`] wraps every request body so that it can tell, once the response is ready,
//! whether the body was read to its end. If it was not, it reads the rest and throws it away
//! in a task of its own ([`discard_body`]), one chunk at a time, while the response is written:
//! bandwidth, not memory. It stops once the body has cost twice the body limit
//! (`--max-body-bytes`) in all, or after [`DISCARD_DEADLINE`], whichever comes first, and then
//! the connection is let go. A remainder that is known to fit (its `Content-Length`) leaves the
//! connection open for the next request; any other gets `Connection: close`, so that a client
//! that pools connections never sends its next request into one the server is closing. This
//! is what nginx's `lingering_close` does by default. A request with `Expect: 100-continue`
//! whose body nothing asked for yet is left alone: its client sends no body after a final answer.

use std::pin::Pin;
use std::sync::{Arc, Mutex, PoisonError};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::{Body, Bytes};
use axum::extract::{Request, State};
use axum::http::header;
use axum::middleware::Next;
use axum::response::Response;
use http_body::{Body as HttpBody, Frame, SizeHint};

use super::state::AppState;

/// How long an unread body is read and thrown away before its connection is let go.
pub const DISCARD_DEADLINE: Duration = Duration::from_secs(10);

/// Middleware (the outermost layer): after the response is ready, discard whatever of the
/// request body was not read, and say `Connection: close` when the rest may be more than will
/// be discarded (the connection then cannot carry another request).
pub async fn linger(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let (parts, body) = req.into_parts();
    // Requests without a body (GETs, the `/stream` handshake) pass untouched.
    if body.is_end_stream() {
        return next.run(Request::from_parts(parts, body)).await;
    }
    let expects_continue = parts
        .headers
        .get(header::EXPECT)
        .is_some_and(|v| v.as_bytes().eq_ignore_ascii_case(b"100-continue"));
    let slot = Arc::new(Mutex::new(Slot {
        body: Some(body),
        read: 0,
    }));
    let tracked = Body::new(Tracked { slot: slot.clone() });
    let mut res = next.run(Request::from_parts(parts, tracked)).await;
    let (rest, read) = {
        let mut slot = slot.lock().unwrap_or_else(PoisonError::into_inner);
        (slot.body.take(), slot.read)
    };
    let Some(rest) = rest.filter(|b| !b.is_end_stream()) else {
        return res;
    };
    if res.extensions().get::<super::deadline::Stalled>().is_some() {
        // A stalled body is the client's fault, not a race: waiting on it would hold the
        // connection open for what the deadline just refused.
        return res;
    }
    if expects_continue && read == 0 {
        // The client waits for "100 Continue" before it sends the body; reading it now would
        // ask for it, so the body it was refused for would be uploaded only to be dropped.
        // Answered at once, it sends nothing (curl does this for bodies over 1 MiB).
        return res;
    }
    let allowance = discard_allowance(state.config().max_body_bytes, read);
    let fits = rest
        .size_hint()
        .exact()
        .is_some_and(|left| left <= allowance as u64);
    if !fits {
        res.headers_mut().insert(
            header::CONNECTION,
            header::HeaderValue::from_static("close"),
        );
    }
    tokio::spawn(discard_body(rest, allowance, DISCARD_DEADLINE));
    res
}

/// Bytes of an unread remainder that are read and dropped: up to twice the body limit in all,
/// so any body up to that size gets its answer.
pub fn discard_allowance(max_body: usize, already_read: usize) -> usize {
    max_body.saturating_mul(2).saturating_sub(already_read)
}

/// The request body while the handlers may read it, and how many bytes they have read.
struct Slot {
    body: Option<Body>,
    read: usize,
}

/// The request body as the handlers see it; the body itself stays in the shared slot until it
/// has ended, so [`linger`] can take back an unread remainder.
struct Tracked {
    slot: Arc<Mutex<Slot>>,
}

impl HttpBody for Tracked {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        let mut slot = self.slot.lock().unwrap_or_else(PoisonError::into_inner);
        let Some(body) = slot.body.as_mut() else {
            return Poll::Ready(None);
        };
        let polled = Pin::new(body).poll_frame(cx);
        match &polled {
            Poll::Ready(Some(Ok(frame))) => {
                slot.read += frame.data_ref().map_or(0, Bytes::len);
            }
            // ended (or broken): nothing is left to discard
            Poll::Ready(None | Some(Err(_))) => slot.body = None,
            Poll::Pending => {}
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        let slot = self.slot.lock().unwrap_or_else(PoisonError::into_inner);
        slot.body.as_ref().is_none_or(HttpBody::is_end_stream)
    }

    fn size_hint(&self) -> SizeHint {
        let slot = self.slot.lock().unwrap_or_else(PoisonError::into_inner);
        slot.body
            .as_ref()
            .map_or_else(|| SizeHint::with_exact(0), HttpBody::size_hint)
    }
}

/// Read `body` to its end and drop every chunk, stopping after `max_bytes` or `deadline`
/// (whichever comes first); returns the bytes read.
pub async fn discard_body(body: Body, max_bytes: usize, deadline: Duration) -> usize {
    use futures_util::StreamExt;
    let mut data = body.into_data_stream();
    let mut read = 0usize;
    let _ = tokio::time::timeout(deadline, async {
        while read <= max_bytes {
            match data.next().await {
                Some(Ok(chunk)) => read += chunk.len(),
                _ => break,
            }
        }
    })
    .await;
    read
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunks() -> Body {
        let parts = (0..10).map(|_| Ok::<_, std::io::Error>(vec![0u8; 1000]));
        Body::from_stream(futures_util::stream::iter(parts))
    }

    #[tokio::test]
    async fn discarding_reads_to_the_end_and_stops_at_the_limit() {
        let long = Duration::from_secs(5);
        assert_eq!(discard_body(chunks(), 1 << 20, long).await, 10_000);
        // Past the limit it stops at the first chunk over it.
        assert_eq!(discard_body(chunks(), 2500, long).await, 3000);
        // A body that never ends is let go at the deadline.
        let stalled = Body::from_stream(futures_util::stream::pending::<
            Result<Vec<u8>, std::io::Error>,
        >());
        let t0 = std::time::Instant::now();
        assert_eq!(
            discard_body(stalled, 1000, Duration::from_millis(50)).await,
            0
        );
        assert!(t0.elapsed() < Duration::from_secs(5));
    }

    #[tokio::test]
    async fn the_tracked_body_reads_through_and_leaves_the_unread_rest_in_the_slot() {
        use futures_util::StreamExt;
        let slot = Arc::new(Mutex::new(Slot {
            body: Some(chunks()),
            read: 0,
        }));
        let mut stream = Body::new(Tracked { slot: slot.clone() }).into_data_stream();
        assert_eq!(stream.next().await.unwrap().unwrap().len(), 1000);
        drop(stream);
        let rest = slot
            .lock()
            .unwrap()
            .body
            .take()
            .expect("the unread rest stays");
        assert_eq!(slot.lock().unwrap().read, 1000);
        assert_eq!(
            discard_body(rest, 1 << 20, Duration::from_secs(5)).await,
            9000
        );

        let slot = Arc::new(Mutex::new(Slot {
            body: Some(chunks()),
            read: 0,
        }));
        let all = axum::body::to_bytes(Body::new(Tracked { slot: slot.clone() }), usize::MAX)
            .await
            .unwrap();
        assert_eq!(all.len(), 10_000);
        assert!(
            slot.lock().unwrap().body.is_none(),
            "a body read to its end leaves nothing"
        );
        assert_eq!(discard_allowance(1000, 300), 1700);
        assert_eq!(discard_allowance(1000, 5000), 0);
    }
}
