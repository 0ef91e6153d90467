//! `aquadepth evaluate`: score one prediction file against ground truth (JSON out), or a whole
//! dataset folder through the shared depth pipeline, one row per enhancement method (Table I,
//! Markdown or JSON).
//!
//! All the mathematics is `crate::eval`; this file only reads files, runs the pipeline and
//! prints.

use super::{UsageError, list};
use crate::codec::{self, CodecError, DecodeLimits, DepthReadOptions};
use crate::depth::Convention;
use crate::depth::metric::PointsMethod;
use crate::depth::points::{self as pts, Frame, Perturb};
use crate::engine::PoolConfig;
use crate::enhance::{EnhanceParams, Method};
use crate::eval::dataset::{self, DEFAULT_METHODS, Pair, Prediction, Sample};
use crate::eval::points::{PointsTable, points_file_names};
use crate::eval::{Align, EvalOptions, Evaluation, evaluate, parse_convention, table};
use crate::pipeline::{DepthOptions, EMBEDDED_PRIOR, PRIOR, PointsInput, Refine, Services};
use anyhow::{Context, bail};
use image::RgbImage;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Output format of the dataset mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TableFormat {
    Markdown,
    Json,
}

#[derive(Debug, clap::Args)]
#[command(
    after_help = "One pair:  aquadepth evaluate --pred P --gt G [--mask M] [--pred-convention ...]\n\
                  Dataset:   aquadepth evaluate --images DIR --gt DIR [--model prior] [--compare none,ghe,...]"
)]
pub struct EvaluateArgs {
    /// Predicted depth file (one-pair mode): float32 TIFF, OpenEXR, .npy, or an integer PNG
    /// (aquadepth's png16 outputs state their scale and convention; others need --pred-scale).
    #[arg(long, conflicts_with_all = ["images", "model", "compare", "format"])]
    pub pred: Option<PathBuf>,

    /// Ground truth: a depth file with --pred, a folder with --images.
    #[arg(long)]
    pub gt: PathBuf,

    /// Folder of camera images (dataset mode); paired with --gt files by name stem.
    #[arg(long, conflicts_with_all = ["pred", "mask", "pred_convention"])]
    pub images: Option<PathBuf>,

    /// Validity mask (one-pair mode): 8-bit image of the ground truth's size, non-zero = valid.
    #[arg(long)]
    pub mask: Option<PathBuf>,

    /// Alignment before scoring: none | median | scale-shift | auto (none for metric
    /// predictions, scale-shift in inverse-depth space for inverse-relative ones).
    #[arg(long, default_value = "auto", value_parser = parse_align)]
    pub align: Align,

    /// What the prediction file's values mean (one-pair mode): metric | inverse-relative.
    /// Default: what the file's own aquadepth metadata says, else metric; a value that
    /// contradicts the metadata is an error. In dataset mode the model states it.
    #[arg(long, value_parser = parse_conv)]
    pub pred_convention: Option<Convention>,

    /// Ground truth at or below this is invalid; predictions are clipped up to it.
    #[arg(long, default_value_t = 1e-3)]
    pub min_depth: f64,

    /// Ground truth at or above this is invalid; predictions are clipped down to it.
    /// Default: no upper bound.
    #[arg(long)]
    pub max_depth: Option<f64>,

    /// Metres per count of integer ground truth (8/16-bit PNG, TIFF, .npy): 0.001 for
    /// millimetres, 0.00390625 (1/256) for KITTI-style files. Required for such files.
    #[arg(long)]
    pub gt_scale: Option<f64>,

    /// Depth per count of an integer prediction without aquadepth metadata (aquadepth's
    /// png16 outputs state theirs; a value that contradicts it is an error).
    #[arg(long)]
    pub pred_scale: Option<f64>,

    /// Depth model for dataset mode: `prior` (default, the native domain projection),
    /// `prior-onnx` (its embedded ONNX graph), or an ONNX model folder / manifest file.
    #[arg(long)]
    pub model: Option<String>,

    /// Enhancement methods to compare in dataset mode, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = parse_method)]
    pub compare: Vec<Method>,

    /// Refinement of the predicted maps in dataset mode (as `/depth`'s `refine`): guided,
    /// none, or mask (with --masks DIR).
    #[arg(long, default_value = "guided", value_parser = parse_refine)]
    pub refine: Refine,

    /// Dataset mode with --refine mask: the folder of guide masks (for image stem S: `S.png`
    /// or `S_mask.png`, any image type), e.g. USOD10K's `masks/`. Not the validity --mask.
    #[arg(long, requires = "images", required_if_eq("refine", "mask"))]
    pub masks: Option<PathBuf>,

