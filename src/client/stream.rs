//! Live frames: [`Client::stream`] sends a sequence of encoded frames at a given rate and
//! hands back each answer as it comes.
//!
//! Over `GET /stream` (a WebSocket; latest frame wins on the server) the protocol is: each
//! frame is one binary message; for each answered frame the server sends a text message
//! (JSON: `frame`, `dropped` since the previous reply, `content_type`, the endpoint's
//! headers, timings) and then a binary message with the output; a frame it cannot use gets a
//! text message with a problem object (`type`, `title`, `status`, `detail`) and `frame`. The
//! server always answers the last frame, so the stream ends when frame `n − 1` is answered.
//!
//! A server without `/stream` (404 at the handshake) gets the same behaviour from sequential
//! POSTs to `/depth` or `/enhance`: one request in flight, the newest frame waiting, an older
//! waiting frame dropped when a newer one arrives, the last frame always sent.

use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bytes::Bytes;
use futures_util::{SinkExt, StreamExt};
use serde::Serialize;
use tokio_tungstenite::tungstenite::{self, Message, client::IntoClientRequest};

use super::{Client, ClientError};

type WsStream =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;
use crate::http::depth::DepthQuery;
use crate::http::enhance::EnhanceQuery;
use crate::http::problem::{Problem, code_for_status};

/// What each frame goes through, with that endpoint's options.
#[derive(Debug, Clone)]
pub enum StreamQuery {
    Depth(DepthQuery),
    Enhance(EnhanceQuery),
}

impl StreamQuery {
    /// `/stream`'s `mode`.
    pub fn mode(&self) -> &'static str {
        match self {
            StreamQuery::Depth(_) => "depth",
            StreamQuery::Enhance(_) => "enhance",
        }
    }
}

#[derive(Debug, Clone)]
pub struct StreamOptions {
    pub query: StreamQuery,
    /// Frames sent per second (> 0).
    pub fps: f64,
    /// Longest wait for the next server message before the stream is declared dead.
    pub reply_timeout: Duration,
}

/// How the frames travelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// `GET /stream`.
    Websocket,
    /// Sequential POSTs (the server has no `/stream`).
    Http,
}

/// One frame's outcome, in frame order.
#[derive(Debug)]
pub enum StreamEvent {
    Answered {
        frame: usize,
        /// The reply's JSON message (for HTTP: the same fields built from the headers).
        meta: serde_json::Value,
        bytes: Bytes,
        /// From sending the frame to receiving its output.
        latency: Duration,
    },
    Failed {
        frame: usize,
        error: ClientError,
    },
}

/// Counts of a finished stream.
#[derive(Debug, Clone, Serialize)]
pub struct StreamReport {
    pub transport: Transport,
    pub sent: usize,
    pub answered: usize,
    pub failed: usize,
    /// Frames that got no reply because a newer frame replaced them.
    pub dropped: usize,
    pub seconds: f64,
}

/// The answer of one frame, before it is handed out.
fn answered(frame: usize, meta: serde_json::Value, bytes: Bytes, sent: Instant) -> StreamEvent {
    StreamEvent::Answered {
        frame,
        meta,
        bytes,
        latency: sent.elapsed(),
    }
}

/// A problem object as a stream sends it (`code` may be absent).
fn problem_of(v: &serde_json::Value) -> Problem {
    serde_json::from_value::<Problem>(v.clone()).unwrap_or_else(|_| {
        let status = v["status"].as_u64().unwrap_or(500) as u16;
        let status = axum::http::StatusCode::from_u16(status)
            .unwrap_or(axum::http::StatusCode::INTERNAL_SERVER_ERROR);
        Problem::new(
            status,
            code_for_status(status),
            v["detail"].as_str().unwrap_or("").to_owned(),
        )
    })
}

fn frame_error(p: Problem) -> ClientError {
    ClientError::Status {
        status: p.status,
        problem: Some(Box::new(p)),
        body: String::new(),
        retries: 0,
        note: None,
    }
}

