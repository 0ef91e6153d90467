//! HTTP integration tests against real in-process servers on 127.0.0.1:0, and the deployment
//! manifests (Docker, Kubernetes) checked against the router. One test binary for the suite
//! to link once; nextest runs every test in its own process.

mod client_batch;
mod client_stream;
mod deploy_manifests;
mod http_api;
mod http_console;
mod http_errors;
mod http_evaluate_files;
mod http_load;
mod http_mask;
mod http_ops;
mod http_points;
mod http_providers;
mod http_quality;
mod http_seathru;
mod http_shutdown;
mod http_slow;
mod http_sources;
mod http_stream;
mod http_support;
mod http_uploads;
