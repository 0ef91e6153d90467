//! Connections that cannot lock the service out: the accept loop with its connection cap, and
//! the deadlines of each connection's socket (see docs/http.md, "Slow and stalled clients").
//!
//! - **Cap** ([`Limits::max_connections`]): a connection past it is answered `503` with
//!   `Retry-After: 1` and closed at once, counted in `aquadepth_connections_refused_total` and
//!   logged (at most once every 10 s); the ones already open are served as before. Its permit
//!   lives in the socket, so an upgraded `/stream` connection counts until it closes.
//! - **Header deadline**: a new connection must deliver a complete request head within
//!   `header_timeout`, and a kept-alive one within `header_timeout` of the head's first byte.
//!   Past it the client gets `408` (when it sent part of a head) and the connection is closed.
//! - **Idle deadline**: a kept-alive connection with no new request for `idle_timeout` is
//!   closed (no answer: nothing was asked).
//! - **Send deadline**: a write that cannot make progress for `send_timeout` (a client that
//!   reads nothing) fails, and the connection with it.
//!
//! The deadlines live in [`Deadlined`], a wrapper of the socket that hyper reads and writes;
//! it learns where the connection is (waiting for a head, in a request, upgraded) from
//! [`Tracked`], the wrapper of the router that marks each request's start and its response's
//! end. The body's own deadline is a middleware ([`super::deadline`]), because only the request
//! knows how much of its body has arrived.

use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::Router;
use axum::body::Body;
use axum::extract::ConnectInfo;
use axum::http::{Request, Response, StatusCode};
use http_body::{Body as HttpBody, Frame, SizeHint};
use hyper_util::rt::{TokioExecutor, TokioIo};
use hyper_util::server::conn::auto::Builder;
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};
use tokio::time::Sleep;
use tower::Service;

use crate::config::ServeConfig;

/// Counter: connections closed by a deadline, by `kind` (`header`, `idle`, `send`, `body`).
pub const TIMEOUTS: &str = "aquadepth_connection_timeouts_total";
/// Counter: connections refused at the cap.
pub const REFUSED: &str = "aquadepth_connections_refused_total";
/// Gauge: open connections.
pub const OPEN: &str = "aquadepth_open_connections";

/// File descriptors kept out of the default cap: listener, models, logs, the pools' threads
/// and files the CLI-side code may open, plus a tenth of the limit.
pub const FD_HEADROOM: u64 = 256;

/// The soft open-file limit of this process (`RLIMIT_NOFILE`), when it can be read.
pub fn fd_limit() -> Option<u64> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes into the struct we own; no other memory is touched.
    let rc = unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) };
    (rc == 0 && r.rlim_cur != libc::RLIM_INFINITY).then_some(r.rlim_cur)
}

/// The default cap for a soft open-file limit `fds`: `0.9·fds − 256`, at least 16; 16 384
/// when the limit cannot be read or is unlimited.
pub fn default_max_connections(fds: Option<u64>) -> usize {
    match fds {
        Some(n) => ((n * 9 / 10).saturating_sub(FD_HEADROOM)).max(16) as usize,
        None => 16_384,
    }
}

/// The connection deadlines and cap of one server.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub header_timeout: Duration,
    pub idle_timeout: Duration,
    pub send_timeout: Duration,
    pub body_timeout: Duration,
    pub body_min_rate: u64,
    pub max_connections: usize,
}

impl Limits {
    /// The limits `cfg` asks for (`max_connections` from the fd limit when unset), or why
    /// they cannot be used ([`Limits::check`]'s message).
    pub fn of(cfg: &ServeConfig) -> Result<Limits, String> {
        Limits::check(cfg)?;
        // check() bounds every value to (0, 1e9) seconds, which Duration holds.
        let secs = Duration::from_secs_f64;
        Ok(Limits {
            header_timeout: secs(cfg.header_timeout_s),
            idle_timeout: secs(cfg.idle_timeout_s),
            send_timeout: secs(cfg.send_timeout_s),
            body_timeout: secs(cfg.body_timeout_s),
            body_min_rate: cfg.body_min_rate.max(1),
            max_connections: cfg
                .max_connections
                .unwrap_or_else(|| default_max_connections(fd_limit()))
                .max(1),
        })
    }

