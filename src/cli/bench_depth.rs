//! `aquadepth bench depth IMAGE`: the shared depth pipeline on one image, `--frames` times in
//! process, printing ONE JSON line of per-frame medians in milliseconds:
//! `decode_ms`, `enhance_ms`, `preprocess_ms` (enhancement + model input preparation: all the
//! work before the model), `queue_ms`, `infer_ms` (the model: the native prior, or the ONNX
//! session run), `postprocess_ms` (refinement + resize), `encode_ms`, and `total_ms` (the
//! wall time of the whole call, so it also holds the pools' hand-offs), plus the image size,
//! model and settings, and `bytes` (the size of the encoded map). Each stage's median is taken on its own, so the medians need not add up
//! to `total_ms`.
//!
//! With `--points FILE` (and `--points-frame`, `--points-method`) every measured frame is run
//! twice, alternately: once without points (the baseline above) and once with them (a metric
//! map); the line adds `points` (how many the file holds), `points_used`, `points_rejected`,
//! `metric_ms` (median of the metric step itself), `metric_total_ms` (median wall time with
//! points) and `added_ms` = `metric_total_ms − total_ms`, both measured in the same run.

use super::depth::{ModelArgs, PointsArgs, depth_metric_once, depth_once, runtime};
use crate::codec::DepthFormat;
use anyhow::{Context, bail};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, clap::Args)]
pub struct BenchDepthArgs {
    /// Input image (PNG, JPEG, TIFF or WebP).
    pub image: PathBuf,
    /// Frames measured.
    #[arg(long, default_value_t = 50)]
    pub frames: usize,
    /// Frames run before measuring (not reported).
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// Encoding of the map: png16, exr, npy or colormap.
    #[arg(long, default_value = "png16")]
    pub format: DepthFormat,
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub points: PointsArgs,
}

fn median_ms(mut v: Vec<Duration>) -> f64 {
    v.sort_unstable();
    let n = v.len();
    let mid = if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2
    };
    mid.as_secs_f64() * 1e3
}

/// Round to microseconds for the JSON line.
fn ms(v: f64) -> f64 {
    (v * 1e3).round() / 1e3
}

pub fn run(args: BenchDepthArgs) -> anyhow::Result<()> {
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let intra = args.model.intra_threads.unwrap_or(1).max(1);
    let (services, model) = args.model.services(1)?;
    let opts = args.model.options(model.clone())?;
    opts.validate()?;
    let bytes: bytes::Bytes = std::fs::read(&args.image)
        .with_context(|| format!("reading {}", args.image.display()))?
        .into();

    let points = args.points.load()?;
    let rt = runtime()?;
    for _ in 0..args.warmup {
        depth_once(&rt, &services, bytes.clone(), &opts, args.format)?;
        if let Some(p) = &points {
            depth_metric_once(&rt, &services, bytes.clone(), &opts, p, args.format)?;
        }
    }
    let (mut metric_step, mut metric_total) = (Vec::new(), Vec::new());
    let mut report = None;
    let mut stages: [Vec<Duration>; 8] = Default::default();
    let mut info = None;
    let mut bytes_out = 0usize;
    for _ in 0..args.frames {
        let t = Instant::now();
        let out = depth_once(&rt, &services, bytes.clone(), &opts, args.format)?;
        let total = t.elapsed();
        let tm = out.timings;
        for (v, d) in stages.iter_mut().zip([
            tm.decode,
            tm.enhance,
            tm.enhance + tm.preprocess,
            tm.queue,
            tm.infer,
            tm.postprocess,
            tm.encode,
            total,
        ]) {
            v.push(d);
        }
        bytes_out = out.bytes.len();
        info = Some(out.info);
        if let Some(p) = &points {
            let t = Instant::now();
            let (_, r) = depth_metric_once(&rt, &services, bytes.clone(), &opts, p, args.format)?;
            metric_total.push(t.elapsed());
            metric_step.push(r.elapsed);
            report = Some(r);
        }
    }
    let info = info.expect("at least one frame");
    let [
        decode,
        enhance,
        preprocess,
        queue,
        infer,
        postprocess,
        encode,
        total,
    ] = stages.map(|v| ms(median_ms(v)));
    // The provider the model's pool really got (`native` for the built-in prior).
    let provider = services
        .models()
        .get(&model)
        .map_or("native", |p| p.provider().name());
    let mut line = serde_json::json!({
        "image": args.image.display().to_string(),
        "execution_provider": provider,
        "width": info.input_width,
        "height": info.input_height,
        "model": model,
        "model_width": info.model_width,
        "model_height": info.model_height,
        "enhance": args.model.enhance.name(),
        "refine": args.model.refine.name(),
        "size": args.model.size.name(),
        "format": args.format.name(),
        "intra_threads": intra,
        "frames": args.frames,
        "decode_ms": decode,
        "enhance_ms": enhance,
        "preprocess_ms": preprocess,
        "queue_ms": queue,
        "infer_ms": infer,
        "postprocess_ms": postprocess,
        "encode_ms": encode,
        "bytes": bytes_out,
        "total_ms": total,
    });
    if let (Some(p), Some(r)) = (&points, report) {
        let metric_total = ms(median_ms(metric_total));
        let extra = serde_json::json!({
            "points": p.points.len(),
            "points_method": r.method.name(),
            "points_used": r.used,
            "points_rejected": r.rejected,
            "metric_ms": ms(median_ms(metric_step)),
            "metric_total_ms": metric_total,
            "added_ms": ms(metric_total - total),
        });
        if let (Some(obj), serde_json::Value::Object(more)) = (line.as_object_mut(), extra) {
            obj.extend(more);
        }
    }
    println!("{line}");
    Ok(())
}
