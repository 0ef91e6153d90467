//! Running sources. Each source has two tasks:
//!
//! - the **supervisor** starts ffmpeg ([`super::ffmpeg::Decoder`]), reads its frames in a
//!   task of their own into a one-frame slot (a newer frame replaces a waiting one, which
//!   counts as dropped, so the decoder never waits on processing), watches for a stall, and
//!   restarts ffmpeg when it exits or stalls, after a capped, jittered, doubling backoff;
//! - the **processing loop** takes the newest frame whenever the previous one is done (at
//!   most `fps` a second when the source sets it), runs it through the same pipeline
//!   operations and pools as `POST /depth` / `POST /enhance` (same queues, deadlines and
//!   limits), and publishes the result; viewers read the latest result from a watch channel,
//!   so a slow viewer skips frames and never holds anyone else back.
//!
//! States (`/sources`): `connecting` (waiting for a UDP feed's first datagram, or ffmpeg
//! started and no frame yet) → `live` (frames arrive)
//! → `stalled` (none for the stall time) → `restarting` (ffmpeg exited or was stopped after
//! twice the stall time; waiting out the backoff, with the reason in `last_error`) → … ;
//! `stopped` once the server drains (every ffmpeg is killed and reaped first).

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bytes::Bytes;
use image::RgbImage;
use tokio::sync::{Notify, watch};
use tokio_util::sync::CancellationToken;

use super::ffmpeg::{self, Decoder, Sniffed};
use super::{SourceMode, SourceSpec};
use crate::ErrorKind;
use crate::codec::ImageFormat;
use crate::enhance::{EnhanceParams, Method};
use crate::error::{Error, Result};
use crate::pipeline::{DepthOptions, Services, Timings};

/// Frames of a source, by outcome (`decoded`, `processed`, `dropped`, `failed`); label `source`.
pub const SOURCE_FRAMES: &str = "aquadepth_source_frames_total";
/// ffmpeg restarts of a source; label `source`.
pub const SOURCE_RESTARTS: &str = "aquadepth_source_restarts_total";
/// 1 while a source is `live`, else 0; label `source`.
pub const SOURCE_LIVE: &str = "aquadepth_source_live";
/// Viewers connected to a source's watch socket; label `source`.
pub const SOURCE_VIEWERS: &str = "aquadepth_source_viewers";

/// First restart delay; doubled per consecutive failed start, up to [`BACKOFF_CAP`].
pub const BACKOFF_BASE: Duration = Duration::from_millis(500);
/// Longest restart delay: short enough that a feed that comes back is picked up within
/// seconds (the listening ffmpeg is what notices it), long enough not to spin.
pub const BACKOFF_CAP: Duration = Duration::from_secs(5);
/// Each delay is multiplied by a factor drawn from [1 − J, 1 + J], so sources that failed
/// together do not restart in lockstep.
pub const BACKOFF_JITTER: f64 = 0.25;
/// Window of the frame-rate figures: the last this many frames, within [`RATE_WINDOW`].
const RATE_SAMPLES: usize = 32;
const RATE_WINDOW: Duration = Duration::from_secs(3);
/// Time a fresh ffmpeg has for its first frame, at least: opening and probing a feed, and
/// waiting for its next key frame, takes seconds however short the stall time is.
pub const FIRST_FRAME_ALLOWANCE: Duration = Duration::from_secs(10);
/// Pause before taking a frame again after the CPU queue refused one as full.
const FULL_QUEUE_RETRY: Duration = Duration::from_millis(5);

/// Settings shared by every source.
#[derive(Debug, Clone)]
pub struct HubSettings {
    /// The ffmpeg program (a path or a name on PATH).
    pub ffmpeg: PathBuf,
    /// No frame for this long: `stalled`; for twice this long: ffmpeg is restarted.
    pub stall_after: Duration,
    /// Largest decoded frame (the upload limit, `--max-pixels`).
    pub max_pixels: u64,
}

/// Where a source is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SourceState {
    Connecting,
    Live,
    Stalled,
    Restarting,
    Stopped,
}