    /// Every value positive and finite (a usage error at start-up otherwise).
    pub fn check(cfg: &ServeConfig) -> Result<(), String> {
        for (name, v) in [
            ("--header-timeout-s", cfg.header_timeout_s),
            ("--idle-timeout-s", cfg.idle_timeout_s),
            ("--send-timeout-s", cfg.send_timeout_s),
            ("--body-timeout-s", cfg.body_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v < 1e9) {
                return Err(format!(
                    "{name} must be a positive number of seconds, got {v}"
                ));
            }
        }
        if cfg.max_connections == Some(0) {
            return Err("--max-connections must be at least 1".into());
        }
        Ok(())
    }
}

/// Where a connection is, as its socket's deadlines need to know.
const AWAITING_FIRST: u8 = 0;
const AWAITING_NEXT: u8 = 1;
const IN_REQUEST: u8 = 2;
const UPGRADED: u8 = 3;

/// What [`Tracked`] tells [`Deadlined`]: the phase, and when it began.
#[derive(Debug)]
struct Shared {
    phase: AtomicU8,
    since: Mutex<Instant>,
    /// Requests begun and not yet answered to their end (several at once over HTTP/2).
    in_flight: std::sync::atomic::AtomicUsize,
}

impl Shared {
    fn set(&self, phase: u8) {
        let mut since = self.since.lock().unwrap_or_else(PoisonError::into_inner);
        if self.phase.load(Ordering::Acquire) == UPGRADED {
            return; // the socket belongs to the upgrade now
        }
        *since = Instant::now();
        self.phase.store(phase, Ordering::Release);
    }

    fn begin(&self) {
        self.in_flight.fetch_add(1, Ordering::AcqRel);
        self.set(IN_REQUEST);
    }

    fn end(&self) {
        if self.in_flight.fetch_sub(1, Ordering::AcqRel) == 1 {
            self.set(AWAITING_NEXT);
        }
    }
}

/// The socket with its header, idle and send deadlines (module docs).
pub struct Deadlined {
    inner: TcpStream,
    shared: Arc<Shared>,
    limits: Limits,
    /// The phase the read timer was armed for, and whether a head byte has arrived in it.
    armed: Option<(u8, Instant)>,
    head_started: Option<Instant>,
    read_timer: Pin<Box<Sleep>>,
    write_timer: Option<Pin<Box<Sleep>>>,
    timed_out: bool,
    _permit: OwnedSemaphorePermit,
}

/// A complete problem+json response that closes the connection, as raw bytes: written
/// straight to the socket where hyper has nothing to answer with (a head that never came, a
/// connection past the cap).
fn raw_problem(status: StatusCode, code: &str, detail: &str, extra: &str) -> Vec<u8> {
    let body = serde_json::to_string(&super::problem::Problem::new(status, code, detail))
        .expect("a problem serialises");
    format!(
        "HTTP/1.1 {} {}\r\ncontent-type: application/problem+json\r\n{extra}connection: close\r\n\
         content-length: {}\r\n\r\n{body}",
        status.as_u16(),
        status.canonical_reason().unwrap_or(""),
        body.len()
    )
    .into_bytes()
}

/// The 408 a client whose head did not arrive in time gets before the connection closes.
static REQUEST_TIMEOUT: std::sync::LazyLock<Vec<u8>> = std::sync::LazyLock::new(|| {
    raw_problem(
        StatusCode::REQUEST_TIMEOUT,
        "header-timeout",
        "the request head did not arrive within the header deadline (--header-timeout-s)",
        "",
    )
});

/// The answer a connection past the cap gets before it is closed.
static OVER_CAP: std::sync::LazyLock<Vec<u8>> = std::sync::LazyLock::new(|| {
    raw_problem(
        StatusCode::SERVICE_UNAVAILABLE,
        "overloaded",
        "the server is at its connection cap (--max-connections); retry in a second",
        "retry-after: 1\r\n",
    )
});

