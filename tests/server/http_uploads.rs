//! Forgiving uploads and the memory budget over request bodies: raw bodies labelled the way
//! scripts and curl label them are sniffed like `application/octet-stream`, and the bytes of
//! admitted bodies never exceed `--max-queued-bytes` (503 + `Retry-After` beyond it).

use crate::http_support::{self, Server, png, problem, scene};

/// `curl --data-binary @frame.png URL` (curl's default `Content-Type`), a body with no
/// `Content-Type` at all, and `application/octet-stream` all decode like `image/png`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unlabelled_and_curl_default_bodies_are_sniffed() {
    let s = Server::start(&[]).await;
    let frame = png(&scene(40, 30));
    for label in [
        Some("application/x-www-form-urlencoded"),
        None,
        Some("application/octet-stream"),
        Some("image/png"),
    ] {
        let mut req = s
            .client
            .post(s.url("/depth"))
            .query(&[("format", "npy"), ("size", "input")])
            .body(frame.clone());
        if let Some(ct) = label {
            req = req.header("content-type", ct);
        }
        let res = req.send().await.unwrap();
        assert_eq!(res.status(), 200, "{label:?}");
        let (h, w, data) = http_support::parse_npy_f32(&res.bytes().await.unwrap());
        assert_eq!((h, w), (30, 40), "{label:?}");
        assert!(data.iter().all(|v| v.is_finite()), "{label:?}");
    }
    // The same labels on bytes that are not an image stay a 415.
    let res = s
        .client
        .post(s.url("/enhance"))
        .header("content-type", "application/x-www-form-urlencoded")
        .body("a=1&b=2")
        .send()
        .await
        .unwrap();
    let body = problem(res, 415).await;
    assert_eq!(body["code"], "unsupported-media");
    // A media type that is neither an image nor a generic label is refused by name.
    let res = s
        .client
        .post(s.url("/enhance"))
        .header("content-type", "text/plain")
        .body(frame)
        .send()
        .await
        .unwrap();
    let body = problem(res, 415).await;
    assert!(
        body["detail"].as_str().unwrap().contains("text/plain"),
        "{body}"
    );
    s.stop().await;
}

/// Incompressible pixels, so the PNG is about `w·h·3` bytes.
fn noise_png(w: u32, h: u32, seed: u64) -> Vec<u8> {
    let mut x = seed | 1;
    let img = image::RgbImage::from_fn(w, h, |_, _| {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let b = x.to_le_bytes();
        image::Rgb([b[0], b[1], b[2]])
    });
    png(&img)
}

/// One upload holds its bytes from its headers on: while its body is still arriving, five
/// concurrent bodies that would take the total past a 2 MB budget are answered 503 +
/// `Retry-After` at once (counted with reason `memory_budget`); the held upload then completes
/// with 200 and the budget is free again.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn bodies_past_the_memory_budget_get_503_with_retry_after() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let s = Server::start(&["--workers", "1", "--max-queued-bytes", "2000000"]).await;
    let frames: Vec<Vec<u8>> = (0..6).map(|i| noise_png(640, 640, 7 + i)).collect();
    assert!(
        frames
            .iter()
            .all(|f| f.len() > 1_100_000 && f.len() < 1_300_000)
    );

    // The first upload: headers and half its body, then it stalls.
    let first = &frames[0];
    let mut sock = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    let head = format!(
        "POST /enhance?format=jpeg HTTP/1.1\r\nhost: {}\r\ncontent-type: image/png\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
        s.addr,
        first.len()
    );
    sock.write_all(head.as_bytes()).await.unwrap();
    sock.write_all(&first[..first.len() / 2]).await.unwrap();
    let t0 = std::time::Instant::now();
    while s.state.budget().held() == 0 {
        assert!(
            t0.elapsed().as_secs() < 10,
            "the first upload was never admitted"
        );
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
    assert_eq!(s.state.budget().held(), first.len());

    let sends = frames[1..].iter().cloned().map(|body| {
        let client = s.client.clone();
        let url = s.url("/enhance?method=fusion&format=jpeg");
        tokio::spawn(async move {
            let res = client
                .post(url)
                .header("content-type", "image/png")
                .body(body)
                .send()
                .await
                .unwrap();
            let retry = res
                .headers()
                .get("retry-after")
                .map(|v| v.to_str().unwrap().to_owned());
            (retry, problem(res, 503).await)
        })
    });
    for h in sends.collect::<Vec<_>>() {
        let (retry, body) = h.await.unwrap();
        assert_eq!(retry.as_deref(), Some("1"));
        assert_eq!(body["code"], "overloaded", "{body}");
        assert!(
            body["detail"]
                .as_str()
                .unwrap()
                .contains("--max-queued-bytes"),
            "{body}"
        );
    }

    // The held upload finishes and is served.
    sock.write_all(&first[first.len() / 2..]).await.unwrap();
    let mut raw = Vec::new();
    sock.read_to_end(&mut raw).await.unwrap();
    let text = String::from_utf8_lossy(&raw[..raw.len().min(200)]).into_owned();
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(
        text.to_ascii_lowercase()
            .contains("content-type: image/jpeg"),
        "{text}"
    );
    assert_eq!(
        s.state.budget().held(),
        0,
        "every admitted body was given back"
    );

    let metrics = s.get_text("/metrics").await;
    let line = metrics
        .lines()
        .find(|l| {
            l.starts_with("aquadepth_rejections_total") && l.contains("reason=\"memory_budget\"")
        })
        .unwrap_or_else(|| panic!("no memory_budget rejections in\n{metrics}"));
    let counted: f64 = line.rsplit(' ').next().unwrap().parse().unwrap();
    assert_eq!(counted, 5.0, "{line}");
    // With the budget free again, the next body is served.
    let res = s
        .client
        .post(s.url("/enhance?format=jpeg"))
        .header("content-type", "image/png")
        .body(frames[1].clone())
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    s.stop().await;
}