/// One reply of `/stream`, put together from its messages.
enum Reply {
    Answer {
        frame: usize,
        meta: serde_json::Value,
        bytes: Bytes,
    },
    Failed {
        frame: usize,
        problem: Problem,
    },
}

/// Reads `/stream`'s replies message by message: a JSON text message, then (for an answer)
/// the binary output; frame numbers must rise and stay below `limit` (when known).
#[derive(Default)]
struct ReplyReader {
    meta: Option<(usize, serde_json::Value)>,
    last: Option<usize>,
}

impl ReplyReader {
    /// The reply `msg` completes, if it completes one; `Err` is a protocol error (the detail).
    fn read(&mut self, msg: Message, limit: Option<usize>) -> Result<Option<Reply>, String> {
        match msg {
            Message::Text(text) => {
                let v: serde_json::Value = serde_json::from_str(text.as_str())
                    .map_err(|e| format!("a text message is not JSON: {e}"))?;
                let frame = v["frame"]
                    .as_u64()
                    .ok_or_else(|| format!("a message has no frame number: {v}"))?
                    as usize;
                if limit.is_some_and(|n| frame >= n) || self.last.is_some_and(|l| frame <= l) {
                    return Err(format!("reply for frame {frame} out of order"));
                }
                if v.get("status").is_some() && v.get("detail").is_some() {
                    self.last = Some(frame);
                    return Ok(Some(Reply::Failed {
                        frame,
                        problem: problem_of(&v),
                    }));
                }
                self.meta = Some((frame, v));
                Ok(None)
            }
            Message::Binary(bytes) => {
                let (frame, meta) = self
                    .meta
                    .take()
                    .ok_or("an output came without its JSON message")?;
                self.last = Some(frame);
                Ok(Some(Reply::Answer { frame, meta, bytes }))
            }
            Message::Close(_) => Err("the server closed the stream".into()),
            _ => Ok(None),
        }
    }
}

impl Client {
    /// Send `n` frames (`load(i)` reads frame `i`) at `opts.fps`, over `/stream` when the
    /// server has it, else over sequential POSTs; `on_event` gets every answer and failure.
    /// An error that ends the whole stream (refused key, bad parameter, lost connection) is
    /// the `Err`.
    pub async fn stream<L, F>(
        &self,
        n: usize,
        load: L,
        opts: &StreamOptions,
        mut on_event: impl FnMut(StreamEvent),
    ) -> Result<StreamReport, ClientError>
    where
        L: Fn(usize) -> F,
        F: Future<Output = std::io::Result<Bytes>>,
    {
        if !(opts.fps.is_finite() && opts.fps > 0.0) {
            return Err(ClientError::Config(format!(
                "--fps must be a number > 0, got {}",
                opts.fps
            )));
        }
        let started = Instant::now();
        match self.stream_ws(n, &load, opts, &mut on_event).await {
            Err(ClientError::Status { status: 404, .. }) => {
                let mut r = self.stream_http(n, &load, opts, &mut on_event).await?;
                r.seconds = started.elapsed().as_secs_f64();
                Ok(r)
            }
            other => other.map(|mut r| {
                r.seconds = started.elapsed().as_secs_f64();
                r
            }),
        }
    }

    fn stream_url(&self, q: &StreamQuery) -> Result<reqwest::Url, ClientError> {
        // reqwest serialises the shared query struct exactly as for the POST endpoints.
        let rb = self
            .http
            .get(format!("{}/stream", self.base_url()))
            .query(&[("mode", q.mode())]);
        let rb = match q {
            StreamQuery::Depth(d) => rb.query(d),
            StreamQuery::Enhance(e) => rb.query(e),
        };
        let mut url = rb
            .build()
            .map_err(|e| ClientError::Config(e.to_string()))?
            .url()
            .clone();
        url.set_scheme("ws")
            .map_err(|_| ClientError::Config("cannot make a ws:// URL".into()))?;
        Ok(url)
    }

