//! `aquadepth bench enhance IMAGE`: decode, enhance and encode one image `--frames` times
//! in-process and print one JSON line of per-frame medians.
//!
//! `--method seathru` takes the range flags of `aquadepth enhance` (`--depth`, `--points`,
//! `--range-min/--range-max`) and times the range map, the fit and the apply step apart; it
//! also times `fusion` on the same decoded frame in the same loop (alternating), so the
//! report carries the two cost ratios against `fusion` measured in one run.

use super::enhance::pool_for;
use crate::codec::{DecodeLimits, ImageFormat, decode_rgb8, encode_image};
use crate::cpu_time::thread_cpu_ns;
use crate::enhance::{EnhanceParams, Method, enhance, enhance_with_pool};
use anyhow::Context;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct BenchEnhanceArgs {
    /// Image to process (PNG, JPEG, TIFF or WebP).
    pub image: PathBuf,
    /// Frames to time (after one untimed warm-up frame).
    #[arg(long, default_value_t = 20)]
    pub frames: usize,
    /// Threads for one frame (1 = single-threaded `enhance`, more = `enhance_with_pool`).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Where the pipeline stops: none, compensate, whitebalance, ghe, unsharp, fusion, ancuti.
    #[arg(long, default_value = "fusion")]
    pub method: Method,
    /// Gaussian σ of the unsharp step.
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
    pub sigma: f32,
    /// Encoding timed per frame: png or jpeg.
    #[arg(long, default_value = "png", value_parser = ["png", "jpeg"])]
    pub encode: String,
    #[command(flatten)]
    pub range: super::enhance::RangeArgs,
}

/// The seathru part of a report: medians per frame in milliseconds, and ratios to `fusion`
/// timed in the same loop.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct SeathruTimes {
    pub source: String,
    pub range_ms: f64,
    pub fit_ms: f64,
    pub apply_ms: f64,
    pub fusion_ms: f64,
    /// (fit + apply) / fusion.
    pub fit_apply_over_fusion: f64,
    /// apply / fusion.
    pub apply_over_fusion: f64,
}

/// What the command prints (one JSON line).
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct BenchEnhanceReport {
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    pub threads: usize,
    pub method: Method,
    pub encode: String,
    /// Medians per frame, in milliseconds.
    pub decode_ms: f64,
    pub enhance_ms: f64,
    pub encode_ms: f64,
    pub total_ms: f64,
    /// Median CPU time of the enhancement on the calling thread (64-bit Linux, `--threads 1`):
    /// on a shared, oversubscribed machine it shows the cost without the waiting.
    pub enhance_cpu_ms: Option<f64>,
    /// Megapixels per second of the enhancement alone (width·height / enhance_ms).
    pub mpix_per_s: f64,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub seathru: Option<SeathruTimes>,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

pub fn run(args: BenchEnhanceArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.frames >= 1, "--frames must be at least 1");
    let params = EnhanceParams {
        method: args.method,
        sigma: args.sigma,
        ..Default::default()
    };
    params.validate()?;
    let pool = pool_for(args.threads)?;
    let format = if args.encode == "jpeg" {
        ImageFormat::Jpeg
    } else {
        ImageFormat::Png
    };
    let bytes =
        std::fs::read(&args.image).with_context(|| format!("reading {}", args.image.display()))?;
    let limits = DecodeLimits::default();
    let seathru = args.method == Method::Seathru;
    let range = seathru.then(|| args.range.input()).transpose()?;
    let fusion = EnhanceParams {
        method: Method::Fusion,
        sigma: args.sigma,
        ..Default::default()
    };
    let (mut rng, mut fit, mut app, mut fus) = (vec![], vec![], vec![], vec![]);

    let (mut dec, mut enh, mut enc, mut tot) = (vec![], vec![], vec![], vec![]);
    let mut cpu = vec![];
    let (mut width, mut height) = (0, 0);
    for i in 0..=args.frames {
        let t0 = Instant::now();
        let img = decode_rgb8(&bytes, &limits)
            .with_context(|| format!("decoding {}", args.image.display()))?;
        let d = ms(t0);
        let c1 = thread_cpu_ns();
        let t1 = Instant::now();
        let out = match (&range, &pool) {
            (Some(range), _) => {
                let r = crate::restore::restore(&img, range, &limits)?;
                if i > 0 {
                    rng.push(r.range_time.as_secs_f64() * 1e3);
                    fit.push(r.fit_time.as_secs_f64() * 1e3);
                    app.push(r.apply_time.as_secs_f64() * 1e3);
                }
                r.image
            }
            (None, Some(p)) => enhance_with_pool(&img, &params, p)?,
            (None, None) => enhance(&img, &params)?,
        };
        let e = ms(t1);
        if seathru {
            let t = Instant::now();
            std::hint::black_box(enhance(&img, &fusion)?);
            if i > 0 {
                fus.push(ms(t));
            }
        }
        let c = thread_cpu_ns()
            .zip(c1)
            .map(|(b, a)| b.saturating_sub(a) as f64 / 1e6);
        let t2 = Instant::now();
        let encoded = encode_image(&out, format)?;
        let en = ms(t2);
        std::hint::black_box(encoded);
        (width, height) = img.dimensions();
        if i > 0 {
            dec.push(d);
            enh.push(e);
            enc.push(en);
            tot.push(d + e + en);
            if let (Some(c), None) = (c, &pool) {
                cpu.push(c);
            }
        }
    }
    let enhance_ms = median(&mut enh);
    let report = BenchEnhanceReport {
        width,
        height,
        frames: args.frames,
        threads: args.threads,
        method: args.method,
        encode: args.encode,
        decode_ms: median(&mut dec),
        enhance_ms,
        encode_ms: median(&mut enc),
        total_ms: median(&mut tot),
        enhance_cpu_ms: (!cpu.is_empty()).then(|| median(&mut cpu)),
        mpix_per_s: f64::from(width) * f64::from(height) / 1e6 / (enhance_ms / 1e3),
        seathru: range.as_ref().map(|r| {
            let (fit_ms, apply_ms, fusion_ms) =
                (median(&mut fit), median(&mut app), median(&mut fus));
            SeathruTimes {
                source: r.name().to_string(),
                range_ms: median(&mut rng),
                fit_ms,
                apply_ms,
                fusion_ms,
                fit_apply_over_fusion: (fit_ms + apply_ms) / fusion_ms,
                apply_over_fusion: apply_ms / fusion_ms,
            }
        }),
    };
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}
