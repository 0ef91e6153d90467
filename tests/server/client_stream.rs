//! `client stream`: against the real `/stream`, against a server without it (the 404 at the
//! handshake falls back to sequential POSTs, latest frame wins on the client), and, through the library,
//! against a small WebSocket server written here to the `/stream` protocol of issue 13
//! (binary frames in; per answered frame a JSON text message then the binary output; a
//! problem object with `frame` for a bad frame; latest frame wins; bearer auth).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use aquadepth::client::stream::{StreamEvent, StreamOptions, StreamQuery, Transport};
use aquadepth::client::{Client, ClientConfig};
use aquadepth::http::enhance::EnhanceQuery;
use bytes::Bytes;
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};

use crate::http_support::{Server, png, scene};

const BIN: &str = env!("CARGO_BIN_EXE_aquadepth");

/// Runs `client stream` over 8 frames against `s`; returns the summary and the output folder.
async fn client_stream_run(s: &Server) -> (serde_json::Value, tempfile::TempDir, u32) {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir_all(d.join("frames")).unwrap();
    let n = 8;
    for i in 0..n {
        std::fs::write(
            d.join(format!("frames/{i:03}.png")),
            png(&scene(160 + i, 120)),
        )
        .unwrap();
    }
    let out = tokio::process::Command::new(BIN)
        .args([
            "client",
            "stream",
            "--server",
            &s.base,
            "--mode",
            "enhance",
            "--method",
            "ghe",
            "--fps",
            "200",
            "--sidecar",
            "-o",
            d.join("out").to_str().unwrap(),
            d.join("frames").to_str().unwrap(),
        ])
        .output()
        .await
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let sum: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(sum["sent"], n, "{sum}");
    let answered = sum["answered"].as_u64().unwrap();
    assert_eq!(
        answered + sum["dropped"].as_u64().unwrap(),
        n as u64,
        "{sum}"
    );
    assert!(answered >= 1, "{sum}");
    let last = d.join(format!("out/{:03}.png", n - 1));
    assert!(last.exists(), "the last frame is always answered");
    let written: Vec<_> = std::fs::read_dir(d.join("out"))
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().unwrap() == "png")
        .collect();
    assert_eq!(written.len() as u64, answered);
    for e in &written {
        let img = image::open(e.path()).unwrap();
        assert_eq!(img.height(), 120);
        let side: serde_json::Value =
            serde_json::from_slice(&std::fs::read(format!("{}.json", e.path().display())).unwrap())
                .unwrap();
        let frame = side["frame"].as_u64().unwrap();
        assert_eq!(
            e.path().file_stem().unwrap().to_str().unwrap(),
            format!("{frame:03}")
        );
        assert_eq!(img.width() as u64, 160 + frame);
    }
    (sum, dir, n)
}

/// A server without `/stream` (its handshake answers 404): the client falls back to
/// sequential POSTs, the newest frame winning on the client.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_stream_endpoint_frames_go_as_posts_and_the_last_is_answered() {
    use axum::extract::Request as AxRequest;
    use axum::middleware::Next;
    use axum::response::IntoResponse;
    let s = Server::start_with(&["--workers", "1"], |r| {
        r.layer(axum::middleware::from_fn(
            |req: AxRequest, next: Next| async move {
                if req.uri().path() == "/stream" {
                    axum::http::StatusCode::NOT_FOUND.into_response()
                } else {
                    next.run(req).await
                }
            },
        ))
    })
    .await;
    let (sum, dir, n) = client_stream_run(&s).await;
    assert_eq!(sum["transport"], "http", "{sum}");
    for i in 0..n {
        let side = dir.path().join(format!("out/{i:03}.png.json"));
        if side.exists() {
            let side: serde_json::Value =
                serde_json::from_slice(&std::fs::read(side).unwrap()).unwrap();
            assert_eq!(side["method"], "ghe", "{side}");
        }
    }
}