    /// Open `GET /stream` with the options' query (and the API key as a bearer token).
    async fn open_stream(
        &self,
        opts: &StreamOptions,
    ) -> Result<(WsStream, reqwest::Url), ClientError> {
        let url = self.stream_url(&opts.query)?;
        let mut req = url
            .as_str()
            .into_client_request()
            .map_err(|e| ClientError::Config(e.to_string()))?;
        if let Some(t) = self.token() {
            let v = format!("Bearer {t}")
                .parse()
                .map_err(|_| ClientError::Config("the API key is not a valid header".into()))?;
            req.headers_mut().insert("authorization", v);
        }
        let connect = tokio_tungstenite::connect_async(req);
        let ws = match tokio::time::timeout(opts.reply_timeout, connect).await {
            Err(_) => {
                return Err(ClientError::Connect {
                    url: url.to_string(),
                    detail: "the WebSocket handshake timed out".into(),
                    retries: 0,
                });
            }
            Ok(Err(tungstenite::Error::Http(res))) => {
                let body = res.body().clone().unwrap_or_default();
                let mut headers = reqwest::header::HeaderMap::new();
                for (k, v) in res.headers() {
                    headers.insert(k.clone(), v.clone());
                }
                return Err(super::status_error(res.status().as_u16(), &headers, &body));
            }
            Ok(Err(e)) => {
                return Err(ClientError::Connect {
                    url: url.to_string(),
                    detail: super::chain(&e),
                    retries: 0,
                });
            }
            Ok(Ok((ws, _))) => ws,
        };
        Ok((ws, url))
    }

