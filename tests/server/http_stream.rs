//! `GET /stream` against real in-process servers, through a real WebSocket client: frame
//! order, latest-frame-wins under a burst at one worker, bad frames mid-stream, handshake
//! validation, auth by header and by query, limits, drain on shutdown, metrics.

use crate::http_support::{self, Server, jpeg, png, scene, slow_frame};

use std::time::Duration;

use bytes::Bytes;
use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::{Error as WsError, Message};

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

fn ws_url(s: &Server, query: &str) -> String {
    format!("ws://{}/stream{query}", s.addr)
}

async fn connect(url: &str) -> Ws {
    let (ws, res) = tokio_tungstenite::connect_async(url)
        .await
        .unwrap_or_else(|e| panic!("handshake to {url}: {e}"));
    assert_eq!(res.status(), 101);
    ws
}

/// The refused handshake's status and problem body.
async fn refused(req: impl IntoClientRequest + Unpin) -> (u16, Value) {
    match tokio_tungstenite::connect_async(req).await {
        Ok(_) => panic!("the handshake was accepted"),
        Err(WsError::Http(res)) => {
            let status = res.status().as_u16();
            assert_eq!(
                res.headers()["content-type"],
                "application/problem+json",
                "{status}"
            );
            let body = res.body().as_deref().expect("a problem body");
            (status, serde_json::from_slice(body).unwrap())
        }
        Err(e) => panic!("unexpected handshake error {e}"),
    }
}

/// One reply: the JSON of its text message, and the binary that follows an answer.
struct Reply {
    meta: Value,
    body: Option<Bytes>,
}

impl Reply {
    fn frame(&self) -> u64 {
        self.meta["frame"].as_u64().expect("frame number")
    }
    fn is_problem(&self) -> bool {
        self.meta.get("status").is_some()
    }
}

async fn next_message(ws: &mut Ws) -> Message {
    loop {
        let msg = tokio::time::timeout(Duration::from_secs(60), ws.next())
            .await
            .expect("a message within 60 s")
            .expect("the stream is open")
            .expect("a well-formed message");
        if !matches!(msg, Message::Ping(_) | Message::Pong(_)) {
            return msg;
        }
    }
}

async fn reply(ws: &mut Ws) -> Reply {
    let Message::Text(text) = next_message(ws).await else {
        panic!("a reply starts with a text message");
    };
    let meta: Value = serde_json::from_str(&text).unwrap();
    if meta.get("status").is_some() {
        return Reply { meta, body: None };
    }
    let Message::Binary(body) = next_message(ws).await else {
        panic!("an answer's text message is followed by a binary one: {meta}");
    };
    assert_eq!(meta["bytes"], body.len(), "{meta}");
    Reply {
        meta,
        body: Some(body),
    }
}

/// Replies until the one for `last` (inclusive).
async fn replies_until(ws: &mut Ws, last: u64) -> Vec<Reply> {
    let mut out = Vec::new();
    loop {
        let r = reply(ws).await;
        let done = r.frame() == last;
        out.push(r);
        if done {
            return out;
        }
    }
}

async fn send(ws: &mut Ws, bytes: Vec<u8>) {
    ws.send(Message::Binary(Bytes::from(bytes))).await.unwrap();
}

async fn metrics_text(s: &Server) -> String {
    let res = s.client.get(s.url("/metrics")).send().await.unwrap();
    res.text().await.unwrap()
}

