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
    let res = s.post_png("/enhance?format=jpeg", frames[1].clone()).await;
    assert_eq!(res.status(), 200);
    s.stop().await;
}

/// Send a whole request (headers, then every byte of `body`) before reading anything back, as
/// Python's `http.client` and `requests` do; returns the raw response text, or why the
/// exchange broke (a reset while writing or reading loses the response for such a client).
async fn send_all_then_read(
    s: &Server,
    path: &str,
    headers: &str,
    body: &[u8],
) -> Result<String, String> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut sock = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    let head = format!(
        "POST {path} HTTP/1.1\r\nhost: {}\r\ncontent-type: image/png\r\ncontent-length: {}\r\n{headers}connection: close\r\n\r\n",
        s.addr,
        body.len()
    );
    sock.write_all(head.as_bytes())
        .await
        .map_err(|e| format!("writing the headers: {e}"))?;
    for chunk in body.chunks(64 * 1024) {
        sock.write_all(chunk)
            .await
            .map_err(|e| format!("writing the body: {e}"))?;
    }
    let mut raw = Vec::new();
    sock.read_to_end(&mut raw)
        .await
        .map_err(|e| format!("reading the response: {e}"))?;
    Ok(String::from_utf8_lossy(&raw).into_owned())
}

/// One HTTP/1.1 response with a `Content-Length` body, read from a kept-alive socket.
async fn read_one_response(sock: &mut tokio::net::TcpStream) -> String {
    use tokio::io::AsyncReadExt;
    let mut raw = Vec::new();
    let mut byte = [0u8; 1];
    while !raw.ends_with(b"\r\n\r\n") {
        assert_eq!(
            sock.read(&mut byte).await.unwrap(),
            1,
            "connection closed mid-headers"
        );
        raw.push(byte[0]);
    }
    let head = String::from_utf8_lossy(&raw).into_owned();
    let len: usize = head
        .lines()
        .find_map(|l| {
            l.to_ascii_lowercase()
                .strip_prefix("content-length:")
                .map(|v| v.trim().parse().unwrap())
        })
        .expect("a content-length");
    let mut body = vec![0u8; len];
    sock.read_exact(&mut body).await.unwrap();
    head + &String::from_utf8_lossy(&body)
}

/// The response's status line is `status` (the head of the response otherwise).
fn assert_status(text: &str, status: u16) {
    let want = format!("HTTP/1.1 {status}");
    assert!(text.starts_with(&want), "{}", &text[..text.len().min(300)]);
}

/// [`send_all_then_read`], which must get an answer with this `status`; returns its text.
async fn refused_after_the_whole_body(
    s: &Server,
    path: &str,
    headers: &str,
    body: &[u8],
    status: u16,
) -> String {
    let text = send_all_then_read(s, path, headers, body)
        .await
        .unwrap_or_else(|e| panic!("{status} lost: {e}"));
    assert_status(&text, status);
    text
}

/// A refusal sent before the body is read (a wrong API key, a body over the limit by its
/// `Content-Length`, an unknown path, a misspelt query parameter) still reaches a client that
/// writes its whole body first: the server reads and drops the rest instead of closing on it,
/// which would reset the connection and lose the answer.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refusals_reach_clients_that_send_the_whole_body_first() {
    let s = Server::start_with_keys("good-key\n", &[]).await;
    let body = vec![7u8; 12 << 20];
    for _ in 0..3 {
        let text = refused_after_the_whole_body(
            &s,
            "/enhance",
            "authorization: Bearer wrong\r\n",
            &body,
            401,
        )
        .await;
        assert!(text.contains("application/problem+json"), "{text}");
        assert!(text.contains("invalid_token"), "{text}");
    }
    // `Expect: 100-continue` (curl's habit past 1 MiB): the refusal comes at once, without a
    // "100 Continue" that would make the client upload the body only to have it dropped.
    {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut sock = tokio::net::TcpStream::connect(s.addr).await.unwrap();
        let head = "POST /enhance HTTP/1.1\r\nhost: x\r\nauthorization: Bearer wrong\r\ncontent-type: image/png\r\ncontent-length: 12000000\r\nexpect: 100-continue\r\n\r\n";
        sock.write_all(head.as_bytes()).await.unwrap();
        let mut buf = vec![0u8; 4096];
        let n = tokio::time::timeout(std::time::Duration::from_secs(5), sock.read(&mut buf))
            .await
            .expect("an answer without the body")
            .unwrap();
        let text = String::from_utf8_lossy(&buf[..n]).into_owned();
        assert_status(&text, 401);
        assert!(!text.contains("100 Continue"), "{text}");
    }
    // While draining, work is refused with 503: a 12 MB upload still reads its answer.
    s.state.set_phase(aquadepth::http::Phase::Draining);
    let text = refused_after_the_whole_body(
        &s,
        "/enhance",
        "authorization: Bearer good-key\r\n",
        &body,
        503,
    )
    .await;
    assert!(text.contains("application/problem+json"), "{text}");
    s.state.set_phase(aquadepth::http::Phase::Ready);
    s.stop().await;

    let s = Server::start(&["--max-body-bytes", "4000000"]).await;
    let over = vec![7u8; 6_000_000];
    for _ in 0..3 {
        let text = refused_after_the_whole_body(&s, "/depth", "", &over, 413).await;
        assert!(text.contains("payload-too-large"), "{text}");
        refused_after_the_whole_body(&s, "/no-such-route", "", &body[..3_000_000], 404).await;
        // a misspelt query parameter is refused before the upload is read
        let text =
            refused_after_the_whole_body(&s, "/depth?fromat=npy", "", &body[..3_000_000], 400)
                .await;
        assert!(text.contains("fromat"), "{text}");
    }
    // A drained 413 leaves its connection open: the same socket then carries a request that
    // is served. A body past twice the limit is not drained to its end, so its 413 closes.
    {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut sock = tokio::net::TcpStream::connect(s.addr).await.unwrap();
        let head = format!(
            "POST /depth HTTP/1.1\r\nhost: x\r\ncontent-type: image/png\r\ncontent-length: {}\r\n\r\n",
            over.len()
        );
        sock.write_all(head.as_bytes()).await.unwrap();
        sock.write_all(&over).await.unwrap();
        let first = read_one_response(&mut sock).await;
        assert_status(&first, 413);
        assert!(
            !first.to_ascii_lowercase().contains("connection: close"),
            "{first}"
        );
        let frame = png(&scene(40, 30));
        let head = format!(
            "POST /enhance?format=jpeg HTTP/1.1\r\nhost: x\r\ncontent-type: image/png\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
            frame.len()
        );
        sock.write_all(head.as_bytes()).await.unwrap();
        sock.write_all(&frame).await.unwrap();
        let mut raw = Vec::new();
        sock.read_to_end(&mut raw).await.unwrap();
        let second = String::from_utf8_lossy(&raw[..raw.len().min(200)]).into_owned();
        assert_status(&second, 200);
    }
    let huge = vec![7u8; 9_000_000];
    let res = s.post_png("/depth", huge).await;
    assert_eq!(
        res.headers().get("connection").map(|v| v.to_str().unwrap()),
        Some("close")
    );
    problem(res, 413).await;
    // The connection slots are free again: a normal request is served.
    let res = s
        .post_png("/enhance?format=jpeg", png(&scene(40, 30)))
        .await;
    assert_eq!(res.status(), 200);
    s.stop().await;
}