/// A source as `GET /sources` reports it.
#[derive(Debug, Clone, serde::Serialize, utoipa::ToSchema)]
pub struct SourceStatus {
    pub name: String,
    /// The URL, credentials replaced by `***`.
    pub url: String,
    pub mode: SourceMode,
    /// The enhancement method (`mode=enhance`) or the pre-enhancement (`mode=depth`).
    pub method: Method,
    /// `mode=depth`: the model (`null`: the server's default model).
    pub model: Option<String>,
    pub state: SourceState,
    /// Seconds in the current state.
    pub state_for_s: f64,
    /// Why the last ffmpeg ended (its last error line, a stall, a missing ffmpeg), if one did.
    pub last_error: Option<String>,
    /// The last frame that failed in processing (e.g. an unknown model).
    pub processing_error: Option<String>,
    /// Size of the last decoded frame.
    pub width: Option<u32>,
    pub height: Option<u32>,
    /// Frames decoded per second, over the last few seconds.
    pub fps_in: f64,
    /// Frames processed per second, over the last few seconds.
    pub fps_out: f64,
    /// The `fps=` limit of processing, if set.
    pub fps_limit: Option<f64>,
    pub frames_decoded: u64,
    pub frames_processed: u64,
    /// Decoded frames replaced by a newer one before processing took them.
    pub frames_dropped: u64,
    pub frames_failed: u64,
    /// Milliseconds from decoding to the result of the last processed frame.
    pub latency_ms: Option<f64>,
    pub restarts: u64,
    pub viewers: usize,
}

/// A processed frame, as every viewer gets it; encoded once per format, when first asked.
pub struct Processed {
    /// The frame's number among the source's decoded frames (from 0, across restarts).
    pub frame: u64,
    /// Its number among the source's processed frames (from 0): a viewer's gap in it is what
    /// that viewer skipped.
    pub seq: u64,
    pub mode: SourceMode,
    /// Decoded frames dropped so far.
    pub dropped: u64,
    /// From decoding to the end of processing.
    pub latency: Duration,
    pub timings: Timings,
    /// The enhanced frame, or the depth map as an inferno colour map.
    pub image: Arc<RgbImage>,
    png: tokio::sync::OnceCell<Bytes>,
    jpeg: tokio::sync::OnceCell<Bytes>,
}

impl Processed {
    pub fn width(&self) -> u32 {
        self.image.width()
    }
    pub fn height(&self) -> u32 {
        self.image.height()
    }

    /// The image encoded as `format` (PNG or JPEG), on the CPU pool the first time.
    pub async fn encoded(&self, services: &Services, format: ImageFormat) -> Result<Bytes> {
        let cell = match format {
            ImageFormat::Jpeg => &self.jpeg,
            _ => &self.png,
        };
        cell.get_or_try_init(|| async {
            let img = self.image.clone();
            let (bytes, _) = services
                .on_cpu(move || Ok(crate::codec::encode_image(&img, format)?))
                .await?;
            Ok(Bytes::from(bytes))
        })
        .await
        .cloned()
    }
}

struct Decoded {
    index: u64,
    image: Arc<RgbImage>,
    at: Instant,
}

struct Status {
    state: SourceState,
    since: Instant,
    last_error: Option<String>,
    processing_error: Option<String>,
    size: Option<(u32, u32)>,
    last_frame: Option<Instant>,
    decoded_at: VecDeque<Instant>,
    processed_at: VecDeque<Instant>,
    latency: Option<Duration>,
}

fn rate(times: &VecDeque<Instant>) -> f64 {
    let now = Instant::now();
    let recent: Vec<_> = times
        .iter()
        .filter(|t| now.duration_since(**t) <= RATE_WINDOW)
        .collect();
    match (recent.first(), recent.last()) {
        (Some(a), Some(b)) if recent.len() >= 2 && *b > *a => {
            (recent.len() - 1) as f64 / b.duration_since(**a).as_secs_f64()
        }
        _ => 0.0,
    }
}

fn push_time(times: &mut VecDeque<Instant>, t: Instant) {
    if times.len() == RATE_SAMPLES {
        times.pop_front();
    }
    times.push_back(t);
}

/// One configured source.
pub struct Source {
    spec: SourceSpec,
    status: Mutex<Status>,
    slot: Mutex<Option<Decoded>>,
    slot_ready: Notify,
    output: watch::Sender<Option<Arc<Processed>>>,
    decoded: AtomicU64,
    processed: AtomicU64,
    dropped: AtomicU64,
    failed: AtomicU64,
    restarts: AtomicU64,
    viewers: AtomicUsize,
}