    /// Guided-filter radius of the refinement in dataset mode (default 4).
    #[arg(long, requires = "images")]
    pub gf_radius: Option<u32>,

    /// Guided-filter eps in dataset mode (default 0.01; 0.2 with --refine mask).
    #[arg(long, requires = "images", allow_negative_numbers = true)]
    pub gf_eps: Option<f32>,

    /// Dataset-mode output.
    #[arg(long, value_enum)]
    pub format: Option<TableFormat>,

    /// Worker threads for dataset mode (default: the number of cores).
    #[arg(long)]
    pub workers: Option<usize>,

    /// Dataset mode with range points: the folder of points files (for image stem S:
    /// `S_features.csv`, `S.csv` or `S.json`). Rows are then points methods, scored in metres.
    #[arg(long, conflicts_with_all = ["pred", "compare"])]
    pub points: Option<PathBuf>,

    /// Frame WIDTHxHEIGHT of the points' row/column (default: each image's pixels).
    #[arg(long, requires = "points")]
    pub points_frame: Option<Frame>,

    /// Points methods to compare, comma-separated: robust, global, points-only.
    #[arg(
        long,
        requires = "points",
        value_delimiter = ',',
        default_value = "robust,global,points-only"
    )]
    pub points_method: Vec<PointsMethod>,

    /// Enhancement before the model with --points (default fusion, as `/depth`).
    #[arg(long, requires = "points", default_value = "fusion", value_parser = parse_method)]
    pub enhance: Method,

    /// Measurement knob: this fraction of each file's points gets its depth multiplied by a
    /// factor drawn uniformly from [0.3, 3].
    #[arg(long, requires = "points", default_value_t = 0.0)]
    pub points_outliers: f64,

    /// Measurement knob: multiplicative noise, every depth × exp(REL·n), n standard normal.
    #[arg(long, requires = "points", default_value_t = 0.0)]
    pub points_noise: f64,

    /// Measurement knob: keep a random subset of N points per file.
    #[arg(long, requires = "points")]
    pub points_keep: Option<usize>,

    /// Seed of the knobs (each file also mixes in its name, so files differ).
    #[arg(long, requires = "points", default_value_t = 0)]
    pub points_seed: u64,
}

fn parse_align(s: &str) -> Result<Align, String> {
    s.parse().map_err(|e: crate::eval::EvalError| e.to_string())
}

fn parse_conv(s: &str) -> Result<Convention, String> {
    parse_convention(s).map_err(|e| e.to_string())
}

fn parse_method(s: &str) -> Result<Method, String> {
    s.trim()
        .parse()
        .map_err(|e: crate::enhance::EnhanceError| e.to_string())
}

fn parse_refine(s: &str) -> Result<Refine, String> {
    s.parse().map_err(|e: crate::error::Error| e.to_string())
}

pub fn run(args: EvaluateArgs) -> anyhow::Result<()> {
    let opts = EvalOptions {
        align: args.align,
        min_depth: args.min_depth,
        max_depth: args.max_depth.unwrap_or(f64::INFINITY),
        pred_convention: args.pred_convention.unwrap_or(Convention::Metric),
    };
    opts.validate()?;
    for (name, s) in [
        ("--gt-scale", args.gt_scale),
        ("--pred-scale", args.pred_scale),
    ] {
        if let Some(s) = s
            && !(s.is_finite() && s > 0.0)
        {
            bail!("{name} must be a finite number > 0, got {s}");
        }
    }
    match (&args.pred, &args.images) {
        (Some(pred), None) => {
            let out = evaluate_pair(pred, &args, &opts)?;
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(())
        }
        (None, Some(_)) if args.points.is_some() && args.refine == Refine::Mask => {
            Err(super::UsageError(
                "--refine mask is not available with --points; score the masked maps without points"
                    .into(),
            )
            .into())
        }
        (None, Some(images)) if args.points.is_some() => run_points_dataset(images, &args, &opts),
        (None, Some(images)) => run_dataset(images, &args, &opts),
        _ => bail!("give either --pred FILE (one pair) or --images DIR (dataset mode) with --gt"),
    }
}

