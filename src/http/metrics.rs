//! Prometheus metrics: the process-wide recorder (installed once, without the exporter's own
//! HTTP listener — `/metrics` is served by our router), the per-request counter and latency
//! histogram, and the `/metrics` handler. The engine records its queue, inference, batch and
//! rejection metrics through the same `metrics` facade, so they appear here too.

use std::sync::OnceLock;
use std::time::{Duration, Instant};

use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderValue, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};

use super::state::AppState;

/// Requests answered, by endpoint (route template or `unmatched`), method and status.
pub const REQUESTS_TOTAL: &str = "aquadepth_http_requests_total";
/// Time from the request reaching the router to the response head, by endpoint and method.
pub const REQUEST_SECONDS: &str = "aquadepth_http_request_duration_seconds";
/// Requests being handled now.
pub const IN_FLIGHT: &str = "aquadepth_http_requests_in_flight";

/// Latency buckets (seconds): 1 ms … 30 s, dense where frames are served.
const SECONDS_BUCKETS: &[f64] = &[
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.075, 0.1, 0.15, 0.25, 0.5, 0.75, 1.0, 2.5, 5.0,
    10.0, 30.0,
];
const BATCH_BUCKETS: &[f64] = &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0];

static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();

/// The global recorder's handle, installing it on first use. Idempotent, so several servers
/// in one process (tests) share it. If some other recorder was installed first, we still
/// return a working (but detached) handle so the server runs; `/metrics` is then empty.
pub fn install() -> PrometheusHandle {
    HANDLE
        .get_or_init(|| {
            let builder = || {
                PrometheusBuilder::new()
                    .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), SECONDS_BUCKETS)
                    .and_then(|b| b.set_buckets_for_metric(Matcher::Full("aquadepth_batch_size".into()), BATCH_BUCKETS))
                    .expect("non-empty bucket lists")
            };
            let handle = match builder().install_recorder() {
                Ok(handle) => handle,
                Err(err) => {
                    tracing::warn!(%err, "a metrics recorder was already installed; /metrics will be empty");
                    builder().build_recorder().handle()
                }
            };
            describe();
            // Histograms are kept in rolling windows that need periodic upkeep.
            let upkeep = handle.clone();
            std::thread::Builder::new()
                .name("metrics-upkeep".into())
                .spawn(move || {
                    loop {
                        std::thread::sleep(Duration::from_secs(5));
                        upkeep.run_upkeep();
                    }
                })
                .ok();
            handle
        })
        .clone()
}

fn describe() {
    metrics::describe_counter!(
        REQUESTS_TOTAL,
        "HTTP requests answered, by endpoint, method and status"
    );
    metrics::describe_histogram!(
        REQUEST_SECONDS,
        metrics::Unit::Seconds,
        "HTTP request latency"
    );
    metrics::describe_gauge!(IN_FLIGHT, "HTTP requests being handled");
    metrics::describe_gauge!("aquadepth_queue_depth", "Jobs waiting in a pool's queue");
    metrics::describe_histogram!(
        "aquadepth_queue_wait_seconds",
        metrics::Unit::Seconds,
        "Time a job waited in a queue"
    );
    metrics::describe_histogram!(
        "aquadepth_inference_seconds",
        metrics::Unit::Seconds,
        "ONNX Runtime run time per batch"
    );
    metrics::describe_histogram!("aquadepth_batch_size", "Jobs per inference run");
    metrics::describe_counter!(
        "aquadepth_rejections_total",
        "Jobs refused or dropped, by pool and reason"
    );
    use super::stream;
    metrics::describe_gauge!(stream::STREAMS_OPEN, "Open /stream connections");
    metrics::describe_counter!(stream::FRAMES_RECEIVED, "Frames received over /stream");
    metrics::describe_counter!(
        stream::FRAMES_ANSWERED,
        "Frames answered over /stream with an output"
    );
    metrics::describe_counter!(
        stream::FRAMES_FAILED,
        "Frames answered over /stream with a problem"
    );
    metrics::describe_counter!(
        stream::FRAMES_DROPPED,
        "Frames replaced by a newer one on /stream and never answered"
    );
}

/// Middleware: count every response and time it. The endpoint label is the matched route
/// template (bounded cardinality), or `unmatched` for unknown paths.
pub async fn track(req: Request, next: Next) -> Response {
    let endpoint = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_owned())
        .unwrap_or_else(|| "unmatched".to_owned());
    let method = req.method().as_str().to_owned();
    let start = Instant::now();
    let gauge = metrics::gauge!(IN_FLIGHT);
    gauge.increment(1.0);
    let res = next.run(req).await;
    gauge.decrement(1.0);
    let status = res.status().as_u16().to_string();
    metrics::counter!(REQUESTS_TOTAL, "endpoint" => endpoint.clone(), "method" => method.clone(), "status" => status)
        .increment(1);
    metrics::histogram!(REQUEST_SECONDS, "endpoint" => endpoint, "method" => method)
        .record(start.elapsed().as_secs_f64());
    res
}

/// `GET /metrics`
#[utoipa::path(
    get,
    path = "/metrics",
    tag = "operations",
    summary = "Prometheus metrics",
    description = "Prometheus text exposition (version 0.0.4): `aquadepth_http_requests_total{endpoint,method,status}`, \
        `aquadepth_http_request_duration_seconds{endpoint,method}`, `aquadepth_http_requests_in_flight`, and the engine's \
        `aquadepth_queue_depth{pool}`, `aquadepth_queue_wait_seconds{pool}`, `aquadepth_inference_seconds{model}`, \
        `aquadepth_batch_size{model}`, `aquadepth_rejections_total{pool,reason}`, and for `/stream` \
        `aquadepth_streams_open`, `aquadepth_stream_frames_{received,answered,failed,dropped}_total`.",
    responses(
        (status = 200, description = "Prometheus text exposition", content_type = "text/plain; version=0.0.4", body = String),
    )
)]
pub async fn metrics_handler(State(state): State<AppState>) -> Response {
    let body = state.metrics().render();
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
        )],
        body,
    )
        .into_response()
}
