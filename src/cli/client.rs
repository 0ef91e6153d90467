//! `aquadepth client enhance|depth|evaluate|stream`: files and folders through a remote
//! aquadepth with [`crate::client::Client`] — retries, resume, atomic outputs named after the
//! inputs, a progress bar, and one JSON summary line on stdout.
//!
//! Exit status: 0 when every input succeeded (or was already done), 1 when some failed or the
//! run stopped (wrong key, server unreachable), 2 for usage errors.

use std::future::Future;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use bytes::Bytes;
use futures_util::StreamExt;
use serde::Serialize;

use crate::client::files::{self, DEPTH_EXTENSIONS, IMAGE_EXTENSIONS, Input};
use crate::client::retry::RetryPolicy;
use crate::client::stream::{StreamEvent, StreamOptions, StreamQuery};
use crate::client::{Client, ClientConfig, ClientError, EvaluateInput, EvaluateRequest};
use crate::http::depth::{DepthQuery, depth_format, options_of};
use crate::http::enhance::{EnhanceQuery, image_format, params_of};
use crate::http::evaluate::EvaluateQuery;

#[derive(Debug, clap::Args)]
pub struct ClientArgs {
    #[command(subcommand)]
    pub command: ClientCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum ClientCommand {
    /// Enhance image files or folders through POST /enhance.
    Enhance(EnhanceCmd),
    /// Depth maps of image files or folders through POST /depth.
    Depth(DepthCmd),
    /// Score images (or predictions) against a ground-truth folder through POST /evaluate.
    Evaluate(EvaluateCmd),
    /// Send a sequence of frames over GET /stream (latest frame wins) at --fps.
    Stream(StreamCmd),
}

/// Where the server is and how patient to be with it.
#[derive(Debug, Clone, clap::Args)]
pub struct ServerArgs {
    /// Base URL of the server, e.g. http://10.0.0.2:8080.
    #[arg(long, env = "AQUADEPTH_SERVER")]
    pub server: String,
    /// File with the API key (the first line that is not blank or a `#` comment).
    #[arg(long, env = "AQUADEPTH_API_KEY_FILE")]
    pub api_key_file: Option<PathBuf>,
    /// Seconds one request may take, upload to download.
    #[arg(long, default_value_t = 120.0)]
    pub timeout: f64,
    /// Seconds to wait for a connection.
    #[arg(long, default_value_t = 5.0)]
    pub connect_timeout: f64,
    /// Retries of one request answered 503 (504 and connection failures: 3).
    #[arg(long, default_value_t = 8)]
    pub max_retries: u32,
}

/// Inputs, outputs and pacing of a batch.
#[derive(Debug, Clone, clap::Args)]
pub struct BatchArgs {
    /// Requests being worked on at once; the server's worker count keeps it busy.
    #[arg(long, short = 'j', default_value_t = 4)]
    pub concurrency: usize,
    /// Requests uploaded ahead of those, waiting in the server's queue, so that a worker that
    /// finishes finds its next frame already there (0: exactly --concurrency in flight).
    #[arg(long, default_value_t = 1)]
    pub ahead: usize,
    /// Output folder; output names mirror the inputs (stem + the format's extension).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Redo outputs that exist (default: skip them without contacting the server).
    #[arg(long)]
    pub overwrite: bool,
    /// Retries allowed in the whole run (default: 2 × the inputs to send, at least 8).
    #[arg(long)]
    pub retry_budget: Option<u64>,
    /// Image files, folders (walked recursively), or `-` for a list of paths on stdin.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct EnhanceCmd {
    #[command(flatten)]
    pub server: ServerArgs,
    #[command(flatten)]
    pub batch: BatchArgs,
    /// /enhance `method`: none, compensate, whitebalance, ghe, unsharp, fusion.
    #[arg(long)]
    pub method: Option<String>,
    /// /enhance `sigma`.
    #[arg(long, allow_negative_numbers = true)]
    pub sigma: Option<f32>,
    /// /enhance `compensate_blue` (true or false).
    #[arg(long)]
    pub compensate_blue: Option<bool>,
    /// png or jpeg.
    #[arg(long, default_value = "png")]
    pub format: String,
    /// seathru: a folder of metric depth maps, paired with the images by stem (`S.tif`,
    /// `S_depth.tif`, …); each goes as the `depth` part.
    #[arg(long, conflicts_with_all = ["points", "range_min"])]
    pub depth: Option<PathBuf>,
    /// seathru: metres per count of integer depth files without aquadepth metadata.
    #[arg(long, requires = "depth")]
    pub depth_scale: Option<f64>,
    /// seathru: a folder of range points files (`S_features.csv`, `S.csv` or `S.json`); each
    /// goes as the `points` part.
    #[arg(long, conflicts_with = "range_min")]
    pub points: Option<PathBuf>,
    /// seathru: the frame WIDTHxHEIGHT of the points' row/column.
    #[arg(long, requires = "points")]
    pub points_frame: Option<String>,
    /// seathru: the nearest range (metres) for the server's relative map, with --range-max.
    #[arg(long, requires = "range_max")]
    pub range_min: Option<f32>,
    /// seathru: the farthest range (metres), with --range-min.
    #[arg(long, requires = "range_min")]
    pub range_max: Option<f32>,
}

/// The refinement options of `/depth` and `/evaluate`, by the query's names.
#[derive(Debug, Clone, clap::Args)]
pub struct RefineFlags {
    /// guided, none or mask (with --masks DIR).
    #[arg(long)]
    pub refine: Option<String>,
    #[arg(long)]
    pub gf_radius: Option<u32>,
    #[arg(long, allow_negative_numbers = true)]
    pub gf_eps: Option<f32>,
}

/// `/depth`'s options, by the query's names.
#[derive(Debug, Clone, clap::Args)]
pub struct DepthFlags {
    /// Model name on the server (see GET /models).
    #[arg(long)]
    pub model: Option<String>,
    /// Enhancement before the model: a method name or none.
    #[arg(long)]
    pub enhance: Option<String>,
    /// Gaussian σ of the enhancement's unsharp step.
    #[arg(long, allow_negative_numbers = true)]
    pub sigma: Option<f32>,
    #[command(flatten)]
    pub refine: RefineFlags,
    /// input or model.
    #[arg(long)]
    pub size: Option<String>,
}

#[derive(Debug, clap::Args)]
pub struct DepthCmd {
    #[command(flatten)]
    pub server: ServerArgs,
    #[command(flatten)]
    pub batch: BatchArgs,
    #[command(flatten)]
    pub depth: DepthFlags,
    /// png16, exr, npy or colormap.
    #[arg(long, default_value = "png16")]
    pub format: String,
    /// Also write OUTPUT.json with the response's metadata (model, convention, min/max,
    /// scale, size, timings).
    #[arg(long)]
    pub sidecar: bool,
    /// --refine mask: the folder of guide masks, paired with the inputs by stem (`S.png` or
    /// `S_mask.png`); each goes as the `mask` part.
    #[arg(long)]
    pub masks: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct EvaluateCmd {
    #[command(flatten)]
    pub server: ServerArgs,
    #[command(flatten)]
    pub batch: BatchArgs,
    /// Ground-truth folder; files pair with the inputs as `aquadepth evaluate --images` pairs
    /// them (same stem, or stem + _depth/_gt…).
    #[arg(long)]
    pub gt: PathBuf,
    /// The inputs are depth predictions (sent as `prediction`), not camera images.
    #[arg(long)]
    pub prediction: bool,
    #[arg(long)]
    pub align: Option<String>,
    #[arg(long)]
    pub min_depth: Option<f64>,
    #[arg(long)]
    pub max_depth: Option<f64>,
    #[arg(long)]
    pub pred_convention: Option<String>,
    #[arg(long)]
    pub model: Option<String>,
    #[arg(long)]
    pub enhance: Option<String>,
    /// Comma-separated enhancement methods, one result per method.
    #[arg(long)]
    pub compare: Option<String>,
    #[arg(long)]
    pub gt_scale: Option<f64>,
    #[arg(long)]
    pub pred_scale: Option<f64>,
    /// Refinement of the predicted maps.
    #[command(flatten)]
    pub refine: RefineFlags,
    /// --refine mask: the folder of guide masks, paired by stem; each goes as `refine_mask`.
    #[arg(long)]
    pub masks: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StreamMode {
    Depth,
    Enhance,
}

#[derive(Debug, clap::Args)]
pub struct StreamCmd {
    #[command(flatten)]
    pub server: ServerArgs,
    /// What each frame goes through.
    #[arg(long, value_enum, default_value_t = StreamMode::Depth)]
    pub mode: StreamMode,
    /// Frames sent per second.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Output folder; each answered frame is written under its input's name.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Also write OUTPUT.json with each reply's message.
    #[arg(long)]
    pub sidecar: bool,
    #[command(flatten)]
    pub depth: DepthFlags,
    /// --mode enhance: the method.
    #[arg(long)]
    pub method: Option<String>,
    /// --mode enhance: compensate_blue.
    #[arg(long)]
    pub compensate_blue: Option<bool>,
    /// Output format (png16, exr, npy, colormap for depth; png, jpeg for enhance).
    #[arg(long)]
    pub format: Option<String>,
    /// A live feed instead of files, decoded here by ffmpeg: `udp://…` (MPEG-TS),
    /// `rtp://0.0.0.0:5600` (RTP/H.264), `rtsp://…`, `/dev/videoN` or a video file. The newest
    /// decoded frame is sent whenever the server can take one; outputs are numbered
    /// `OUTPUT/000000.EXT` in sending order.
    #[arg(long, conflicts_with = "inputs")]
    pub input: Option<String>,
    /// --input: stop after sending this many frames (default: until the feed ends).
    #[arg(long, requires = "input")]
    pub frames: Option<usize>,
    /// --input with a file: play it again from the start at its end.
    #[arg(long = "loop", requires = "input")]
    pub looped: bool,
    /// --input: scale frames to this width before sending (height keeps the aspect ratio).
    #[arg(long, requires = "input")]
    pub width: Option<u32>,
    /// --input: the ffmpeg program.
    #[arg(long, default_value = "ffmpeg", requires = "input")]
    pub ffmpeg: PathBuf,
    /// Frame files or folders (sorted by name), or `-` for a list of paths on stdin.
    #[arg(required_unless_present = "input")]
    pub inputs: Vec<PathBuf>,
}

/// A usage error (exit 2) or a run that could not start (exit 1).
enum Fail {
    Usage(String),
    Run(String),
}

fn usage(e: impl std::fmt::Display) -> Fail {
    Fail::Usage(e.to_string())
}

pub fn run(args: ClientArgs) -> ExitCode {
    let rt = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = rt.block_on(async move {
        match args.command {
            ClientCommand::Enhance(c) => enhance(c).await,
            ClientCommand::Depth(c) => depth(c).await,
            ClientCommand::Evaluate(c) => evaluate(c).await,
            ClientCommand::Stream(c) => stream(c).await,
        }
    });
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(Fail::Usage(e)) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
        Err(Fail::Run(e)) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The first token of an API key file.
pub fn read_key(path: &Path) -> Result<String, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read the API key file {}: {e}", path.display()))?;
    text.lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))
        .map(str::to_owned)
        .ok_or_else(|| format!("the API key file {} holds no key", path.display()))
}

fn secs(v: f64, name: &str) -> Result<Duration, Fail> {
    Duration::try_from_secs_f64(v)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| usage(format!("--{name} must be a number of seconds > 0, got {v}")))
}

