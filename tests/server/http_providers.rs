//! Execution providers on a CPU-only machine (`engine::providers`): `cuda,cpu` falls back to
//! the CPU and says why; `cuda` alone fails that model with the reason in `/models` and
//! `/readyz` while the native prior stays served; `/models` and the metrics report the
//! provider each pool really runs on; a bad list is a usage error.

use crate::http_support::{Server, png, scene};

fn repo_prior() -> String {
    format!("{}/models/prior", env!("CARGO_MANIFEST_DIR"))
}

fn model<'a>(models: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    models["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == name)
        .unwrap_or_else(|| panic!("{name} in {models}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cuda_then_cpu_falls_back_to_the_cpu_and_reports_it() {
    let prior = repo_prior();
    let s = Server::start(&[
        "--models",
        &prior,
        "--execution-providers",
        "cuda,cpu",
        "--workers",
        "1",
    ])
    .await;
    let models = s.models().await;
    let m = model(&models, "prior-onnx");
    assert_eq!(m["status"], "ready", "{m}");
    assert_eq!(m["execution_provider"], "cpu", "{m}");
    assert_eq!(model(&models, "prior")["execution_provider"], "native");
    let res = s
        .post_png("/depth?model=prior-onnx&format=npy", png(&scene(64, 48)))
        .await;
    assert_eq!(res.status(), 200);
    let metrics = s.get_text("/metrics").await;
    assert!(
        metrics
            .contains("aquadepth_inference_seconds_count{model=\"prior-onnx\",provider=\"cpu\"}"),
        "{metrics}"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cuda_alone_fails_that_model_clearly_and_the_rest_is_served() {
    let prior = repo_prior();
    let s = Server::start(&["--models", &prior, "--execution-providers", "cuda"]).await;
    let models = s.models().await;
    let m = model(&models, "prior-onnx");
    assert_eq!(m["status"], "failed", "{m}");
    let why = m["error"].as_str().unwrap();
    assert!(why.contains("no execution provider of [cuda]"), "{why}");
    assert!(why.contains("without the CUDA provider"), "{why}");
    // A configured model that failed makes the service unready, with the reason.
    let res = s.client.get(s.url("/readyz")).send().await.unwrap();
    assert_eq!(res.status(), 503);
    let body: serde_json::Value = res.json().await.unwrap();
    assert!(
        body.to_string().contains("without the CUDA provider"),
        "{body}"
    );
    // The model itself answers 503 with the reason; the native prior is still served.
    let res = s
        .post_png("/depth?model=prior-onnx", png(&scene(64, 48)))
        .await;
    assert_eq!(res.status(), 503);
    let p: serde_json::Value = res.json().await.unwrap();
    assert!(p["detail"].as_str().unwrap().contains("CUDA"), "{p}");
    let res = s.post_png("/depth?model=prior", png(&scene(64, 48))).await;
    assert_eq!(res.status(), 200);
    s.stop().await;
}

#[test]
fn a_bad_provider_list_is_a_usage_error() {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_aquadepth"))
        .args(["serve", "--execution-providers", "cuda,gpu"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("unknown execution provider 'gpu'"), "{err}");
}