/// The one-pair JSON: the evaluation (metric keys at the top level) plus what was compared.
#[derive(serde::Serialize)]
struct PairOutput<'a> {
    #[serde(flatten)]
    evaluation: Evaluation,
    pred: &'a Path,
    gt: &'a Path,
    mask: Option<&'a Path>,
    align: Align,
    min_depth: f64,
    /// Absent when unbounded (JSON has no infinity).
    #[serde(skip_serializing_if = "Option::is_none")]
    max_depth: Option<f64>,
}

fn read(path: &Path, what: &str) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read {what} {}", path.display()))
}

/// How ground truth is read: at `--gt-scale` if integer, and it must be metric.
fn gt_options(args: &EvaluateArgs) -> DepthReadOptions<'static> {
    DepthReadOptions {
        scale: args.gt_scale,
        scale_param: "--gt-scale",
        convention: Some(Convention::Metric),
        convention_param: "ground truth (which must be metric depth)",
    }
}

/// A missing or contradicting parameter is the command line's fault (exit 2); any other
/// read error is the file's.
fn read_error(e: CodecError, what: String) -> anyhow::Error {
    match e {
        CodecError::NeedsParameter(_) | CodecError::Contradicts(_) => {
            anyhow::Error::new(UsageError(format!("{what}: {e}")))
        }
        other => anyhow::Error::new(other).context(what),
    }
}

fn evaluate_pair<'a>(
    pred_path: &'a Path,
    args: &'a EvaluateArgs,
    opts: &EvalOptions,
) -> anyhow::Result<PairOutput<'a>> {
    let limits = DecodeLimits::default();
    let pred_opts = DepthReadOptions {
        scale: args.pred_scale,
        scale_param: "--pred-scale",
        convention: args.pred_convention,
        convention_param: "--pred-convention",
    };
    let pred = codec::read_depth(&read(pred_path, "prediction")?, &pred_opts, &limits)
        .map_err(|e| read_error(e, format!("prediction {}", pred_path.display())))?;
    let opts = &EvalOptions {
        pred_convention: pred.convention.unwrap_or(Convention::Metric),
        ..*opts
    };
    let pred = pred.map;
    let gt = codec::read_depth(&read(&args.gt, "ground truth")?, &gt_options(args), &limits)
        .map_err(|e| read_error(e, format!("ground truth {}", args.gt.display())))?
        .map;
    let mask = match &args.mask {
        Some(p) => Some(
            codec::decode_mask(&read(p, "mask")?, &limits)
                .with_context(|| format!("mask {}", p.display()))?,
        ),
        None => None,
    };
    let evaluation = evaluate(&pred, &gt, mask.as_ref(), opts)?;
    Ok(PairOutput {
        evaluation,
        pred: pred_path,
        gt: &args.gt,
        mask: args.mask.as_deref(),
        align: opts.align,
        min_depth: opts.min_depth,
        max_depth: args.max_depth,
    })
}

/// Images and ground truth paired: by the ground-truth naming rules when both live in one
/// folder, by stem otherwise.
fn pair_dataset(images: &Path, gt: &Path) -> anyhow::Result<dataset::Pairing> {
    let same_folder = std::fs::canonicalize(images).ok() == std::fs::canonicalize(gt).ok();
    Ok(if same_folder {
        dataset::pair_in_one_folder(&list(images)?)
    } else {
        dataset::pair_by_stem(&list(images)?, &list(gt)?)
    })
}

/// The shared services for `--model`, and the model name to ask the pipeline for:
/// `prior` (default) is the native domain projection; `prior-onnx` the embedded ONNX graph of
/// it; anything else is a model folder or manifest file, loaded into the registry, which must
/// come up ready (ONNX Runtime present, manifest valid) before any pair runs.
fn services_for(model: Option<&str>, workers: usize) -> anyhow::Result<(Services, String)> {
    let pool = PoolConfig::default();
    match model.unwrap_or(PRIOR) {
        PRIOR => Ok((Services::local(workers, &[], pool)?, PRIOR.to_string())),
        name => {
            let path = PathBuf::from(name);
            if name != EMBEDDED_PRIOR && !path.exists() {
                bail!(
                    "--model {name:?} is neither {PRIOR:?}, {EMBEDDED_PRIOR:?} nor an existing \
                     model folder or manifest"
                );
            }
            let services = Services::local(workers, &[path], pool)?;
            let info = services.models().list();
            let entry = info
                .first()
                .ok_or_else(|| anyhow::anyhow!("--model {name:?}: no model was loaded"))?;
            if let Some(err) = &entry.error {
                bail!("model {name:?} could not be loaded: {err}");
            }
            let resolved = entry.name.clone();
            Ok((services, resolved))
        }
    }
}

