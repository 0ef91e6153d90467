//! Every client error the issue lists, triggered for real, each followed by a valid request
//! on the same server that still succeeds.

use crate::http_support;

use http_support::{Server, jpeg, png, png_header_claiming, problem, scene};
use reqwest::multipart::{Form, Part};

/// A valid /depth request must still succeed.
async fn still_serves(s: &Server) {
    let res = s
        .client
        .post(s.url("/depth"))
        .query(&[("format", "npy")])
        .header("content-type", "image/png")
        .body(png(&scene(24, 16)))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200, "a valid request after an error");
    let bytes = res.bytes().await.unwrap();
    assert_eq!(http_support::parse_npy_f32(&bytes).2.len(), 24 * 16);
}

async fn post_raw(
    s: &Server,
    path: &str,
    content_type: &str,
    body: Vec<u8>,
    query: &[(&str, &str)],
) -> reqwest::Response {
    s.client
        .post(s.url(path))
        .query(query)
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_body_is_413() {
    let s = Server::start(&["--max-body-bytes", "100000"]).await;
    let big = vec![0u8; 300_000];
    // Raw body (Content-Length over the limit) and multipart.
    let body = problem(
        post_raw(&s, "/enhance", "image/png", big.clone(), &[]).await,
        413,
    )
    .await;
    assert_eq!(body["code"], "payload-too-large");
    still_serves(&s).await;
    let form = Form::new().part("image", Part::bytes(big.clone()));
    let res = s
        .client
        .post(s.url("/depth"))
        .multipart(form)
        .send()
        .await
        .unwrap();
    problem(res, 413).await;
    still_serves(&s).await;
    // A chunked body with no Content-Length is cut off at the limit as well.
    let (status, text) = raw_chunked(&s, "/depth", "image/png", &big).await;
    assert_eq!(status, 413, "{text}");
    assert!(text.contains("application/problem+json"), "{text}");
    still_serves(&s).await;
    s.stop().await;
}

/// Send `body` with `Transfer-Encoding: chunked` over a plain socket; returns the status and
/// the raw response text.
async fn raw_chunked(s: &Server, path: &str, content_type: &str, body: &[u8]) -> (u16, String) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut sock = tokio::net::TcpStream::connect(s.addr).await.unwrap();
    let head = format!(
        "POST {path} HTTP/1.1\r\nhost: {}\r\ncontent-type: {content_type}\r\ntransfer-encoding: chunked\r\nconnection: close\r\n\r\n",
        s.addr
    );
    sock.write_all(head.as_bytes()).await.unwrap();
    for chunk in body.chunks(16 * 1024) {
        let mut frame = format!("{:x}\r\n", chunk.len()).into_bytes();
        frame.extend_from_slice(chunk);
        frame.extend_from_slice(b"\r\n");
        // The server may answer and close before the whole body is sent.
        if sock.write_all(&frame).await.is_err() {
            break;
        }
    }
    let _ = sock.write_all(b"0\r\n\r\n").await;
    let mut out = Vec::new();
    let _ = sock.read_to_end(&mut out).await;
    let text = String::from_utf8_lossy(&out).into_owned();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (status, text)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_images_are_415_or_422() {
    let s = Server::start(&[]).await;
    for path in ["/enhance", "/depth"] {
        // A PNG header claiming 60000×60000: refused from the header, before any allocation.
        let body = problem(
            post_raw(
                &s,
                path,
                "image/png",
                png_header_claiming(60_000, 60_000),
                &[],
            )
            .await,
            422,
        )
        .await;
        assert_eq!(body["code"], "unprocessable");
        still_serves(&s).await;
        // Truncated JPEG.
        let mut j = jpeg(&scene(64, 48));
        j.truncate(j.len() / 3);
        problem(post_raw(&s, path, "image/jpeg", j, &[]).await, 415).await;
        still_serves(&s).await;
        // Truncated PNG.
        let mut p = png(&scene(64, 48));
        p.truncate(p.len() / 2);
        problem(post_raw(&s, path, "image/png", p, &[]).await, 415).await;
        still_serves(&s).await;
        // Text sent as image/png.
        let body = problem(
            post_raw(
                &s,
                path,
                "image/png",
                b"hello, I am not an image".to_vec(),
                &[],
            )
            .await,
            415,
        )
        .await;
        assert_eq!(body["code"], "unsupported-media");
        still_serves(&s).await;
        // Empty body.
        problem(post_raw(&s, path, "image/png", Vec::new(), &[]).await, 415).await;
        still_serves(&s).await;
        // Wrong content type, and none at all.
        let body = problem(
            post_raw(&s, path, "application/json", b"{}".to_vec(), &[]).await,
            415,
        )
        .await;
        assert!(
            body["detail"]
                .as_str()
                .unwrap()
                .contains("multipart/form-data"),
            "{body}"
        );
        still_serves(&s).await;
        // No Content-Type at all: sniffed, so bytes that are not an image are a 415.
        let res = s
            .client
            .post(s.url(path))
            .body(b"hello, I am not an image".to_vec())
            .send()
            .await
            .unwrap();
        let body = problem(res, 415).await;
        assert_eq!(body["code"], "unsupported-media");
        still_serves(&s).await;
        // Multipart without an `image` field, or with a misspelt one.
        let form = Form::new().part("picture", Part::bytes(png(&scene(8, 8))));
        problem(
            s.client
                .post(s.url(path))
                .multipart(form)
                .send()
                .await
                .unwrap(),
            400,
        )
        .await;
        still_serves(&s).await;
        // Malformed multipart (boundary never closes).
        let res = post_raw(
            &s,
            path,
            "multipart/form-data; boundary=XYZ",
            b"--XYZ\r\nContent-Disposition: form-data; name=\"image\"\r\n\r\nabc".to_vec(),
            &[],
        )
        .await;
        problem(res, 400).await;
        still_serves(&s).await;
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_the_pixel_limit_is_422() {
    let s = Server::start(&["--max-pixels", "1000"]).await;
    let body = problem(
        post_raw(&s, "/depth", "image/png", png(&scene(40, 40)), &[]).await,
        422,
    )
    .await;
    assert!(
        body["detail"].as_str().unwrap().contains("1000")
            || body["detail"].as_str().unwrap().contains("pixel"),
        "{body}"
    );
    let res = post_raw(
        &s,
        "/depth",
        "image/png",
        png(&scene(30, 30)),
        &[("format", "npy")],
    )
    .await;
    assert_eq!(res.status(), 200);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_parameters_are_400_and_unknown_model_404() {
    let s = Server::start(&[]).await;
    let img = || png(&scene(16, 16));
    type Case<'a> = (&'a str, &'a [(&'a str, &'a str)], u16);
    let cases: &[Case] = &[
        ("/enhance", &[("method", "sharpen")], 400),
        ("/enhance", &[("format", "gif")], 400),
        ("/enhance", &[("sigma", "-1")], 400),
        ("/enhance", &[("sigma", "NaN")], 400),
        ("/enhance", &[("sigma", "abc")], 400),
        ("/enhance", &[("compensate_blue", "maybe")], 400),
        ("/enhance", &[("unknown_param", "1")], 400),
        ("/depth", &[("model", "no-such-model")], 404),
        ("/depth", &[("format", "tiff")], 400),
        ("/depth", &[("enhance", "sharpen")], 400),
        ("/depth", &[("refine", "bilateral")], 400),
        ("/depth", &[("size", "huge")], 400),
        ("/depth", &[("sigma", "-3")], 400),
        ("/depth", &[("gf_eps", "-1")], 400),
    ];
    for (path, query, status) in cases {
        let body = problem(post_raw(&s, path, "image/png", img(), query).await, *status).await;
        let expected = if *status == 404 {
            "not-found"
        } else {
            "bad-parameter"
        };
        assert_eq!(body["code"], expected, "{path} {query:?}: {body}");
        still_serves(&s).await;
    }
    s.stop().await;
}