/// Requests a batch keeps in flight: `--concurrency` worked on plus `--ahead` queued.
fn in_flight(b: &BatchArgs) -> Result<usize, Fail> {
    if b.concurrency == 0 {
        return Err(usage("--concurrency must be at least 1"));
    }
    Ok(b.concurrency + b.ahead)
}

fn client_for(s: &ServerArgs, concurrency: usize, budget: Option<u64>) -> Result<Client, Fail> {
    let token = s
        .api_key_file
        .as_deref()
        .map(read_key)
        .transpose()
        .map_err(usage)?;
    let cfg = ClientConfig {
        base_url: s.server.clone(),
        token,
        timeout: secs(s.timeout, "timeout")?,
        connect_timeout: secs(s.connect_timeout, "connect-timeout")?,
        concurrency,
        retry: RetryPolicy {
            max_overload_retries: s.max_retries,
            budget,
            ..RetryPolicy::default()
        },
    };
    Client::new(cfg).map_err(usage)
}

fn problem_detail(e: crate::http::problem::ApiError) -> String {
    e.0.detail
}

/// One input to send and where its answer goes.
#[derive(Debug, Clone)]
struct Job {
    input: Input,
    out: PathBuf,
}

/// A failed input, as the summary lists it.
#[derive(Debug, Serialize)]
struct Failure {
    input: PathBuf,
    #[serde(skip_serializing_if = "Option::is_none")]
    status: Option<u16>,
    error: String,
}

