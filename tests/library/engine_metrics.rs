//! The engine's metrics, read back through the Prometheus recorder the server installs.
//! One test per process-wide recorder, so everything is in a single test.

use crate::engine_support;

use std::time::{Duration, Instant};

use aquadepth::engine::registry::{EMBEDDED_PRIOR_ONNX, embedded_prior_manifest};
use aquadepth::engine::{CpuPool, EngineError, ModelSource, PoolConfig, SessionPool};
use metrics_exporter_prometheus::PrometheusBuilder;

fn line_value(text: &str, prefix: &str) -> Option<f64> {
    text.lines()
        .find(|l| l.starts_with(prefix))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
}

#[test]
fn pools_report_depth_wait_inference_batch_and_rejections() {
    let handle = PrometheusBuilder::new().install_recorder().unwrap();

    // CPU pool: one queue-full, one cancelled, one past its deadline, one shutdown.
    let pool = CpuPool::new("mcpu", 1, 1).unwrap();
    let (release, wait) = std::sync::mpsc::channel::<()>();
    let (started_tx, started) = std::sync::mpsc::channel::<()>();
    let blocker = pool
        .submit(Instant::now() + Duration::from_secs(60), move || {
            started_tx.send(()).unwrap();
            let _ = wait.recv();
        })
        .unwrap();
    started.recv().unwrap();
    let cancelled = pool
        .submit(Instant::now() + Duration::from_secs(60), || ())
        .unwrap();
    let err = pool
        .submit(Instant::now() + Duration::from_secs(60), || ())
        .unwrap_err();
    assert!(matches!(err, EngineError::QueueFull { .. }));
    let depth = handle.render();
    assert_eq!(
        line_value(&depth, "aquadepth_queue_depth{pool=\"mcpu\"}"),
        Some(1.0),
        "{depth}"
    );
    drop(cancelled);
    release.send(()).unwrap();
    blocker.blocking_recv().unwrap().unwrap();
    // The worker drops the abandoned job when it takes it; wait for that before submitting.
    let until = Instant::now() + Duration::from_secs(10);
    while pool.stats().cancelled == 0 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(1));
    }
    let late = pool
        .submit(Instant::now() - Duration::from_millis(1), || ())
        .unwrap();
    assert!(matches!(
        late.blocking_recv().unwrap(),
        Err(EngineError::DeadlineExceeded { .. })
    ));
    pool.join();
    assert!(pool.submit(Instant::now(), || ()).is_err());

    // Session pool: two runs, the second a batch of two.
    engine_support::require_ort();
    let config = PoolConfig {
        workers: Some(1),
        intra_threads: Some(1),
        queue_capacity: 8,
        max_batch: 2,
        batch_wait: Duration::from_secs(2),
        warmup: true,
        ..PoolConfig::default()
    };
    let sessions = SessionPool::new(
        embedded_prior_manifest(),
        ModelSource::Static(EMBEDDED_PRIOR_ONNX),
        &config,
    )
    .unwrap();
    let input = vec![0.5f32; 3 * 640 * 480];
    let far = Instant::now() + Duration::from_secs(60);
    let a = sessions.submit(input.clone(), far).unwrap();
    let b = sessions.submit(input, far).unwrap();
    assert_eq!(a.blocking_recv().unwrap().unwrap().batch, 2);
    assert_eq!(b.blocking_recv().unwrap().unwrap().batch, 2);

    let text = handle.render();
    for (reason, count) in [
        ("queue_full", 1.0),
        ("cancelled", 1.0),
        ("deadline", 1.0),
        ("shutdown", 1.0),
    ] {
        let key = format!("aquadepth_rejections_total{{pool=\"mcpu\",reason=\"{reason}\"}}");
        assert_eq!(line_value(&text, &key), Some(count), "{key} in\n{text}");
    }
    assert_eq!(
        line_value(&text, "aquadepth_queue_depth{pool=\"mcpu\"}"),
        Some(0.0)
    );
    // The blocker ran: one queue wait observation for the CPU pool, two for the model.
    assert_eq!(
        line_value(&text, "aquadepth_queue_wait_seconds_count{pool=\"mcpu\"}"),
        Some(1.0),
        "{text}"
    );
    assert_eq!(
        line_value(
            &text,
            "aquadepth_queue_wait_seconds_count{pool=\"prior-onnx\"}"
        ),
        Some(2.0),
        "{text}"
    );
    // One batched run (warm-up runs are not requests and are not recorded).
    assert_eq!(
        line_value(
            &text,
            "aquadepth_inference_seconds_count{model=\"prior-onnx\",provider=\"cpu\"}"
        ),
        Some(1.0),
        "{text}"
    );
    assert_eq!(
        line_value(&text, "aquadepth_batch_size_sum{model=\"prior-onnx\"}"),
        Some(2.0),
        "{text}"
    );
}