impl Source {
    fn new(spec: SourceSpec) -> Source {
        Source {
            spec,
            status: Mutex::new(Status {
                state: SourceState::Connecting,
                since: Instant::now(),
                last_error: None,
                processing_error: None,
                size: None,
                last_frame: None,
                decoded_at: VecDeque::new(),
                processed_at: VecDeque::new(),
                latency: None,
            }),
            slot: Mutex::new(None),
            slot_ready: Notify::new(),
            output: watch::Sender::new(None),
            decoded: AtomicU64::new(0),
            processed: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            failed: AtomicU64::new(0),
            restarts: AtomicU64::new(0),
            viewers: AtomicUsize::new(0),
        }
    }

    pub fn name(&self) -> &str {
        &self.spec.name
    }

    pub fn spec(&self) -> &SourceSpec {
        &self.spec
    }

    pub fn state(&self) -> SourceState {
        self.status.lock().expect("not poisoned").state
    }

    /// The latest processed frame, and every later one as it comes.
    pub fn subscribe(&self) -> watch::Receiver<Option<Arc<Processed>>> {
        self.output.subscribe()
    }

    /// Count a viewer until the guard drops.
    pub fn viewer(self: &Arc<Self>) -> ViewerGuard {
        let n = self.viewers.fetch_add(1, Ordering::AcqRel) + 1;
        metrics::gauge!(SOURCE_VIEWERS, "source" => self.spec.name.clone()).set(n as f64);
        ViewerGuard {
            source: self.clone(),
        }
    }

    pub fn status(&self) -> SourceStatus {
        let s = self.status.lock().expect("not poisoned");
        SourceStatus {
            name: self.spec.name.clone(),
            url: self.spec.display_url(),
            mode: self.spec.mode,
            method: self.spec.method(),
            model: self.spec.model.clone(),
            state: s.state,
            state_for_s: s.since.elapsed().as_secs_f64(),
            last_error: s.last_error.clone(),
            processing_error: s.processing_error.clone(),
            width: s.size.map(|(w, _)| w),
            height: s.size.map(|(_, h)| h),
            fps_in: rate(&s.decoded_at),
            fps_out: rate(&s.processed_at),
            fps_limit: self.spec.fps,
            frames_decoded: self.decoded.load(Ordering::Acquire),
            frames_processed: self.processed.load(Ordering::Acquire),
            frames_dropped: self.dropped.load(Ordering::Acquire),
            frames_failed: self.failed.load(Ordering::Acquire),
            latency_ms: s.latency.map(|d| d.as_secs_f64() * 1e3),
            restarts: self.restarts.load(Ordering::Acquire),
            viewers: self.viewers.load(Ordering::Acquire),
        }
    }

    fn set_state(&self, state: SourceState, error: Option<String>) {
        let mut s = self.status.lock().expect("not poisoned");
        if s.state != state {
            tracing::info!(source = %self.spec.name, from = ?s.state, to = ?state, error = error.as_deref().unwrap_or(""), "source state");
            s.state = state;
            s.since = Instant::now();
        }
        if error.is_some() {
            s.last_error = error;
        }
        metrics::gauge!(SOURCE_LIVE, "source" => self.spec.name.clone())
            .set(f64::from(u8::from(state == SourceState::Live)));
    }

    fn count(&self, outcome: &'static str, counter: &AtomicU64) -> u64 {
        metrics::counter!(SOURCE_FRAMES, "source" => self.spec.name.clone(), "outcome" => outcome)
            .increment(1);
        counter.fetch_add(1, Ordering::AcqRel)
    }

    /// A frame from the decoder: into the slot, replacing (dropping) a waiting one.
    fn frame_decoded(&self, image: RgbImage) {
        let now = Instant::now();
        let index = self.count("decoded", &self.decoded);
        {
            let mut s = self.status.lock().expect("not poisoned");
            s.size = Some(image.dimensions());
            s.last_frame = Some(now);
            push_time(&mut s.decoded_at, now);
        }
        if self.state() != SourceState::Live {
            self.set_state(SourceState::Live, None);
        }
        let replaced = self
            .slot
            .lock()
            .expect("not poisoned")
            .replace(Decoded {
                index,
                image: Arc::new(image),
                at: now,
            })
            .is_some();
        if replaced {
            self.count("dropped", &self.dropped);
        }
        self.slot_ready.notify_one();
    }

    fn last_frame(&self) -> Option<Instant> {
        self.status.lock().expect("not poisoned").last_frame
    }
}