/// The JSON line printed at the end of a batch.
#[derive(Debug, Serialize)]
struct Summary {
    done: usize,
    skipped: usize,
    failed: Vec<Failure>,
    /// Inputs not done because the run stopped (never sent, or cut off in flight).
    not_sent: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    stopped: Option<String>,
    requests: u64,
    retries: u64,
    seconds: f64,
    frames_per_second: f64,
}

/// Why one input failed: the server's answer, or a local file problem.
enum JobError {
    Server(ClientError),
    Local(String),
}

/// Progress on a terminal (a bar), else one log line per input on stderr.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
}

impl Progress {
    fn new(total: usize) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(total as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{wide_bar} {pos}/{len} {per_sec} {msg} {elapsed} (eta {eta})",
                )
                .expect("valid template"),
            );
            bar.enable_steady_tick(Duration::from_millis(200));
            bar
        });
        Progress { bar }
    }

    fn line(&self, text: String) {
        match &self.bar {
            Some(bar) => bar.println(text),
            None => eprintln!("{text}"),
        }
    }

    fn done(&self, client: &Client, failed: usize, input: &Path, out: &Path) {
        match &self.bar {
            Some(bar) => {
                bar.inc(1);
                bar.set_message(format!(
                    "retries {} failed {failed}",
                    client.stats().retries()
                ));
            }
            None => eprintln!("done {} -> {}", input.display(), out.display()),
        }
    }

    fn failed(&self, input: &Path, why: &str) {
        if let Some(bar) = &self.bar {
            bar.inc(1);
        }
        self.line(format!("FAILED {}: {why}", input.display()));
    }

    fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// Skip the inputs whose outputs exist (unless `overwrite`), then send the rest `concurrency`
