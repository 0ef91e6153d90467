//! Back-pressure: a full queue answers 503 + Retry-After at once, a request that waited past
//! the queue timeout 504; the server keeps serving afterwards.

use crate::http_support;

use http_support::{Server, png, problem, scene, slow_frame};

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_burst_on_a_queue_of_one_gets_503_with_retry_after() {
    let s = std::sync::Arc::new(Server::start(&["--workers", "1", "--queue-capacity", "1"]).await);
    let body = slow_frame();
    let burst: Vec<_> = (0..12)
        .map(|_| {
            let (s, body) = (s.clone(), body.clone());
            tokio::spawn(async move { s.post_png("/enhance", body).await })
        })
        .collect();
    let (mut ok, mut full) = (0, 0);
    for r in burst {
        let res = r.await.unwrap();
        match res.status().as_u16() {
            200 => {
                ok += 1;
                assert_eq!(
                    image::load_from_memory(&res.bytes().await.unwrap())
                        .unwrap()
                        .width(),
                    3000
                );
            }
            503 => {
                full += 1;
                assert_eq!(res.headers()["retry-after"], "1");
                let body = problem(res, 503).await;
                assert_eq!(body["code"], "overloaded");
            }
            other => panic!("unexpected status {other}: {:?}", res.text().await),
        }
    }
    assert!(
        ok >= 1,
        "some requests are served ({ok} ok, {full} rejected)"
    );
    assert!(
        full >= 1,
        "a burst of 12 on 1 worker + 1 slot rejects some ({ok} ok)"
    );
    // Afterwards the server serves normally.
    let res = s.post_png("/enhance", png(&scene(32, 32))).await;
    assert_eq!(res.status(), 200);
    let metrics = s.get_text("/metrics").await;
    assert!(
        metrics.contains("endpoint=\"/enhance\",method=\"POST\",status=\"503\""),
        "{metrics}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn waiting_past_the_queue_timeout_is_504() {
    let s = std::sync::Arc::new(
        Server::start(&[
            "--workers",
            "1",
            "--queue-capacity",
            "16",
            "--queue-timeout-ms",
            "40",
        ])
        .await,
    );
    let body = slow_frame();
    let burst: Vec<_> = (0..6)
        .map(|_| {
            let (s, body) = (s.clone(), body.clone());
            tokio::spawn(async move { s.post_png("/enhance", body).await })
        })
        .collect();
    let (mut ok, mut late) = (0, 0);
    for r in burst {
        let res = r.await.unwrap();
        match res.status().as_u16() {
            200 => ok += 1,
            504 => {
                late += 1;
                let body = problem(res, 504).await;
                assert_eq!(body["code"], "timeout");
            }
            other => panic!("unexpected status {other}: {:?}", res.text().await),
        }
    }
    assert!(
        late >= 1,
        "jobs queued behind ~100 ms of work wait past 40 ms ({ok} ok)"
    );
    let res = s.post_png("/enhance", png(&scene(32, 32))).await;
    assert_eq!(
        res.status(),
        200,
        "an idle server still serves within the timeout"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_client_that_disconnects_has_its_queued_job_dropped() {
    let s = std::sync::Arc::new(Server::start(&["--workers", "1", "--queue-capacity", "8"]).await);
    let cpu = || s.state.loaded().unwrap().cpu().stats();
    let before = cpu();
    // A occupies the only worker.
    let a = {
        let s = s.clone();
        tokio::spawn(async move { s.post_png("/enhance", slow_frame()).await })
    };
    let t = std::time::Instant::now();
    while cpu().started == before.started {
        assert!(
            t.elapsed() < std::time::Duration::from_secs(30),
            "A never started"
        );
        tokio::time::sleep(std::time::Duration::from_millis(2)).await;
    }
    // B queues behind it and gives up (its connection closes) before A is done.
    let b = s
        .client
        .post(s.url("/enhance"))
        .header("content-type", "image/png")
        .body(png(&scene(64, 48)))
        .timeout(std::time::Duration::from_millis(30))
        .send()
        .await;
    assert!(b.is_err(), "B timed out on the client side");
    assert_eq!(a.await.unwrap().status(), 200);
    // The worker skips B's job instead of running it.
    let t = std::time::Instant::now();
    while cpu().cancelled == before.cancelled {
        assert!(
            t.elapsed() < std::time::Duration::from_secs(30),
            "B's job was not dropped: {:?}",
            cpu()
        );
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
    let after = cpu();
    assert_eq!(after.started - before.started, 1, "only A ran: {after:?}");
    assert_eq!(
        s.post_png("/enhance", png(&scene(16, 16))).await.status(),
        200
    );
}