/// A connected viewer, counted in `/sources` and the viewers gauge while it lives.
pub struct ViewerGuard {
    source: Arc<Source>,
}

impl Drop for ViewerGuard {
    fn drop(&mut self) {
        let n = self.source.viewers.fetch_sub(1, Ordering::AcqRel) - 1;
        metrics::gauge!(SOURCE_VIEWERS, "source" => self.source.spec.name.clone()).set(n as f64);
    }
}

/// Every configured source.
pub struct SourceHub {
    sources: Vec<Arc<Source>>,
    settings: HubSettings,
}

impl SourceHub {
    pub fn new(specs: &[SourceSpec], settings: HubSettings) -> SourceHub {
        SourceHub {
            sources: specs
                .iter()
                .cloned()
                .map(|s| Arc::new(Source::new(s)))
                .collect(),
            settings,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.sources.is_empty()
    }

    pub fn list(&self) -> &[Arc<Source>] {
        &self.sources
    }

    pub fn get(&self, name: &str) -> Option<&Arc<Source>> {
        self.sources.iter().find(|s| s.spec.name == name)
    }

    /// Run every source until `stop` is cancelled: ffmpeg starts at once, processing once
    /// `services` resolves (the models are loaded; `None`: never). Returns when every
    /// ffmpeg has been killed and reaped.
    pub async fn run(
        &self,
        services: impl std::future::Future<Output = Option<Services>> + Send,
        stop: CancellationToken,
    ) {
        if self.sources.is_empty() {
            return;
        }
        let mut tasks = tokio::task::JoinSet::new();
        for src in &self.sources {
            tasks.spawn(supervise(src.clone(), self.settings.clone(), stop.clone()));
        }
        let services = tokio::select! {
            s = services => s,
            () = stop.cancelled() => None,
        };
        if let Some(services) = services {
            for src in &self.sources {
                tasks.spawn(process_loop(src.clone(), services.clone(), stop.clone()));
            }
        }
        while tasks.join_next().await.is_some() {}
    }
}

/// The restart delay after `failures` consecutive failed starts (0: the first restart).
pub fn backoff(failures: u32, rng: &mut fastrand::Rng) -> Duration {
    let base = BACKOFF_BASE.as_secs_f64() * 2f64.powi(failures.min(16) as i32);
    let capped = base.min(BACKOFF_CAP.as_secs_f64());
    let factor = 1.0 - BACKOFF_JITTER + 2.0 * BACKOFF_JITTER * rng.f64();
    Duration::from_secs_f64(capped * factor)
}

async fn supervise(src: Arc<Source>, settings: HubSettings, stop: CancellationToken) {
    let mut failures = 0u32;
    let mut rng = fastrand::Rng::new();
    let mut first = true;
    while !stop.is_cancelled() {
        if !first {
            src.restarts.fetch_add(1, Ordering::AcqRel);
            metrics::counter!(SOURCE_RESTARTS, "source" => src.spec.name.clone()).increment(1);
        }
        first = false;
        // A UDP port is opened as what its first datagram carries (MPEG-TS or RTP); while no
        // datagram comes the source is connecting, as ffmpeg waiting on the port would be.
        let sniffed = match ffmpeg::require(&settings.ffmpeg) {
            Err(e) => Err(e),
            Ok(()) => {
                if src.state() == SourceState::Restarting {
                    src.set_state(SourceState::Connecting, None);
                }
                tokio::select! {
                    s = ffmpeg::sniff(&src.spec.input) => Ok(s),
                    () = stop.cancelled() => break,
                }
            }
        };
        if let Ok(Some(s @ (Sniffed::Rtp { .. } | Sniffed::Unknown))) = sniffed {
            tracing::info!(source = %src.spec.name, carries = ?s, "first datagram on the feed's port");
        }
        let started = Instant::now();
        let spawned = sniffed.and_then(|sniffed| {
            Decoder::spawn(
                &settings.ffmpeg,
                &src.spec.input,
                settings.max_pixels,
                sniffed,
            )
        });
        let reason = match spawned {
            Err(e) => e.to_string(),
            Ok(decoder) => {
                if src.state() != SourceState::Connecting {
                    src.set_state(SourceState::Connecting, None);
                }
                feed(&src, decoder, &settings, &stop).await
            }
        };
        if stop.is_cancelled() {
            break;
        }
        // A start that delivered frames was a success: the next restart waits the base delay.
        if src.last_frame().is_some_and(|t| t > started) {
            failures = 0;
        }
        let delay = backoff(failures, &mut rng);
        failures = failures.saturating_add(1);
        tracing::warn!(source = %src.spec.name, error = %reason, retry_in_ms = delay.as_millis() as u64, "source ended; restarting ffmpeg");
        src.set_state(SourceState::Restarting, Some(reason));
        tokio::select! {
            () = tokio::time::sleep(delay) => {}
            () = stop.cancelled() => break,
        }
    }
    src.set_state(SourceState::Stopped, None);
}

/// Read one ffmpeg's frames into the slot until it ends, stalls for twice the stall time, or
/// `stop`; ffmpeg is reaped before this returns. Returns why it ended.
async fn feed(
    src: &Arc<Source>,
    mut decoder: Decoder,
    settings: &HubSettings,
    stop: &CancellationToken,
) -> String {
    let mut frames = decoder.frames().expect("a fresh decoder has its frames");
    let mut reader = tokio::spawn({
        let src = src.clone();
        async move {
            loop {
                match frames.next().await {
                    Ok(Some(img)) => src.frame_decoded(img),
                    Ok(None) => return None,
                    Err(e) => return Some(e.to_string()),
                }
            }
        }
    });
    let started = Instant::now();
    let stall = settings.stall_after;
    let mut check = tokio::time::interval((stall / 4).max(Duration::from_millis(50)));
    check.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            () = stop.cancelled() => {
                reader.abort();
                decoder.stop().await;
                return "the server is shutting down".into();
            }
            ended = &mut reader => {
                let read_error = ended.ok().flatten();
                let ffmpeg_error = decoder.finish(Duration::from_secs(1)).await;
                return match (read_error, ffmpeg_error) {
                    (Some(r), Some(f)) => format!("{r} (ffmpeg: {f})"),
                    (Some(r), None) => r,
                    (None, Some(f)) => f,
                    (None, None) => "the feed ended".into(),
                };
            }
            _ = check.tick() => {
                let last = src.last_frame().filter(|t| *t > started);
                let quiet = last.unwrap_or(started).elapsed();
                let limit = if last.is_some() { 2 * stall } else { (2 * stall).max(FIRST_FRAME_ALLOWANCE) };
                if quiet >= limit {
                    reader.abort();
                    let ffmpeg_error = decoder.stop().await;
                    let what = if last.is_some() { "no frame" } else { "no first frame" };
                    let mut why = format!("{what} for {:.1} s; ffmpeg restarted", quiet.as_secs_f64());
                    if let Some(f) = ffmpeg_error {
                        why.push_str(&format!(" (ffmpeg: {f})"));
                    }
                    return why;
                }
                if quiet >= stall && last.is_some() && src.state() == SourceState::Live {
                    src.set_state(
                        SourceState::Stalled,
                        Some(format!("no frame for {:.1} s", quiet.as_secs_f64())),
                    );
                }
            }
        }
    }
}