/// at a time through `work`; prints the summary and returns whether every input succeeded.
async fn run_batch<W, Fut>(
    client: &Client,
    jobs: Vec<Job>,
    skipped: usize,
    concurrency: usize,
    work: W,
) -> bool
where
    W: Fn(Bytes, Job) -> Fut,
    Fut: Future<Output = Result<(), JobError>>,
{
    let started = Instant::now();
    let progress = Progress::new(jobs.len());
    let failed: Mutex<Vec<Failure>> = Mutex::new(Vec::new());
    let stopped: Mutex<Option<String>> = Mutex::new(None);
    let (mut done, mut not_sent) = (0usize, 0usize);
    {
        // Set when an error stops the run: inputs not yet sent are not sent, requests in flight
        // are cut off (they would get the same answer).
        let cancel = tokio_util::sync::CancellationToken::new();
        let outcomes = futures_util::stream::iter(jobs.iter())
            .map(|job| {
                let (work, failed, stopped, progress, cancel) =
                    (&work, &failed, &stopped, &progress, &cancel);
                async move {
                    if cancel.is_cancelled() {
                        return None;
                    }
                    let result = match tokio::fs::read(&job.input.path).await {
                        Ok(bytes) => tokio::select! {
                            biased;
                            () = cancel.cancelled() => return None,
                            r = work(Bytes::from(bytes), job.clone()) => r,
                        },
                        Err(e) => Err(JobError::Local(format!("cannot read it: {e}"))),
                    };
                    let (status, why) = match result {
                        Ok(()) => {
                            let n = failed.lock().expect("not poisoned").len();
                            progress.done(client, n, &job.input.path, &job.out);
                            return Some(true);
                        }
                        Err(JobError::Local(why)) => (None, why),
                        Err(JobError::Server(e)) => {
                            if e.stops_the_run() {
                                let mut s = stopped.lock().expect("not poisoned");
                                if s.is_none() {
                                    *s = Some(e.to_string());
                                    progress.line(format!("stopping: {e}"));
                                }
                                cancel.cancel();
                            }
                            (e.status(), e.to_string())
                        }
                    };
                    progress.failed(&job.input.path, &why);
                    failed.lock().expect("not poisoned").push(Failure {
                        input: job.input.path.clone(),
                        status,
                        error: why,
                    });
                    Some(false)
                }
            })
            // Twice the requests in flight: the extra inputs are read and wait for a request
            // slot (the client's limiter), so the next request goes out as soon as one finishes.
            .buffer_unordered(2 * concurrency.max(1));
        let mut outcomes = std::pin::pin!(outcomes);
        while let Some(o) = outcomes.next().await {
            match o {
                Some(true) => done += 1,
                Some(false) => {}
                None => not_sent += 1,
            }
        }
    }
    progress.finish();
    let seconds = started.elapsed().as_secs_f64();
    let failed = failed.into_inner().expect("not poisoned");
    let ok = failed.is_empty() && not_sent == 0;
    let summary = Summary {
        done,
        skipped,
        failed,
        not_sent,
        stopped: stopped.into_inner().expect("not poisoned"),
        requests: client.stats().requests(),
        retries: client.stats().retries(),
        seconds,
        frames_per_second: if seconds > 0.0 {
            done as f64 / seconds
        } else {
            0.0
        },
    };
    if let Some(why) = &summary.stopped {
        eprintln!(
            "error: stopped after {done} done: {why}; {} inputs not sent (rerun to resume)",
            summary.not_sent
        );
    }
    println!(
        "{}",
        serde_json::to_string(&summary).expect("a summary serialises")
    );
    ok
}

