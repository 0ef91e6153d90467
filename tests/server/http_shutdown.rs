//! SIGTERM on the real binary with requests in flight: every one completes, new connections
//! are refused, and the process exits 0.

use crate::http_support;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use http_support::slow_frame;

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn sigterm_drains_in_flight_requests_and_exits_zero() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args([
            "serve",
            "--addr",
            "127.0.0.1:0",
            "--workers",
            "1",
            "--queue-capacity",
            "16",
            "--shutdown-grace-s",
            "60",
        ])
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let log = std::thread::spawn(move || {
        let mut lines = Vec::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(addr) = line.strip_prefix("listening on ") {
                let _ = tx.send(addr.trim().to_owned());
            }
            lines.push(line);
        }
        lines
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the server prints `listening on ADDR`");
    let base = format!("http://{addr}");
    let client = reqwest::Client::builder().no_proxy().build().unwrap();

    // Models load in the background: /readyz turns 200 when they have.
    let start = Instant::now();
    while client
        .get(format!("{base}/readyz"))
        .send()
        .await
        .map(|r| r.status() != 200)
        .unwrap_or(true)
    {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the server never became ready"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    // Four slow requests on one worker: one runs, three queue.
    let body = slow_frame();
    let inflight: Vec<_> = (0..4)
        .map(|_| {
            let (client, url, body) = (client.clone(), format!("{base}/enhance"), body.clone());
            tokio::spawn(async move {
                client
                    .post(url)
                    .header("content-type", "image/png")
                    .body(body)
                    .send()
                    .await
            })
        })
        .collect();
    // Wait until all four are being handled (the gauge also counts the /metrics request).
    let start = Instant::now();
    loop {
        let text = client
            .get(format!("{base}/metrics"))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        let n: f64 = text
            .lines()
            .find(|l| l.starts_with("aquadepth_http_requests_in_flight"))
            .and_then(|l| l.rsplit(' ').next()?.parse().ok())
            .unwrap_or(0.0);
        if n >= 5.0 {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "requests never got in flight"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }

    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());

    for r in inflight {
        let res = r
            .await
            .unwrap()
            .expect("an in-flight request is answered, not cut");
        assert_eq!(res.status(), 200);
        let img = image::load_from_memory(&res.bytes().await.unwrap()).unwrap();
        assert_eq!((img.width(), img.height()), (3000, 2000));
    }
    let exit = tokio::task::spawn_blocking(move || child.wait())
        .await
        .unwrap()
        .unwrap();
    let lines = log.join().unwrap();
    assert!(
        exit.success(),
        "exit status {exit:?}; log:\n{}",
        lines.join("\n")
    );
    assert!(
        lines.iter().any(|l| l.contains("draining")),
        "{}",
        lines.join("\n")
    );
    // The listener is gone.
    assert!(
        tokio::net::TcpStream::connect(&addr).await.is_err(),
        "new connections are refused after exit"
    );
}
