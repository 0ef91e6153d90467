//! `aquadepth enhance IN -o OUT`: decode one image file, run the SPEC §1 pipeline, write the
//! result in the format named by OUT's extension.
//!
//! `--method seathru` (SPEC §8) needs exactly one range source: `--depth FILE` (metres),
//! `--points FILE [--points-frame WxH]`, or `--range-min A --range-max B`; without one it
//! exits 2 naming them. `--fit-json FILE` writes what was fitted.

use crate::codec::{DecodeLimits, ImageFormat, decode_rgb8, encode_image};
use crate::enhance::{EnhanceParams, Method, enhance, enhance_with_pool};
use crate::restore::{RangeInput, range_pair};
use anyhow::Context;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct EnhanceArgs {
    /// Input image (PNG, JPEG, TIFF or WebP).
    pub input: PathBuf,
    /// Output file; its extension picks the format: .png, .jpg or .jpeg.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Where the pipeline stops: none, compensate, whitebalance, ghe, unsharp, fusion, ancuti, ancuti2018;
    /// or seathru (depth-aware restoration, needs a range source).
    #[arg(long, default_value = "fusion")]
    pub method: Method,
    /// Gaussian σ of the unsharp step, in [0, 64].
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
    pub sigma: f32,
    /// Saturation fraction of the white balance, in (0, 0.5).
    #[arg(long, default_value_t = 0.005, allow_negative_numbers = true)]
    pub alpha: f32,
    /// Compensate only the red channel, not the blue one.
    #[arg(long)]
    pub no_compensate_blue: bool,
    /// Threads for one frame (1 = the calling thread only).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    #[command(flatten)]
    pub range: RangeArgs,
    /// With seathru: write the fit and range report (the `X-Restore-Fit` JSON) to this file.
    #[arg(long)]
    pub fit_json: Option<PathBuf>,
}

/// The range source of `--method seathru` (exactly one of them).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RangeArgs {
    /// A metric depth map of the frame (EXR, float TIFF, .npy in metres; png16 with aquadepth
    /// metadata or --depth-scale).
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// Metres per count of an integer depth file without aquadepth metadata.
    #[arg(long, requires = "depth")]
    pub depth_scale: Option<f64>,
    /// Range points (CSV row,column,depth or JSON), completed by SPEC §7's robust method.
    #[arg(long)]
    pub points: Option<PathBuf>,
    /// Frame WIDTHxHEIGHT of the points' row/column (default: the image's pixels).
    #[arg(long, requires = "points")]
    pub points_frame: Option<crate::depth::points::Frame>,
    /// Nearest range in metres for the model's relative map (with --range-max).
    #[arg(long, requires = "range_max")]
    pub range_min: Option<f32>,
    /// Farthest range in metres for the model's relative map (with --range-min).
    #[arg(long, requires = "range_min")]
    pub range_max: Option<f32>,
}

impl RangeArgs {
    /// True when any range flag is given.
    pub fn any(&self) -> bool {
        self.depth.is_some() || self.points.is_some() || self.range_min.is_some()
    }

    /// The one range source given (a [`super::UsageError`] when none or several).
    pub fn input(&self) -> anyhow::Result<RangeInput> {
        let depth = match &self.depth {
            Some(p) => Some((
                bytes::Bytes::from(
                    std::fs::read(p).with_context(|| format!("reading depth {}", p.display()))?,
                ),
                self.depth_scale,
            )),
            None => None,
        };
        // The points file is read as `aquadepth depth --points` reads it.
        let points = super::depth::PointsArgs {
            points: self.points.clone(),
            points_frame: self.points_frame,
            points_method: Default::default(),
        }
        .load()?;
        let pair =
            range_pair(self.range_min, self.range_max).map_err(|e| super::UsageError(e.detail))?;
        if depth.is_none() && points.is_none() && pair.is_none() {
            return Err(super::UsageError(
                "--method seathru needs a range source: --depth FILE (a metric depth map), \
                 --points FILE [--points-frame WxH] (range points), or --range-min A --range-max B \
                 (metres, for the model's relative map)"
                    .into(),
            )
            .into());
        }
        RangeInput::choose(depth, points, pair).map_err(|e| super::UsageError(e.detail).into())
    }
}

impl EnhanceArgs {
    pub fn params(&self) -> EnhanceParams {
        EnhanceParams {
            method: self.method,
            sigma: self.sigma,
            alpha: self.alpha,
            compensate_blue: !self.no_compensate_blue,
        }
    }
}

/// The output format named by a path's extension (case-insensitive).
pub fn format_from_path(path: &Path) -> anyhow::Result<ImageFormat> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("png") => Ok(ImageFormat::Png),
        Some("jpg" | "jpeg") => Ok(ImageFormat::Jpeg),
        _ => anyhow::bail!(
            "cannot tell the output format from '{}': use a .png, .jpg or .jpeg file name",
            path.display()
        ),
    }
}

/// A rayon pool of `threads` workers, or `None` for 1 (run on the calling thread).
pub fn pool_for(threads: usize) -> anyhow::Result<Option<rayon::ThreadPool>> {
    match threads {
        0 => anyhow::bail!("--threads must be at least 1"),
        1 => Ok(None),
        n => Ok(Some(
            rayon::ThreadPoolBuilder::new().num_threads(n).build()?,
        )),
    }
}

pub fn run(args: EnhanceArgs) -> anyhow::Result<()> {
    // Check everything that can be checked before reading a byte.
    let format = format_from_path(&args.output)?;
    let params = args.params();
    params.validate()?;
    let pool = pool_for(args.threads)?;
    if params.method != Method::Seathru && args.range.any() {
        return Err(super::UsageError(
            "--depth, --points and --range-min/--range-max apply only to --method seathru".into(),
        )
        .into());
    }
    let range = (params.method == Method::Seathru)
        .then(|| args.range.input())
        .transpose()?;

    let bytes =
        std::fs::read(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let img = decode_rgb8(&bytes, &DecodeLimits::default())
        .with_context(|| format!("decoding {}", args.input.display()))?;
    let out = match (&range, &pool) {
        (Some(range), _) => {
            let limits = DecodeLimits::default();
            let r = crate::restore::restore(&img, range, &limits).map_err(|e| match e.kind {
                crate::ErrorKind::BadParameter => anyhow::Error::from(super::UsageError(e.detail)),
                _ => anyhow::Error::from(e),
            })?;
            if let Some(path) = &args.fit_json {
                std::fs::write(path, serde_json::to_vec_pretty(&r.fit_json())?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            r.image
        }
        (None, Some(p)) => enhance_with_pool(&img, &params, p)?,
        (None, None) => enhance(&img, &params)?,
    };
    let encoded = encode_image(&out, format)?;
    std::fs::write(&args.output, encoded)
        .with_context(|| format!("writing {}", args.output.display()))?;
    Ok(())
}