/// The inputs of a batch with their outputs; those already done are split off (resume).
fn plan(
    batch: &BatchArgs,
    exts: &[&str],
    out_ext: &str,
    done: impl Fn(&Path) -> bool,
) -> Result<(Vec<Job>, usize), Fail> {
    let inputs = files::collect_inputs(&batch.inputs, exts, out_ext, std::io::stdin().lock())
        .map_err(usage)?;
    if inputs.is_empty() {
        return Err(usage("the inputs name no image file"));
    }
    std::fs::create_dir_all(&batch.output)
        .map_err(|e| Fail::Run(format!("cannot create {}: {e}", batch.output.display())))?;
    files::remove_stale_parts(&batch.output);
    let mut jobs = Vec::new();
    let mut skipped = 0;
    for input in inputs {
        let out = input.output(&batch.output, out_ext);
        if !batch.overwrite && done(&out) {
            skipped += 1;
        } else {
            jobs.push(Job { input, out });
        }
    }
    Ok((jobs, skipped))
}

fn budget(batch: &BatchArgs, jobs: usize) -> Option<u64> {
    Some(batch.retry_budget.unwrap_or((2 * jobs as u64).max(8)))
}

async fn write(path: PathBuf, bytes: Bytes) -> Result<(), JobError> {
    tokio::task::spawn_blocking(move || files::write_atomic(&path, &bytes))
        .await
        .map_err(|e| JobError::Local(e.to_string()))?
        .map_err(|e| JobError::Local(format!("cannot write the output: {e}")))
}

async fn enhance(c: EnhanceCmd) -> Result<bool, Fail> {
    let q = EnhanceQuery {
        method: c.method,
        sigma: c.sigma,
        compensate_blue: c.compensate_blue,
        format: Some(c.format),
        range_min: c.range_min,
        range_max: c.range_max,
        depth_scale: c.depth_scale,
        points_frame: c.points_frame.clone(),
        ..Default::default()
    };
    let params = params_of(&q).map_err(|e| usage(problem_detail(e)))?;
    let ranged = c.depth.is_some() || c.points.is_some() || c.range_min.is_some();
    if params.method.needs_range() != ranged {
        return Err(usage(if ranged {
            "--depth, --points and --range-min/--range-max are for --method seathru"
        } else {
            "--method seathru needs --depth DIR, --points DIR or --range-min/--range-max"
        }));
    }
    // The range file of each image, by stem.
    let range_dir = c.depth.clone().or(c.points.clone());
    let depth_names = match &c.depth {
        Some(dir) => crate::cli::list(dir).map_err(|e| usage(format!("{e:#}")))?,
        None => Vec::new(),
    };
    let range_file = |image: &Path| -> Result<Option<crate::client::RangePart>, JobError> {
        let Some(dir) = &range_dir else {
            return Ok(None);
        };
        let name = image
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        let found = if c.depth.is_some() {
            crate::eval::dataset::pair_by_stem(std::slice::from_ref(&name), &depth_names)
                .pairs
                .pop()
                .map(|p| p.gt)
        } else {
            let stem = image
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or_default();
            crate::eval::points::points_file_names(stem)
                .into_iter()
                .find(|n| dir.join(n).is_file())
        };
        let file = found.ok_or_else(|| {
            JobError::Local(format!("no range file for {name} in {}", dir.display()))
        })?;
        let bytes = std::fs::read(dir.join(&file))
            .map_err(|e| JobError::Local(format!("cannot read {file}: {e}")))?;
        Ok(Some(if c.depth.is_some() {
            crate::client::RangePart::Depth(bytes.into())
        } else {
            crate::client::RangePart::Points(bytes.into())
        }))
    };
    let format = image_format(q.format.as_deref(), &Default::default())
        .map_err(|e| usage(problem_detail(e)))?;
    let (jobs, skipped) = plan(&c.batch, IMAGE_EXTENSIONS, format.extension(), Path::exists)?;
    let client = client_for(
        &c.server,
        in_flight(&c.batch)?,
        budget(&c.batch, jobs.len()),
    )?;
    let q = &q;
    let client_ref = &client;
    Ok(run_batch(
        &client,
        jobs,
        skipped,
        c.batch.concurrency + c.batch.ahead,
        |bytes, job| {
            let range = range_file(&job.input.path);
            async move {
                let out = match range? {
                    Some(r) => client_ref.restore(bytes, &r, q).await,
                    None => client_ref.enhance(bytes, q).await,
                }
                .map_err(JobError::Server)?;
                write(job.out.clone(), out.bytes).await
            }
        },
    )
    .await)
}

fn sidecar_of(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".json");
    PathBuf::from(s)
}

/// The guide masks of `--refine mask`: the folder's file names, checked against the refinement
/// asked for (a usage error either way round).
fn mask_names(
    refine: Option<&str>,
    masks: Option<&Path>,
) -> Result<Option<(PathBuf, Vec<String>)>, Fail> {
    match (refine == Some("mask"), masks) {
        (false, None) => Ok(None),
        (true, None) => Err(usage(
            "--refine mask needs --masks DIR (the guide masks, paired by stem)",
        )),
        (false, Some(_)) => Err(usage("--masks applies only with --refine mask")),
        (true, Some(dir)) => {
            let names = super::file_names(dir)
                .map_err(|e| usage(format!("--masks {}: {e}", dir.display())))?;
            Ok(Some((dir.to_path_buf(), names)))
        }
    }
}

