//! Operational routes and cross-cutting behaviour: health, readiness, models, metrics, the
//! OpenAPI document and Swagger UI, request ids, API keys, panics, draining, 404/405.

use crate::http_support;

use aquadepth::http::{self, Phase, ROUTES};
use axum::routing::get;
use http_support::{Server, png, problem, scene};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_ready_and_models() {
    let s = Server::start(&[]).await;
    let res = s.client.get(s.url("/healthz")).send().await.unwrap();
    assert_eq!(res.status(), 200);
    let body: serde_json::Value = res.json().await.unwrap();
    assert_eq!(body["status"], "ok");

    let res = s.client.get(s.url("/readyz")).send().await.unwrap();
    assert_eq!(res.status(), 200);
    let body: serde_json::Value = res.json().await.unwrap();
    assert_eq!(body["ready"], true);
    assert_eq!(body["phase"], "ready");
    assert_eq!(body["reasons"], serde_json::json!([]));

    let body = s.models().await;
    assert_eq!(body["default_model"], "prior");
    let prior = body["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == "prior")
        .expect("prior listed");
    assert_eq!(prior["status"], "ready");
    assert_eq!(prior["backend"], "native");
    assert_eq!(prior["convention"], "inverse-relative");
    assert_eq!(prior["queue_capacity"], 32);
    assert!(prior["workers"].as_u64().unwrap() >= 1);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn readiness_reports_starting_and_draining_and_work_is_refused_while_draining() {
    let s = Server::start(&[]).await;
    s.state.set_phase(Phase::Starting);
    let res = s.client.get(s.url("/readyz")).send().await.unwrap();
    assert_eq!(res.status(), 503);
    assert_eq!(res.headers()["content-type"], "application/json");
    let body: serde_json::Value = res.json().await.unwrap();
    assert_eq!(body["ready"], false);
    assert!(
        body["reasons"][0].as_str().unwrap().starts_with("starting"),
        "{body}"
    );

    s.state.set_phase(Phase::Draining);
    let res = s.client.get(s.url("/readyz")).send().await.unwrap();
    assert_eq!(res.status(), 503);
    let body: serde_json::Value = res.json().await.unwrap();
    assert_eq!(body["phase"], "draining");
    assert!(
        body["reasons"][0].as_str().unwrap().contains("draining"),
        "{body}"
    );

    // New work is refused at once with Retry-After; liveness stays up.
    let res = s.post_png("/enhance", png(&scene(16, 16))).await;
    assert_eq!(res.headers()["retry-after"], "1");
    let body = problem(res, 503).await;
    assert_eq!(body["code"], "overloaded");
    assert_eq!(
        s.client
            .get(s.url("/healthz"))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
    // Draining is final.
    s.state.set_phase(Phase::Ready);
    assert_eq!(s.state.phase(), Phase::Draining);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_json_equals_the_committed_file_and_documents_every_route() {
    let s = Server::start(&[]).await;
    let res = s.client.get(s.url("/openapi.json")).send().await.unwrap();
    assert_eq!(res.status(), 200);
    assert_eq!(res.headers()["content-type"], "application/json");
    let served = res.text().await.unwrap();
    let committed =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi/openapi.json"))
            .expect("openapi/openapi.json is committed");
    assert!(
        served == committed,
        "openapi/openapi.json is stale: regenerate it with `cargo run -- openapi -o openapi/openapi.json`"
    );
    assert_eq!(served, http::openapi::document_json());

    let doc: serde_json::Value = serde_json::from_str(&served).unwrap();
    assert_eq!(doc["openapi"], "3.1.0");
    for (method, path) in ROUTES {
        let op = &doc["paths"][path][method.to_ascii_lowercase()];
        assert!(op.is_object(), "{method} {path} is not documented");
        assert!(
            ["200", "303", "101"]
                .iter()
                .any(|s| op["responses"][s].is_object()),
            "{method} {path}"
        );
    }
    for path in ["/enhance", "/depth", "/evaluate"] {
        let op = &doc["paths"][path]["post"];
        for status in ["400", "401", "413", "415", "422", "500", "503", "504"] {
            assert!(op["responses"][status].is_object(), "{path} lacks {status}");
        }
        assert!(
            op["requestBody"]["content"]["multipart/form-data"].is_object(),
            "{path}"
        );
        assert!(
            op["parameters"].as_array().is_some_and(|p| !p.is_empty()),
            "{path} documents its query"
        );
    }
    let depth_headers = &doc["paths"]["/depth"]["post"]["responses"]["200"]["headers"];
    for h in [
        "X-Model",
        "X-Depth-Convention",
        "X-Depth-Min",
        "X-Depth-Max",
        "X-Depth-Scale",
        "Server-Timing",
        "x-request-id",
    ] {
        assert!(depth_headers[h].is_object(), "/depth 200 lacks header {h}");
    }
    assert!(doc["components"]["responses"]["E503"]["headers"]["Retry-After"].is_object());
    assert!(doc["components"]["schemas"]["Problem"].is_object());
    assert_eq!(
        doc["components"]["securitySchemes"]["bearer"]["scheme"],
        "bearer"
    );
    assert_eq!(
        doc["paths"]["/healthz"]["get"]["security"],
        serde_json::json!([{}])
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn swagger_ui_is_served_from_vendored_assets() {
    let s = Server::start(&[]).await;
    let client = reqwest::Client::builder()
        .no_proxy()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap();
    let res = client.get(s.url("/docs")).send().await.unwrap();
    assert_eq!(res.status(), 303);
    assert_eq!(res.headers()["location"], "/docs/");
    let res = s.client.get(s.url("/docs/")).send().await.unwrap();
    assert_eq!(res.status(), 200);
    let html = res.text().await.unwrap();
    assert!(html.contains("swagger-ui"), "{html}");
    assert!(
        !html.contains("cdn") && !html.contains("unpkg"),
        "no CDN: {html}"
    );
    let res = s
        .client
        .get(s.url("/docs/swagger-initializer.js"))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert!(res.text().await.unwrap().contains("/openapi.json"));
    let res = s
        .client
        .get(s.url("/docs/swagger-ui-bundle.js"))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    assert!(res.bytes().await.unwrap().len() > 100_000);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn request_ids_are_echoed_or_generated_on_every_response() {
    let s = Server::start(&[]).await;
    let res = s
        .client
        .get(s.url("/healthz"))
        .header("x-request-id", "robot-7.frame-42")
        .send()
        .await
        .unwrap();
    assert_eq!(res.headers()["x-request-id"], "robot-7.frame-42");
    let res = s.client.get(s.url("/healthz")).send().await.unwrap();
    let id = res.headers()["x-request-id"].to_str().unwrap();
    assert_eq!(uuid::Uuid::parse_str(id).unwrap().get_version_num(), 4);
    // An unsafe id is replaced, not echoed.
    let res = s
        .client
        .get(s.url("/healthz"))
        .header("x-request-id", "a b")
        .send()
        .await
        .unwrap();
    assert_ne!(res.headers()["x-request-id"], "a b");
    // Errors carry it too, in the header and the problem body.
    let res = s
        .client
        .get(s.url("/nope"))
        .header("x-request-id", "mine-1")
        .send()
        .await
        .unwrap();
    assert_eq!(res.headers()["x-request-id"], "mine-1");
    let body = problem(res, 404).await;
    assert_eq!(body["request_id"], "mine-1");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_route_and_wrong_method_are_problems() {
    let s = Server::start(&[]).await;
    let body = problem(
        s.client.get(s.url("/no/such/route")).send().await.unwrap(),
        404,
    )
    .await;
    assert_eq!(body["code"], "not-found");
    let res = s.client.get(s.url("/enhance")).send().await.unwrap();
    assert_eq!(res.headers()["allow"], "POST");
    let body = problem(res, 405).await;
    assert_eq!(body["code"], "method-not-allowed");
    let res = s.client.delete(s.url("/healthz")).send().await.unwrap();
    problem(res, 405).await;
    assert_eq!(
        s.client
            .get(s.url("/healthz"))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn api_keys_guard_everything_but_probes() {
    let s = Server::start_with_keys("# robots\nk-alpha\n\n k-beta \n", &[]).await;

    // Missing key.
    let res = s.client.get(s.url("/models")).send().await.unwrap();
    assert!(
        res.headers()["www-authenticate"]
            .to_str()
            .unwrap()
            .starts_with("Bearer")
    );
    let body = problem(res, 401).await;
    assert_eq!(body["code"], "unauthorized");
    // Wrong key, and a key of another scheme.
    let res = s
        .client
        .get(s.url("/models"))
        .bearer_auth("k-gamma")
        .send()
        .await
        .unwrap();
    assert!(
        res.headers()["www-authenticate"]
            .to_str()
            .unwrap()
            .contains("invalid_token")
    );
    problem(res, 401).await;
    let res = s
        .client
        .get(s.url("/metrics"))
        .header("authorization", "Basic azphbHBoYQ==")
        .send()
        .await
        .unwrap();
    problem(res, 401).await;
    let res = s.post_png("/depth", png(&scene(8, 8))).await;
    problem(res, 401).await;
    // Probes stay open.
    assert_eq!(
        s.client
            .get(s.url("/healthz"))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
    assert_eq!(
        s.client
            .get(s.url("/readyz"))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
    // Either key works afterwards.
    for key in ["k-alpha", "k-beta"] {
        let res = s
            .client
            .get(s.url("/models"))
            .bearer_auth(key)
            .send()
            .await
            .unwrap();
        assert_eq!(res.status(), 200, "{key}");
    }
    let res = s
        .client
        .get(s.url("/openapi.json"))
        .header("authorization", "bearer k-alpha")
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), 200);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicking_handler_is_a_500_problem_and_the_server_stays_up() {
    let s = Server::start_with(&[], |r| {
        r.route(
            "/boom",
            get(|| async {
                if std::hint::black_box(true) {
                    panic!("deliberate test panic");
                }
                "unreachable"
            }),
        )
    })
    .await;
    for _ in 0..3 {
        let body = problem(s.client.get(s.url("/boom")).send().await.unwrap(), 500).await;
        assert_eq!(body["code"], "internal");
        assert!(
            !body["detail"].as_str().unwrap().contains("deliberate"),
            "panic text is not leaked"
        );
    }
    assert_eq!(
        s.client
            .get(s.url("/healthz"))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_count_requests_by_endpoint_and_status() {
    let s = Server::start(&[]).await;
    for _ in 0..2 {
        s.client.get(s.url("/healthz")).send().await.unwrap();
    }
    s.client
        .get(s.url("/definitely-missing"))
        .send()
        .await
        .unwrap();
    let res = s.client.get(s.url("/metrics")).send().await.unwrap();
    assert_eq!(res.status(), 200);
    assert!(
        res.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/plain")
    );
    let text = res.text().await.unwrap();
    let count = |needle: &str| -> f64 {
        text.lines()
            .find(|l| {
                l.starts_with("aquadepth_http_requests_total{")
                    && needle.split(',').all(|n| l.contains(n))
            })
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0)
    };
    // The recorder is process-wide (other tests' servers add to it): at least ours.
    assert!(
        count("endpoint=\"/healthz\",method=\"GET\",status=\"200\"") >= 2.0,
        "{text}"
    );
    assert!(
        count("endpoint=\"unmatched\",method=\"GET\",status=\"404\"") >= 1.0,
        "{text}"
    );
    assert!(
        text.contains("# TYPE aquadepth_http_request_duration_seconds histogram"),
        "{text}"
    );
    assert!(text.contains("aquadepth_http_request_duration_seconds_bucket{endpoint=\"/healthz\",method=\"GET\",le=\"0.005\"}"));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_configured_model_that_fails_makes_readyz_503_but_the_rest_serves() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = dir.path().join("manifest.toml");
    std::fs::write(&manifest, "name = \"broken\"\nthis is not toml [").unwrap();
    let s = Server::start(&["--models", manifest.to_str().unwrap()]).await;
    let res = s.client.get(s.url("/readyz")).send().await.unwrap();
    assert_eq!(res.status(), 503);
    let body: serde_json::Value = res.json().await.unwrap();
    assert_eq!(body["ready"], false);
    assert_eq!(
        body["phase"], "ready",
        "the server runs; a model is what is missing"
    );
    let reasons = body["reasons"].as_array().unwrap();
    assert!(
        reasons
            .iter()
            .any(|r| r.as_str().unwrap().contains("manifest.toml")),
        "{body}"
    );

    let models = s.models().await;
    let failed = models["models"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["status"] == "failed")
        .expect("listed as failed");
    assert!(
        failed["error"].as_str().is_some_and(|e| !e.is_empty()),
        "{failed}"
    );

    // The native prior still serves.
    let res = s.post_png("/depth", png(&scene(16, 16))).await;
    assert_eq!(res.status(), 200);
    s.stop().await;
}