impl Deadlined {
    fn new(
        inner: TcpStream,
        shared: Arc<Shared>,
        limits: Limits,
        permit: OwnedSemaphorePermit,
    ) -> Self {
        Deadlined {
            inner,
            shared,
            limits,
            armed: None,
            head_started: None,
            read_timer: Box::pin(tokio::time::sleep(Duration::ZERO)),
            write_timer: None,
            timed_out: false,
            _permit: permit,
        }
    }

    /// The read deadline of the current phase, if it has one.
    fn read_deadline(&mut self) -> Option<(Instant, &'static str)> {
        let phase = self.shared.phase.load(Ordering::Acquire);
        let since = *self
            .shared
            .since
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        if self.armed != Some((phase, since)) {
            self.armed = Some((phase, since));
            self.head_started = None;
        }
        match phase {
            AWAITING_FIRST => Some((since + self.limits.header_timeout, "header")),
            AWAITING_NEXT => match self.head_started {
                Some(t) => Some((t + self.limits.header_timeout, "header")),
                None => Some((since + self.limits.idle_timeout, "idle")),
            },
            _ => None,
        }
    }
}

impl AsyncRead for Deadlined {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = &mut *self;
        if this.timed_out {
            return Poll::Ready(Ok(())); // end of stream: hyper closes the connection
        }
        let before = buf.filled().len();
        let res = Pin::new(&mut this.inner).poll_read(cx, buf);
        if let Poll::Ready(Ok(())) = res {
            if buf.filled().len() > before && this.head_started.is_none() {
                let phase = this.shared.phase.load(Ordering::Acquire);
                if phase == AWAITING_NEXT {
                    this.read_deadline();
                    this.head_started = Some(Instant::now());
                }
            }
            return res;
        }
        if res.is_ready() {
            return res;
        }
        let Some((deadline, kind)) = this.read_deadline() else {
            return res;
        };
        let deadline = tokio::time::Instant::from_std(deadline);
        if this.read_timer.deadline() != deadline {
            this.read_timer.as_mut().reset(deadline);
        }
        if this.read_timer.as_mut().poll(cx).is_pending() {
            return res;
        }
        this.timed_out = true;
        // A header deadline means a head is due (a new connection's, or one begun): answer it.
        if kind == "header" {
            // Nothing of a response was written in this phase, so the whole 408 fits in the
            // socket's buffer; a client that reads nothing loses it, which costs nothing.
            let _ = this.inner.try_write(&REQUEST_TIMEOUT);
        }
        metrics::counter!(TIMEOUTS, "kind" => kind).increment(1);
        Poll::Ready(Ok(()))
    }
}

impl Deadlined {
    /// The send deadline over one write attempt: armed when the socket cannot take bytes,
    /// cleared when it takes some, an error once it has waited `send_timeout`.
    fn timed_write(
        &mut self,
        cx: &mut Context<'_>,
        res: Poll<io::Result<usize>>,
    ) -> Poll<io::Result<usize>> {
        if res.is_ready() {
            self.write_timer = None;
            return res;
        }
        let send = self.limits.send_timeout;
        let timer = self
            .write_timer
            .get_or_insert_with(|| Box::pin(tokio::time::sleep(send)));
        if timer.as_mut().poll(cx).is_ready() {
            metrics::counter!(TIMEOUTS, "kind" => "send").increment(1);
            return Poll::Ready(Err(io::Error::new(
                io::ErrorKind::TimedOut,
                "the client read nothing within the send deadline",
            )));
        }
        Poll::Pending
    }
}

impl AsyncWrite for Deadlined {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        data: &[u8],
    ) -> Poll<io::Result<usize>> {
        let this = &mut *self;
        let res = Pin::new(&mut this.inner).poll_write(cx, data);
        this.timed_write(cx, res)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }

    // Vectored as the socket is, so hyper writes a response's head and body chunks in one
    // call instead of copying them into one buffer first.
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let this = &mut *self;
        let res = Pin::new(&mut this.inner).poll_write_vectored(cx, bufs);
        this.timed_write(cx, res)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}

