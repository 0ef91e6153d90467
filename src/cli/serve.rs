//! `aquadepth serve`: logging, the tokio runtime, the pipeline services, the HTTP server and
//! signal handling. Prints `listening on ADDR` (to stderr, and in the log) once bound, so
//! scripts and tests started with `--addr 127.0.0.1:0` can find the port.

use std::time::{Duration, Instant};

use anyhow::Context;

use crate::config::{LogFormat, ServeConfig};
use crate::http::{self, AppState, auth::ApiKeys};
use crate::pipeline::Services;

/// Logs go to stderr; `RUST_LOG` overrides the default `info,ort=warn` filter.
fn init_logging(format: LogFormat) {
    use tracing_subscriber::EnvFilter;
    // ONNX Runtime logs every graph transformation at info: keep it to warnings by default.
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,ort=warn"));
    use std::io::IsTerminal;
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal());
    let _ = match format {
        LogFormat::Text => builder.try_init(),
        LogFormat::Json => builder
            .json()
            .flatten_event(true)
            .with_current_span(true)
            .with_span_list(false)
            .try_init(),
    };
}

pub fn run(cfg: ServeConfig) -> anyhow::Result<()> {
    init_logging(cfg.log_format);
    http::conn::Limits::check(&cfg).map_err(super::UsageError)?;
    crate::source::check_config(&cfg.sources, cfg.source_stall_s).map_err(super::UsageError)?;
    let keys = match &cfg.api_keys_file {
        Some(path) => Some(ApiKeys::load(path)?),
        None => None,
    };
    // Before any pool exists: workers apply it to themselves when they start.
    crate::engine::priority::set_worker_nice(cfg.worker_nice);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("aquadepth-http")
        .build()
        .context("cannot start the tokio runtime")?;
    let grace = Duration::from_secs(cfg.shutdown_grace_s);
    let result = runtime.block_on(async move {
        let metrics = http::metrics::install();
        let listener = tokio::net::TcpListener::bind(cfg.addr)
            .await
            .with_context(|| format!("cannot listen on {}", cfg.addr))?;
        let addr = listener.local_addr()?;
        if let Some(keys) = &keys {
            tracing::info!(keys = keys.len(), "API keys required (except /healthz and /readyz)");
        }
        let state = AppState::new(cfg, keys, metrics)?;
        eprintln!("listening on {addr}");
        tracing::info!(%addr, "listening; /readyz answers 503 until the models are loaded");

        // Models load (and warm up) off the reactor while the server already answers probes.
        // A fatal configuration error (e.g. an unknown --default-model) stops the server.
        let (fatal_tx, fatal_rx) = tokio::sync::oneshot::channel::<String>();
        let loader = {
            let state = state.clone();
            tokio::task::spawn_blocking(move || {
                let t = Instant::now();
                match Services::from_config(state.config()) {
                    Ok(services) => {
                        for m in services.models().list() {
                            match &m.error {
                                None => tracing::info!(model = %m.name, source = %m.source, "model ready"),
                                Some(e) => tracing::warn!(model = %m.name, source = %m.source, error = %e, required = m.required, "model could not be loaded"),
                            }
                        }
                        state.install(services);
                        tracing::info!(load_ms = t.elapsed().as_millis() as u64, "ready");
                    }
                    Err(e) => {
                        let _ = fatal_tx.send(e.to_string());
                    }
                }
            })
        };
        let fatal = std::sync::Arc::new(std::sync::Mutex::new(None::<String>));
        let shutdown = {
            let fatal = fatal.clone();
            async move {
                tokio::select! {
                    () = http::shutdown::signal() => {}
                    Ok(msg) = fatal_rx => {
                        tracing::error!(error = %msg, "cannot start");
                        *fatal.lock().unwrap() = Some(msg);
                    }
                }
            }
        };
        http::serve(listener, state.clone(), shutdown).await.context("server error")?;
        let _ = loader.await;
        if let Some(msg) = fatal.lock().unwrap().take() {
            anyhow::bail!("{msg}");
        }
        // Requests are done (or the grace period is over): let the pools finish what they hold.
        let drained = tokio::task::spawn_blocking(move || state.drain_pools(grace)).await.unwrap_or(false);
        if drained {
            tracing::info!("stopped");
        } else {
            tracing::warn!("stopped with pool work unfinished after the grace period");
        }
        anyhow::Ok(())
    });
    // Blocking threads still busy past the grace period must not keep the process alive.
    runtime.shutdown_timeout(Duration::from_millis(200));
    result
}