/// The real `/stream`: the client speaks the WebSocket protocol to it; every sidecar is the
/// server's own frame message.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_the_real_stream_endpoint_the_last_frame_is_answered() {
    let s = Server::start(&["--workers", "1"]).await;
    let (sum, dir, n) = client_stream_run(&s).await;
    assert_eq!(sum["transport"], "websocket", "{sum}");
    let last = dir.path().join(format!("out/{:03}.png.json", n - 1));
    let side: serde_json::Value = serde_json::from_slice(&std::fs::read(last).unwrap()).unwrap();
    assert_eq!(side["frame"], n - 1, "{side}");
    assert_eq!(side["headers"]["x-enhance-method"], "ghe", "{side}");
    assert_eq!(side["content_type"], "image/png", "{side}");
}

/// The frame waiting (number, bytes) and how many were dropped since the last reply.
type Waiting = (Option<(u64, Vec<u8>)>, u64);

/// A `/stream` stand-in: one frame in work (taking `work`), one waiting; a newer frame
/// replaces the waiting one. A frame starting with `BAD` gets a problem. Requires the bearer
/// token `k` and records the request's query.
async fn stream_server(work: Duration) -> (String, Arc<Mutex<Vec<String>>>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let queries = Arc::new(Mutex::new(Vec::new()));
    let seen = queries.clone();
    tokio::spawn(async move {
        while let Ok((tcp, _)) = listener.accept().await {
            let seen = seen.clone();
            tokio::spawn(async move {
                let check = |req: &Request, res: Response| -> Result<Response, ErrorResponse> {
                    seen.lock()
                        .unwrap()
                        .push(req.uri().query().unwrap_or("").to_owned());
                    if req
                        .headers()
                        .get("authorization")
                        .is_some_and(|v| v == "Bearer k")
                    {
                        return Ok(res);
                    }
                    let body = r#"{"type":"about:blank","title":"Unauthorized","status":401,"detail":"an API key is required","code":"unauthorized"}"#;
                    Err(tokio_tungstenite::tungstenite::http::Response::builder()
                        .status(401)
                        .header("content-type", "application/problem+json")
                        .body(Some(body.to_owned()))
                        .unwrap())
                };
                let Ok(ws) = tokio_tungstenite::accept_hdr_async(tcp, check).await else {
                    return;
                };
                let (mut tx, mut rx) = ws.split();
                let slot: Arc<Mutex<Waiting>> = Arc::new(Mutex::new((None, 0)));
                let notify = Arc::new(tokio::sync::Notify::new());
                let (s2, n2) = (slot.clone(), notify.clone());
                let worker = tokio::spawn(async move {
                    loop {
                        let next = {
                            let mut g = s2.lock().unwrap();
                            g.0.take().map(|f| (f, std::mem::take(&mut g.1)))
                        };
                        let Some(((frame, bytes), dropped)) = next else {
                            n2.notified().await;
                            continue;
                        };
                        tokio::time::sleep(work).await;
                        if bytes.starts_with(b"BAD") {
                            let p = serde_json::json!({"type": "about:blank", "title": "Unsupported Media Type",
                                "status": 415, "detail": "not a PNG/JPEG/TIFF/WebP image", "frame": frame});
                            tx.send(Message::text(p.to_string())).await.unwrap();
                            continue;
                        }
                        let meta = serde_json::json!({"frame": frame, "dropped": dropped,
                            "content_type": "image/png", "method": "ghe", "timings": {"enhance": 1.0}});
                        tx.send(Message::text(meta.to_string())).await.unwrap();
                        let mut out = b"out:".to_vec();
                        out.extend_from_slice(&bytes);
                        tx.send(Message::binary(out)).await.unwrap();
                    }
                });
                let mut frame = 0u64;
                while let Some(Ok(msg)) = rx.next().await {
                    match msg {
                        Message::Binary(b) => {
                            let mut g = slot.lock().unwrap();
                            if g.0.is_some() {
                                g.1 += 1;
                            }
                            g.0 = Some((frame, b.to_vec()));
                            frame += 1;
                            notify.notify_one();
                        }
                        Message::Close(_) => break,
                        _ => {}
                    }
                }
                worker.abort();
            });
        }
    });
    (format!("http://{addr}"), queries)
}

