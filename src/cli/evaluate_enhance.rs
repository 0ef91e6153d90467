//! `aquadepth evaluate-enhance --images DIR [--references DIR]`: score every enhancement method
//! on a folder of images (PSNR and SSIM against same-stem references when given, UIQM and
//! UCIQE always) and print one row per method, Markdown or JSON.
//!
//! The mathematics is `crate::eval::quality`; this file lists folders, decodes and prints.
//!
//! `--depth DIR` (metric maps, paired by stem as `evaluate`'s dataset mode pairs ground truth:
//! `S.tif`, `S_depth.tif`, …) or `--points DIR` (`S_features.csv`, `S.csv`, `S.json`) gives
//! `seathru` its range per image and adds its row; an image without a range file is skipped
//! and listed.

use super::evaluate::TableFormat;
use super::list;
use crate::codec::{DecodeLimits, decode_rgb8};
use crate::enhance::{EnhanceParams, Method, enhance};
use crate::eval::quality_dataset::{self, DEFAULT_METHODS, QualityPair};
use anyhow::bail;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example: aquadepth evaluate-enhance --images lsui/input --references lsui/GT --format markdown"
)]
pub struct EvaluateEnhanceArgs {
    /// Folder of camera images (PNG, JPEG, TIFF, WebP).
    #[arg(long)]
    pub images: PathBuf,

    /// Folder of reference images paired by file stem (any supported extension); adds the
    /// `psnr` and `ssim` columns.
    #[arg(long)]
    pub references: Option<PathBuf>,

    /// Methods to compare, comma-separated (default: none,whitebalance,ghe,unsharp,fusion,ancuti).
    #[arg(long, value_delimiter = ',', value_parser = parse_method)]
    pub compare: Vec<Method>,

    /// Output format.
    #[arg(long, value_enum, default_value = "markdown")]
    pub format: TableFormat,

    /// Worker threads (default: the number of cores).
    #[arg(long)]
    pub workers: Option<usize>,

    /// Folder of metric depth maps for `seathru`, paired by stem (`S.tif`, `S_depth.tif`, …).
    #[arg(long, conflicts_with = "points")]
    pub depth: Option<PathBuf>,

    /// Metres per count of integer depth files without aquadepth metadata.
    #[arg(long, requires = "depth")]
    pub depth_scale: Option<f64>,

    /// Folder of range points files for `seathru` (`S_features.csv`, `S.csv` or `S.json`).
    #[arg(long)]
    pub points: Option<PathBuf>,

    /// Frame WIDTHxHEIGHT of the points' row/column (default: each image's pixels).
    #[arg(long, requires = "points")]
    pub points_frame: Option<crate::depth::points::Frame>,
}

fn parse_method(s: &str) -> Result<Method, String> {
    s.trim()
        .parse()
        .map_err(|e: crate::enhance::EnhanceError| e.to_string())
}