/// A dataset frame and its `refine=mask` guide.
struct Framed {
    image: Arc<RgbImage>,
    guide: Option<Arc<image::GrayImage>>,
}

fn run_dataset(images: &Path, args: &EvaluateArgs, opts: &EvalOptions) -> anyhow::Result<()> {
    let methods: Vec<Method> = if args.compare.is_empty() {
        DEFAULT_METHODS.to_vec()
    } else {
        args.compare.clone()
    };
    let pairing = pair_dataset(images, &args.gt)?;
    if pairing.pairs.is_empty() {
        bail!(
            "no image in {} has ground truth in {} (expected e.g. 0003.tiff ↔ 0003_depth.tif, \
             or the same stem)",
            images.display(),
            args.gt.display()
        );
    }

    let workers = args
        .workers
        .unwrap_or_else(crate::config::available_cores)
        .max(1);
    // A unit the ground truth does not state is a usage error for the whole run: find out
    // on the first file rather than skipping every pair.
    {
        let first = &pairing.pairs[0].gt;
        let bytes = read(&args.gt.join(first), "ground truth")?;
        if let Err(e) = codec::read_depth(&bytes, &gt_options(args), &DecodeLimits::default())
            && matches!(
                e,
                CodecError::NeedsParameter(_) | CodecError::Contradicts(_)
            )
        {
            return Err(read_error(e, format!("ground truth {first}")));
        }
    }
    let (services, model) = services_for(args.model.as_deref(), workers)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let handle = runtime.handle().clone();
    let limits = *services.limits();

    let mask_names = match (&args.masks, args.refine) {
        (Some(dir), Refine::Mask) => Some(super::list(dir)?),
        (Some(_), _) => {
            return Err(super::UsageError("--masks applies only with --refine mask".into()).into());
        }
        (None, _) => None,
    };
    let guided = args.refine.params(args.gf_radius, args.gf_eps);
    let load = |p: &Pair| -> Result<Sample<Framed>, String> {
        let read = |dir: &Path, name: &str| {
            std::fs::read(dir.join(name)).map_err(|e| format!("cannot read {name}: {e}"))
        };
        let img = codec::decode_rgb8(&read(images, &p.image)?, &limits)
            .map_err(|e| format!("image {}: {e}", p.image))?;
        let gt = codec::read_depth(&read(&args.gt, &p.gt)?, &gt_options(args), &limits)
            .map_err(|e| format!("ground truth {}: {e}", p.gt))?
            .map;
        let guide = match (&args.masks, &mask_names) {
            (Some(dir), Some(names)) => {
                let name = dataset::mask_for(&p.stem, names)?;
                let m = codec::decode_guide_mask(&read(dir, &name)?, &limits)
                    .map_err(|e| format!("mask {name}: {e}"))?;
                Some(Arc::new(m))
            }
            _ => None,
        };
        Ok(Sample {
            image: Framed {
                image: Arc::new(img),
                guide,
            },
            gt,
            mask: None,
        })
    };
    let predict = |f: &Framed, method: Method| -> Result<Prediction, String> {
        let o = DepthOptions {
            model: Some(model.clone()),
            enhance: EnhanceParams {
                method,
                ..EnhanceParams::default()
            },
            refine: args.refine,
            guided,
            mask: f.guide.clone(),
            ..DepthOptions::default()
        };
        let p = handle
            .block_on(services.predict_image(f.image.clone(), &o))
            .map_err(|e| e.to_string())?;
        Ok(Prediction {
            map: p.map,
            convention: p.info.convention,
        })
    };

    // Parallel over pairs: each pair's methods share one rayon thread, the CPU pool bounds
    // the depth work itself.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(workers)
        .build()?;
    let bar = if std::io::stderr().is_terminal() {
        let bar = indicatif::ProgressBar::new(pairing.pairs.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} pairs {elapsed} (eta {eta})",
            )
            .expect("valid template"),
        );
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut report =
        pool.install(|| dataset::run(&pairing.pairs, &methods, opts, load, predict, || bar.inc(1)));
    bar.finish_and_clear();
    let mut skipped = pairing.unmatched;
    skipped.append(&mut report.skipped);
    report.skipped = skipped;

    match args.format.unwrap_or(TableFormat::Markdown) {
        TableFormat::Markdown => print!("{}", table::markdown(&report)),
        TableFormat::Json => println!("{}", table::json(&report)),
    }
    if report.pairs == 0 {
        bail!(
            "none of the {} pairs could be evaluated (see skipped)",
            pairing.pairs.len()
        );
    }
    Ok(())
}

