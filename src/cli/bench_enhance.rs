//! `aquadepth bench enhance IMAGE`: decode, enhance and encode one image `--frames` times
//! in-process and print one JSON line of per-frame medians.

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
        let out = match &pool {
            Some(p) => enhance_with_pool(&img, &params, p)?,
            None => enhance(&img, &params)?,
        };
        let e = ms(t1);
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
    };
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}