pub fn run(args: EvaluateEnhanceArgs) -> anyhow::Result<()> {
    let ranged = args.depth.is_some() || args.points.is_some();
    let methods: Vec<Method> = if args.compare.is_empty() {
        let mut m = DEFAULT_METHODS.to_vec();
        if ranged {
            m.push(Method::Seathru);
        }
        m
    } else {
        args.compare.clone()
    };
    if methods.contains(&Method::Seathru) && !ranged {
        return Err(super::UsageError(
            "seathru needs a range per image: --depth DIR (metric maps) or --points DIR".into(),
        )
        .into());
    }
    let depth_files = args.depth.as_deref().map(list).transpose()?;
    for (i, m) in methods.iter().enumerate() {
        if methods[..i].contains(m) {
            bail!("method '{m}' appears twice in --compare");
        }
    }
    let images = list(&args.images)?;
    let references = args.references.as_deref().map(list).transpose()?;
    let (pairs, unmatched) = quality_dataset::pair(&images, references.as_deref());
    if pairs.is_empty() {
        match &args.references {
            Some(r) => bail!(
                "no image in {} has a reference of the same stem in {}",
                args.images.display(),
                r.display()
            ),
            None => bail!(
                "no image (png, jpg, jpeg, tif, tiff, webp) in {}",
                args.images.display()
            ),
        }
    }

    let limits = DecodeLimits::default();
    let read = |dir: &Path, name: &str| -> Result<image::RgbImage, String> {
        let bytes =
            std::fs::read(dir.join(name)).map_err(|e| format!("cannot read {name}: {e}"))?;
        decode_rgb8(&bytes, &limits).map_err(|e| format!("{name}: {e}"))
    };
    let load = |p: &QualityPair| {
        let img = read(&args.images, &p.image)?;
        let reference = match (&p.reference, &args.references) {
            (Some(name), Some(dir)) => Some(read(dir, name)?),
            _ => None,
        };
        Ok((img, reference))
    };
    // The range file of an image, by stem.
    let depth_of: std::collections::BTreeMap<String, String> = match &depth_files {
        Some(files) => crate::eval::dataset::pair_by_stem(&images, files)
            .pairs
            .into_iter()
            .map(|p| (p.image, p.gt))
            .collect(),
        None => Default::default(),
    };
    let range_of = |p: &QualityPair| -> Result<crate::restore::RangeInput, String> {
        if let Some(dir) = &args.depth {
            let name = depth_of.get(&p.image).ok_or_else(|| {
                format!("no depth map for stem '{}' in {}", p.stem, dir.display())
            })?;
            let bytes =
                std::fs::read(dir.join(name)).map_err(|e| format!("cannot read {name}: {e}"))?;
            return Ok(crate::restore::RangeInput::Depth {
                bytes: bytes.into(),
                scale: args.depth_scale,
            });
        }
        let dir = args
            .points
            .as_ref()
            .expect("seathru runs only with a range folder");
        let name = crate::eval::points::points_file_names(&p.stem)
            .into_iter()
            .find(|n| dir.join(n).is_file())
            .ok_or_else(|| format!("no points file for stem '{}' in {}", p.stem, dir.display()))?;
        let bytes =
            std::fs::read(dir.join(&name)).map_err(|e| format!("cannot read {name}: {e}"))?;
        let points = crate::depth::points::parse(&bytes).map_err(|e| format!("{name}: {e}"))?;
        Ok(crate::restore::RangeInput::Points(
            crate::pipeline::PointsInput {
                points,
                frame: args.points_frame,
                method: Default::default(),
            },
        ))
    };
    let run_method = |p: &QualityPair, img: &image::RgbImage, method: Method| {
        if method == Method::Seathru {
            let range = range_of(p)?;
            return crate::restore::restore(img, &range, &limits)
                .map(|r| r.image)
                .map_err(|e| e.to_string());
        }
        let params = EnhanceParams {
            method,
            ..EnhanceParams::default()
        };
        enhance(img, &params).map_err(|e| e.to_string())
    };

    let workers = args
        .workers
        .unwrap_or_else(crate::config::available_cores)
        .max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(workers)
        .build()?;
    let bar = if std::io::stderr().is_terminal() {
        let bar = indicatif::ProgressBar::new(pairs.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} images {elapsed} (eta {eta})",
            )
            .expect("valid template"),
        );
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut report =
        pool.install(|| quality_dataset::run(&pairs, &methods, load, run_method, || bar.inc(1)));
    bar.finish_and_clear();
    let mut skipped = unmatched;
    skipped.append(&mut report.skipped);
    report.skipped = skipped;
    // The columns follow the request, even if every pair with a reference was skipped.
    report.with_reference = args.references.is_some();

    match args.format {
        TableFormat::Markdown => print!("{}", quality_dataset::markdown(&report)),
        TableFormat::Json => println!("{}", quality_dataset::json(&report)),
    }
    if report.pairs == 0 {
        bail!(
            "none of the {} images could be scored (see skipped)",
            pairs.len()
        );
    }
    Ok(())
}
