//! `GET /sources`, `GET /sources/{name}` and `GET /sources/{name}/watch`: the live camera
//! sources the service pulls itself (`serve --source`, [`crate::source`]), and a WebSocket
//! per viewer (docs/http.md, "Live camera sources").
//!
//! A viewer gets the latest processed frame of the source as a text message (JSON: `frame`,
//! `source`, `mode`, `width`, `height`, `latency_ms`, `dropped`, `skipped`, `content_type`,
//! `bytes`) followed by one binary message (PNG or JPEG by `format=`; a depth source as an
//! inferno colour map). Each viewer reads the source's latest result when it is ready for
//! the next one, so a slow viewer skips frames (`skipped`) and nobody else waits for it; a
//! frame is encoded once per format, whoever asks first. The key is the bearer token or the
//! `access_token` query parameter, as for `/stream`. When draining starts, viewers get a
//! close frame (1001).

use std::sync::Arc;

use axum::Json;
use axum::extract::ws::{Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query, State};
use axum::response::Response;
use serde::{Deserialize, Serialize};

use super::problem::ApiError;
use super::state::AppState;
use super::stream::{Liveness, close_going_away};
use crate::ErrorKind;
use crate::codec::ImageFormat;
use crate::error::Error;
use crate::pipeline::Services;
use crate::source::SourceStatus;
use crate::source::hub::{Processed, Source};

/// `GET /sources`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct SourceList {
    pub sources: Vec<SourceStatus>,
}

/// `GET /sources`
#[utoipa::path(
    get,
    path = "/sources",
    tag = "sources",
    summary = "Live camera sources and their state",
    description = "Every `--source` the server pulls: its state (`connecting`, `live`, `stalled`, `restarting`, `stopped`), \
        the last error, the frame size, frames per second decoded (`fps_in`) and processed (`fps_out`), frame counts, \
        latency and viewers. An empty list when none is configured.",
    responses((status = 200, description = "The sources", body = SourceList))
)]
pub async fn list(State(state): State<AppState>) -> Json<SourceList> {
    Json(SourceList {
        sources: state.sources().list().iter().map(|s| s.status()).collect(),
    })
}

fn find(state: &AppState, name: &str) -> Result<Arc<Source>, ApiError> {
    state.sources().get(name).cloned().ok_or_else(|| {
        let known: Vec<&str> = state.sources().list().iter().map(|s| s.name()).collect();
        ApiError::from(Error::new(
            ErrorKind::NotFound,
            if known.is_empty() {
                format!("no source named '{name}': this server has none (serve --source NAME=URL)")
            } else {
                format!("no source named '{name}' (sources: {})", known.join(", "))
            },
        ))
    })
}

/// `GET /sources/{name}`
#[utoipa::path(
    get,
    path = "/sources/{name}",
    tag = "sources",
    summary = "One live camera source",
    params(("name" = String, Path, description = "The source's name", example = "rov")),
    responses((status = 200, description = "The source", body = SourceStatus))
)]
pub async fn one(
    State(state): State<AppState>,
    Path(name): Path<String>,
) -> Result<Json<SourceStatus>, ApiError> {
    Ok(Json(find(&state, &name)?.status()))
}

/// Query of `GET /sources/{name}/watch`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct WatchQuery {
    /// Encoding of each frame: `jpeg` (default: small and quick) or `png` (lossless).
    #[param(example = "jpeg")]
    pub format: Option<String>,
    /// The API key, for clients that cannot send an `Authorization` header on a WebSocket.
    pub access_token: Option<String>,
}

fn watch_format(q: &WatchQuery) -> Result<ImageFormat, ApiError> {
    match q.format.as_deref().unwrap_or("jpeg") {
        "jpeg" | "jpg" => Ok(ImageFormat::Jpeg),
        "png" => Ok(ImageFormat::Png),
        other => Err(ApiError::bad_parameter(format!(
            "format '{other}': a watched source is sent as jpeg or png"
        ))),
    }
}

