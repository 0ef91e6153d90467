//! The bounded-queue discipline through the CPU pool (no ONNX Runtime needed): queue-full at
//! once, cancelled jobs skipped unrun, deadlines, panics contained, graceful drain.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use aquadepth::ErrorKind;
use aquadepth::engine::{CpuPool, EngineError};

fn later(secs: u64) -> Instant {
    Instant::now() + Duration::from_secs(secs)
}

/// Occupies the pool's only worker until the returned sender is used (or dropped).
fn block_worker(pool: &CpuPool) -> mpsc::Sender<()> {
    let (release, wait) = mpsc::channel::<()>();
    let (started_tx, started) = mpsc::channel::<()>();
    let rx = pool
        .submit(later(60), move || {
            started_tx.send(()).unwrap();
            let _ = wait.recv();
        })
        .expect("the blocker is accepted");
    // Keep the blocker's reply alive in the background so it is not itself cancelled.
    std::thread::spawn(move || {
        let _ = rx.blocking_recv();
    });
    started
        .recv_timeout(Duration::from_secs(10))
        .expect("the blocker started");
    release
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn storm_every_job_answered_exactly_once() {
    let pool = Arc::new(CpuPool::new("storm", 2, 8).unwrap());
    let runs = Arc::new(AtomicUsize::new(0));
    let mut tasks = Vec::new();
    for i in 0..64u64 {
        let pool = pool.clone();
        let runs = runs.clone();
        tasks.push(tokio::spawn(async move {
            pool.run(later(30), move || {
                runs.fetch_add(1, Ordering::SeqCst);
                std::thread::sleep(Duration::from_millis(3));
                i * 2
            })
            .await
            .map(|v| (i, v))
        }));
    }
    let results = tokio::time::timeout(Duration::from_secs(60), async {
        let mut out = Vec::new();
        for t in tasks {
            out.push(t.await.expect("task did not panic"));
        }
        out
    })
    .await
    .expect("no deadlock: every submission was answered");

    let mut ok = 0;
    let mut full = 0;
    for r in &results {
        match r {
            Ok((i, v)) => {
                assert_eq!(*v, i * 2, "each job gets its own result");
                ok += 1;
            }
            Err(e @ EngineError::QueueFull { capacity, .. }) => {
                assert_eq!(*capacity, 8);
                assert_eq!(e.kind(), ErrorKind::Overloaded);
                full += 1;
            }
            Err(other) => panic!("unexpected error {other:?}"),
        }
    }
    assert_eq!(ok + full, 64);
    assert!(ok >= 8, "at least a full queue's worth ran, got {ok}");
    assert_eq!(
        runs.load(Ordering::SeqCst),
        ok,
        "exactly the accepted jobs ran"
    );
    let stats = pool.stats();
    assert_eq!(stats.submitted as usize, ok);
    assert_eq!(stats.started as usize, ok);
    assert_eq!(stats.rejected_full as usize, full);
    assert_eq!(pool.queue_depth(), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn storm_on_busy_workers_accepts_exactly_the_capacity() {
    let pool = Arc::new(CpuPool::new("busy-storm", 2, 8).unwrap());
    let releases = [block_worker(&pool), block_worker(&pool)];
    let runs = Arc::new(AtomicUsize::new(0));
    let mut tasks = Vec::new();
    for i in 0..64usize {
        let pool = pool.clone();
        let runs = runs.clone();
        tasks.push(tokio::spawn(async move {
            // Submit now (concurrently with the others), wait for the answer later.
            let rx = pool.submit(later(60), move || {
                runs.fetch_add(1, Ordering::SeqCst);
                i
            });
            match rx {
                Ok(rx) => Ok(rx.await.expect("answered").expect("ran")),
                Err(e) => Err(e),
            }
        }));
    }
    // Let every submission land before the workers are released.
    while pool.stats().submitted + pool.stats().rejected_full < 64 {
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    for r in releases {
        r.send(()).unwrap();
    }
    let mut ok = Vec::new();
    let mut full = 0;
    for t in tasks {
        match tokio::time::timeout(Duration::from_secs(30), t)
            .await
            .expect("no deadlock")
            .unwrap()
        {
            Ok(i) => ok.push(i),
            Err(EngineError::QueueFull { .. }) => full += 1,
            Err(e) => panic!("unexpected {e:?}"),
        }
    }
    assert_eq!(ok.len(), 8, "exactly the queue's capacity was accepted");
    assert_eq!(full, 56);
    ok.sort_unstable();
    ok.dedup();
    assert_eq!(
        ok.len(),
        8,
        "each accepted job answered once with its own value"
    );
    assert_eq!(runs.load(Ordering::SeqCst), 8);
}

#[test]
fn full_queue_rejects_at_once() {
    let pool = CpuPool::new("full", 1, 2).unwrap();
    let release = block_worker(&pool);
    let a = pool.submit(later(60), || 1).unwrap();
    let b = pool.submit(later(60), || 2).unwrap();
    let t0 = Instant::now();
    let err = pool.submit(later(60), || 3).unwrap_err();
    assert!(t0.elapsed() < Duration::from_secs(1), "no waiting for room");
    assert!(
        matches!(err, EngineError::QueueFull { capacity: 2, .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("queue is full"), "{err}");
    assert_eq!(pool.queue_depth(), 2);
    release.send(()).unwrap();
    assert_eq!(a.blocking_recv().unwrap().unwrap(), 1);
    assert_eq!(b.blocking_recv().unwrap().unwrap(), 2);
}

#[test]
fn cancelled_jobs_are_not_run() {
    let pool = CpuPool::new("cancel", 1, 16).unwrap();
    let release = block_worker(&pool);
    let runs = Arc::new(AtomicUsize::new(0));
    let mut kept = Vec::new();
    for i in 0..10 {
        let r = runs.clone();
        let rx = pool
            .submit(later(60), move || {
                r.fetch_add(1, Ordering::SeqCst);
                i
            })
            .unwrap();
        if i % 2 == 0 {
            kept.push((i, rx));
        } else {
            drop(rx); // the requester goes away while the job waits
        }
    }
    release.send(()).unwrap();
    for (i, rx) in kept {
        assert_eq!(rx.blocking_recv().unwrap().unwrap(), i);
    }
    pool.join();
    assert_eq!(
        runs.load(Ordering::SeqCst),
        5,
        "only the jobs still awaited ran"
    );
    let stats = pool.stats();
    assert_eq!(stats.cancelled, 5);
    assert_eq!(stats.started, 6, "5 kept jobs + the blocker");
}

#[tokio::test]
async fn dropped_future_cancels_its_job() {
    let pool = Arc::new(CpuPool::new("drop-future", 1, 4).unwrap());
    let release = block_worker(&pool);
    let ran = Arc::new(AtomicUsize::new(0));
    let r = ran.clone();
    let p = pool.clone();
    // A request handler that gives up (client gone) while its job is still queued.
    let gave_up = tokio::time::timeout(
        Duration::from_millis(50),
        p.run(later(60), move || {
            r.fetch_add(1, Ordering::SeqCst);
        }),
    )
    .await;
    assert!(gave_up.is_err(), "the job could not have run yet");
    release.send(()).unwrap();
    let after = pool.run(later(60), || "still serving").await.unwrap();
    assert_eq!(after, "still serving");
    assert_eq!(ran.load(Ordering::SeqCst), 0);
    assert_eq!(pool.stats().cancelled, 1);
}

#[test]
fn job_past_its_deadline_fails_without_running() {
    let pool = CpuPool::new("deadline", 1, 4).unwrap();
    let release = block_worker(&pool);
    let ran = Arc::new(AtomicUsize::new(0));
    let r = ran.clone();
    let rx = pool
        .submit(Instant::now() + Duration::from_millis(20), move || {
            r.fetch_add(1, Ordering::SeqCst);
        })
        .unwrap();
    std::thread::sleep(Duration::from_millis(60));
    release.send(()).unwrap();
    let err = rx.blocking_recv().unwrap().unwrap_err();
    match &err {
        EngineError::DeadlineExceeded { pool, waited } => {
            assert_eq!(pool, "deadline");
            assert!(*waited >= Duration::from_millis(20), "{waited:?}");
        }
        other => panic!("expected DeadlineExceeded, got {other:?}"),
    }
    assert_eq!(err.kind(), ErrorKind::Timeout);
    assert_eq!(err.kind().status(), 504);
    assert_eq!(ran.load(Ordering::SeqCst), 0);
    assert_eq!(pool.stats().expired, 1);
}

#[test]
fn panic_in_a_job_is_an_error_and_the_pool_keeps_working() {
    let pool = CpuPool::new("panics", 1, 4).unwrap();
    let err = pool
        .run_blocking(later(10), || -> u32 { panic!("boom in job") })
        .unwrap_err();
    match &err {
        EngineError::Panicked { detail, .. } => assert!(detail.contains("boom in job"), "{detail}"),
        other => panic!("expected Panicked, got {other:?}"),
    }
    assert_eq!(err.kind(), ErrorKind::Internal);
    // Same single worker thread, still alive.
    assert_eq!(pool.run_blocking(later(10), || 7).unwrap(), 7);
    assert_eq!(pool.stats().panicked, 1);
}

#[test]
fn close_drains_queued_jobs_then_refuses_new_ones() {
    let pool = CpuPool::new("drain", 1, 8).unwrap();
    let release = block_worker(&pool);
    let done = Arc::new(AtomicUsize::new(0));
    let mut rxs = Vec::new();
    for _ in 0..5 {
        let d = done.clone();
        rxs.push(
            pool.submit(later(60), move || {
                std::thread::sleep(Duration::from_millis(5));
                d.fetch_add(1, Ordering::SeqCst);
            })
            .unwrap(),
        );
    }
    pool.close();
    let err = pool.submit(later(60), || ()).unwrap_err();
    assert!(matches!(err, EngineError::ShuttingDown { .. }), "{err:?}");
    assert_eq!(err.kind(), ErrorKind::Overloaded);
    release.send(()).unwrap();
    assert!(
        pool.shutdown(Duration::from_secs(10)),
        "workers finished in the grace period"
    );
    assert_eq!(
        done.load(Ordering::SeqCst),
        5,
        "every queued job ran before exit"
    );
    for rx in rxs {
        assert!(rx.blocking_recv().unwrap().is_ok());
    }
    assert_eq!(pool.stats().rejected_shutdown, 1);
}

#[test]
fn shutdown_reports_a_grace_period_overrun() {
    let pool = CpuPool::new("overrun", 1, 2).unwrap();
    let release = block_worker(&pool);
    assert!(
        !pool.shutdown(Duration::from_millis(30)),
        "the blocker is still running"
    );
    release.send(()).unwrap();
    assert!(pool.shutdown(Duration::from_secs(10)));
}

#[test]
fn engine_errors_map_to_the_service_kinds() {
    let cases = [
        (
            EngineError::QueueFull {
                pool: "p".into(),
                capacity: 1,
            },
            503,
        ),
        (EngineError::ShuttingDown { pool: "p".into() }, 503),
        (
            EngineError::DeadlineExceeded {
                pool: "p".into(),
                waited: Duration::from_secs(1),
            },
            504,
        ),
        (EngineError::RuntimeMissing { detail: "x".into() }, 503),
        (
            EngineError::UnknownModel {
                name: "x".into(),
                available: "prior".into(),
            },
            404,
        ),
        (
            EngineError::Panicked {
                pool: "p".into(),
                detail: "x".into(),
            },
            500,
        ),
    ];
    for (err, status) in cases {
        let shared: aquadepth::error::Error = err.clone().into();
        assert_eq!(shared.kind.status(), status, "{err:?}");
        assert_eq!(shared.detail, err.to_string());
    }
    let missing = EngineError::RuntimeMissing {
        detail: "tried x".into(),
    }
    .to_string();
    assert!(missing.contains("scripts/install-ort.sh") && missing.contains("ORT_DYLIB_PATH"));
}
