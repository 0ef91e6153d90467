//! `GET /stream`: a WebSocket for live video where the latest frame wins (SPEC §4 addendum,
//! docs/http.md "Live stream").
//!
//! The client sends binary messages, one encoded image each; frames are numbered from 0 in
//! the order received (bad ones included). Per connection at most one frame is in work and at
//! most one waits: a newer frame replaces the waiting one, which counts as dropped, so a
//! service slower than the camera answers the freshest frame instead of building a backlog.
//! Each answer is a text message (JSON: `frame`, `dropped`, `content_type`, the headers
//! `/depth` or `/enhance` would send, per-stage `timings`) followed by a binary message with
//! the encoded output; a frame that fails gets one text message, a problem object with
//! `frame`, and the stream goes on.
//!
//! The work is the same [`crate::pipeline::Services`] call as `POST /depth` / `POST /enhance`
//! (same pools, decoder limits, queue deadlines). A full CPU queue is retried while the frame
//! is the newest one, until the queue timeout; a newer frame replaces it (dropped). When
//! draining starts, the frame in work is answered, the waiting one dropped, and the server
//! sends a close frame (1001 going away).

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade, close_code};
use axum::extract::{Query, State};
use axum::http::{HeaderMap, header};
use axum::response::Response;
use bytes::Bytes;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use super::budget::ByteBudget;
use super::depth::{DepthQuery, depth_format, options_of};
use super::enhance::{EnhanceQuery, image_format, params_of};
use super::problem::{ApiError, Problem};
use super::state::AppState;
use crate::ErrorKind;
use crate::codec::{DepthFormat, ImageFormat};
use crate::enhance::EnhanceParams;
use crate::error::Error;
use crate::pipeline::{DepthOptions, Services, Timings};

/// `/stream` connections open now.
pub const STREAMS_OPEN: &str = "aquadepth_streams_open";
/// Frames received over `/stream` (every binary or text message).
pub const FRAMES_RECEIVED: &str = "aquadepth_stream_frames_received_total";
/// Frames answered with an output.
pub const FRAMES_ANSWERED: &str = "aquadepth_stream_frames_answered_total";
/// Frames answered with a problem.
pub const FRAMES_FAILED: &str = "aquadepth_stream_frames_failed_total";
/// Frames replaced by a newer one (or left waiting when the stream closed) and never answered.
pub const FRAMES_DROPPED: &str = "aquadepth_stream_frames_dropped_total";

/// Frames larger than the body limit but at most this many times it get a 413 problem and the
/// stream goes on; anything larger closes the connection (1009), so the server never buffers
/// an unbounded message.
const OVERSIZE_TOLERANCE: usize = 2;

/// Pause before retrying a frame the CPU queue refused as full.
const FULL_QUEUE_RETRY: Duration = Duration::from_millis(5);

/// Query of `GET /stream`: `mode` plus the query of `/depth` or `/enhance`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct StreamQuery {
    /// `depth` (default: every frame as `POST /depth`) or `enhance` (as `POST /enhance`).
    #[param(example = "depth")]
    pub mode: Option<String>,
    /// depth: model name (see `/models`).
    pub model: Option<String>,
    /// depth: enhancement before the model (default `fusion`).
    #[param(value_type = Option<crate::enhance::Method>)]
    pub enhance: Option<String>,
    /// enhance: where the pipeline stops (default `fusion`).
    #[param(value_type = Option<crate::enhance::Method>)]
    pub method: Option<String>,
    /// Gaussian σ of the unsharp step (default 2.0).
    pub sigma: Option<f32>,
    /// enhance: compensate the blue channel too (default true).
    pub compensate_blue: Option<bool>,
    /// depth: refinement (`guided` default, `none`; `mask` needs a mask per frame and is a 400 here).
    #[param(value_type = Option<crate::pipeline::Refine>)]
    pub refine: Option<String>,
    /// depth: guided-filter radius (default 4).
    pub gf_radius: Option<u32>,
    /// depth: guided-filter ε (default 0.01).
    pub gf_eps: Option<f32>,
    /// depth: `input` (default) or `model`.
    #[param(value_type = Option<crate::pipeline::OutputSize>)]
    pub size: Option<String>,
    /// Output encoding: depth `png16` (default), `exr`, `npy`, `colormap`; enhance `png` (default), `jpeg`.
    pub format: Option<String>,
    /// enhance with `method=seathru`: the nearest range in metres of the prior's relative map (with `range_max`).
    #[param(exclusive_minimum = 0.0, maximum = 1000.0)]
    pub range_min: Option<f32>,
    /// enhance with `method=seathru`: the farthest range in metres (with `range_min`).
    #[param(exclusive_minimum = 0.0, maximum = 1000.0)]
    pub range_max: Option<f32>,
    /// The API key, for clients that cannot send an `Authorization` header on a WebSocket
    /// (browsers); checked by the auth layer.
    pub access_token: Option<String>,
}