/// The router as one connection's service: marks each request's start and its response's
/// end (or upgrade) for [`Deadlined`], and gives handlers the peer's address.
#[derive(Clone)]
struct Tracked {
    router: Router,
    shared: Arc<Shared>,
    peer: SocketAddr,
}

impl Service<Request<hyper::body::Incoming>> for Tracked {
    type Response = Response<Body>;
    type Error = std::convert::Infallible;
    type Future = Pin<Box<dyn Future<Output = Result<Response<Body>, Self::Error>> + Send>>;

    fn poll_ready(&mut self, _cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        Poll::Ready(Ok(()))
    }

    fn call(&mut self, req: Request<hyper::body::Incoming>) -> Self::Future {
        self.shared.begin();
        let mut req = req.map(Body::new);
        req.extensions_mut().insert(ConnectInfo(self.peer));
        let mut router = self.router.clone();
        let shared = self.shared.clone();
        Box::pin(async move {
            let res = router.call(req).await?;
            if res.status() == StatusCode::SWITCHING_PROTOCOLS {
                shared.set(UPGRADED);
                shared.end();
                return Ok(res);
            }
            Ok(res.map(|b| {
                Body::new(EndMarked {
                    inner: b,
                    shared: Some(shared),
                })
            }))
        })
    }
}

/// A response body that moves the connection back to "awaiting the next head" when it ends
/// (or is dropped unfinished).
struct EndMarked {
    inner: Body,
    shared: Option<Arc<Shared>>,
}

impl EndMarked {
    fn ended(&mut self) {
        if let Some(s) = self.shared.take() {
            s.end();
        }
    }
}

impl Drop for EndMarked {
    fn drop(&mut self) {
        self.ended();
    }
}

