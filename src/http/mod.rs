//! The HTTP layer (SPEC §4, §5): a thin axum router over [`crate::pipeline`].
//!
//! Handlers parse the request (query, raw body or multipart, content negotiation), call the
//! shared pipeline operation, and write the response and its headers; all CPU work happens in
//! the pipeline's pools, never on the reactor threads. Middleware, outermost first:
//! lingering close (an unread request body is still read, so early answers reach the client)
//! → request id + tracing span → request metrics → problem+json for every error → panic
//! containment (500, the process stays up) → request time limit → API keys → body limit, with
//! the body deadline between the metrics and the problem layers. Connections are accepted and
//! timed by [`conn`] (cap, header/idle/send deadlines), not by `axum::serve`.
//!
//! [`serve`] runs the router on a bound listener until a shutdown future resolves, then flips
//! readiness to draining, lets in-flight requests finish within the grace period, and returns.

use std::future::Future;
use std::time::{Duration, Instant};

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::middleware::{from_fn, from_fn_with_state};
use axum::routing::{get, post};
use tokio::net::TcpListener;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::TimeoutLayer;

pub mod auth;
pub mod budget;
pub mod conn;
pub mod console;
pub mod deadline;
pub mod depth;
pub mod enhance;
pub mod evaluate;
pub mod evaluate_enhance;
pub mod headers;
pub mod health;
pub mod input;
pub mod layers;
pub mod linger;
pub mod metrics;
pub mod models;
pub mod openapi;
pub mod problem;
pub mod shutdown;
pub mod sources;
pub mod state;
pub mod stream;

pub use state::{AppState, Phase};

/// Every route the server answers, as (method, path). `/docs` also serves `/docs/` and the
/// Swagger UI's assets below it.
pub const ROUTES: &[(&str, &str)] = &[
    ("POST", "/enhance"),
    ("POST", "/depth"),
    ("POST", "/evaluate"),
    ("GET", "/healthz"),
    ("GET", "/readyz"),
    ("GET", "/models"),
    ("GET", "/metrics"),
    ("GET", "/openapi.json"),
    ("GET", "/docs"),
    ("GET", "/stream"),
    ("GET", "/sources"),
    ("GET", "/sources/{name}"),
    ("GET", "/sources/{name}/watch"),
    ("GET", "/"),
];

/// Headroom added to the queue timeout for the whole-request time limit (upload, decode,
/// encode); a request past it is answered 504 and its work is dropped.
pub const REQUEST_TIME_HEADROOM: Duration = Duration::from_secs(60);

/// The routes, without middleware. Tests may add routes before [`with_middleware`].
pub fn routes(state: &AppState) -> Router<AppState> {
    // Work endpoints refuse new requests at once while draining, then admit the body against
    // the memory budget (route layers run last-added first).
    let work = Router::new()
        .route("/enhance", post(enhance::enhance))
        .route("/depth", post(depth::depth))
        .route("/evaluate", post(evaluate::evaluate))
        .route("/stream", get(stream::stream))
        .route("/sources/{name}/watch", get(sources::watch))
        .route_layer(from_fn_with_state(state.clone(), budget::admit_body))
        .route_layer(from_fn_with_state(
            state.clone(),
            layers::refuse_while_draining,
        ));
    work.merge(console::routes())
        .route("/healthz", get(health::healthz))
        .route("/models", get(models::models))
        .route("/sources", get(sources::list))
        .route("/sources/{name}", get(sources::one))
        .route("/readyz", get(health::readyz))
        .route("/metrics", get(metrics::metrics_handler))
        .route("/openapi.json", get(openapi::openapi_json))
        .merge(openapi::swagger_ui())
}

/// Wrap routes in the service's middleware and bind the state.
pub fn with_middleware(routes: Router<AppState>, state: AppState) -> Router {
    let cfg = state.config();
    let request_time =
        Duration::from_millis(cfg.queue_timeout_ms).saturating_add(REQUEST_TIME_HEADROOM);
    let max_body = cfg.max_body_bytes;
    // `Router::layer` wraps each route after matching, so the last layer added runs first.
    routes
        .fallback(|| async { StatusCode::NOT_FOUND })
        .layer(DefaultBodyLimit::max(max_body))
        .layer(RequestBodyLimitLayer::new(max_body))
        .layer(from_fn_with_state(state.clone(), auth::require_key))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::GATEWAY_TIMEOUT,
            request_time,
        ))
        .layer(CatchPanicLayer::custom(layers::panic_response))
        .layer(from_fn(layers::problem_errors))
        // a body that stops keeping up is answered 408 here, its work dropped (see `deadline`)
        .layer(from_fn_with_state(state.clone(), deadline::body_deadline))
        .layer(from_fn(metrics::track))
        .layer(from_fn(layers::request_id))
        // outermost: whatever was answered before the body was read, the body is still read
        // and dropped, so the answer reaches a client that is still writing (see `linger`)
        .layer(from_fn_with_state(state.clone(), linger::linger))
        .with_state(state)
}

/// The whole application.
pub fn router(state: AppState) -> Router {
    with_middleware(routes(&state), state)
}

/// Serve `router` on `listener` until `shutdown` resolves; then readiness turns 503 at once,
/// new connections stop, and in-flight requests get `grace` to finish. Returns when they
/// have (or when the grace period is over, logging how it ended).
pub async fn serve_router(
    listener: TcpListener,
    router: Router,
    state: AppState,
    grace: Duration,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let (began_tx, began_rx) = tokio::sync::oneshot::channel::<Instant>();
    let drain_state = state.clone();
    let signal = async move {
        shutdown.await;
        drain_state.set_phase(Phase::Draining);
        tracing::info!("draining: /readyz answers 503, in-flight requests are finishing");
        let _ = began_tx.send(Instant::now());
    };
    let limits = *state.conn_limits();
    // Live camera sources run beside the server: ffmpeg starts now, processing once the
    // models are loaded; draining stops them (every ffmpeg killed and reaped).
    let sources = {
        let state = state.clone();
        let stop = tokio_util::sync::CancellationToken::new();
        let stopper = stop.clone();
        let draining = state.draining();
        tokio::spawn(async move {
            draining.await;
            stopper.cancel();
        });
        tokio::spawn(async move {
            let hub = state.sources().clone();
            hub.run(state.services_installed(), stop).await;
        })
    };
    let server = conn::serve_connections(listener, router, limits, signal);
    // Upgraded `/stream` connections are not followed by axum's graceful shutdown: they close
    // themselves once draining starts (after their frame in work), and are waited for here.
    let streams_state = state.clone();
    let server = async move {
        let res = server.await;
        streams_state.streams_closed().await;
        let _ = sources.await;
        res
    };
    let deadline = async move {
        match began_rx.await {
            Ok(_) => tokio::time::sleep(grace).await,
            Err(_) => std::future::pending().await,
        }
    };
    tokio::select! {
        res = server => {
            tracing::info!("all connections closed");
            res
        }
        () = deadline => {
            tracing::warn!(grace_s = grace.as_secs_f64(), "grace period over with requests still in flight; closing");
            Ok(())
        }
    }
}

/// [`serve_router`] with the application's router and the configured grace period.
pub async fn serve(
    listener: TcpListener,
    state: AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let grace = Duration::from_secs(state.config().shutdown_grace_s);
    serve_router(listener, router(state.clone()), state, grace, shutdown).await
}