/// The guide mask of one input, read.
fn mask_of(
    masks: &Option<(PathBuf, Vec<String>)>,
    input: &Path,
) -> Result<Option<Bytes>, JobError> {
    let Some((dir, names)) = masks else {
        return Ok(None);
    };
    let stem = input
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or_default();
    let name = crate::eval::dataset::mask_for(stem, names).map_err(JobError::Local)?;
    let bytes = std::fs::read(dir.join(&name))
        .map_err(|e| JobError::Local(format!("cannot read mask {name}: {e}")))?;
    Ok(Some(bytes.into()))
}

async fn depth(c: DepthCmd) -> Result<bool, Fail> {
    let q = depth_query(&c.depth, Some(c.format));
    let masks = mask_names(q.refine.as_deref(), c.masks.as_deref())?;
    options_of(&q).map_err(|e| usage(problem_detail(e)))?;
    let format = depth_format(q.format.as_deref(), &Default::default())
        .map_err(|e| usage(problem_detail(e)))?;
    let sidecar = c.sidecar;
    let (jobs, skipped) = plan(&c.batch, IMAGE_EXTENSIONS, format.extension(), |p| {
        p.exists() && (!sidecar || sidecar_of(p).exists())
    })?;
    let client = client_for(
        &c.server,
        in_flight(&c.batch)?,
        budget(&c.batch, jobs.len()),
    )?;
    let q = &q;
    let client_ref = &client;
    let masks = &masks;
    Ok(run_batch(&client, jobs, skipped, c.batch.concurrency + c.batch.ahead, |bytes, job| async move {
        let mask = mask_of(masks, &job.input.path)?;
        let out = client_ref
            .depth_with_mask(bytes, mask, q)
            .await
            .map_err(JobError::Server)?;
        if sidecar {
            // Before the output: an output on disk always has its sidecar.
            let meta = serde_json::json!({
                "input": job.input.path,
                "content_type": out.content_type,
                "depth": out.headers,
                "timings_ms": out.timings.iter().cloned().collect::<std::collections::BTreeMap<_, _>>(),
            });
            let text = serde_json::to_vec_pretty(&meta).expect("metadata serialises");
            write(sidecar_of(&job.out), text.into()).await?;
        }
        write(job.out.clone(), out.bytes).await
    })
    .await)
}

fn depth_query(d: &DepthFlags, format: Option<String>) -> DepthQuery {
    DepthQuery {
        model: d.model.clone(),
        enhance: d.enhance.clone(),
        sigma: d.sigma,
        refine: d.refine.refine.clone(),
        gf_radius: d.refine.gf_radius,
        gf_eps: d.refine.gf_eps,
        format,
        size: d.size.clone(),
        ..DepthQuery::default()
    }
}

async fn evaluate(c: EvaluateCmd) -> Result<bool, Fail> {
    let q = EvaluateQuery {
        align: c.align,
        min_depth: c.min_depth,
        max_depth: c.max_depth,
        pred_convention: c.pred_convention,
        model: c.model,
        enhance: c.enhance,
        compare: c.compare,
        gt_scale: c.gt_scale,
        pred_scale: c.pred_scale,
        refine: c.refine.refine.clone(),
        gf_radius: c.refine.gf_radius,
        gf_eps: c.refine.gf_eps,
        ..EvaluateQuery::default()
    };
    let masks = mask_names(q.refine.as_deref(), c.masks.as_deref())?;
    let exts = if c.prediction {
        DEPTH_EXTENSIONS
    } else {
        IMAGE_EXTENSIONS
    };
    let (jobs, skipped) = plan(&c.batch, exts, "json", Path::exists)?;
    // Pair by file name, as the offline dataset mode does.
    let names: Vec<String> = jobs
        .iter()
        .filter_map(|j| j.input.path.file_name()?.to_str().map(str::to_owned))
        .collect();
    let pairing = crate::eval::dataset::pair_by_stem(
        &names,
        &super::file_names(&c.gt).map_err(|e| usage(format!("--gt {}: {e}", c.gt.display())))?,
    );
    let gt_of: std::collections::HashMap<String, String> =
        pairing.pairs.into_iter().map(|p| (p.image, p.gt)).collect();
    let client = client_for(
        &c.server,
        in_flight(&c.batch)?,
        budget(&c.batch, jobs.len()),
    )?;
    let (q, gt_dir, prediction, client_ref) = (&q, &c.gt, c.prediction, &client);
    let gt_of = &gt_of;
    let masks = &masks;
    Ok(run_batch(
        &client,
        jobs,
        skipped,
        c.batch.concurrency + c.batch.ahead,
        |bytes, job| async move {
            let name = job
                .input
                .path
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or("");
            let Some(gt) = gt_of.get(name) else {
                return Err(JobError::Local(format!(
                    "no ground truth for it in {}",
                    gt_dir.display()
                )));
            };
            let ground_truth = tokio::fs::read(gt_dir.join(gt))
                .await
                .map_err(|e| JobError::Local(format!("cannot read ground truth {gt}: {e}")))?;
            let req = EvaluateRequest {
                input: if prediction {
                    EvaluateInput::Prediction(bytes)
                } else {
                    EvaluateInput::Image(bytes)
                },
                ground_truth: ground_truth.into(),
                mask: None,
                refine_mask: mask_of(masks, &job.input.path)?,
            };
            let v = client_ref
                .evaluate(&req, q)
                .await
                .map_err(JobError::Server)?;
            let text = serde_json::to_vec_pretty(&v).expect("JSON serialises");
            write(job.out.clone(), text.into()).await
        },
    )
    .await)
}

