//! ONNX Runtime sessions, pools and the registry, on the committed prior model and on
//! deliberately wrong graphs. These tests need ONNX Runtime and FAIL (naming
//! scripts/install-ort.sh) when it is absent.

use crate::engine_support;

use std::sync::Arc;
use std::time::{Duration, Instant};

use aquadepth::ErrorKind;
use aquadepth::depth::InputSpace;
use aquadepth::depth::prior::{onnx_prior_reference, prior_value};
use aquadepth::depth::rmi::prepare_input;
use aquadepth::engine::registry::{EMBEDDED_PRIOR_NAME, embedded_prior_manifest};
use aquadepth::engine::{
    EngineError, Manifest, ModelSession, ModelSource, ModelStatus, PoolConfig, Registry,
    RegistryOptions, SessionPool,
};
use engine_support::{
    FLOAT, INT64, identity_model, manifest_text, prior_onnx_path, require_ort, underwater_frame,
};

fn later(secs: u64) -> Instant {
    Instant::now() + Duration::from_secs(secs)
}

fn pool_config(workers: usize, capacity: usize, max_batch: usize) -> PoolConfig {
    PoolConfig {
        workers: Some(workers),
        intra_threads: Some(1),
        queue_capacity: capacity,
        max_batch,
        batch_wait: Duration::from_millis(2),
        warmup: true,
        ..PoolConfig::default()
    }
}

fn prior_pool(config: &PoolConfig) -> SessionPool {
    require_ort();
    SessionPool::new(
        embedded_prior_manifest(),
        ModelSource::File(prior_onnx_path()),
        config,
    )
    .expect("the committed prior loads")
}

/// One RMI input with constant planes R = r, M = m, I = i.
fn constant_input(r: f32, m: f32, i: f32) -> Vec<f32> {
    let n = 640 * 480;
    let mut v = vec![r; n];
    v.extend(std::iter::repeat_n(m, n));
    v.extend(std::iter::repeat_n(i, n));
    v
}

/// Writes `manifest.toml` (+ optional model bytes) into a fresh folder.
fn model_dir(manifest: &str, model: Option<&[u8]>) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("manifest.toml"), manifest).unwrap();
    if let Some(bytes) = model {
        std::fs::write(dir.path().join("model.onnx"), bytes).unwrap();
    }
    dir
}

fn load_err(manifest: &str, model: Option<&[u8]>) -> EngineError {
    require_ort();
    let dir = model_dir(manifest, model);
    let m = Manifest::load(dir.path()).expect("the manifest itself is well-formed");
    SessionPool::new(m, ModelSource::ManifestFile, &pool_config(1, 4, 1))
        .expect_err("this model must not load")
}

#[test]
fn onnx_prior_equals_the_native_prior_within_1e_5() {
    require_ort();
    let manifest = embedded_prior_manifest();
    let mut session =
        ModelSession::load(&manifest, &ModelSource::File(prior_onnx_path()), 1).unwrap();
    // Frames of other sizes too, so the resize into the model's input is part of the check.
    for (w, h) in [(640, 480), (800, 600), (333, 251)] {
        let img = underwater_frame(w, h);
        let input = prepare_input(&img, InputSpace::Rmi, 640, 480).unwrap();
        let out = session.run(&input.data, 1).unwrap();
        let native = onnx_prior_reference(&img).unwrap();
        assert_eq!((native.width, native.height), (320, 240));
        assert_eq!(out.len(), native.data.len());
        let max_diff = out
            .iter()
            .zip(&native.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            max_diff <= 1e-5,
            "{w}×{h}: max |onnx - native| = {max_diff}"
        );
        // Not trivially equal: the frame has structure.
        let (lo, hi) = native.finite_range().unwrap();
        assert!(hi - lo > 0.05, "{lo}..{hi}");
    }
}