impl HttpBody for EndMarked {
    type Data = axum::body::Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Self::Data>, Self::Error>>> {
        let res = Pin::new(&mut self.inner).poll_frame(cx);
        if matches!(res, Poll::Ready(None)) {
            self.ended();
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

/// Answer a connection past the cap and close it, without waiting on the client.
/// Refused connections whose request is read and dropped for a moment after the 503, so that
/// the answer is not lost to a reset (beyond it they are just closed).
const LINGERING_REFUSALS: usize = 64;
/// How long, and how much, a refused connection's request is read before it is closed.
const REFUSAL_LINGER: Duration = Duration::from_millis(500);
const REFUSAL_LINGER_BYTES: usize = 64 * 1024;

fn refuse(
    stream: TcpStream,
    last_log: &mut Option<Instant>,
    cap: usize,
    lingering: &Arc<Semaphore>,
) {
    metrics::counter!(REFUSED).increment(1);
    if last_log.is_none_or(|t| t.elapsed() >= Duration::from_secs(10)) {
        *last_log = Some(Instant::now());
        tracing::warn!(
            max_connections = cap,
            "connection cap reached: new connections are answered 503 until some close \
             (--max-connections)"
        );
    }
    // A non-blocking write of what fits: the accept loop never waits here.
    let _ = stream.try_write(&OVER_CAP);
    // Closing with the client's request unread would reset the connection and could destroy
    // the 503 before the client reads it; so a few refusals at a time read and drop the
    // request briefly first (a bounded number, since each still holds a descriptor).
    let Ok(permit) = lingering.clone().try_acquire_owned() else {
        return;
    };
    tokio::spawn(async move {
        let _permit = permit;
        let mut stream = stream;
        let mut buf = [0u8; 4096];
        let mut read = 0;
        let _ = tokio::time::timeout(REFUSAL_LINGER, async {
            use tokio::io::{AsyncReadExt, AsyncWriteExt};
            // FIN after the 503: the client sees the end of the answer, not a reset.
            let _ = stream.shutdown().await;
            while read < REFUSAL_LINGER_BYTES {
                match stream.read(&mut buf).await {
                    Ok(0) | Err(_) => break,
                    Ok(n) => read += n,
                }
            }
        })
        .await;
    });
}

/// Accept connections on `listener` and serve `router` on each under `limits`, until
/// `shutdown` resolves; then stop accepting, ask every connection to finish its request and
/// close, and return once all are closed (upgraded ones included).
pub async fn serve_connections(
    listener: TcpListener,
    router: Router,
    limits: Limits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> io::Result<()> {
    let cap = Arc::new(Semaphore::new(limits.max_connections));
    let lingering = Arc::new(Semaphore::new(LINGERING_REFUSALS));
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut shutdown = std::pin::pin!(shutdown);
    let mut last_log = None;
    tracing::info!(
        max_connections = limits.max_connections,
        header_timeout_s = limits.header_timeout.as_secs_f64(),
        body_timeout_s = limits.body_timeout.as_secs_f64(),
        body_min_rate = limits.body_min_rate,
        idle_timeout_s = limits.idle_timeout.as_secs_f64(),
        send_timeout_s = limits.send_timeout.as_secs_f64(),
        "connection limits"
    );
    loop {
        let (stream, peer) = tokio::select! {
            () = &mut shutdown => break,
            accepted = listener.accept() => match accepted {
                Ok(a) => a,
                Err(e) => {
                    // EMFILE and friends: back off instead of spinning; the cap normally
                    // keeps us from getting here.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        let Ok(permit) = cap.clone().try_acquire_owned() else {
            refuse(stream, &mut last_log, limits.max_connections, &lingering);
            continue;
        };
        let _ = stream.set_nodelay(true);
        let shared = Arc::new(Shared {
            phase: AtomicU8::new(AWAITING_FIRST),
            since: Mutex::new(Instant::now()),
            in_flight: std::sync::atomic::AtomicUsize::new(0),
        });
        let io = Deadlined::new(stream, shared.clone(), limits, permit);
        let service = TowerToHyperService::new(Tracked {
            router: router.clone(),
            shared,
            peer,
        });
        let mut stop = stop_rx.clone();
        tokio::spawn(async move {
            metrics::gauge!(OPEN).increment(1.0);
            let builder = Builder::new(TokioExecutor::new());
            let conn = builder.serve_connection_with_upgrades(TokioIo::new(io), service);
            let mut conn = std::pin::pin!(conn);
            let mut stopping = false;
            loop {
                tokio::select! {
                    res = conn.as_mut() => {
                        if let Err(e) = res {
                            tracing::trace!(error = %e, "connection ended with an error");
                        }
                        break;
                    }
                    changed = stop.changed(), if !stopping => {
                        stopping = true;
                        if changed.is_ok() {
                            conn.as_mut().graceful_shutdown();
                        }
                    }
                }
            }
            metrics::gauge!(OPEN).decrement(1.0);
        });
    }
    drop(listener);
    let _ = stop_tx.send(true);
    // Every connection holds one permit until its socket is dropped.
    let _all = cap
        .acquire_many(limits.max_connections as u32)
        .await
        .map_err(|e| io::Error::other(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_cap_leaves_headroom_under_the_fd_limit() {
        assert_eq!(default_max_connections(Some(1024)), 665);
        assert_eq!(default_max_connections(Some(1_048_576)), 943_462);
        // A tiny limit still admits a few connections; an unreadable one gets a fixed cap.
        assert_eq!(default_max_connections(Some(100)), 16);
        assert_eq!(default_max_connections(None), 16_384);
        assert!(fd_limit().is_some_and(|n| n > 0));
    }

    #[test]
    fn raw_answers_are_complete_http_messages() {
        let text = String::from_utf8(REQUEST_TIMEOUT.clone()).unwrap();
        let (head, body) = text.split_once("\r\n\r\n").unwrap();
        assert!(
            head.starts_with("HTTP/1.1 408 Request Timeout\r\n"),
            "{head}"
        );
        assert!(
            head.contains(&format!("content-length: {}", body.len())),
            "{head}"
        );
        let v: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(v["status"], 408);
        let text = String::from_utf8(OVER_CAP.clone()).unwrap();
        assert!(text.starts_with("HTTP/1.1 503 Service Unavailable\r\n"));
        assert!(text.contains("retry-after: 1\r\n"));
    }
}
