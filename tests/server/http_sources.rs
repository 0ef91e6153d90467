//! Live camera sources (`serve --source`), on loopback only: ffmpeg sends an H.264 MPEG-TS
//! test pattern to a UDP port on 127.0.0.1, the service's own ffmpeg pulls it; `/sources`
//! states, two viewers over `/sources/{name}/watch`, a sender that stops and comes back, a
//! bad URL and a missing ffmpeg, auth, metrics, and every ffmpeg gone after shutdown or a kill.
//! Needs Debian's ffmpeg (scripts/test.sh installs it).

use crate::http_support::Server;

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A loopback UDP port nobody uses now.
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// An ffmpeg sending a 10 fps 160×120 H.264 test pattern as MPEG-TS to `port`; killed on drop.
pub struct Sender(Child);

impl Sender {
    pub fn start(port: u16) -> Sender {
        Sender::spawn("mpegts", &format!("udp://127.0.0.1:{port}?pkt_size=1316"))
    }

    /// RTP/H.264 as BlueOS sends it (payload type 96, no SDP handed over).
    pub fn start_rtp(port: u16) -> Sender {
        Sender::start_rtp_with(port, 96)
    }

    /// RTP/H.264 with another dynamic payload type.
    pub fn start_rtp_with(port: u16, payload_type: u8) -> Sender {
        let url = format!("rtp://127.0.0.1:{port}");
        Sender::spawn_with(&["-payload_type", &payload_type.to_string()], "rtp", &url)
    }

    /// 640×480 lossless H.264 MPEG-TS at 10 fps: frames larger than the probe's 32 KiB, as a
    /// camera's are.
    pub fn start_large(port: u16) -> Sender {
        let url = format!("udp://127.0.0.1:{port}?pkt_size=1316");
        Sender::spawn_from(
            "testsrc2=size=640x480:rate=10",
            &["-qp", "0"],
            "mpegts",
            &url,
        )
    }

    fn spawn(format: &str, url: &str) -> Sender {
        Sender::spawn_with(&[], format, url)
    }

    fn spawn_with(muxer_options: &[&str], format: &str, url: &str) -> Sender {
        Sender::spawn_from("testsrc=size=160x120:rate=10", muxer_options, format, url)
    }

    fn spawn_from(pattern: &str, options: &[&str], format: &str, url: &str) -> Sender {
        let child = Command::new("ffmpeg")
            .args([
                "-hide_banner",
                "-loglevel",
                "error",
                "-nostdin",
                "-re",
                "-f",
                "lavfi",
                "-i",
                pattern,
                "-c:v",
                "libx264",
                "-pix_fmt",
                "yuv420p",
                "-preset",
                "ultrafast",
                "-tune",
                "zerolatency",
                "-g",
                "10",
            ])
            .args(options)
            .args(["-f", format, url])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .expect("ffmpeg must be installed for the source tests (scripts/test.sh installs it)");
        Sender(child)
    }
}