fn client(base: &str, token: Option<&str>) -> Client {
    let mut cfg = ClientConfig::new(base);
    cfg.token = token.map(str::to_owned);
    Client::new(cfg).unwrap()
}

fn opts(fps: f64) -> StreamOptions {
    StreamOptions {
        query: StreamQuery::Enhance(EnhanceQuery {
            method: Some("ghe".into()),
            ..EnhanceQuery::default()
        }),
        fps,
        reply_timeout: Duration::from_secs(10),
    }
}

/// Frame `i`'s bytes: `BAD…` for the indices in `bad`.
fn frame(i: usize, bad: &[usize]) -> Bytes {
    if bad.contains(&i) {
        Bytes::from(format!("BAD{i}"))
    } else {
        Bytes::from(format!("frame{i}"))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_a_websocket_answers_keep_order_and_a_bad_frame_fails_alone() {
    let (base, queries) = stream_server(Duration::from_millis(5)).await;
    let c = client(&base, Some("k"));
    let mut events = Vec::new();
    let load = |i| async move { Ok(frame(i, &[2])) };
    let r = c
        .stream(5, load, &opts(20.0), |e| events.push(e))
        .await
        .unwrap();
    assert_eq!(r.transport, Transport::Websocket);
    assert_eq!(
        (r.sent, r.answered, r.failed, r.dropped),
        (5, 4, 1, 0),
        "{r:?}"
    );
    assert_eq!(queries.lock().unwrap()[0], "mode=enhance&method=ghe");
    let mut frames = Vec::new();
    for e in events {
        match e {
            StreamEvent::Answered {
                frame: f,
                meta,
                bytes,
                ..
            } => {
                assert_eq!(meta["frame"], f as u64);
                assert_eq!(bytes, format!("out:frame{f}").as_bytes());
                frames.push(f);
            }
            StreamEvent::Failed { frame: f, error } => {
                assert_eq!(f, 2);
                assert_eq!(error.status(), Some(415));
                assert_eq!(error.detail(), Some("not a PNG/JPEG/TIFF/WebP image"));
                frames.push(f);
            }
        }
    }
    assert_eq!(frames, [0, 1, 2, 3, 4]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_a_websocket_a_burst_drops_stale_frames_but_answers_the_last() {
    let (base, _) = stream_server(Duration::from_millis(40)).await;
    let c = client(&base, Some("k"));
    let mut answered = Vec::new();
    let mut dropped_field = 0;
    let load = |i| async move { Ok(frame(i, &[])) };
    let r = c
        .stream(12, load, &opts(1000.0), |e| {
            if let StreamEvent::Answered { frame, meta, .. } = e {
                dropped_field += meta["dropped"].as_u64().unwrap();
                answered.push(frame);
            }
        })
        .await
        .unwrap();
    assert_eq!(r.answered + r.dropped, 12, "{r:?}");
    assert!(r.dropped > 0, "{r:?}");
    assert_eq!(r.dropped as u64, dropped_field);
    assert_eq!(answered.last(), Some(&11));
    assert!(answered.windows(2).all(|w| w[0] < w[1]), "{answered:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_a_websocket_a_wrong_key_is_the_handshakes_401() {
    let (base, _) = stream_server(Duration::ZERO).await;
    for token in [None, Some("nope")] {
        let err = client(&base, token)
            .stream(1, |i| async move { Ok(frame(i, &[])) }, &opts(10.0), |_| {})
            .await
            .unwrap_err();
        assert_eq!(err.status(), Some(401), "{err}");
        assert_eq!(err.detail(), Some("an API key is required"));
        assert!(err.stops_the_run());
    }
}
