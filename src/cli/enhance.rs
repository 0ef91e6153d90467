//! `aquadepth enhance IN -o OUT`: decode one image file, run the SPEC §1 pipeline, write the
//! result in the format named by OUT's extension.

use crate::codec::{DecodeLimits, ImageFormat, decode_rgb8, encode_image};
use crate::enhance::{EnhanceParams, Method, enhance, enhance_with_pool};
use anyhow::Context;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct EnhanceArgs {
    /// Input image (PNG, JPEG, TIFF or WebP).
    pub input: PathBuf,
    /// Output file; its extension picks the format: .png, .jpg or .jpeg.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Where the pipeline stops: none, compensate, whitebalance, ghe, unsharp, fusion, ancuti.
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

    let bytes =
        std::fs::read(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let img = decode_rgb8(&bytes, &DecodeLimits::default())
        .with_context(|| format!("decoding {}", args.input.display()))?;
    let out = match &pool {
        Some(p) => enhance_with_pool(&img, &params, p)?,
        None => enhance(&img, &params)?,
    };
    let encoded = encode_image(&out, format)?;
    std::fs::write(&args.output, encoded)
        .with_context(|| format!("writing {}", args.output.display()))?;
    Ok(())
}