fn decoded_size(bytes: &[u8]) -> (u32, u32) {
    let img = image::load_from_memory(bytes).expect("the answer decodes");
    (img.width(), img.height())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn depth_answers_carry_the_depth_headers_and_timings() {
    let s = Server::start(&[]).await;
    let mut ws = connect(&ws_url(&s, "?refine=none")).await;
    send(&mut ws, png(&scene(96, 64))).await;
    let r = reply(&mut ws).await;
    let m = &r.meta;
    assert_eq!(m["frame"], 0, "{m}");
    assert_eq!(m["dropped"], 0, "{m}");
    assert_eq!(m["mode"], "depth", "{m}");
    assert_eq!(m["content_type"], "image/png", "{m}");
    let h = &m["headers"];
    assert_eq!(h["x-model"], "prior", "{m}");
    assert_eq!(h["x-depth-convention"], "inverse-relative", "{m}");
    assert_eq!(h["x-depth-scale"], "1", "{m}");
    assert_eq!(h["x-depth-width"], "96", "{m}");
    assert_eq!(h["x-depth-height"], "64", "{m}");
    let (min, max): (f32, f32) = (
        h["x-depth-min"].as_str().unwrap().parse().unwrap(),
        h["x-depth-max"].as_str().unwrap().parse().unwrap(),
    );
    assert!(0.0 <= min && min < max && max <= 1.0, "{m}");
    assert!(
        h["server-timing"]
            .as_str()
            .is_some_and(|t| t.starts_with("decode;dur=")),
        "{m}"
    );
    for stage in [
        "decode",
        "enhance",
        "preprocess",
        "queue",
        "infer",
        "postprocess",
        "encode",
    ] {
        assert!(m["timings"][stage].as_f64().is_some(), "{stage}: {m}");
    }
    assert!(m["timings"]["infer"].as_f64().unwrap() > 0.0, "{m}");

    // The binary is what POST /depth answers for the same image and query.
    let body = r.body.unwrap();
    let http = s.post_png("/depth?refine=none", png(&scene(96, 64))).await;
    assert_eq!(http.status(), 200);
    assert_eq!(http.bytes().await.unwrap(), body);
    let img = image::load_from_memory(&body).unwrap();
    assert_eq!(img.color(), image::ColorType::L16);
    ws.close(None).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn enhance_mode_answers_in_order_with_the_enhance_headers() {
    let s = Server::start(&[]).await;
    let mut ws = connect(&ws_url(&s, "?mode=enhance&method=ghe&format=jpeg")).await;
    for i in 0..4u64 {
        // One at a time, waiting for each answer: nothing may be dropped.
        send(&mut ws, jpeg(&scene(80 + 8 * i as u32, 60))).await;
        let r = reply(&mut ws).await;
        assert_eq!(r.frame(), i);
        assert_eq!(r.meta["dropped"], 0);
        assert_eq!(r.meta["mode"], "enhance");
        assert_eq!(r.meta["content_type"], "image/jpeg");
        assert_eq!(r.meta["headers"]["x-enhance-method"], "ghe");
        assert_eq!(decoded_size(&r.body.unwrap()), (80 + 8 * i as u32, 60));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_burst_at_one_worker_keeps_only_the_latest_frame_and_answers_the_last() {
    let s = Server::start(&["--workers", "1"]).await;
    let mut ws = connect(&ws_url(&s, "?mode=enhance&method=fusion")).await;
    // Frame 0 keeps the only worker busy (3000×2000) while eleven small frames arrive.
    let small = png(&scene(64, 48));
    send(&mut ws, slow_frame()).await;
    for _ in 1..12 {
        send(&mut ws, small.clone()).await;
    }
    let replies = replies_until(&mut ws, 11).await;
    let frames: Vec<u64> = replies.iter().map(Reply::frame).collect();
    assert_eq!(frames, [0, 11], "frame 0 was in work, 11 replaced 1..=10");
    assert_eq!(replies[0].meta["dropped"], 0);
    assert_eq!(
        replies[1].meta["dropped"], 10,
        "dropped since the previous reply"
    );
    let dropped: u64 = replies
        .iter()
        .map(|r| r.meta["dropped"].as_u64().unwrap())
        .sum();
    assert_eq!(
        replies.len() as u64 + dropped,
        12,
        "answered + dropped = sent"
    );
    assert!(replies.iter().all(|r| !r.is_problem()));
    assert_eq!(
        decoded_size(replies[1].body.as_ref().unwrap()),
        (64, 48),
        "the last frame's own answer"
    );

    // The stream goes on: a frame sent now is answered on its own.
    send(&mut ws, small.clone()).await;
    let r = reply(&mut ws).await;
    assert_eq!((r.frame(), r.meta["dropped"].as_u64()), (12, Some(0)));

    let metrics = metrics_text(&s).await;
    let value = |name: &str| -> f64 {
        metrics
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{name} in /metrics:\n{metrics}"))
    };
    assert_eq!(value("aquadepth_stream_frames_received_total"), 13.0);
    assert_eq!(value("aquadepth_stream_frames_answered_total"), 3.0);
    assert_eq!(value("aquadepth_stream_frames_dropped_total"), 10.0);
    assert_eq!(value("aquadepth_streams_open"), 1.0);
    ws.close(None).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_bad_frame_mid_stream_gets_a_problem_and_the_stream_goes_on() {
    let s = Server::start(&["--max-pixels", "20000"]).await;
    let mut ws = connect(&ws_url(&s, "?format=npy")).await;
    send(&mut ws, png(&scene(64, 48))).await;
    assert_eq!(reply(&mut ws).await.frame(), 0);

    let checks: [(Message, u16, &str); 3] = [
        (
            Message::Binary(Bytes::from_static(b"not an image at all")),
            415,
            "unsupported-media",
        ),
        (
            Message::Binary(Bytes::from(png(&scene(200, 200)))),
            422,
            "unprocessable",
        ),
        (Message::Text("hello".into()), 415, "unsupported-media"),
    ];
    for (frame, (msg, status, code)) in (1u64..).zip(checks) {
        ws.send(msg).await.unwrap();
        let r = reply(&mut ws).await;
        let m = &r.meta;
        assert!(r.is_problem(), "{m}");
        assert_eq!(m["frame"], frame, "{m}");
        assert_eq!(m["status"], status, "{m}");
        assert_eq!(m["code"], code, "{m}");
        assert_eq!(m["type"], "about:blank", "{m}");
        assert!(m["title"].as_str().is_some_and(|t| !t.is_empty()), "{m}");
        assert!(m["detail"].as_str().is_some_and(|t| !t.is_empty()), "{m}");
    }
    send(&mut ws, png(&scene(64, 48))).await;
    let r = reply(&mut ws).await;
    assert_eq!(r.frame(), 4);
    let (h, w, values) = http_support::parse_npy_f32(r.body.as_ref().unwrap());
    assert_eq!((w, h), (64, 48));
    assert!(values.iter().all(|v| v.is_finite()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn frames_over_the_body_limit_are_refused_and_far_over_it_close_the_stream() {
    let s = Server::start(&["--max-body-bytes", "100000"]).await;
    let mut ws = connect(&ws_url(&s, "")).await;
    send(&mut ws, vec![0u8; 150_000]).await;
    let r = reply(&mut ws).await;
    assert_eq!((r.frame(), r.meta["status"].as_u64()), (0, Some(413)));
    assert!(
        r.meta["detail"].as_str().unwrap().contains("100000"),
        "{}",
        r.meta
    );
    send(&mut ws, png(&scene(32, 32))).await;
    assert_eq!(reply(&mut ws).await.frame(), 1);

    // Over twice the limit the server will not buffer the message: it closes (1009).
    let _ = ws
        .send(Message::Binary(Bytes::from(vec![0u8; 250_000])))
        .await;
    let closed = tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            match ws.next().await {
                Some(Ok(Message::Close(Some(f)))) => return Some(f.code),
                Some(Ok(Message::Close(None))) | None | Some(Err(_)) => return None,
                Some(Ok(_)) => continue,
            }
        }
    })
    .await
    .expect("the server closes the stream");
    if let Some(code) = closed {
        assert_eq!(code, CloseCode::Size);
    }
}

#[tokio::test]
async fn seathru_reuses_its_fit_until_the_scene_changes() {
    let s = Server::start(&[]).await;
    let mut ws = connect(&ws_url(
        &s,
        "?mode=enhance&method=seathru&range_min=1&range_max=7",
    ))
    .await;
    let frame = png(&scene(80, 60));
    let mut refits = Vec::new();
    for i in 0..3u64 {
        send(&mut ws, frame.clone()).await;
        let r = reply(&mut ws).await;
        assert_eq!(r.frame(), i);
        assert_eq!(r.meta["headers"]["x-enhance-method"], "seathru");
        assert_eq!(r.meta["headers"]["x-restore-source"], "relative");
        let fit: Value =
            serde_json::from_str(r.meta["headers"]["x-restore-fit"].as_str().unwrap()).unwrap();
        refits.push(fit["refitted"].as_bool().unwrap());
        assert_eq!(decoded_size(&r.body.unwrap()), (80, 60));
    }
    assert_eq!(refits, [true, false, false], "fit once, then apply");
    // A darker scene refits at once.
    let dark = image::RgbImage::from_fn(80, 60, |x, y| {
        image::Rgb(scene(80, 60).get_pixel(x, y).0.map(|v| v / 3))
    });
    send(&mut ws, png(&dark)).await;
    let r = reply(&mut ws).await;
    let fit: Value =
        serde_json::from_str(r.meta["headers"]["x-restore-fit"].as_str().unwrap()).unwrap();
    assert_eq!(fit["refitted"], true);
    // Without a range the handshake is refused, naming what to send.
    let (status, body) = refused(ws_url(&s, "?mode=enhance&method=seathru")).await;
    assert_eq!(status, 422, "{body}");
    assert!(
        body["detail"].as_str().unwrap().contains("range_min"),
        "{body}"
    );
    let (status, _) = refused(ws_url(&s, "?mode=depth&range_min=1&range_max=5")).await;
    assert_eq!(status, 400);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn bad_parameters_refuse_the_handshake_with_a_problem() {
    let s = Server::start(&[]).await;
    for (query, needle) in [
        ("?format=gif", "unknown format"),
        ("?mode=video", "unknown mode"),
        (
            "?mode=depth&method=ghe",
            "'method' is a parameter of mode=enhance",
        ),
        (
            "?mode=enhance&model=prior",
            "'model' is a parameter of mode=depth",
        ),
        ("?enhance=sharpen", "sharpen"),
        ("?colour=red", "colour"),
        // No frame carries a mask part.
        ("?refine=mask", "refine=mask is not available on /stream"),
    ] {
        let (status, body) = refused(ws_url(&s, query)).await;
        assert_eq!(status, 400, "{query}: {body}");
        assert_eq!(body["status"], 400, "{query}: {body}");
        assert!(
            body["detail"].as_str().unwrap().contains(needle),
            "{query}: {body}"
        );
    }
    let (status, body) = refused(ws_url(&s, "?model=nope")).await;
    assert_eq!(status, 404, "unknown model: {body}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn keys_are_checked_at_the_handshake_by_header_and_by_query() {
    let s = Server::start_with_keys("s3cret-key\n", &[]).await;

    let (status, body) = refused(ws_url(&s, "")).await;
    assert_eq!(status, 401, "{body}");
    let (status, _) = refused(ws_url(&s, "?access_token=wrong")).await;
    assert_eq!(status, 401);
    let mut req = ws_url(&s, "").into_client_request().unwrap();
    req.headers_mut()
        .insert("authorization", "Bearer wrong".parse().unwrap());
    assert_eq!(refused(req).await.0, 401);

    let mut req = ws_url(&s, "?mode=enhance").into_client_request().unwrap();
    req.headers_mut()
        .insert("authorization", "Bearer s3cret-key".parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::connect_async(req).await.unwrap();
    send(&mut ws, png(&scene(32, 24))).await;
    assert_eq!(reply(&mut ws).await.frame(), 0);

    let mut ws = connect(&ws_url(&s, "?mode=enhance&access_token=s3cret-key")).await;
    send(&mut ws, png(&scene(32, 24))).await;
    assert_eq!(reply(&mut ws).await.frame(), 0);

    // The query token is for the WebSocket only: a POST must send the header.
    let res = s
        .post_png("/enhance?access_token=s3cret-key", png(&scene(32, 24)))
        .await;
    http_support::problem(res, 401).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn shutdown_answers_the_frame_in_work_then_closes_the_stream() {
    let s = Server::start(&["--workers", "1", "--shutdown-grace-s", "60"]).await;
    let mut ws = connect(&ws_url(&s, "?mode=enhance")).await;
    send(&mut ws, slow_frame()).await;
    // Once the server has received the frame it is in work (the only worker is free): drain.
    let base = s.base.clone();
    let client = s.client.clone();
    let start = std::time::Instant::now();
    while !metrics_text(&s)
        .await
        .contains("aquadepth_stream_frames_received_total 1")
    {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the frame never arrived"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(s.state.open_streams(), 1);
    let stop = tokio::spawn(s.stop());

    let r = reply(&mut ws).await;
    assert_eq!(r.frame(), 0);
    assert_eq!(decoded_size(r.body.as_ref().unwrap()), (3000, 2000));
    match next_message(&mut ws).await {
        Message::Close(Some(f)) => assert_eq!(f.code, CloseCode::Away),
        other => panic!("expected a close frame, got {other:?}"),
    }
    tokio::time::timeout(Duration::from_secs(30), stop)
        .await
        .expect("the server returns once the stream closed")
        .unwrap();
    assert!(client.get(format!("{base}/healthz")).send().await.is_err());
}