/// What every frame of a connection goes through.
#[derive(Debug, Clone)]
pub enum Work {
    Depth {
        opts: DepthOptions,
        format: DepthFormat,
    },
    Enhance {
        params: EnhanceParams,
        format: ImageFormat,
    },
    /// `seathru` on the prior's relative map between two ranges, the fit reused across
    /// frames (`crate::restore::FitCache`: refit every 30 frames or on a scene change).
    Restore {
        range: (f32, f32),
        format: ImageFormat,
        cache: Arc<crate::restore::FitCache>,
    },
}

impl Work {
    fn mode(&self) -> &'static str {
        match self {
            Work::Depth { .. } => "depth",
            Work::Enhance { .. } | Work::Restore { .. } => "enhance",
        }
    }
}

fn not_for(mode: &str, name: &str, other: &str) -> ApiError {
    ApiError::bad_parameter(format!(
        "'{name}' is a parameter of mode={other}, not of mode={mode}"
    ))
}

/// The work of a query, validated as `/depth` or `/enhance` would (400 on a bad value, and
/// on a parameter of the other mode).
pub fn work_of(q: &StreamQuery, headers: &HeaderMap) -> Result<Work, ApiError> {
    match q.mode.as_deref().unwrap_or("depth") {
        "depth" => {
            for (name, given) in [
                ("method", q.method.is_some()),
                ("compensate_blue", q.compensate_blue.is_some()),
                ("range_min", q.range_min.is_some()),
                ("range_max", q.range_max.is_some()),
            ] {
                if given {
                    return Err(not_for("depth", name, "enhance"));
                }
            }
            let dq = DepthQuery {
                model: q.model.clone(),
                enhance: q.enhance.clone(),
                sigma: q.sigma,
                refine: q.refine.clone(),
                gf_radius: q.gf_radius,
                gf_eps: q.gf_eps,
                format: q.format.clone(),
                size: q.size.clone(),
                ..DepthQuery::default()
            };
            let opts = options_of(&dq)?;
            if opts.refine == crate::pipeline::Refine::Mask {
                return Err(ApiError::bad_parameter(
                    "refine=mask is not available on /stream: its frames carry no 'mask' part \
                     (use POST /depth with parts 'image' and 'mask')",
                ));
            }
            let format = depth_format(dq.format.as_deref(), headers)?;
            Ok(Work::Depth { opts, format })
        }
        "enhance" => {
            for (name, given) in [
                ("model", q.model.is_some()),
                ("enhance", q.enhance.is_some()),
                ("refine", q.refine.is_some()),
                ("gf_radius", q.gf_radius.is_some()),
                ("gf_eps", q.gf_eps.is_some()),
                ("size", q.size.is_some()),
            ] {
                if given {
                    return Err(not_for("enhance", name, "depth"));
                }
            }
            let eq = EnhanceQuery {
                method: q.method.clone(),
                sigma: q.sigma,
                compensate_blue: q.compensate_blue,
                format: q.format.clone(),
                ..Default::default()
            };
            let params = params_of(&eq)?;
            let format = image_format(eq.format.as_deref(), headers)?;
            let pair = crate::restore::range_pair(q.range_min, q.range_max)?;
            if params.method == crate::enhance::Method::Seathru {
                let Some(range) = pair else {
                    return Err(ApiError::from(crate::error::Error::new(
                        ErrorKind::Unprocessable,
                        "method=seathru on /stream needs range_min and range_max (metres): the frames \
                         carry no depth or points part, so the prior's relative map is scaled to them",
                    )));
                };
                return Ok(Work::Restore {
                    range,
                    format,
                    cache: Arc::new(crate::restore::FitCache::default()),
                });
            }
            if pair.is_some() {
                return Err(ApiError::bad_parameter(
                    "range_min and range_max apply only to method=seathru",
                ));
            }
            Ok(Work::Enhance { params, format })
        }
        other => Err(ApiError::bad_parameter(format!(
            "unknown mode '{other}' (expected depth or enhance)"
        ))),
    }
}

