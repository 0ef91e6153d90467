//! `aquadepth depth IN -o OUT`: one image file through the shared depth pipeline
//! ([`crate::pipeline::Services::depth`]), the encoded map written to OUT.
//!
//! The format comes from `--format`, else from OUT's extension (.png → png16, .exr, .npy);
//! `--format colormap` writes an inferno PNG whatever the extension. `--model` is `prior`
//! (native), `prior-onnx` (the embedded ONNX prior) or a model folder / manifest file.
//! With `--points FILE` (CSV `row,column,depth` or JSON) the map is metric (metres, SPEC §7).

use super::UsageError;
use crate::codec::DepthFormat;
use crate::depth::metric::PointsMethod;
use crate::depth::points::Frame;
use crate::engine::{Manifest, PoolConfig};
use crate::enhance::{EnhanceParams, Method};
use crate::pipeline::{
    DepthOptions, DepthResponse, EMBEDDED_PRIOR, OutputSize, PRIOR, PointsInput, PointsReport,
    Refine, Services,
};
use anyhow::{Context, bail};
use std::path::{Path, PathBuf};

/// Options shared by `depth` and `bench depth`: which model and how to run it.
#[derive(Debug, Clone, clap::Args)]
pub struct ModelArgs {
    /// `prior` (native domain projection), `prior-onnx` (the embedded ONNX prior), or a model
    /// folder / manifest file.
    #[arg(long, default_value = PRIOR)]
    pub model: String,
    /// Enhancement before the model: none, compensate, whitebalance, ghe, unsharp, fusion, ancuti, ancuti2018.
    #[arg(long, default_value = "fusion")]
    pub enhance: Method,
    /// Refinement of the model's map: guided (the image's I channel as guide), none, or mask
    /// (the UDepth authors' filter guided by --mask).
    #[arg(long, default_value = "guided")]
    pub refine: Refine,
    /// The guide of --refine mask: an 8-bit salient-object mask of the frame (grey, or RGB
    /// reduced to luma); another size is resized to the map.
    #[arg(long, required_if_eq("refine", "mask"))]
    pub mask: Option<PathBuf>,
    /// Guided filter radius (default 4).
    #[arg(long)]
    pub gf_radius: Option<u32>,
    /// Guided filter regulariser, > 0 (default 0.01 on the [0, 1] luma guide; 0.2 on the
    /// 0-255 mask with --refine mask).
    #[arg(long, allow_negative_numbers = true)]
    pub gf_eps: Option<f32>,
    /// Output size: input (the image's) or model (the model's native output size).
    #[arg(long, default_value = "input")]
    pub size: OutputSize,
    /// ONNX Runtime intra-op threads of the model's session (default: all cores here; 1 for
    /// `bench depth`).
    #[arg(long)]
    pub intra_threads: Option<usize>,
    /// ONNX Runtime execution providers to try in order (cpu, cuda, tensorrt), as `serve`'s.
    #[arg(long, env = "AQUADEPTH_EXECUTION_PROVIDERS", default_value = "cpu")]
    pub execution_providers: crate::engine::providers::ProviderList,
    /// GPU device of the cuda/tensorrt providers.
    #[arg(long, env = "AQUADEPTH_DEVICE_ID", default_value_t = 0)]
    pub device_id: i32,
}

impl ModelArgs {
    /// The pipeline options these flags ask for (the model is resolved separately), with the
    /// mask read and decoded. A mask without `--refine mask` is a usage error (exit 2).
    pub fn options(&self, model: String) -> anyhow::Result<DepthOptions> {
        let mask = match &self.mask {
            None => None,
            Some(_) if self.refine != Refine::Mask => {
                return Err(UsageError("--mask applies only with --refine mask".into()).into());
            }
            Some(path) => Some(std::sync::Arc::new(read_guide_mask(path)?)),
        };
        Ok(DepthOptions {
            model: Some(model),
            enhance: EnhanceParams {
                method: self.enhance,
                ..EnhanceParams::default()
            },
            refine: self.refine,
            guided: self.refine.params(self.gf_radius, self.gf_eps),
            size: self.size,
            mask,
        })
    }

    /// Services that can run `--model` and the name to ask them for. One session with
    /// `intra_threads` threads (one frame at a time needs no more), one CPU worker.
    pub fn services(&self, default_intra: usize) -> anyhow::Result<(Services, String)> {
        let pool = PoolConfig {
            workers: Some(1),
            intra_threads: Some(self.intra_threads.unwrap_or(default_intra).max(1)),
            queue_capacity: 4,
            providers: self.execution_providers.0.clone(),
            device_id: self.device_id,
            ..PoolConfig::default()
        };
        let name = self.model.as_str();
        if name == PRIOR {
            return Ok((Services::local(1, &[], pool)?, PRIOR.to_string()));
        }
        let (path, model) = if name == EMBEDDED_PRIOR {
            (PathBuf::from(EMBEDDED_PRIOR), EMBEDDED_PRIOR.to_string())
        } else {
            let path = PathBuf::from(name);
            if !path.exists() {
                bail!(
                    "--model {name:?} is neither {PRIOR:?}, {EMBEDDED_PRIOR:?} nor an existing \
                     model folder or manifest file"
                );
            }
            let manifest = Manifest::load(&path)?;
            (path, manifest.name)
        };
        let services = Services::local(1, &[path], pool)?;
        // Fail here, with the registry's reason (e.g. ONNX Runtime missing), not per frame.
        if let Err(reasons) = services.models().ready() {
            bail!("{}", reasons.join("; "));
        }
        Ok((services, model))
    }
}