/// The line `client stream` prints at the end.
#[derive(Debug, Serialize)]
struct StreamSummary {
    #[serde(flatten)]
    report: crate::client::stream::StreamReport,
    failed_frames: Vec<Failure>,
    frames_per_second: f64,
    latency_ms: Latency,
}

#[derive(Debug, Default, Serialize)]
struct Latency {
    mean: f64,
    p50: f64,
    p95: f64,
    max: f64,
}

fn latency(mut ms: Vec<f64>) -> Latency {
    if ms.is_empty() {
        return Latency::default();
    }
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    Latency {
        mean: ms.iter().sum::<f64>() / ms.len() as f64,
        p50: at(0.5),
        p95: at(0.95),
        max: ms[ms.len() - 1],
    }
}

async fn stream(c: StreamCmd) -> Result<bool, Fail> {
    let (query, ext) = match c.mode {
        StreamMode::Depth => {
            if c.method.is_some() || c.compensate_blue.is_some() {
                return Err(usage(
                    "--method and --compensate-blue are for --mode enhance",
                ));
            }
            let q = depth_query(&c.depth, c.format.clone());
            options_of(&q).map_err(|e| usage(problem_detail(e)))?;
            let f = depth_format(
                Some(q.format.as_deref().unwrap_or("png16")),
                &Default::default(),
            )
            .map_err(|e| usage(problem_detail(e)))?;
            (StreamQuery::Depth(q), f.extension())
        }
        StreamMode::Enhance => {
            let d = &c.depth;
            if d.model.is_some()
                || d.enhance.is_some()
                || d.refine.refine.is_some()
                || d.refine.gf_radius.is_some()
                || d.refine.gf_eps.is_some()
                || d.size.is_some()
            {
                return Err(usage(
                    "--model, --enhance, --refine, --gf-radius, --gf-eps and --size are for --mode depth",
                ));
            }
            let q = EnhanceQuery {
                method: c.method.clone(),
                sigma: d.sigma,
                compensate_blue: c.compensate_blue,
                format: c.format.clone(),
                ..Default::default()
            };
            params_of(&q).map_err(|e| usage(problem_detail(e)))?;
            let f = image_format(
                Some(q.format.as_deref().unwrap_or("png")),
                &Default::default(),
            )
            .map_err(|e| usage(problem_detail(e)))?;
            (StreamQuery::Enhance(q), f.extension())
        }
    };
    if let Some(url) = &c.input {
        return stream_feed(&c, url, query, ext).await;
    }
    let inputs = files::collect_inputs(&c.inputs, IMAGE_EXTENSIONS, ext, std::io::stdin().lock())
        .map_err(usage)?;
    if inputs.is_empty() {
        return Err(usage("the inputs name no image file"));
    }
    let (client, opts) = stream_setup(&c, query)?;
    let mut rec = StreamRecorder::new(c.sidecar, |frame| {
        (
            inputs[frame].output(&c.output, ext),
            inputs[frame].path.clone(),
        )
    });
    let load = |i: usize| {
        let p = inputs[i].path.clone();
        async move { tokio::fs::read(p).await.map(Bytes::from) }
    };
    let report = client
        .stream(inputs.len(), load, &opts, |event| rec.event(event))
        .await
        .map_err(|e| match e {
            ClientError::Config(m) => usage(m),
            other => Fail::Run(other.to_string()),
        })?;
    rec.finish(report)
}