/// `GET /sources/{name}/watch`
#[utoipa::path(
    get,
    path = "/sources/{name}/watch",
    tag = "sources",
    summary = "Watch a live source over a WebSocket",
    description = "Upgrade to a WebSocket that receives the source's latest processed frame, again and again: a text message \
        (JSON `{frame, source, mode, width, height, latency_ms, dropped, skipped, content_type, bytes}`) followed by one binary \
        message (JPEG or PNG; a depth source as an inferno colour map). A viewer that reads slowly skips frames and slows \
        nobody else. Any number of viewers may watch one source.",
    params(("name" = String, Path, description = "The source's name", example = "rov"), WatchQuery),
    responses((status = 101, description = "Switching protocols: the WebSocket is open"))
)]
pub async fn watch(
    State(state): State<AppState>,
    Path(name): Path<String>,
    Query(q): Query<WatchQuery>,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    let source = find(&state, &name)?;
    let format = watch_format(&q)?;
    let services = state.services()?.clone();
    Ok(ws.on_upgrade(move |socket| view(socket, state, services, source, format)))
}

/// The text message before each frame.
#[derive(Serialize)]
struct FrameMessage<'a> {
    frame: u64,
    source: &'a str,
    mode: &'static str,
    width: u32,
    height: u32,
    latency_ms: f64,
    /// Decoded frames the source dropped so far (replaced before processing took them).
    dropped: u64,
    /// Processed frames this viewer did not get since its previous one (it was still busy).
    skipped: u64,
    content_type: &'static str,
    bytes: usize,
}

async fn send_frame(
    socket: &mut WebSocket,
    services: &Services,
    source: &Source,
    p: &Processed,
    format: ImageFormat,
    skipped: u64,
) -> Result<(), ()> {
    let bytes = match p.encoded(services, format).await {
        Ok(b) => b,
        // The CPU pool is full: this viewer skips the frame, the next one will do.
        Err(e) if e.kind == ErrorKind::Overloaded => return Ok(()),
        Err(e) => {
            tracing::warn!(source = source.name(), error = %e.detail, "cannot encode a watched frame");
            return Ok(());
        }
    };
    let meta = FrameMessage {
        frame: p.frame,
        source: source.name(),
        mode: p.mode.name(),
        width: p.width(),
        height: p.height(),
        latency_ms: p.latency.as_secs_f64() * 1e3,
        dropped: p.dropped,
        skipped,
        content_type: format.content_type(),
        bytes: bytes.len(),
    };
    let json = serde_json::to_string(&meta).unwrap_or_else(|_| "{}".into());
    socket
        .send(Message::Text(Utf8Bytes::from(json)))
        .await
        .map_err(|_| ())?;
    socket.send(Message::Binary(bytes)).await.map_err(|_| ())
}

/// One viewer's loop: send the latest result whenever there is a newer one than the last sent.
async fn view(
    mut socket: WebSocket,
    state: AppState,
    services: Services,
    source: Arc<Source>,
    format: ImageFormat,
) {
    let _open = state.open_stream();
    let _viewer = source.viewer();
    let mut draining = std::pin::pin!(state.draining());
    let mut latest = source.subscribe();
    // The frame already there goes out at once.
    latest.mark_changed();
    let mut live = Liveness::start(state.conn_limits().idle_timeout).await;
    // The `seq` of the last frame sent.
    let mut last_sent: Option<u64> = None;
    loop {
        tokio::select! {
            () = &mut draining => {
                close_going_away(&mut socket).await;
                break;
            }
            () = live.due() => {
                if !live.check(&mut socket).await {
                    break;
                }
            }
            msg = socket.recv() => match msg {
                Some(Ok(Message::Close(_))) | Some(Err(_)) | None => break,
                // A viewer sends nothing but pongs; anything it says proves it is there.
                Some(Ok(_)) => live.heard(),
            },
            changed = latest.changed() => {
                if changed.is_err() {
                    break;
                }
                let Some(p) = latest.borrow_and_update().clone() else { continue };
                if last_sent.is_some_and(|seq| seq >= p.seq) {
                    continue;
                }
                let skipped = last_sent.map_or(0, |seq| p.seq - seq - 1);
                if send_frame(&mut socket, &services, &source, &p, format, skipped).await.is_err() {
                    break;
                }
                last_sent = Some(p.seq);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn watch_formats() {
        let q = |f: Option<&str>| WatchQuery {
            format: f.map(str::to_owned),
            access_token: None,
        };
        assert_eq!(watch_format(&q(None)).unwrap(), ImageFormat::Jpeg);
        assert_eq!(watch_format(&q(Some("png"))).unwrap(), ImageFormat::Png);
        assert!(watch_format(&q(Some("exr"))).is_err());
    }
}
