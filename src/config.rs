//! Server configuration: every setting is a command-line flag with an `AQUADEPTH_*`
//! environment variable (flag wins over variable, variable over default).
//!
//! The defaults fill the machine without oversubscribing it: `workers` and `intra_threads`
//! are derived from the number of cores when left unset (see [`ServeConfig::resolved`]).

use std::net::SocketAddr;
use std::path::PathBuf;

/// Log line format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    Text,
    Json,
}

/// `aquadepth serve` settings.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct ServeConfig {
    /// Address to listen on.
    #[arg(long, env = "AQUADEPTH_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,

    /// ONNX models to load: manifest files or model folders, comma-separated. When unset, the
    /// repository's `models/prior` is loaded if ONNX Runtime is present.
    #[arg(long, env = "AQUADEPTH_MODELS", value_delimiter = ',')]
    pub models: Vec<PathBuf>,

    /// Model used when a request names none (`prior` when unset).
    #[arg(long, env = "AQUADEPTH_DEFAULT_MODEL")]
    pub default_model: Option<String>,

    /// Worker threads per pool (the CPU pool and each model's session pool). Default: the
    /// number of cores divided by `intra_threads`.
    #[arg(long, env = "AQUADEPTH_WORKERS")]
    pub workers: Option<usize>,

    /// Queue capacity per pool: jobs waiting beyond the running ones. A full queue answers 503.
    #[arg(long, env = "AQUADEPTH_QUEUE_CAPACITY", default_value_t = 32)]
    pub queue_capacity: usize,

    /// ONNX Runtime intra-op threads per session (default 1).
    #[arg(long, env = "AQUADEPTH_INTRA_THREADS")]
    pub intra_threads: Option<usize>,

    /// Nice value (0–19) of the pools' worker threads. Above 0 the async reactor preempts
    /// running jobs, so rejections and responses never wait behind one; but a client storm of
    /// instant retries then starves the accepted work (docs/load-benchmark.md). 0 (default):
    /// workers and reactor share the CPU fairly.
    #[arg(long, env = "AQUADEPTH_WORKER_NICE", default_value_t = 0, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub worker_nice: i32,

    /// Largest dynamic batch gathered into one inference run (1 disables batching).
    #[arg(long, env = "AQUADEPTH_MAX_BATCH", default_value_t = 1)]
    pub max_batch: usize,

    /// How long a session waits for more jobs to fill a batch, in microseconds.
    #[arg(long, env = "AQUADEPTH_BATCH_WAIT_US", default_value_t = 2000)]
    pub batch_wait_us: u64,

    /// A job that waited longer than this in a queue is answered 504 without running.
    #[arg(long, env = "AQUADEPTH_QUEUE_TIMEOUT_MS", default_value_t = 30_000)]
    pub queue_timeout_ms: u64,

    /// Largest request body accepted (413 beyond). The default fits a 4K 16-bit PNG.
    #[arg(long, env = "AQUADEPTH_MAX_BODY_BYTES", default_value_t = 64 * 1024 * 1024)]
    pub max_body_bytes: usize,

    /// Memory budget for request bodies: the bytes of every work request admitted and not yet
    /// finished, across all pools. A request that does not fit is answered 503 +
    /// `Retry-After` at once. The default (512 MiB) leaves room for decoding within the 2 GiB
    /// memory limit of k8s/deployment.yaml.
    #[arg(long, env = "AQUADEPTH_MAX_QUEUED_BYTES", default_value_t = 512 * 1024 * 1024)]
    pub max_queued_bytes: usize,

    /// Largest decoded image, in pixels (422 beyond). Default: 8K UHD (7680×4320).
    #[arg(long, env = "AQUADEPTH_MAX_PIXELS", default_value_t = 7680 * 4320)]
    pub max_pixels: u64,

    /// File of accepted bearer tokens, one per line (`#` comments). When set, every route but
    /// `/healthz` and `/readyz` requires `Authorization: Bearer <token>`.
    #[arg(long, env = "AQUADEPTH_API_KEYS_FILE")]
    pub api_keys_file: Option<PathBuf>,

    /// Log format.
    #[arg(long, env = "AQUADEPTH_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,

    /// Seconds that queued and running work gets to finish after SIGTERM/SIGINT.
    #[arg(long, env = "AQUADEPTH_SHUTDOWN_GRACE_S", default_value_t = 25)]
    pub shutdown_grace_s: u64,

    /// Seconds a new connection has to deliver its first request head, and a kept-alive one
    /// to complete a head once its first byte came; then 408 and close (docs/http.md, "Slow
    /// and stalled clients").
    #[arg(long, env = "AQUADEPTH_HEADER_TIMEOUT_S", default_value_t = 10.0)]
    pub header_timeout_s: f64,

    /// Seconds a request body may go without a byte, and the allowance of its rate rule:
    /// the body must be complete within `body_timeout_s + received / body_min_rate`.
    #[arg(long, env = "AQUADEPTH_BODY_TIMEOUT_S", default_value_t = 20.0)]
    pub body_timeout_s: f64,

    /// Bytes per second a request body must average (after the allowance); a slower one is
    /// answered 408 and its memory-budget reservation released.
    #[arg(long, env = "AQUADEPTH_BODY_MIN_RATE", default_value_t = 32 * 1024)]
    pub body_min_rate: u64,

    /// Seconds a kept-alive connection may sit idle between requests before it is closed.
    #[arg(long, env = "AQUADEPTH_IDLE_TIMEOUT_S", default_value_t = 60.0)]
    pub idle_timeout_s: f64,

    /// Seconds a response (or a /stream message) may wait for a client that reads nothing.
    #[arg(long, env = "AQUADEPTH_SEND_TIMEOUT_S", default_value_t = 30.0)]
    pub send_timeout_s: f64,

    /// ONNX Runtime execution providers to try in order, comma-separated: cpu, cuda,
    /// tensorrt (a model's manifest may set its own). One that cannot run is skipped with a log
    /// line when a later one exists; the last failing fails the model (docs/engine.md).
    #[arg(long, env = "AQUADEPTH_EXECUTION_PROVIDERS", default_value = "cpu", value_parser = parse_providers)]
    pub execution_providers: crate::engine::providers::ProviderList,

    /// GPU device id of the cuda and tensorrt providers.
    #[arg(long, env = "AQUADEPTH_DEVICE_ID", default_value_t = 0)]
    pub device_id: i32,

    /// Most open connections (/stream included); a connection past it is answered 503 and
    /// closed at once. Default: the open-file limit read at start-up, less headroom for
    /// models, logs and the pools (see `http::conn::default_max_connections`).
    #[arg(long, env = "AQUADEPTH_MAX_CONNECTIONS")]
    pub max_connections: Option<usize>,

    /// A live camera source the service pulls itself through ffmpeg:
    /// `NAME=URL[,mode=depth|enhance][,fps=N][,method=M][,model=M][,width=N][,loop=true]`,
    /// repeatable (in the variable, `;` between sources). URL is anything ffmpeg opens:
    /// `udp://0.0.0.0:5600` (MPEG-TS), `rtp://0.0.0.0:5600` (RTP/H.264), `rtsp://…`,
    /// `/dev/video0`, a file. Watched at `GET /sources/{name}/watch` (docs/http.md, "Live
    /// camera sources").
    #[arg(long = "source", env = "AQUADEPTH_SOURCES", value_delimiter = ';', value_parser = crate::source::parse_source)]
    pub sources: Vec<crate::source::SourceSpec>,

    /// The ffmpeg program of the sources (a path, or a name looked up on PATH).
    #[arg(long, env = "AQUADEPTH_FFMPEG", default_value = "ffmpeg")]
    pub ffmpeg: PathBuf,

    /// Seconds without a frame before a source is `stalled`; after twice this its ffmpeg is
    /// restarted.
    #[arg(long, env = "AQUADEPTH_SOURCE_STALL_S", default_value_t = 5.0)]
    pub source_stall_s: f64,
}

fn parse_providers(s: &str) -> Result<crate::engine::providers::ProviderList, String> {
    s.parse()
}

/// Number of cores this process may use.
pub fn available_cores() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// Pool sizing after defaults are filled in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct PoolSizing {
    pub workers: usize,
    pub intra_threads: usize,
}

impl ServeConfig {
    /// Workers × intra-op threads = cores unless the user says otherwise.
    pub fn resolved(&self) -> PoolSizing {
        let cores = available_cores();
        let intra_threads = self.intra_threads.unwrap_or(1).max(1);
        let workers = self
            .workers
            .unwrap_or((cores / intra_threads).max(1))
            .max(1);
        PoolSizing {
            workers,
            intra_threads,
        }
    }
}