    async fn stream_ws<L, F>(
        &self,
        n: usize,
        load: &L,
        opts: &StreamOptions,
        on_event: &mut impl FnMut(StreamEvent),
    ) -> Result<StreamReport, ClientError>
    where
        L: Fn(usize) -> F,
        F: Future<Output = std::io::Result<Bytes>>,
    {
        let (ws, url) = self.open_stream(opts).await?;
        let (mut sink, mut source) = ws.split();
        let sent_at: Arc<Mutex<Vec<Option<Instant>>>> = Arc::new(Mutex::new(vec![None; n]));
        let lost = |detail: String| ClientError::Protocol {
            url: url.to_string(),
            detail,
        };

        let send = {
            let sent_at = sent_at.clone();
            async move {
                let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / opts.fps));
                for i in 0..n {
                    tick.tick().await;
                    let bytes = load(i)
                        .await
                        .map_err(|e| ClientError::Config(format!("cannot read frame {i}: {e}")))?;
                    sent_at.lock().expect("not poisoned")[i] = Some(Instant::now());
                    sink.send(Message::binary(bytes))
                        .await
                        .map_err(|e| lost(format!("sending frame {i}: {e}")))?;
                }
                Ok::<_, ClientError>(sink)
            }
        };

        let mut report = StreamReport {
            transport: Transport::Websocket,
            sent: n,
            answered: 0,
            failed: 0,
            dropped: 0,
            seconds: 0.0,
        };
        let recv = async {
            let mut replies = ReplyReader::default();
            while n > 0 && replies.last != Some(n - 1) {
                let msg = match tokio::time::timeout(opts.reply_timeout, source.next()).await {
                    Err(_) => return Err(lost(format!("no message for {:?}", opts.reply_timeout))),
                    Ok(None) => return Err(lost("the server ended the stream".into())),
                    Ok(Some(Err(e))) => return Err(lost(e.to_string())),
                    Ok(Some(Ok(m))) => m,
                };
                match replies.read(msg, Some(n)).map_err(lost)? {
                    Some(Reply::Failed { frame, problem }) => {
                        report.failed += 1;
                        on_event(StreamEvent::Failed {
                            frame,
                            error: frame_error(problem),
                        });
                    }
                    Some(Reply::Answer { frame, meta, bytes }) => {
                        let sent = sent_at.lock().expect("not poisoned")[frame];
                        let sent = sent.unwrap_or_else(Instant::now);
                        report.answered += 1;
                        on_event(answered(frame, meta, bytes, sent));
                    }
                    None => {}
                }
            }
            Ok::<_, ClientError>(())
        };
        let (mut sink, ()) = tokio::try_join!(send, recv)?;
        let _ = sink.send(Message::Close(None)).await;
        report.dropped = n - report.answered - report.failed;
        Ok(report)
    }

    async fn stream_http<L, F>(
        &self,
        n: usize,
        load: &L,
        opts: &StreamOptions,
        on_event: &mut impl FnMut(StreamEvent),
    ) -> Result<StreamReport, ClientError>
    where
        L: Fn(usize) -> F,
        F: Future<Output = std::io::Result<Bytes>>,
    {
        struct Slot {
            frame: Option<(usize, Bytes, Instant)>,
            dropped: u64,
            done: bool,
        }
        let slot = Mutex::new(Slot {
            frame: None,
            dropped: 0,
            done: false,
        });
        let ready = tokio::sync::Notify::new();
        let camera = async {
            let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / opts.fps));
            for i in 0..n {
                tick.tick().await;
                let bytes = load(i)
                    .await
                    .map_err(|e| ClientError::Config(format!("cannot read frame {i}: {e}")))?;
                let mut s = slot.lock().expect("not poisoned");
                if s.frame.is_some() {
                    s.dropped += 1;
                }
                s.frame = Some((i, bytes, Instant::now()));
                ready.notify_one();
            }
            slot.lock().expect("not poisoned").done = true;
            ready.notify_one();
            Ok::<_, ClientError>(())
        };
        let mut report = StreamReport {
            transport: Transport::Http,
            sent: 0,
            answered: 0,
            failed: 0,
            dropped: 0,
            seconds: 0.0,
        };
        let sender = async {
            loop {
                let next = {
                    let mut s = slot.lock().expect("not poisoned");
                    match s.frame.take() {
                        Some(f) => Some((f, std::mem::take(&mut s.dropped))),
                        None if s.done => break,
                        None => None,
                    }
                };
                let Some(((frame, bytes, t), dropped)) = next else {
                    ready.notified().await;
                    continue;
                };
                report.sent += 1;
                let result = match &opts.query {
                    StreamQuery::Depth(q) => self.depth(bytes, q).await.map(|d| {
                        let mut meta = serde_json::to_value(&d.headers).unwrap_or_default();
                        meta["content_type"] = d.content_type.into();
                        (meta, d.timings, d.bytes)
                    }),
                    StreamQuery::Enhance(q) => self.enhance(bytes, q).await.map(|e| {
                        let meta = serde_json::json!({
                            "content_type": e.content_type,
                            "method": e.method,
                        });
                        (meta, e.timings, e.bytes)
                    }),
                };
                match result {
                    Ok((mut meta, timings, out)) => {
                        meta["frame"] = frame.into();
                        meta["dropped"] = dropped.into();
                        meta["timings"] = timings
                            .into_iter()
                            .map(|(k, v)| (k, serde_json::Value::from(v)))
                            .collect::<serde_json::Map<_, _>>()
                            .into();
                        report.answered += 1;
                        on_event(answered(frame, meta, out, t));
                    }
                    Err(e) if e.stops_the_run() => return Err(e),
                    Err(error) => {
                        report.failed += 1;
                        on_event(StreamEvent::Failed { frame, error });
                    }
                }
            }
            Ok::<_, ClientError>(())
        };
        tokio::try_join!(camera, sender)?;
        report.dropped = n - report.sent;
        report.sent = n;
        Ok(report)
    }
}

/// A live feed for [`Client::stream_feed`]: what ffmpeg reads, and when to stop.
#[derive(Debug, Clone)]
pub struct FeedOptions {
    pub input: crate::source::FeedInput,
    /// The ffmpeg program.
    pub ffmpeg: std::path::PathBuf,
    /// Stop after sending this many frames (default: until the feed ends).
    pub max_frames: Option<usize>,
    /// Largest decoded frame, in pixels.
    pub max_pixels: u64,
}