/// `GET /stream`
#[utoipa::path(
    get,
    path = "/stream",
    tag = "inference",
    summary = "Live stream over a WebSocket (latest frame wins)",
    description = "Upgrade to a WebSocket. Send binary messages, one encoded image (PNG/JPEG/TIFF/WebP) each; frames are numbered \
        from 0 in the order received. At most one frame per connection is in work and one waits; a newer frame replaces the \
        waiting one (counted as dropped). Each answered frame gets a text message — JSON `{frame, dropped, mode, content_type, \
        headers, timings, bytes}`, `headers` being what `/depth` or `/enhance` would send — followed by a binary message with the \
        output. A bad frame gets one text message: a problem object plus `frame` and `dropped`. With `--api-keys-file` the key is \
        the bearer token or the `access_token` query parameter. See docs/http.md for the protocol.",
    params(StreamQuery),
    responses(
        (status = 101, description = "Switching protocols: the WebSocket is open"),
    )
)]
pub async fn stream(
    State(state): State<AppState>,
    Query(q): Query<StreamQuery>,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    let work = work_of(&q, &headers)?;
    let services = state.services()?.clone();
    // An unknown or failed model is refused at the handshake, not frame by frame.
    if let Work::Depth { opts, .. } = &work {
        let name = opts.model.as_deref().unwrap_or(services.default_model());
        if name != crate::pipeline::PRIOR {
            services
                .models()
                .get(name)
                .map_err(crate::error::Error::from)?;
        }
    }
    let limit = state.config().max_body_bytes;
    let hard_limit = limit.saturating_mul(OVERSIZE_TOLERANCE);
    Ok(ws
        .max_message_size(hard_limit)
        .max_frame_size(hard_limit)
        .on_upgrade(move |socket| run(socket, state, services, work, limit)))
}

/// A received frame, waiting or in work.
struct Pending {
    index: u64,
    frame: Frame,
    /// When it was first submitted (a full queue is retried until the queue timeout).
    first_try: Option<Instant>,
}

enum Frame {
    Image(Bytes),
    /// Refused on receipt (not an image message, over the size limit).
    Refused(Problem),
}

/// The outcome of one frame.
enum Outcome {
    Answer {
        headers: HeaderMap,
        timings: Timings,
        bytes: Vec<u8>,
    },
    Failed(Problem),
    /// The CPU queue was full; retry while this is still the newest frame.
    Retry(Pending),
}

type InWork = Pin<Box<dyn Future<Output = (u64, Outcome)> + Send>>;

/// Answer message of a frame.
#[derive(Serialize)]
struct AnswerMessage<'a> {
    frame: u64,
    dropped: u64,
    mode: &'static str,
    content_type: &'a str,
    /// The response headers of `/depth` or `/enhance`, lower-case names.
    headers: Map<String, Value>,
    /// Stage durations in milliseconds (the `Server-Timing` entries).
    timings: Map<String, Value>,
    /// Length of the binary message that follows.
    bytes: usize,
}

/// Problem message of a frame.
#[derive(Serialize)]
struct ProblemMessage {
    #[serde(flatten)]
    problem: Problem,
    frame: u64,
    dropped: u64,
}