/// Read and decode a `refine=mask` guide file under the default decode limits.
pub fn read_guide_mask(path: &Path) -> anyhow::Result<image::GrayImage> {
    let bytes = std::fs::read(path).with_context(|| format!("reading mask {}", path.display()))?;
    crate::codec::decode_guide_mask(&bytes, &crate::codec::DecodeLimits::default())
        .with_context(|| format!("mask {}", path.display()))
}

/// Range points for a metric map (shared by `depth` and `bench depth`).
#[derive(Debug, Clone, clap::Args)]
pub struct PointsArgs {
    /// Range points: CSV with the header `row,column,depth` or JSON
    /// `[{"row","column","depth"}]`, depth in metres. Makes the map metric.
    #[arg(long)]
    pub points: Option<PathBuf>,
    /// Frame WIDTHxHEIGHT of the points' row/column (default: the image's pixels), e.g. 320x240
    /// for FLSea's feature files.
    #[arg(long, requires = "points")]
    pub points_frame: Option<Frame>,
    /// robust (default), global or points-only.
    #[arg(long, requires = "points", default_value = "robust")]
    pub points_method: PointsMethod,
}

impl PointsArgs {
    /// The parsed points, when `--points` is given.
    pub fn load(&self) -> anyhow::Result<Option<PointsInput>> {
        let Some(path) = &self.points else {
            return Ok(None);
        };
        let bytes =
            std::fs::read(path).with_context(|| format!("reading points {}", path.display()))?;
        let points = crate::depth::points::parse(&bytes)
            .with_context(|| format!("points file {}", path.display()))?;
        Ok(Some(PointsInput {
            points,
            frame: self.points_frame,
            method: self.points_method,
        }))
    }
}

#[derive(Debug, clap::Args)]
pub struct DepthArgs {
    /// Input image (PNG, JPEG, TIFF or WebP).
    pub input: PathBuf,
    /// Output file.
    #[arg(short, long)]
    pub output: PathBuf,
    /// png16, exr, npy or colormap (default: from OUT's extension).
    #[arg(long)]
    pub format: Option<DepthFormat>,
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub points: PointsArgs,
}

/// `--format`, else the format OUT's extension implies.
pub fn output_format(explicit: Option<DepthFormat>, out: &Path) -> anyhow::Result<DepthFormat> {
    if let Some(f) = explicit {
        return Ok(f);
    }
    DepthFormat::from_extension(out).with_context(|| {
        format!(
            "cannot tell the depth format from '{}': use a .png (png16), .exr or .npy file \
             name, or --format png16|exr|npy|colormap",
            out.display()
        )
    })
}

/// A small runtime to drive the pipeline's futures: the work itself runs on the services'
/// pools, so one thread that only waits is enough.
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()?)
}

/// Run the pipeline on one frame.
pub fn depth_once(
    rt: &tokio::runtime::Runtime,
    services: &Services,
    bytes: bytes::Bytes,
    opts: &DepthOptions,
    format: DepthFormat,
) -> anyhow::Result<DepthResponse> {
    Ok(rt.block_on(services.depth(bytes, opts, format))?)
}

/// Run the pipeline with points on one frame (a metric map).
pub fn depth_metric_once(
    rt: &tokio::runtime::Runtime,
    services: &Services,
    bytes: bytes::Bytes,
    opts: &DepthOptions,
    points: &PointsInput,
    format: DepthFormat,
) -> anyhow::Result<(DepthResponse, PointsReport)> {
    Ok(rt.block_on(services.depth_metric(bytes, opts, points, format))?)
}

pub fn run(args: DepthArgs) -> anyhow::Result<()> {
    // Everything that can be checked before reading a byte.
    let format = output_format(args.format, &args.output)?;
    let cores = crate::config::available_cores();
    let (services, model) = args.model.services(cores)?;
    let opts = args.model.options(model)?;
    opts.validate()?;

    let points = args.points.load()?;

    let bytes =
        std::fs::read(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let rt = runtime()?;
    let (out, report) = match &points {
        Some(p) => {
            let (out, r) = depth_metric_once(&rt, &services, bytes.into(), &opts, p, format)
                .with_context(|| format!("estimating metric depth for {}", args.input.display()))?;
            (out, Some(r))
        }
        None => (
            depth_once(&rt, &services, bytes.into(), &opts, format)
                .with_context(|| format!("estimating depth for {}", args.input.display()))?,
            None,
        ),
    };
    std::fs::write(&args.output, &out.bytes)
        .with_context(|| format!("writing {}", args.output.display()))?;
    let i = &out.info;
    eprintln!(
        "{}: {}×{} {} map from model {} ({}, min {} max {}, png16 scale {}) in {:.1} ms",
        args.output.display(),
        i.width,
        i.height,
        format.name(),
        i.model,
        i.convention.name(),
        i.min,
        i.max,
        i.range_max,
        out.timings.total().as_secs_f64() * 1e3,
    );
    if let Some(r) = report {
        eprintln!(
            "points ({}): {} used, {} rejected as outliers, {} dropped (non-finite {}, depth ≤ 0 {}, \
             outside the frame {}); png16 is 0.001 m per count",
            r.method,
            r.used,
            r.rejected,
            r.dropped.total(),
            r.dropped.non_finite,
            r.dropped.non_positive,
            r.dropped.out_of_frame,
        );
    }
    Ok(())
}