/// Frames the server may hold per connection: one in work and one waiting. Sending more
/// would only queue them in the uplink, where the newest frame cannot overtake them.
const IN_FLIGHT: u64 = 2;

impl Client {
    /// Send a live feed, decoded on this machine by ffmpeg, over `GET /stream`, latest frame
    /// wins end to end: the decoder never waits; the newest decoded frame is encoded (PNG)
    /// and sent whenever the server holds fewer than two of this connection's frames, and
    /// every frame decoded meanwhile is dropped here (`dropped` counts both these and the
    /// server's). `opts.fps` caps the sending rate. Ends when the feed ends or after
    /// `feed.max_frames`, once the last frame sent is answered.
    pub async fn stream_feed(
        &self,
        feed: &FeedOptions,
        opts: &StreamOptions,
        mut on_event: impl FnMut(StreamEvent),
    ) -> Result<StreamReport, ClientError> {
        use crate::source::ffmpeg::Decoder;
        if !(opts.fps.is_finite() && opts.fps > 0.0) {
            return Err(ClientError::Config(format!(
                "--fps must be a number > 0, got {}",
                opts.fps
            )));
        }
        let started = Instant::now();
        let mut decoder = match crate::source::ffmpeg::require(&feed.ffmpeg) {
            Ok(()) => {
                let sniffed = crate::source::ffmpeg::sniff(&feed.input).await;
                Decoder::spawn(&feed.ffmpeg, &feed.input, feed.max_pixels, sniffed)
            }
            Err(e) => Err(e),
        }
        .map_err(|e| ClientError::Config(e.to_string()))?;
        let (ws, url) = self.open_stream(opts).await?;
        let (mut sink, mut source) = ws.split();
        let lost = |detail: String| ClientError::Protocol {
            url: url.to_string(),
            detail,
        };

        // The decoder's newest frame (a newer one replaces it: dropped here), and the end.
        struct Slot {
            frame: Option<image::RgbImage>,
            dropped: usize,
            ended: Option<Option<String>>,
        }
        let slot = Arc::new(Mutex::new(Slot {
            frame: None,
            dropped: 0,
            ended: None,
        }));
        let ready = Arc::new(tokio::sync::Notify::new());
        let mut frames = decoder.frames().expect("a fresh decoder has its frames");
        let reader = {
            let (slot, ready) = (slot.clone(), ready.clone());
            tokio::spawn(async move {
                loop {
                    let next = frames.next().await;
                    let mut s = slot.lock().expect("not poisoned");
                    match next {
                        Ok(Some(img)) => {
                            if s.frame.replace(img).is_some() {
                                s.dropped += 1;
                            }
                        }
                        Ok(None) => s.ended = Some(None),
                        Err(e) => s.ended = Some(Some(e.to_string())),
                    }
                    let ended = s.ended.is_some();
                    drop(s);
                    ready.notify_one();
                    if ended {
                        return;
                    }
                }
            })
        };

        // The last frame answered (or failed), for the in-flight window and the end.
        let (answered_tx, answered_rx) = tokio::sync::watch::channel::<Option<u64>>(None);
        let sent_at: Arc<Mutex<Vec<Instant>>> = Arc::new(Mutex::new(Vec::new()));
        let (total_tx, total_rx) = tokio::sync::watch::channel::<Option<u64>>(None);

        let send = {
            let (slot, ready, sent_at) = (slot.clone(), ready.clone(), sent_at.clone());
            let mut answered = answered_rx.clone();
            async move {
                let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / opts.fps));
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
                let mut sent = 0u64;
                let mut feed_error = None;
                loop {
                    if feed.max_frames.is_some_and(|m| sent >= m as u64) {
                        break;
                    }
                    // Wait until the server holds fewer than IN_FLIGHT of our frames.
                    let _ = answered
                        .wait_for(|a| sent - a.map_or(0, |f| f + 1) < IN_FLIGHT)
                        .await;
                    tick.tick().await;
                    let frame = loop {
                        let notified = ready.notified();
                        {
                            let mut s = slot.lock().expect("not poisoned");
                            if let Some(f) = s.frame.take() {
                                break Some(f);
                            }
                            if let Some(e) = &s.ended {
                                feed_error = e.clone();
                                break None;
                            }
                        }
                        notified.await;
                    };
                    let Some(frame) = frame else { break };
                    let png = tokio::task::spawn_blocking(move || {
                        crate::codec::encode_image(&frame, crate::codec::ImageFormat::Png)
                    })
                    .await
                    .map_err(|e| ClientError::Config(format!("encoding a frame: {e}")))?
                    .map_err(|e| ClientError::Config(format!("encoding a frame: {e}")))?;
                    sent_at.lock().expect("not poisoned").push(Instant::now());
                    sink.send(Message::binary(png))
                        .await
                        .map_err(|e| lost(format!("sending frame {sent}: {e}")))?;
                    sent += 1;
                }
                let _ = total_tx.send(Some(sent));
                Ok::<_, ClientError>((sink, sent, feed_error))
            }
        };

        let mut report = StreamReport {
            transport: Transport::Websocket,
            sent: 0,
            answered: 0,
            failed: 0,
            dropped: 0,
            seconds: 0.0,
        };
        let recv = async {
            let mut total = total_rx.clone();
            let mut replies = ReplyReader::default();
            loop {
                let last = replies.last;
                let done = |t: &Option<u64>| {
                    t.is_some_and(|t| t == 0 || last.is_some_and(|l| l as u64 + 1 >= t))
                };
                if done(&total.borrow()) {
                    break;
                }
                let msg = tokio::select! {
                    m = tokio::time::timeout(opts.reply_timeout, source.next()) => m,
                    _ = total.changed() => continue,
                };
                let msg = match msg {
                    // Nothing sent yet is not a dead server: a live feed may be slow to start.
                    Err(_)
                        if sent_at.lock().expect("not poisoned").len()
                            == last.map_or(0, |l| l + 1) =>
                    {
                        continue;
                    }
                    Err(_) => return Err(lost(format!("no message for {:?}", opts.reply_timeout))),
                    Ok(None) => return Err(lost("the server ended the stream".into())),
                    Ok(Some(Err(e))) => return Err(lost(e.to_string())),
                    Ok(Some(Ok(m))) => m,
                };
                match replies.read(msg, None).map_err(lost)? {
                    Some(Reply::Failed { frame, problem }) => {
                        report.failed += 1;
                        let _ = answered_tx.send(Some(frame as u64));
                        on_event(StreamEvent::Failed {
                            frame,
                            error: frame_error(problem),
                        });
                    }
                    Some(Reply::Answer { frame, meta, bytes }) => {
                        let sent = sent_at
                            .lock()
                            .expect("not poisoned")
                            .get(frame)
                            .copied()
                            .unwrap_or_else(Instant::now);
                        report.answered += 1;
                        let _ = answered_tx.send(Some(frame as u64));
                        on_event(answered(frame, meta, bytes, sent));
                    }
                    None => {}
                }
            }
            Ok::<_, ClientError>(())
        };
        let result = tokio::try_join!(send, recv);
        reader.abort();
        let ffmpeg_error = decoder.stop().await;
        let ((mut sink, sent, feed_error), ()) = result?;
        let _ = sink.send(Message::Close(None)).await;
        if sent == 0 {
            let why = feed_error
                .or(ffmpeg_error)
                .unwrap_or_else(|| "the feed ended before its first frame".into());
            return Err(ClientError::Config(format!(
                "no frame from '{}': {why}",
                crate::source::redact_credentials(&feed.input.url)
            )));
        }
        report.sent = sent as usize;
        let local_drops = slot.lock().expect("not poisoned").dropped;
        report.dropped = report.sent - report.answered - report.failed + local_drops;
        report.seconds = started.elapsed().as_secs_f64();
        Ok(report)
    }
}