impl Drop for Sender {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `GET /sources` (no credentials), as JSON.
async fn sources(s: &Server) -> Value {
    let res = s.client.get(s.url("/sources")).send().await.unwrap();
    assert_eq!(res.status(), 200);
    res.json().await.unwrap()
}

async fn source(s: &Server, name: &str) -> Value {
    let res = s
        .client
        .get(s.url(&format!("/sources/{name}")))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    res.json().await.unwrap()
}

/// Poll `/sources/{name}` until `pred` holds (panics with the last status after `limit`).
async fn wait_for(s: &Server, name: &str, limit: Duration, pred: impl Fn(&Value) -> bool) -> Value {
    let t = Instant::now();
    loop {
        let v = source(s, name).await;
        if pred(&v) {
            return v;
        }
        assert!(t.elapsed() < limit, "after {limit:?}: {v:#}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn viewer(s: &Server, path: &str) -> Ws {
    let url = format!("ws://{}{path}", s.addr);
    let (ws, res) = tokio_tungstenite::connect_async(&url)
        .await
        .unwrap_or_else(|e| panic!("handshake to {url}: {e}"));
    assert_eq!(res.status(), 101);
    ws
}

/// The next (metadata, image) pair a viewer gets.
async fn next_frame(ws: &mut Ws) -> (Value, bytes::Bytes) {
    let mut meta = None;
    loop {
        let msg = tokio::time::timeout(Duration::from_secs(10), ws.next())
            .await
            .expect("a frame within 10 s")
            .expect("the socket is open")
            .expect("no socket error");
        match msg {
            Message::Text(t) => meta = Some(serde_json::from_str::<Value>(t.as_str()).unwrap()),
            Message::Binary(b) => {
                let m = meta.take().expect("metadata comes before its image");
                assert_eq!(m["bytes"].as_u64(), Some(b.len() as u64), "{m}");
                return (m, b);
            }
            _ => {}
        }
    }
}

fn counter(metrics: &str, name: &str, labels: &[&str]) -> f64 {
    metrics
        .lines()
        .find(|l| l.starts_with(name) && labels.iter().all(|x| l.contains(x)))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{name} {labels:?} in /metrics:\n{metrics}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_udp_feed_goes_live_and_every_viewer_gets_increasing_frames() {
    let (p1, p2) = (free_udp_port(), free_udp_port());
    let enh = format!("cam=udp://127.0.0.1:{p1},mode=enhance,method=whitebalance");
    let dep = format!("deep=udp://127.0.0.1:{p2},mode=depth,method=none");
    let s = Server::start(&["--source", &enh, "--source", &dep, "--source-stall-s", "1"]).await;
    let list = sources(&s).await;
    let names: Vec<_> = list["sources"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["name"].clone())
        .collect();
    assert_eq!(names, ["cam", "deep"]);
    let _senders = (Sender::start(p1), Sender::start(p2));
    let live = wait_for(&s, "cam", Duration::from_secs(10), |v| v["state"] == "live").await;
    assert_eq!(
        (live["width"].as_u64(), live["height"].as_u64()),
        (Some(160), Some(120))
    );
    assert_eq!(live["mode"], "enhance");
    assert_eq!(live["method"], "whitebalance");

    // Two viewers, one PNG and one JPEG, both get frames with rising numbers.
    let mut a = viewer(&s, "/sources/cam/watch?format=png").await;
    let mut b = viewer(&s, "/sources/cam/watch").await;
    for (ws, content_type) in [(&mut a, "image/png"), (&mut b, "image/jpeg")] {
        let mut last = None;
        for _ in 0..4 {
            let (m, img) = next_frame(ws).await;
            assert_eq!(m["source"], "cam");
            assert_eq!(m["mode"], "enhance");
            assert_eq!(m["content_type"], content_type);
            assert_eq!(
                (m["width"].as_u64(), m["height"].as_u64()),
                (Some(160), Some(120))
            );
            let latency = m["latency_ms"].as_f64().unwrap();
            assert!((0.0..5000.0).contains(&latency), "{m}");
            assert!(m["dropped"].is_u64() && m["skipped"].is_u64(), "{m}");
            let frame = m["frame"].as_u64().unwrap();
            assert!(last.is_none_or(|l| frame > l), "{last:?} then {frame}");
            last = Some(frame);
            let decoded = image::load_from_memory(&img).unwrap();
            assert_eq!((decoded.width(), decoded.height()), (160, 120));
        }
    }
    let status = source(&s, "cam").await;
    assert_eq!(status["viewers"], 2);
    assert!(status["fps_in"].as_f64().unwrap() > 3.0, "{status}");
    assert!(
        status["frames_processed"].as_u64().unwrap() >= 4,
        "{status}"
    );

    // The depth source: a colour map of the frame's size (JPEG by default).
    wait_for(&s, "deep", Duration::from_secs(10), |v| {
        v["state"] == "live"
    })
    .await;
    let mut d = viewer(&s, "/sources/deep/watch").await;
    let (m, img) = next_frame(&mut d).await;
    assert_eq!(m["mode"], "depth");
    let map = image::load_from_memory(&img).unwrap().to_rgb8();
    assert_eq!(map.dimensions(), (160, 120));
    // inferno runs from near-black to pale yellow: a map over a whole range has both ends
    let lum: Vec<u32> = map
        .pixels()
        .map(|p| p.0.iter().map(|&c| u32::from(c)).sum())
        .collect();
    assert!(lum.iter().max().unwrap() - lum.iter().min().unwrap() > 300);

    // The rest of the API answers meanwhile.
    let png = crate::http_support::png(&crate::http_support::scene(64, 48));
    assert_eq!(
        s.post_png("/enhance?method=whitebalance", png)
            .await
            .status(),
        200
    );

    let metrics = s.get_text("/metrics").await;
    let decoded = counter(
        &metrics,
        "aquadepth_source_frames_total",
        &["source=\"cam\"", "outcome=\"decoded\""],
    );
    let processed = counter(
        &metrics,
        "aquadepth_source_frames_total",
        &["source=\"cam\"", "outcome=\"processed\""],
    );
    assert!(
        decoded >= processed && processed >= 4.0,
        "{decoded} {processed}"
    );
    assert_eq!(
        counter(&metrics, "aquadepth_source_live", &["source=\"cam\""]),
        1.0
    );
    assert_eq!(
        counter(&metrics, "aquadepth_source_viewers", &["source=\"cam\""]),
        2.0
    );
    drop((a, b, d));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_rtp_h264_feed_goes_live_without_an_sdp_file() {
    let port = free_udp_port();
    let spec = format!("rov=rtp://127.0.0.1:{port},mode=enhance,method=none");
    let s = Server::start(&["--source", &spec]).await;
    let _sender = Sender::start_rtp(port);
    let live = wait_for(&s, "rov", Duration::from_secs(10), |v| v["state"] == "live").await;
    assert_eq!(
        (live["width"].as_u64(), live["height"].as_u64()),
        (Some(160), Some(120))
    );
    let mut w = viewer(&s, "/sources/rov/watch?format=png").await;
    let (m, _) = next_frame(&mut w).await;
    assert_eq!(m["source"], "rov");
    drop(w);
    s.stop().await;
}

/// What a port carries is read from its first datagram: RTP sent to a `udp://` source (what a
/// BlueOS user who calls the stream "UDP" configures) and an RTP payload type other than 96
/// both go live; ffmpeg alone waits forever on either.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rtp_on_a_udp_source_and_any_payload_type_go_live() {
    let (p1, p2) = (free_udp_port(), free_udp_port());
    let s = Server::start(&[
        "--source",
        &format!("u=udp://0.0.0.0:{p1},mode=enhance,method=none"),
        "--source",
        &format!("r=rtp://127.0.0.1:{p2},mode=enhance,method=none"),
    ])
    .await;
    let _a = Sender::start_rtp(p1);
    let _b = Sender::start_rtp_with(p2, 102);
    for name in ["u", "r"] {
        let live = wait_for(&s, name, Duration::from_secs(10), |v| v["state"] == "live").await;
        assert_eq!(live["width"].as_u64(), Some(160), "{live}");
    }
    s.stop().await;
}

/// A feed joined mid-stream with frames larger than the probe (every start: the sender runs
/// first) keeps the sender's rate. ffmpeg's default constant-rate output guessed a rate from
/// the short probe and duplicated frames by the thousand a second (`-fps_mode passthrough`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_feed_joined_mid_stream_is_decoded_at_its_own_rate() {
    let port = free_udp_port();
    let _sender = Sender::start_large(port);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let spec = format!("cam=udp://127.0.0.1:{port},mode=enhance,method=none");
    let s = Server::start(&["--source", &spec]).await;
    let live = wait_for(&s, "cam", Duration::from_secs(10), |v| v["state"] == "live").await;
    assert_eq!(live["width"].as_u64(), Some(640), "{live}");
    let (t0, n0) = (Instant::now(), live["frames_decoded"].as_u64().unwrap());
    tokio::time::sleep(Duration::from_secs(2)).await;
    let n1 = source(&s, "cam").await["frames_decoded"].as_u64().unwrap();
    let rate = (n1 - n0) as f64 / t0.elapsed().as_secs_f64();
    assert!(
        (4.0..=15.0).contains(&rate),
        "{rate} frames a second from a 10 fps feed"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sender_that_stops_is_recovered_from_when_it_returns() {
    let port = free_udp_port();
    let spec = format!("cam=udp://127.0.0.1:{port},mode=enhance,method=none");
    let s = Server::start(&["--source", &spec, "--source-stall-s", "1"]).await;
    let sender = Sender::start(port);
    wait_for(&s, "cam", Duration::from_secs(10), |v| v["state"] == "live").await;
    let mut w = viewer(&s, "/sources/cam/watch").await;
    let (before, _) = next_frame(&mut w).await;

    drop(sender);
    let quiet = wait_for(&s, "cam", Duration::from_secs(5), |v| {
        v["state"] == "stalled" || v["state"] == "restarting"
    })
    .await;
    assert!(
        quiet["last_error"].as_str().unwrap().contains("no frame"),
        "{quiet}"
    );
    // past twice the stall time ffmpeg is restarted
    wait_for(&s, "cam", Duration::from_secs(8), |v| {
        v["restarts"].as_u64() >= Some(1)
    })
    .await;

    let back = Instant::now();
    let _sender = Sender::start(port);
    let live = wait_for(&s, "cam", Duration::from_secs(15), |v| v["state"] == "live").await;
    assert!(live["restarts"].as_u64().unwrap() >= 1, "{live}");
    // the same viewer goes on getting frames, numbered after the ones before the gap
    let (after, _) = next_frame(&mut w).await;
    assert!(
        after["frame"].as_u64() > before["frame"].as_u64(),
        "{before} {after}"
    );
    assert!(back.elapsed() < Duration::from_secs(15));
    let metrics = s.get_text("/metrics").await;
    assert!(
        counter(
            &metrics,
            "aquadepth_source_restarts_total",
            &["source=\"cam\""]
        ) >= 1.0
    );
    drop(w);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_url_and_a_missing_ffmpeg_are_reported_and_harm_nothing() {
    let s = Server::start(&["--source", "bad=nosuch://nowhere", "--source-stall-s", "1"]).await;
    let v = wait_for(&s, "bad", Duration::from_secs(5), |v| {
        v["last_error"].is_string()
    })
    .await;
    assert!(
        v["last_error"]
            .as_str()
            .unwrap()
            .contains("Protocol not found"),
        "{v}"
    );
    assert!(
        matches!(v["state"].as_str(), Some("restarting" | "connecting")),
        "{v}"
    );
    assert_eq!(v["frames_decoded"], 0);
    s.stop().await;

    let s = Server::start(&[
        "--source",
        "cam=udp://127.0.0.1:9",
        "--ffmpeg",
        "/nonexistent/ffmpeg",
    ])
    .await;
    let v = wait_for(&s, "cam", Duration::from_secs(5), |v| {
        v["state"] == "restarting"
    })
    .await;
    let e = v["last_error"].as_str().unwrap();
    assert!(
        e.contains("ffmpeg is not installed") && e.contains("/nonexistent/ffmpeg"),
        "{e}"
    );
    // the rest of the service is unaffected
    let png = crate::http_support::png(&crate::http_support::scene(64, 48));
    assert_eq!(s.post_png("/depth", png).await.status(), 200);
    let ready = s.client.get(s.url("/readyz")).send().await.unwrap();
    assert_eq!(ready.status(), 200);
    s.stop().await;
}

#[tokio::test]
async fn unknown_sources_bad_formats_and_keys_are_refused() {
    let s = Server::start_with_keys(
        "k3y\n",
        &[
            "--source",
            "cam=udp://127.0.0.1:9",
            "--ffmpeg",
            "/nonexistent/ffmpeg",
        ],
    )
    .await;
    let authed = |path: &str| s.client.get(s.url(path)).bearer_auth("k3y");
    assert_eq!(
        s.client
            .get(s.url("/sources"))
            .send()
            .await
            .unwrap()
            .status(),
        401
    );
    let res = authed("/sources/nope").send().await.unwrap();
    assert_eq!(res.status(), 404);
    assert_eq!(res.headers()["content-type"], "application/problem+json");
    let p: Value = res.json().await.unwrap();
    assert!(
        p["detail"].as_str().unwrap().contains("sources: cam"),
        "{p}"
    );

    let ws = |q: &str| format!("ws://{}/sources/cam/watch{q}", s.addr);
    let status = |r: Result<_, tokio_tungstenite::tungstenite::Error>| match r {
        Ok(_) => 101,
        Err(tokio_tungstenite::tungstenite::Error::Http(res)) => res.status().as_u16(),
        Err(e) => panic!("{e}"),
    };
    assert_eq!(
        status(tokio_tungstenite::connect_async(ws("")).await.map(|_| ())),
        401
    );
    assert_eq!(
        status(
            tokio_tungstenite::connect_async(ws("?access_token=k3y&format=exr"))
                .await
                .map(|_| ())
        ),
        400
    );
    assert_eq!(
        status(
            tokio_tungstenite::connect_async(format!(
                "ws://{}/sources/nope/watch?access_token=k3y",
                s.addr
            ))
            .await
            .map(|_| ())
        ),
        404
    );
    let (ws_ok, _) = tokio_tungstenite::connect_async(ws("?access_token=k3y"))
        .await
        .unwrap();
    drop(ws_ok);

    // a server without sources lists none
    let none = Server::start(&[]).await;
    assert_eq!(sources(&none).await["sources"], serde_json::json!([]));
    none.stop().await;
    s.stop().await;
}

/// The ffmpeg processes whose command line names `needle`.
fn ffmpegs_naming(needle: &str) -> usize {
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| std::fs::read(e.ok()?.path().join("cmdline")).ok())
        .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
        .filter(|c| c.contains("ffmpeg") && c.contains(needle) && c.contains("image2pipe"))
        .count()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_ends_every_ffmpeg_and_closes_viewers() {
    let port = free_udp_port();
    let spec = format!("cam=udp://127.0.0.1:{port},mode=enhance,method=none");
    let s = Server::start(&["--source", &spec, "--source-stall-s", "1"]).await;
    let _sender = Sender::start(port);
    wait_for(&s, "cam", Duration::from_secs(10), |v| v["state"] == "live").await;
    assert_eq!(ffmpegs_naming(&format!("127.0.0.1:{port}")), 1);
    let mut w = viewer(&s, "/sources/cam/watch").await;
    next_frame(&mut w).await;
    let t = Instant::now();
    let stopping = tokio::spawn(s.stop());
    // the viewer is told the server is going away
    let close = loop {
        match tokio::time::timeout(Duration::from_secs(5), w.next())
            .await
            .expect("closed within 5 s")
        {
            Some(Ok(Message::Close(c))) => break c,
            Some(Ok(_)) => continue,
            other => panic!("{other:?}"),
        }
    };
    assert_eq!(close.map(|c| u16::from(c.code)), Some(1001));
    drop(w);
    stopping.await.unwrap();
    assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
    assert_eq!(ffmpegs_naming(&format!("127.0.0.1:{port}")), 0);
}

/// A service killed outright (SIGKILL: no shutdown runs) takes its ffmpeg with it, even one
/// waiting on a silent UDP port that would otherwise hold the port against the next start.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_service_leaves_no_ffmpeg_behind() {
    let port = free_udp_port();
    let spec = format!("cam=udp://127.0.0.1:{port},mode=enhance,method=none");
    let mut child = Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args(["serve", "--addr", "127.0.0.1:0", "--source", &spec])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if let Some(addr) = line.strip_prefix("listening on ") {
                let _ = tx.send(addr.trim().to_owned());
            }
        }
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the server prints `listening on ADDR`");
    let url = format!("http://{addr}/sources/cam");
    let client = reqwest::Client::builder().no_proxy().build().unwrap();
    let sender = Sender::start(port);
    let start = Instant::now();
    loop {
        let state = match client.get(&url).send().await {
            Ok(r) => r.json::<Value>().await.unwrap()["state"].clone(),
            Err(_) => Value::Null,
        };
        if state == "live" {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "never live: {state}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let needle = format!("127.0.0.1:{port}");
    assert_eq!(ffmpegs_naming(&needle), 1);
    // The feed goes silent, so ffmpeg blocks on the socket and never meets a broken pipe.
    drop(sender);
    child.kill().unwrap();
    child.wait().unwrap();
    let start = Instant::now();
    while ffmpegs_naming(&needle) > 0 {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "ffmpeg outlived the killed service"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// `client stream --input URL`: a live UDP feed decoded on the client machine, sent over
/// `/stream`; every answered frame written in sending order, the summary counts them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_stream_sends_a_live_feed() {
    let s = Server::start(&[]).await;
    let port = free_udp_port();
    let _sender = Sender::start(port);
    let dir = tempfile::tempdir().unwrap();
    let out = tokio::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args(["client", "stream", "--server", &s.base, "--mode", "enhance"])
        .args([
            "--method",
            "whitebalance",
            "--frames",
            "6",
            "--sidecar",
            "--timeout",
            "20",
        ])
        .arg("--input")
        .arg(format!("udp://127.0.0.1:{port}"))
        .arg("-o")
        .arg(dir.path())
        .output();
    let out = tokio::time::timeout(Duration::from_secs(30), out)
        .await
        .unwrap()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let sum: Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(sum["sent"], 6, "{sum}");
    let answered = sum["answered"].as_u64().unwrap();
    assert!(
        answered >= 1 && answered + sum["failed"].as_u64().unwrap() <= 6,
        "{sum}"
    );
    // the last frame sent is always answered
    let last = dir.path().join("000005.png");
    let img = image::open(&last).unwrap_or_else(|e| panic!("{}: {e}\n{stderr}", last.display()));
    assert_eq!((img.width(), img.height()), (160, 120));
    let meta: Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("000005.png.json")).unwrap())
            .unwrap();
    assert_eq!(meta["frame"], 5);
    assert_eq!(
        meta["headers"]["x-enhance-method"], "whitebalance",
        "{meta}"
    );

    // a feed that cannot be opened is a clear failure, exit 1
    let bad = tokio::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args([
            "client",
            "stream",
            "--server",
            &s.base,
            "--input",
            "nosuch://x",
            "-o",
        ])
        .arg(dir.path())
        .output()
        .await
        .unwrap();
    assert_eq!(bad.status.code(), Some(1));
    let e = String::from_utf8_lossy(&bad.stderr);
    assert!(
        e.contains("no frame from 'nosuch://x'") && e.contains("Protocol not found"),
        "{e}"
    );
    s.stop().await;
}

/// `serve` refuses a bad `--source` before it starts: exit 2 with the reason.
#[test]
fn serve_refuses_bad_sources_with_exit_2() {
    for (args, want) in [
        (vec!["--source", "cam"], "NAME=URL"),
        (
            vec!["--source", "cam=udp://127.0.0.1:9,fps=-1"],
            "(0, 1000]",
        ),
        (
            vec![
                "--source",
                "a=udp://127.0.0.1:9",
                "--source",
                "a=udp://127.0.0.1:10",
            ],
            "two sources are named 'a'",
        ),
        (vec!["--source-stall-s", "0"], "--source-stall-s"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_aquadepth"))
            .args(["serve", "--addr", "127.0.0.1:0"])
            .args(&args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(want), "{args:?}: {stderr}");
    }
}
