//! `aquadepth serve`: logging, the tokio runtime, the pipeline services, the HTTP server and
//! signal handling. Prints `listening on ADDR` (to stderr, and in the log) once bound, so
//! scripts and tests started with `--addr 127.0.0.1:0` can find the port.

use std::time::{Duration, Instant};

use anyhow::Context;

use crate::config::{LogFormat, ServeConfig};
use crate::http::{self, AppState, Phase, auth::ApiKeys};

/// Logs go to stderr; `RUST_LOG` overrides the default `info` filter.
fn init_logging(format: LogFormat) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    use std::io::IsTerminal;
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal());
    let _ = match format {
        LogFormat::Text => builder.try_init(),
        LogFormat::Json => builder.json().flatten_event(true).with_current_span(true).with_span_list(false).try_init(),
    };
}

pub fn run(cfg: ServeConfig) -> anyhow::Result<()> {
    init_logging(cfg.log_format);
    let keys = match &cfg.api_keys_file {
        Some(path) => Some(ApiKeys::load(path)?),
        None => None,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("aquadepth-http")
        .build()
        .context("cannot start the tokio runtime")?;
    runtime.block_on(async move {
        let metrics = http::metrics::install();
        let grace = Duration::from_secs(cfg.shutdown_grace_s);
        let listener = tokio::net::TcpListener::bind(cfg.addr)
            .await
            .with_context(|| format!("cannot listen on {}", cfg.addr))?;
        let addr = listener.local_addr()?;
        if let Some(keys) = &keys {
            tracing::info!(keys = keys.len(), "API keys required (except /healthz and /readyz)");
        }
        let state = AppState::new(cfg, keys, metrics);
        state.set_phase(Phase::Ready);
        eprintln!("listening on {addr}");
        tracing::info!(%addr, "listening");
        http::serve(listener, state, http::shutdown::signal()).await.context("server error")?;
        let _ = (grace, Instant::now());
        tracing::info!("stopped");
        anyhow::Ok(())
    })?;
    // Blocking pool threads that are still busy past the grace period must not keep the
    // process alive.
    runtime.shutdown_timeout(Duration::from_millis(200));
    Ok(())
}