#[test]
fn the_embedded_prior_is_the_committed_file() {
    let on_disk = std::fs::read(prior_onnx_path()).unwrap();
    assert_eq!(on_disk, aquadepth::engine::registry::EMBEDDED_PRIOR_ONNX);
    require_ort();
    let mut s = ModelSession::load(
        &embedded_prior_manifest(),
        &ModelSource::Static(aquadepth::engine::registry::EMBEDDED_PRIOR_ONNX),
        1,
    )
    .unwrap();
    let out = s.run(&constant_input(1.0, 0.0, 0.5), 1).unwrap();
    let want = prior_value(1.0, 0.0);
    assert!(
        out.iter().all(|v| (v - want).abs() < 1e-6),
        "{} vs {want}",
        out[0]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn session_pool_storm_every_request_answered_once_with_its_own_result() {
    let pool = Arc::new(prior_pool(&pool_config(2, 8, 4)));
    let mut tasks = Vec::new();
    for k in 0..64u32 {
        let pool = pool.clone();
        tasks.push(tokio::spawn(async move {
            let (r, m) = ((k % 8) as f32 / 8.0, (k / 8) as f32 / 8.0);
            let res = pool.infer(constant_input(r, m, 0.3), later(60)).await;
            (r, m, res)
        }));
    }
    let results = tokio::time::timeout(Duration::from_secs(120), async {
        let mut out = Vec::new();
        for t in tasks {
            out.push(t.await.unwrap());
        }
        out
    })
    .await
    .expect("no deadlock");
    let (mut ok, mut full, mut batched) = (0, 0, 0);
    for (r, m, res) in results {
        match res {
            Ok(inf) => {
                ok += 1;
                assert_eq!(inf.output.len(), 320 * 240);
                let want = prior_value(r, m);
                let worst = inf
                    .output
                    .iter()
                    .map(|v| (v - want).abs())
                    .fold(0.0, f32::max);
                assert!(
                    worst < 1e-5,
                    "job (r={r}, m={m}) got another job's map: {worst}"
                );
                assert!((1..=4).contains(&inf.batch));
                if inf.batch > 1 {
                    batched += 1;
                }
            }
            Err(EngineError::QueueFull { .. }) => full += 1,
            Err(e) => panic!("unexpected {e:?}"),
        }
    }
    assert_eq!(ok + full, 64);
    assert!(ok >= 8, "{ok}");
    let stats = pool.stats();
    assert_eq!(stats.submitted as usize, ok);
    assert_eq!(stats.started as usize, ok);
    assert_eq!(stats.rejected_full as usize, full);
    eprintln!("storm: {ok} answered, {full} queue-full, {batched} in batches > 1");
}

#[test]
fn batching_gathers_jobs_into_one_run_and_splits_the_output() {
    let mut config = pool_config(1, 16, 4);
    config.batch_wait = Duration::from_secs(2);
    let pool = prior_pool(&config);
    let inputs: Vec<(f32, f32)> = vec![(0.1, 0.9), (0.5, 0.5), (0.9, 0.2), (0.3, 0.0)];
    let rxs: Vec<_> = inputs
        .iter()
        .map(|&(r, m)| pool.submit(constant_input(r, m, 0.5), later(60)).unwrap())
        .collect();
    for (rx, (r, m)) in rxs.into_iter().zip(inputs) {
        let inf = rx.blocking_recv().unwrap().unwrap();
        assert_eq!(inf.batch, 4, "four queued jobs share one run");
        let want = prior_value(r, m);
        assert!(inf.output.iter().all(|v| (v - want).abs() < 1e-5));
    }
}

#[test]
fn requester_gone_during_batch_gathering_is_not_run() {
    let mut config = pool_config(1, 16, 4);
    config.batch_wait = Duration::from_secs(2);
    let pool = prior_pool(&config);
    let kept = pool
        .submit(constant_input(0.2, 0.4, 0.5), later(60))
        .unwrap();
    drop(
        pool.submit(constant_input(0.9, 0.9, 0.5), later(60))
            .unwrap(),
    );
    drop(
        pool.submit(constant_input(0.9, 0.9, 0.5), later(60))
            .unwrap(),
    );
    let inf = kept.blocking_recv().unwrap().unwrap();
    assert_eq!(inf.batch, 1, "the two abandoned jobs did not join the run");
    let want = prior_value(0.2, 0.4);
    assert!(inf.output.iter().all(|v| (v - want).abs() < 1e-5));
    let stats = pool.stats();
    assert_eq!(stats.cancelled, 2);
    assert_eq!(stats.started, 1);
}

#[test]
fn session_job_past_its_deadline_is_answered_without_running() {
    let pool = prior_pool(&pool_config(1, 4, 1));
    let past = Instant::now() - Duration::from_millis(1);
    let err = pool
        .infer_blocking(constant_input(0.5, 0.5, 0.5), past)
        .unwrap_err();
    assert!(
        matches!(err, EngineError::DeadlineExceeded { .. }),
        "{err:?}"
    );
    assert_eq!(err.kind().status(), 504);
    let stats = pool.stats();
    assert_eq!((stats.expired, stats.started), (1, 0));
    // And the pool still serves.
    let inf = pool
        .infer_blocking(constant_input(0.5, 0.5, 0.5), later(30))
        .unwrap();
    assert_eq!(inf.batch, 1);
    assert!(inf.run_time > Duration::ZERO);
}

#[test]
fn wrong_input_length_is_refused_before_queueing() {
    let pool = prior_pool(&pool_config(1, 4, 1));
    let err = pool.infer_blocking(vec![0.0; 10], later(30)).unwrap_err();
    assert!(matches!(err, EngineError::InvalidInput { .. }), "{err:?}");
    assert!(err.to_string().contains("921600"), "{err}");
    assert_eq!(pool.stats().submitted, 0);
}

#[test]
fn shutdown_drains_the_session_queue() {
    let pool = prior_pool(&pool_config(1, 16, 1));
    let rxs: Vec<_> = (0..6)
        .map(|_| {
            pool.submit(constant_input(0.5, 0.1, 0.5), later(60))
                .unwrap()
        })
        .collect();
    pool.close();
    let err = pool
        .infer_blocking(constant_input(0.5, 0.1, 0.5), later(60))
        .unwrap_err();
    assert!(matches!(err, EngineError::ShuttingDown { .. }), "{err:?}");
    assert!(pool.shutdown(Duration::from_secs(30)));
    for rx in rxs {
        assert!(rx.blocking_recv().unwrap().is_ok(), "queued work finished");
    }
}

#[test]
fn manifest_claiming_other_sizes_than_the_graph_is_rejected() {
    let file = prior_onnx_path().display().to_string();
    let err = load_err(
        &manifest_text(
            "small",
            &file,
            "input_size = [320, 240]\noutput_size = [160, 120]",
        ),
        None,
    );
    assert!(matches!(err, EngineError::Manifest { .. }), "{err:?}");
    let text = err.to_string();
    assert!(text.contains("height is 480 in the graph"), "{text}");
    assert!(text.contains("implies 240"), "{text}");

    let err = load_err(
        &manifest_text("outsize", &file, "output_size = [640, 480]"),
        None,
    );
    assert!(err.to_string().contains("output output"), "{err}");

    let err = load_err(&manifest_text("names", &file, "input = \"image\""), None);
    assert!(
        err.to_string().contains("no input named \"image\"")
            && err.to_string().contains("input f32 [?, 3, 480, 640]"),
        "{err}"
    );

    let err = load_err(
        &manifest_text("fixed", &file, "dynamic_batch = false"),
        None,
    );
    assert!(
        err.to_string().contains("set dynamic_batch = true"),
        "{err}"
    );
}

#[test]
fn wrong_graphs_written_here_are_rejected_with_the_reason() {
    let dims4 = [Some(1), Some(3), Some(480), Some(640)];
    let cases: Vec<(Vec<u8>, &str, &str)> = vec![
        (
            identity_model("input", "output", FLOAT, &[None, Some(3), Some(480)]),
            "",
            "rank 4",
        ),
        (
            identity_model("input", "output", FLOAT, &dims4),
            "dynamic_batch = false",
            "output output f32 [1, 3, 480, 640]: channels is 3",
        ),
        (
            identity_model("input", "output", INT64, &dims4),
            "dynamic_batch = false",
            "must be an f32 tensor",
        ),
        (
            identity_model(
                "input",
                "output",
                FLOAT,
                &[Some(2), Some(3), Some(480), Some(640)],
            ),
            "dynamic_batch = false",
            "must be 1, not 2",
        ),
        (
            identity_model("input", "output", FLOAT, &dims4),
            "",
            "the manifest says dynamic_batch = true but the graph's batch dimension is fixed",
        ),
    ];
    for (bytes, extra, needle) in cases {
        let err = load_err(&manifest_text("bad", "model.onnx", extra), Some(&bytes));
        assert!(
            matches!(err, EngineError::Manifest { .. }),
            "{needle}: {err:?}"
        );
        assert!(
            err.to_string().contains(needle),
            "expected {needle:?} in: {err}"
        );
        assert_eq!(err.kind(), ErrorKind::BadParameter);
    }
}

#[test]
fn missing_or_corrupt_onnx_files_are_clear_errors() {
    let err = load_err(&manifest_text("gone", "model.onnx", ""), None);
    assert!(matches!(err, EngineError::ModelLoad { .. }), "{err:?}");
    let text = err.to_string();
    assert!(
        text.contains("cannot read the model file") && text.contains("model.onnx"),
        "{text}"
    );
    assert_eq!(err.kind(), ErrorKind::Unavailable);

    let err = load_err(
        &manifest_text("garbage", "model.onnx", ""),
        Some(b"this is not a protobuf model at all"),
    );
    assert!(matches!(err, EngineError::ModelLoad { .. }), "{err:?}");
    assert!(
        err.to_string().contains("garbage could not be loaded"),
        "{err}"
    );
}

#[test]
fn registry_keeps_good_models_beside_failed_ones() {
    require_ort();
    let file = prior_onnx_path().display().to_string();
    let good = model_dir(&manifest_text("prior-copy", &file, ""), None);
    let bad = model_dir(&manifest_text("broken", "model.onnx", ""), Some(b"junk"));
    let reserved = model_dir(&manifest_text("prior", &file, ""), None);
    let dup = model_dir(&manifest_text("prior-copy", &file, ""), None);
    let nothing = tempfile::tempdir().unwrap();
    let paths = vec![
        good.path().to_path_buf(),
        bad.path().to_path_buf(),
        reserved.path().to_path_buf(),
        dup.path().to_path_buf(),
        nothing.path().to_path_buf(),
    ];
    let options = RegistryOptions {
        pool: pool_config(1, 4, 1),
        embedded_prior: true,
    };
    let registry = Registry::load(&paths, &options);

    let pool = registry.get("prior-copy").unwrap();
    let inf = pool.infer(constant_input(0.4, 0.2, 0.5), later(30));
    let inf = tokio::runtime::Runtime::new()
        .unwrap()
        .block_on(inf)
        .unwrap();
    assert!((inf.output[0] - prior_value(0.4, 0.2)).abs() < 1e-5);
    assert!(
        registry.get(EMBEDDED_PRIOR_NAME).is_ok(),
        "the embedded prior is served too"
    );

    let err = registry.get("broken").unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Unavailable);
    let err = registry.get("nope").unwrap_err();
    assert_eq!(err.kind(), ErrorKind::NotFound);
    assert!(
        err.to_string().contains("prior-copy"),
        "lists what exists: {err}"
    );
    assert!(matches!(
        registry.status("prior"),
        Some(ModelStatus::Failed(_))
    ));
    let prior_reason = registry.get("prior").unwrap_err().to_string();
    assert!(
        prior_reason.contains("reserved for the native prior"),
        "{prior_reason}"
    );

    let reasons = registry.ready().unwrap_err();
    assert_eq!(reasons.len(), 4, "{reasons:#?}");
    assert!(
        reasons.iter().any(|r| r.contains("already taken")),
        "{reasons:#?}"
    );
    assert!(
        reasons.iter().any(|r| r.contains("manifest.toml")),
        "{reasons:#?}"
    );

    let list = registry.list();
    assert_eq!(list.len(), 6);
    let json = serde_json::to_value(&list).unwrap();
    let copy = json
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == "prior-copy")
        .unwrap();
    assert_eq!(copy["status"], "ready");
    assert_eq!(copy["pool"]["workers"], 1);
    assert_eq!(copy["pool"]["queue_capacity"], 4);
    assert_eq!(copy["pool"]["queue_depth"], 0);
    assert_eq!(
        copy["manifest"]["input_size"],
        serde_json::json!([640, 480])
    );
    assert_eq!(copy["manifest"]["convention"], "inverse-relative");
    let broken = json
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == "broken")
        .unwrap();
    assert_eq!(broken["status"], "failed");
    assert!(
        broken["error"]
            .as_str()
            .unwrap()
            .contains("could not be loaded")
    );

    assert!(registry.shutdown(Duration::from_secs(10)));
    let closed = registry.ready().unwrap_err();
    assert!(
        closed.iter().any(|r| r.contains("shutting down")),
        "{closed:#?}"
    );
}