/// The output folder made, the client and the stream's options.
fn stream_setup(c: &StreamCmd, query: StreamQuery) -> Result<(Client, StreamOptions), Fail> {
    std::fs::create_dir_all(&c.output)
        .map_err(|e| Fail::Run(format!("cannot create {}: {e}", c.output.display())))?;
    let client = client_for(&c.server, 1, None)?;
    let opts = StreamOptions {
        query,
        fps: c.fps,
        reply_timeout: secs(c.server.timeout, "timeout")?,
    };
    Ok((client, opts))
}

fn print_stream_summary(
    report: crate::client::stream::StreamReport,
    failed: Vec<Failure>,
    latencies: Vec<f64>,
) -> Result<bool, Fail> {
    let ok = failed.is_empty();
    let summary = StreamSummary {
        frames_per_second: if report.seconds > 0.0 {
            report.answered as f64 / report.seconds
        } else {
            0.0
        },
        report,
        failed_frames: failed,
        latency_ms: latency(latencies),
    };
    println!(
        "{}",
        serde_json::to_string(&summary).expect("a summary serialises")
    );
    Ok(ok)
}

/// What `client stream` keeps of the events: answers written (with their sidecars), failures
/// and latencies for the summary, the first write error.
struct StreamRecorder<'a> {
    sidecar: bool,
    failed: Vec<Failure>,
    latencies: Vec<f64>,
    write_error: Option<String>,
    /// Frame number → (where its answer goes, how the frame is named in messages).
    place: Box<dyn Fn(usize) -> (PathBuf, PathBuf) + 'a>,
}

impl<'a> StreamRecorder<'a> {
    /// A recorder writing each answer where `place` says (with a JSON sidecar when asked).
    fn new(sidecar: bool, place: impl Fn(usize) -> (PathBuf, PathBuf) + 'a) -> Self {
        StreamRecorder {
            sidecar,
            failed: Vec::new(),
            latencies: Vec::new(),
            write_error: None,
            place: Box::new(place),
        }
    }

    fn event(&mut self, event: StreamEvent) {
        match event {
            StreamEvent::Answered {
                frame,
                meta,
                bytes,
                latency,
            } => {
                let (out, input) = (self.place)(frame);
                self.latencies.push(latency.as_secs_f64() * 1e3);
                let mut written = files::write_atomic(&out, &bytes);
                if self.sidecar && written.is_ok() {
                    let text = serde_json::to_vec_pretty(&meta).expect("JSON serialises");
                    written = files::write_atomic(&sidecar_of(&out), &text);
                }
                match written {
                    Ok(()) => eprintln!("frame {frame} {} -> {}", input.display(), out.display()),
                    Err(e) => {
                        self.write_error
                            .get_or_insert_with(|| format!("cannot write {}: {e}", out.display()));
                    }
                }
            }
            StreamEvent::Failed { frame, error } => {
                let (_, input) = (self.place)(frame);
                eprintln!("FAILED frame {frame} {}: {error}", input.display());
                self.failed.push(Failure {
                    input,
                    status: error.status(),
                    error: error.to_string(),
                });
            }
        }
    }

    /// The summary line, once the stream is over.
    fn finish(self, report: crate::client::stream::StreamReport) -> Result<bool, Fail> {
        if let Some(e) = self.write_error {
            return Err(Fail::Run(e));
        }
        print_stream_summary(report, self.failed, self.latencies)
    }
}

/// `client stream --input URL`: a live feed decoded here, each answer written as
/// `OUTPUT/NNNNNN.EXT` in sending order.
async fn stream_feed(
    c: &StreamCmd,
    url: &str,
    query: StreamQuery,
    ext: &str,
) -> Result<bool, Fail> {
    if c.width.is_some_and(|w| !(16..=16384).contains(&w)) {
        return Err(usage("--width must lie in 16..=16384"));
    }
    if c.looped && crate::source::ffmpeg::InputKind::of(url).is_live() {
        return Err(usage("--loop is for a video file, not a live feed"));
    }
    let (client, opts) = stream_setup(c, query)?;
    let feed = crate::client::stream::FeedOptions {
        input: crate::source::FeedInput {
            url: url.to_owned(),
            looped: c.looped,
            width: c.width,
        },
        ffmpeg: c.ffmpeg.clone(),
        max_frames: c.frames,
        max_pixels: crate::codec::DecodeLimits::default().max_pixels,
    };
    let mut rec = StreamRecorder::new(c.sidecar, |frame| {
        (
            c.output.join(format!("{frame:06}.{ext}")),
            PathBuf::from(format!(
                "{}#{frame}",
                crate::source::redact_credentials(url)
            )),
        )
    });
    let report = client
        .stream_feed(&feed, &opts, |event| rec.event(event))
        .await
        .map_err(|e| Fail::Run(e.to_string()))?;
    rec.finish(report)
}
