//! Slow and stalled clients over real sockets (`http::conn`, `http::deadline`), each bounded
//! in time with short deadlines: stalled uploads that hold the memory budget are answered 408
//! within the body deadline and a normal request then succeeds; a trickled head is answered
//! 408 and closed; an idle keep-alive connection is closed; the connection cap refuses new
//! connections quickly while open ones are served; a slow but steady upload above the minimum
//! rate succeeds; a client that reads nothing of a large answer is dropped at the send deadline;
//! a `/stream` client that answers no ping is dropped. `/metrics` counts each.
//! Unusable limits given to `AppState::new` directly are an error, not a panic.

use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::http_support::{Server, png, scene};

/// Read until the peer closes (or `limit` passes); the bytes and whether it closed.
async fn read_to_close(sock: &mut TcpStream, limit: Duration) -> (String, bool) {
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    let end = Instant::now() + limit;
    loop {
        let left = end.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, sock.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return (String::from_utf8_lossy(&out).into_owned(), true),
            Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
            Err(_) => return (String::from_utf8_lossy(&out).into_owned(), false),
        }
    }
}

async fn metric(s: &Server, name: &str) -> f64 {
    let text = s.get_text("/metrics").await;
    text.lines()
        .filter(|l| l.starts_with(name))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

async fn enhance_ok(s: &Server) -> u16 {
    s.post_png("/enhance?method=none", png(&scene(32, 24)))
        .await
        .status()
        .as_u16()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn stalled_uploads_release_the_budget_within_the_body_deadline() {
    // Eight stalled 1 MiB uploads fill an 8 MiB budget, as eight 64 MiB ones fill 512 MiB.
    let s = Server::start(&[
        "--max-body-bytes",
        "1048576",
        "--max-queued-bytes",
        "8388608",
        "--body-timeout-s",
        "1",
    ])
    .await;
    let mut stalled = Vec::new();
    for _ in 0..8 {
        let mut sock = TcpStream::connect(s.addr).await.unwrap();
        sock.write_all(
            b"POST /enhance HTTP/1.1\r\nhost: x\r\ncontent-type: image/png\r\ncontent-length: 1048576\r\n\r\n\x89",
        )
        .await
        .unwrap();
        stalled.push(sock);
    }
    // The budget is held: a normal request is refused while the uploads stall.
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(enhance_ok(&s).await, 503);
    let began = Instant::now();
    // A byte every 200 ms keeps each upload moving, far below the minimum rate.
    let mut tasks = Vec::new();
    for sock in stalled {
        let (mut rd, mut wr) = sock.into_split();
        let writer = tokio::spawn(async move {
            for _ in 0..25 {
                tokio::time::sleep(Duration::from_millis(200)).await;
                if wr.write_all(b"P").await.is_err() {
                    break;
                }
            }
        });
        tasks.push(tokio::spawn(async move {
            let mut out = Vec::new();
            let mut buf = [0u8; 4096];
            let closed = loop {
                match tokio::time::timeout(Duration::from_secs(5), rd.read(&mut buf)).await {
                    Ok(Ok(0)) | Ok(Err(_)) => break true,
                    Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
                    Err(_) => break false,
                }
            };
            writer.abort();
            (String::from_utf8_lossy(&out).into_owned(), closed)
        }));
    }
    let mut answers = Vec::new();
    for t in tasks {
        answers.push(t.await.unwrap());
    }
    for (text, closed) in &answers {
        assert!(text.starts_with("HTTP/1.1 408"), "{text}");
        assert!(text.contains("body-timeout"), "{text}");
        assert!(closed, "the stalled connection is closed after its 408");
    }
    assert!(
        began.elapsed() < Duration::from_secs(4),
        "answered after {:?}",
        began.elapsed()
    );
    assert_eq!(s.state.budget().held(), 0);
    assert_eq!(enhance_ok(&s).await, 200);
    assert_eq!(
        metric(&s, "aquadepth_connection_timeouts_total{kind=\"body\"}").await,
        8.0
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_trickled_head_is_answered_408_and_closed_and_an_idle_connection_closes() {
    let s = Server::start(&["--header-timeout-s", "1", "--idle-timeout-s", "1"]).await;
    let mut sock = TcpStream::connect(s.addr).await.unwrap();
    sock.write_all(b"POST /enhance HTTP/1.1\r\nhost: x\r\n")
        .await
        .unwrap();
    let began = Instant::now();
    let writer = {
        let (mut rd, mut wr) = sock.into_split();
        let w = tokio::spawn(async move {
            for i in 0..40 {
                if wr
                    .write_all(format!("x-line-{i}: 1\r\n").as_bytes())
                    .await
                    .is_err()
                {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        });
        let mut out = Vec::new();
        let mut buf = [0u8; 1024];
        loop {
            match tokio::time::timeout(Duration::from_secs(5), rd.read(&mut buf)).await {
                Ok(Ok(0)) | Ok(Err(_)) => break,
                Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
                Err(_) => panic!("the trickled head was not closed"),
            }
        }
        w.abort();
        String::from_utf8_lossy(&out).into_owned()
    };
    assert!(writer.starts_with("HTTP/1.1 408"), "{writer}");
    assert!(writer.contains("header-timeout"), "{writer}");
    assert!(
        began.elapsed() < Duration::from_secs(3),
        "{:?}",
        began.elapsed()
    );

    // A kept-alive connection is served, then closed once idle for the idle timeout.
    let mut sock = TcpStream::connect(s.addr).await.unwrap();
    sock.write_all(b"GET /healthz HTTP/1.1\r\nhost: x\r\n\r\n")
        .await
        .unwrap();
    let began = Instant::now();
    let (text, closed) = read_to_close(&mut sock, Duration::from_secs(5)).await;
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(closed, "the idle connection stayed open");
    let idle = began.elapsed();
    assert!(
        idle >= Duration::from_millis(800) && idle < Duration::from_secs(3),
        "{idle:?}"
    );
    assert!(metric(&s, "aquadepth_connection_timeouts_total{kind=\"header\"}").await >= 1.0);
    assert!(metric(&s, "aquadepth_connection_timeouts_total{kind=\"idle\"}").await >= 1.0);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_connection_cap_refuses_quickly_and_serves_the_open_ones() {
    let s = Server::start(&["--max-connections", "4"]).await;
    // One keep-alive client and three idle sockets take the four slots.
    let mut kept = TcpStream::connect(s.addr).await.unwrap();
    let mut idle = Vec::new();
    for _ in 0..3 {
        idle.push(TcpStream::connect(s.addr).await.unwrap());
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    // The fifth is answered 503 and closed at once, its request read and dropped first so
    // that the answer is not lost to a reset.
    let mut fifth = TcpStream::connect(s.addr).await.unwrap();
    fifth
        .write_all(b"POST /enhance HTTP/1.1\r\nhost: x\r\ncontent-length: 5000\r\n\r\n")
        .await
        .unwrap();
    fifth.write_all(&[7u8; 5000]).await.unwrap();
    let began = Instant::now();
    let (text, closed) = read_to_close(&mut fifth, Duration::from_secs(3)).await;
    assert!(text.starts_with("HTTP/1.1 503"), "{text}");
    assert!(
        text.to_ascii_lowercase().contains("retry-after: 1"),
        "{text}"
    );
    assert!(closed);
    assert!(began.elapsed() < Duration::from_secs(1));
    // The open connection keeps being served.
    kept.write_all(b"GET /healthz HTTP/1.1\r\nhost: x\r\n\r\n")
        .await
        .unwrap();
    let mut buf = [0u8; 1024];
    let n = tokio::time::timeout(Duration::from_secs(3), kept.read(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert!(buf[..n].starts_with(b"HTTP/1.1 200"));
    // Slots free as connections close: normal traffic gets through again.
    drop(idle);
    drop(kept);
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(enhance_ok(&s).await, 200);
    assert!(metric(&s, "aquadepth_connections_refused_total").await >= 1.0);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_slow_but_steady_upload_above_the_minimum_rate_succeeds() {
    // 1 s allowance, 16 KiB/s minimum; the upload runs at about 40 KiB/s for ~2.5 s, past
    // the allowance but always ahead of the rate rule.
    let s = Server::start(&["--body-timeout-s", "1", "--body-min-rate", "16384"]).await;
    let body = {
        // Noise so the PNG does not compress to nothing.
        let mut img = scene(320, 240);
        for (i, p) in img.pixels_mut().enumerate() {
            p.0[0] = p.0[0].wrapping_add((i * 7919 % 13) as u8);
        }
        png(&img)
    };
    assert!(body.len() > 60_000, "{}", body.len());
    let mut sock = TcpStream::connect(s.addr).await.unwrap();
    let head = format!(
        "POST /enhance?method=none HTTP/1.1\r\nhost: x\r\ncontent-type: image/png\r\ncontent-length: {}\r\n\r\n",
        body.len()
    );
    sock.write_all(head.as_bytes()).await.unwrap();
    let began = Instant::now();
    for chunk in body.chunks(4096) {
        sock.write_all(chunk).await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(began.elapsed() > Duration::from_secs(1));
    let mut buf = [0u8; 256];
    let n = tokio::time::timeout(Duration::from_secs(5), sock.read(&mut buf))
        .await
        .unwrap()
        .unwrap();
    let text = String::from_utf8_lossy(&buf[..n]);
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_stream_client_that_answers_no_ping_is_dropped() {
    let s = Server::start(&["--idle-timeout-s", "1"]).await;
    let mut sock = TcpStream::connect(s.addr).await.unwrap();
    sock.write_all(
        b"GET /stream HTTP/1.1\r\nhost: x\r\nconnection: upgrade\r\nupgrade: websocket\r\n\
          sec-websocket-version: 13\r\nsec-websocket-key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n",
    )
    .await
    .unwrap();
    // The handshake, then pings this client never answers, then the server's close.
    let began = Instant::now();
    let (text, closed) = read_to_close(&mut sock, Duration::from_secs(6)).await;
    assert!(text.starts_with("HTTP/1.1 101"), "{text}");
    assert!(closed, "the silent stream client was kept");
    let after = began.elapsed();
    assert!(
        after >= Duration::from_millis(900) && after < Duration::from_secs(4),
        "{after:?}"
    );
    assert!(
        text.contains("no pong"),
        "the close frame says why: {text:?}"
    );
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(
        metric(&s, "aquadepth_connection_timeouts_total{kind=\"stream\"}").await,
        1.0
    );
    s.stop().await;
}

/// An embedder building the state itself (not through `serve`, which checks the flags first)
/// gets an error naming the bad limit, not a panic.
#[test]
fn unusable_connection_limits_are_an_error_for_embedders() {
    use aquadepth::ErrorKind;
    for (flags, want) in [
        (["--header-timeout-s", "0"], "--header-timeout-s"),
        (["--send-timeout-s", "NaN"], "--send-timeout-s"),
        (["--max-connections", "0"], "--max-connections"),
    ] {
        let cfg = crate::http_support::config(&flags);
        let metrics = aquadepth::http::metrics::install();
        let err = aquadepth::http::AppState::new(cfg, None, metrics)
            .err()
            .expect("refused");
        assert_eq!(err.kind, ErrorKind::BadParameter, "{flags:?}");
        assert!(err.to_string().contains(want), "{flags:?}: {err}");
    }
    let ok = aquadepth::http::AppState::new(
        crate::http_support::config(&["--header-timeout-s", "0.5"]),
        None,
        aquadepth::http::metrics::install(),
    );
    assert!(ok.is_ok());
}

/// A client that sends a request and then reads nothing of a large answer: once the socket
/// has taken no byte for the send deadline the connection is dropped (not held for ever),
/// `/metrics` counts it, and the next client is served.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_reads_nothing_is_dropped_at_the_send_deadline() {
    let s = Server::start(&["--send-timeout-s", "1", "--idle-timeout-s", "60"]).await;
    // Noise does not compress: a 2048×2048 frame is a 12 MB PNG out, more than the socket
    // buffers of both ends hold.
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let noise = image::RgbImage::from_fn(2048, 2048, |_, _| {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        image::Rgb([rng as u8, (rng >> 8) as u8, (rng >> 16) as u8])
    });
    let body = png(&noise);
    let before = metric(&s, "aquadepth_connection_timeouts_total{kind=\"send\"}").await;

    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(4096).unwrap();
    let mut sock = socket.connect(s.addr).await.unwrap();
    let head = format!(
        "POST /enhance?method=none&format=png HTTP/1.1\r\nhost: x\r\ncontent-type: image/png\r\ncontent-length: {}\r\n\r\n",
        body.len()
    );
    sock.write_all(head.as_bytes()).await.unwrap();
    sock.write_all(&body).await.unwrap();

    // Read nothing until the server has given up on the connection.
    let began = Instant::now();
    while metric(&s, "aquadepth_connection_timeouts_total{kind=\"send\"}").await <= before {
        assert!(
            began.elapsed() < Duration::from_secs(30),
            "the send deadline never fired"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // What the socket still holds arrives, then the end: never the whole answer.
    let mut got = Vec::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        match tokio::time::timeout(Duration::from_secs(10), sock.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => break,
            Ok(Ok(n)) => got.extend_from_slice(&buf[..n]),
            Err(_) => panic!("the connection stayed open"),
        }
    }
    assert!(
        got.starts_with(b"HTTP/1.1 200"),
        "{:?}",
        &got[..got.len().min(64)]
    );
    assert!(
        got.len() < body.len(),
        "{} bytes of a {} byte answer",
        got.len(),
        body.len()
    );
    assert_eq!(enhance_ok(&s).await, 200);
    s.stop().await;
}