/// What every frame of a source goes through.
enum Work {
    Depth(DepthOptions),
    Enhance(EnhanceParams),
}

impl Work {
    fn of(spec: &SourceSpec) -> Work {
        let params = EnhanceParams {
            method: spec.method(),
            ..EnhanceParams::default()
        };
        match spec.mode {
            SourceMode::Depth => Work::Depth(DepthOptions {
                model: spec.model.clone(),
                enhance: params,
                ..DepthOptions::default()
            }),
            SourceMode::Enhance => Work::Enhance(params),
        }
    }
}

async fn process(
    services: &Services,
    work: &Work,
    image: Arc<RgbImage>,
) -> Result<(RgbImage, Timings)> {
    match work {
        Work::Enhance(params) => services.enhance_decoded(image, *params).await,
        Work::Depth(opts) => {
            let p = services.predict_image(image, opts).await?;
            let mut timings = p.timings;
            let t = Instant::now();
            let (img, _) = services
                .on_cpu(move || Ok(crate::codec::colormap_rgb(&p.map)))
                .await?;
            timings.encode = t.elapsed();
            Ok((img, timings))
        }
    }
}

async fn process_loop(src: Arc<Source>, services: Services, stop: CancellationToken) {
    let work = Work::of(&src.spec);
    let min_interval = src.spec.fps.map(|f| Duration::from_secs_f64(1.0 / f));
    let mut last_start: Option<Instant> = None;
    loop {
        // At most `fps` frames a second: wait first, then take the newest frame.
        if let (Some(min), Some(last)) = (min_interval, last_start) {
            tokio::select! {
                () = tokio::time::sleep_until((last + min).into()) => {}
                () = stop.cancelled() => return,
            }
        }
        let frame = loop {
            if let Some(f) = src.slot.lock().expect("not poisoned").take() {
                break f;
            }
            tokio::select! {
                () = src.slot_ready.notified() => {}
                () = stop.cancelled() => return,
            }
        };
        last_start = Some(Instant::now());
        let result = tokio::select! {
            r = process(&services, &work, frame.image.clone()) => r,
            () = stop.cancelled() => return,
        };
        match result {
            Ok((image, timings)) => {
                let seq = src.count("processed", &src.processed);
                let latency = frame.at.elapsed();
                {
                    let mut s = src.status.lock().expect("not poisoned");
                    push_time(&mut s.processed_at, Instant::now());
                    s.latency = Some(latency);
                    s.processing_error = None;
                }
                src.output.send_replace(Some(Arc::new(Processed {
                    frame: frame.index,
                    seq,
                    mode: src.spec.mode,
                    dropped: src.dropped.load(Ordering::Acquire),
                    latency,
                    timings,
                    image: Arc::new(image),
                    png: Default::default(),
                    jpeg: Default::default(),
                })));
            }
            Err(e) if e.kind == ErrorKind::Overloaded => {
                // The pools are full with other work: keep this frame unless a newer one came.
                let kept = {
                    let mut slot = src.slot.lock().expect("not poisoned");
                    slot.is_none().then(|| *slot = Some(frame)).is_some()
                };
                if !kept {
                    src.count("dropped", &src.dropped);
                }
                tokio::time::sleep(FULL_QUEUE_RETRY).await;
            }
            Err(e) => record_failure(&src, e),
        }
    }
}