async fn process(
    services: Services,
    budget: Arc<ByteBudget>,
    work: Work,
    mut pending: Pending,
) -> (u64, Outcome) {
    let index = pending.index;
    let bytes = match &pending.frame {
        Frame::Image(b) => b.clone(),
        Frame::Refused(p) => return (index, Outcome::Failed(p.clone())),
    };
    let first_try = *pending.first_try.get_or_insert_with(Instant::now);
    // The frame in work holds its bytes in the server-wide budget, like an HTTP body; a full
    // budget is a full queue: retry while this is still the newest frame.
    let permit = budget.try_acquire(bytes.len());
    let result: Result<(HeaderMap, Timings, Vec<u8>), Error> = match (&work, permit) {
        (_, None) => Err(Error::new(
            ErrorKind::Overloaded,
            budget.refusal(bytes.len(), "frame"),
        )),
        (work, Some(_permit)) => match work {
            Work::Depth { opts, format } => services.depth(bytes, opts, *format).await.map(|out| {
                let headers = super::depth::response_headers(&out);
                (headers, out.timings, out.bytes)
            }),
            Work::Enhance { params, format } => {
                services.enhance(bytes, *params, *format).await.map(|out| {
                    let headers = super::enhance::response_headers(&out, params.method);
                    (headers, out.timings, out.bytes)
                })
            }
            Work::Restore {
                range,
                format,
                cache,
            } => {
                let input = crate::restore::RangeInput::Relative {
                    min: range.0,
                    max: range.1,
                };
                services
                    .restore(bytes, input, *format, Some(cache.clone()))
                    .await
                    .map(|(out, fit)| {
                        let headers = super::enhance::response_headers_with(
                            &out,
                            crate::enhance::Method::Seathru,
                            Some(&fit),
                        );
                        (headers, out.timings, out.bytes)
                    })
            }
        },
    };
    let outcome = match result {
        Ok((headers, timings, bytes)) => Outcome::Answer {
            headers,
            timings,
            bytes,
        },
        Err(e)
            if e.kind == ErrorKind::Overloaded
                && first_try.elapsed() < services.queue_timeout() =>
        {
            tokio::time::sleep(FULL_QUEUE_RETRY).await;
            Outcome::Retry(pending)
        }
        Err(e) => Outcome::Failed(Problem::from_kind(e.kind, e.detail)),
    };
    (index, outcome)
}

/// Refuse a frame on receipt, or keep it for work.
fn receive(bytes: Bytes, limit: usize) -> Frame {
    if bytes.len() > limit {
        return Frame::Refused(Problem::from_kind(
            ErrorKind::PayloadTooLarge,
            format!(
                "the frame is {} bytes, over the server's limit of {limit} (--max-body-bytes)",
                bytes.len()
            ),
        ));
    }
    Frame::Image(bytes)
}

fn text(value: &impl Serialize) -> Message {
    let json = serde_json::to_string(value).unwrap_or_else(|_| "{}".to_owned());
    Message::Text(Utf8Bytes::from(json))
}

/// One connection's loop: receive frames into the waiting slot, keep one in work, send the
/// answers in order.
async fn run(mut socket: WebSocket, state: AppState, services: Services, work: Work, limit: usize) {
    let _open = state.open_stream();
    let gauge = metrics::gauge!(STREAMS_OPEN);
    gauge.increment(1.0);
    let mut draining = std::pin::pin!(state.draining());
    let mut is_draining = false;
    let mut next_index = 0u64;
    let mut waiting: Option<Pending> = None;
    let mut in_work: Option<InWork> = None;
    // The frame of the previous reply: a reply's `dropped` counts the frames between it and
    // this one, every one of which was replaced and will never be answered.
    let mut last_reply: Option<u64> = None;
    let mode = work.mode();
    let mut live = Liveness::start(state.conn_limits().idle_timeout).await;

    loop {
        if in_work.is_none() {
            if let Some(p) = waiting.take() {
                in_work = Some(Box::pin(process(
                    services.clone(),
                    state.budget().clone(),
                    work.clone(),
                    p,
                )));
            } else if is_draining {
                close_going_away(&mut socket).await;
                break;
            }
        }
        tokio::select! {
            () = &mut draining, if !is_draining => {
                is_draining = true;
                if waiting.take().is_some() {
                    metrics::counter!(FRAMES_DROPPED).increment(1);
                }
            }
            () = live.due() => {
                if !live.check(&mut socket).await {
                    break;
                }
            }
            msg = socket.recv(), if !is_draining => {
                if matches!(msg, Some(Ok(_))) {
                    live.heard();
                }
                let frame = match msg {
                    Some(Ok(Message::Binary(b))) => receive(b, limit),
                    Some(Ok(Message::Text(_))) => Frame::Refused(Problem::from_kind(
                        ErrorKind::UnsupportedMedia,
                        "frames are binary messages, each one encoded image (PNG, JPEG, TIFF or WebP)",
                    )),
                    Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
                    // The client closed or went away: what waits or is in work has nobody to go to.
                    Some(Ok(Message::Close(_))) | Some(Err(_)) | None => break,
                };
                metrics::counter!(FRAMES_RECEIVED).increment(1);
                let index = next_index;
                next_index += 1;
                if waiting.replace(Pending { index, frame, first_try: None }).is_some() {
                    metrics::counter!(FRAMES_DROPPED).increment(1);
                }
            }
            (index, outcome) = async { in_work.as_mut().expect("guarded").await }, if in_work.is_some() => {
                in_work = None;
                let dropped = index - last_reply.map_or(0, |f| f + 1);
                let sent = match outcome {
                    Outcome::Retry(p) => {
                        if waiting.is_some() || is_draining {
                            // A newer frame is waiting (or the stream is closing): this one is stale.
                            metrics::counter!(FRAMES_DROPPED).increment(1);
                        } else {
                            waiting = Some(p);
                        }
                        Ok(())
                    }
                    Outcome::Failed(problem) => {
                        metrics::counter!(FRAMES_FAILED).increment(1);
                        let msg = text(&ProblemMessage { problem, frame: index, dropped });
                        last_reply = Some(index);
                        socket.send(msg).await
                    }
                    Outcome::Answer { headers, timings, bytes } => {
                        metrics::counter!(FRAMES_ANSWERED).increment(1);
                        let msg = answer_message(index, dropped, mode, &headers, &timings, bytes.len());
                        last_reply = Some(index);
                        match socket.send(msg).await {
                            Ok(()) => socket.send(Message::Binary(Bytes::from(bytes))).await,
                            Err(e) => Err(e),
                        }
                    }
                };
                if sent.is_err() {
                    break;
                }
            }
        }
    }
    if waiting.is_some() {
        metrics::counter!(FRAMES_DROPPED).increment(1);
    }
    gauge.decrement(1.0);
}