#[test]
fn registry_of_only_the_embedded_prior_is_ready() {
    require_ort();
    let registry = Registry::load(
        &[],
        &RegistryOptions {
            pool: pool_config(1, 4, 1),
            embedded_prior: true,
        },
    );
    registry.ready().unwrap();
    assert_eq!(registry.names(), vec![EMBEDDED_PRIOR_NAME.to_string()]);
    let info = registry.runtime().unwrap();
    assert!(info.path.ends_with("libonnxruntime.so"), "{info:?}");
    assert!(!info.build_info.is_empty());
}

#[test]
fn open_resolves_the_cli_model_names() {
    require_ort();
    let config = pool_config(1, 4, 1);
    let embedded = Registry::open(EMBEDDED_PRIOR_NAME, &config).unwrap();
    assert_eq!(embedded.name(), EMBEDDED_PRIOR_NAME);
    let folder = Registry::open(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models/prior")
            .display()
            .to_string(),
        &config,
    )
    .unwrap();
    let a = embedded
        .infer_blocking(constant_input(0.7, 0.1, 0.5), later(30))
        .unwrap();
    let b = folder
        .infer_blocking(constant_input(0.7, 0.1, 0.5), later(30))
        .unwrap();
    assert_eq!(a.output, b.output);
    for spec in ["prior", "/no/such/model"] {
        let err = Registry::open(spec, &config).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::NotFound, "{spec}: {err}");
        assert!(err.to_string().contains(EMBEDDED_PRIOR_NAME), "{err}");
    }
    let file = prior_onnx_path().display().to_string();
    let reserved = model_dir(&manifest_text("prior", &file, ""), None);
    let err = Registry::open(reserved.path().to_str().unwrap(), &config).unwrap_err();
    assert!(err.to_string().contains("reserved"), "{err}");
}