fn record_failure(src: &Source, e: Error) {
    src.count("failed", &src.failed);
    let mut s = src.status.lock().expect("not poisoned");
    if s.processing_error.as_deref() != Some(e.detail.as_str()) {
        tracing::warn!(source = %src.spec.name, error = %e.detail, "a source frame failed");
    }
    s.processing_error = Some(e.detail);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_to_its_cap_with_bounded_jitter() {
        let mut rng = fastrand::Rng::with_seed(7);
        for failures in 0..20 {
            let want =
                (BACKOFF_BASE.as_secs_f64() * 2f64.powi(failures)).min(BACKOFF_CAP.as_secs_f64());
            for _ in 0..50 {
                let d = backoff(failures as u32, &mut rng).as_secs_f64();
                assert!(d >= want * (1.0 - BACKOFF_JITTER) - 1e-9, "{failures}: {d}");
                assert!(d <= want * (1.0 + BACKOFF_JITTER) + 1e-9, "{failures}: {d}");
            }
        }
        // the jitter spreads restarts
        let a: Vec<_> = (0..8).map(|_| backoff(3, &mut rng)).collect();
        assert!(a.windows(2).any(|w| w[0] != w[1]));
    }

    #[test]
    fn rates_count_recent_frames_only() {
        let now = Instant::now();
        let mut t = VecDeque::new();
        assert_eq!(rate(&t), 0.0);
        for i in 0..11 {
            push_time(&mut t, now - Duration::from_millis(1000 - 100 * i));
        }
        assert!((rate(&t) - 10.0).abs() < 0.5, "{}", rate(&t));
        let old: VecDeque<_> = (0..5).map(|i| now - Duration::from_secs(10 + i)).collect();
        assert_eq!(rate(&old), 0.0);
    }

    #[test]
    fn a_newer_frame_replaces_the_waiting_one() {
        let src = Source::new(SourceSpec::parse("a=udp://127.0.0.1:9").unwrap());
        for _ in 0..3 {
            src.frame_decoded(RgbImage::new(4, 2));
        }
        let s = src.status();
        assert_eq!((s.frames_decoded, s.frames_dropped), (3, 2));
        assert_eq!((s.width, s.height), (Some(4), Some(2)));
        assert_eq!(s.state, SourceState::Live);
        assert_eq!(src.slot.lock().unwrap().as_ref().unwrap().index, 2);
    }
}