/// Liveness of a server-side WebSocket (`/stream`, `/sources/{name}/watch`): a ping every
/// third of the idle timeout, and a peer heard from for none of it (no message, no pong) is
/// closed with 1008, so a vanished client frees its slot.
pub(super) struct Liveness {
    ping: tokio::time::Interval,
    idle: Duration,
    last_heard: Instant,
}

impl Liveness {
    pub(super) async fn start(idle: Duration) -> Liveness {
        let mut ping = tokio::time::interval(idle / 3);
        ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        ping.tick().await;
        Liveness {
            ping,
            idle,
            last_heard: Instant::now(),
        }
    }

    /// The peer said something.
    pub(super) fn heard(&mut self) {
        self.last_heard = Instant::now();
    }

    /// The next check is due (cancel-safe, for `select!`).
    pub(super) async fn due(&mut self) {
        self.ping.tick().await;
    }

    /// Ping the peer, or close it when it has been silent for the idle timeout; `false` when
    /// the connection is over.
    pub(super) async fn check(&self, socket: &mut WebSocket) -> bool {
        if self.last_heard.elapsed() >= self.idle {
            metrics::counter!(super::conn::TIMEOUTS, "kind" => "stream").increment(1);
            let _ = socket
                .send(Message::Close(Some(CloseFrame {
                    code: close_code::POLICY,
                    reason: Utf8Bytes::from_static("no pong within the idle timeout"),
                })))
                .await;
            return false;
        }
        socket
            .send(Message::Ping(Bytes::from_static(b"aquadepth")))
            .await
            .is_ok()
    }
}

/// Tell the peer the server is shutting down (close 1001).
pub(super) async fn close_going_away(socket: &mut WebSocket) {
    let _ = socket
        .send(Message::Close(Some(CloseFrame {
            code: close_code::AWAY,
            reason: Utf8Bytes::from_static("the server is shutting down"),
        })))
        .await;
}

fn answer_message(
    frame: u64,
    dropped: u64,
    mode: &'static str,
    headers: &HeaderMap,
    timings: &Timings,
    bytes: usize,
) -> Message {
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("application/octet-stream");
    let headers_json = headers
        .iter()
        .filter(|(name, _)| *name != header::CONTENT_TYPE)
        .filter_map(|(name, v)| {
            v.to_str()
                .ok()
                .map(|v| (name.as_str().to_owned(), Value::from(v)))
        })
        .collect();
    let timings_json = timings
        .entries()
        .iter()
        .map(|(name, d)| ((*name).to_owned(), Value::from(d.as_secs_f64() * 1e3)))
        .collect();
    text(&AnswerMessage {
        frame,
        dropped,
        mode,
        content_type,
        headers: headers_json,
        timings: timings_json,
        bytes,
    })
}