/// Dataset mode with range points: for every pair, load its points file, apply the knobs,
/// predict the relative map once per points method and score the metric maps (`align=auto`
/// is `none` for them). Pairs whose points file is missing or unusable are skipped, so every
/// row is over the same images.
fn run_points_dataset(
    images: &Path,
    args: &EvaluateArgs,
    opts: &EvalOptions,
) -> anyhow::Result<()> {
    let dir = args.points.as_deref().expect("checked by the caller");
    let perturb = Perturb {
        keep: args.points_keep,
        outliers: args.points_outliers,
        noise: args.points_noise,
        seed: args.points_seed,
    };
    perturb.validate()?;
    let mut methods: Vec<PointsMethod> = Vec::new();
    for &m in &args.points_method {
        if methods.contains(&m) {
            bail!("--points-method lists {m} twice");
        }
        methods.push(m);
    }
    if methods.is_empty() {
        bail!("--points-method lists no method");
    }
    let pairing = pair_dataset(images, &args.gt)?;
    if pairing.pairs.is_empty() {
        bail!(
            "no image in {} has ground truth in {}",
            images.display(),
            args.gt.display()
        );
    }
    let workers = args
        .workers
        .unwrap_or_else(crate::config::available_cores)
        .max(1);
    let (services, model) = services_for(args.model.as_deref(), workers)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let handle = runtime.handle().clone();
    let limits = *services.limits();
    let depth_opts = DepthOptions {
        model: Some(model),
        enhance: EnhanceParams {
            method: args.enhance,
            ..EnhanceParams::default()
        },
        refine: args.refine,
        ..DepthOptions::default()
    };

    let one = |p: &Pair| -> Result<Vec<(crate::eval::Metrics, usize, usize)>, String> {
        let read = |dir: &Path, name: &str| {
            std::fs::read(dir.join(name)).map_err(|e| format!("cannot read {name}: {e}"))
        };
        let names = points_file_names(&p.stem);
        let name = names
            .iter()
            .find(|n| dir.join(n).is_file())
            .ok_or_else(|| format!("no points file ({})", names.join(", ")))?;
        let points = pts::parse(&read(dir, name)?).map_err(|e| format!("{name}: {e}"))?;
        let points = perturb.apply(&points, pts::salt_of(&p.stem));
        let img = Arc::new(
            codec::decode_rgb8(&read(images, &p.image)?, &limits)
                .map_err(|e| format!("image {}: {e}", p.image))?,
        );
        let gt = codec::read_depth(&read(&args.gt, &p.gt)?, &gt_options(args), &limits)
            .map_err(|e| format!("ground truth {}: {e}", p.gt))?
            .map;
        // One relative prediction, then each method on it.
        let relative = handle
            .block_on(services.predict_image(img.clone(), &depth_opts))
            .map_err(|e| e.to_string())?;
        methods
            .iter()
            .map(|&method| {
                let input = PointsInput {
                    points: points.clone(),
                    frame: args.points_frame,
                    method,
                };
                let (metric, report) =
                    crate::pipeline::metric_from_relative(&img, relative.clone(), &input)
                        .map_err(|e| format!("{method}: {e}"))?;
                let o = EvalOptions {
                    pred_convention: metric.info.convention,
                    ..*opts
                };
                let e =
                    evaluate(&metric.map, &gt, None, &o).map_err(|e| format!("{method}: {e}"))?;
                Ok((e.metrics, report.used, report.rejected))
            })
            .collect()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(workers)
        .build()?;
    let results: Vec<(String, Result<Vec<_>, String>)> = pool.install(|| {
        use rayon::prelude::*;
        pairing
            .pairs
            .par_iter()
            .map(|p| (p.image.clone(), one(p)))
            .collect()
    });
    let mut skipped = pairing.unmatched;
    let mut rows = Vec::new();
    for (name, r) in results {
        match r {
            Ok(row) => rows.push(row),
            Err(reason) => skipped.push(dataset::Skipped { name, reason }),
        }
    }
    let table = PointsTable::from_rows(&methods, &rows, skipped);
    match args.format.unwrap_or(TableFormat::Markdown) {
        TableFormat::Markdown => print!("{}", table.markdown()),
        TableFormat::Json => println!("{}", serde_json::to_string_pretty(&table)?),
    }
    if table.pairs == 0 {
        bail!(
            "none of the {} pairs could be evaluated (see skipped)",
            pairing.pairs.len()
        );
    }
    Ok(())
}
