//! The dataset mode of enhancement quality (`aquadepth evaluate-enhance`): pair images with
//! reference images by file stem, enhance every image with every method, score each result
//! with [`super::quality`], and report the mean over images per method as a table.
//!
//! No I/O here: the caller lists folders and injects how to load a pair and how to enhance,
//! as [`super::dataset`] does for depth.

use super::dataset::{IMAGE_EXTENSIONS, Skipped};
use super::quality::{self, QualityScores};
use crate::enhance::Method;
use image::RgbImage;
use rayon::prelude::*;
use serde::Serialize;
use serde::ser::SerializeMap;
use std::collections::BTreeMap;

/// The default `--compare` list: the raw image, the paper's methods, `ancuti` and `ancuti2018`.
pub const DEFAULT_METHODS: [Method; 7] = [
    Method::None,
    Method::Whitebalance,
    Method::Ghe,
    Method::Unsharp,
    Method::Fusion,
    Method::Ancuti,
    Method::Ancuti2018,
];

/// An image and, when references are given, its reference (file names in their folders).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct QualityPair {
    pub stem: String,
    pub image: String,
    pub reference: Option<String>,
}

/// Split off a supported image extension: `Some(stem)` for `x.JPG`, `None` otherwise.
fn image_stem(name: &str) -> Option<&str> {
    let (stem, ext) = name.rsplit_once('.')?;
    let ext = ext.to_ascii_lowercase();
    (!stem.is_empty() && IMAGE_EXTENSIONS.contains(&ext.as_str())).then_some(stem)
}

/// Pair images with references of the same stem (any supported extension each: `3.jpg` ↔
/// `3.png`). With `references = None` every image is a pair of its own. Images with no
/// reference, or with several, are returned as skipped; files of other types are ignored.
/// Pairs are sorted by image name.
pub fn pair(images: &[String], references: Option<&[String]>) -> (Vec<QualityPair>, Vec<Skipped>) {
    let mut by_stem: BTreeMap<&str, Vec<&String>> = BTreeMap::new();
    for r in references.unwrap_or(&[]) {
        if let Some(s) = image_stem(r) {
            by_stem.entry(s).or_default().push(r);
        }
    }
    let mut names: Vec<&String> = images.iter().filter(|n| image_stem(n).is_some()).collect();
    names.sort();
    let (mut pairs, mut skipped) = (Vec::new(), Vec::new());
    for image in names {
        let stem = image_stem(image).expect("filtered above");
        let reference = match (references, by_stem.get(stem).map(Vec::as_slice)) {
            (None, _) => None,
            (Some(_), Some([one])) => Some((*one).clone()),
            (Some(_), Some(many)) => {
                let names: Vec<&str> = many.iter().map(|s| s.as_str()).collect();
                skipped.push(Skipped {
                    name: image.clone(),
                    reason: format!("ambiguous reference: {}", names.join(", ")),
                });
                continue;
            }
            (Some(_), None) => {
                skipped.push(Skipped {
                    name: image.clone(),
                    reason: "no reference".to_string(),
                });
                continue;
            }
        };
        pairs.push(QualityPair {
            stem: stem.to_string(),
            image: image.clone(),
            reference,
        });
    }
    (pairs, skipped)
}

/// Per-method means over the scored pairs, in the order the methods were asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct QualityReport {
    /// Pairs in the means (every method scored on each).
    pub pairs: usize,
    pub skipped: Vec<Skipped>,
    /// Whether the scores include PSNR and SSIM (references were given).
    pub with_reference: bool,
    pub results: Vec<(Method, QualityScores)>,
}

impl Serialize for QualityReport {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        struct Results<'a>(&'a [(Method, QualityScores)]);
        impl Serialize for Results<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let mut m = s.serialize_map(Some(self.0.len()))?;
                for (method, q) in self.0 {
                    m.serialize_entry(method.name(), q)?;
                }
                m.end()
            }
        }
        let mut m = s.serialize_map(Some(3))?;
        m.serialize_entry("pairs", &self.pairs)?;
        m.serialize_entry("skipped", &self.skipped)?;
        m.serialize_entry("results", &Results(&self.results))?;
        m.end()
    }
}

/// Enhance every pair's image with every method and score it; average per method. `enhance`
/// gets the pair too, so a method that needs more than the image (`seathru`'s range) can
/// find the pair's file.
///
/// A pair is skipped (and reported) when it cannot be loaded, when any method fails, or when
/// it cannot be scored (a reference of another size, an image under 11×11 for SSIM), so every
/// row is a mean over the same images. Pairs run in parallel on the current rayon pool;
/// `progress` is called once per finished pair.
pub fn run<L, E, G>(
    pairs: &[QualityPair],
    methods: &[Method],
    load: L,
    enhance: E,
    progress: G,
) -> QualityReport
where
    L: Fn(&QualityPair) -> Result<(RgbImage, Option<RgbImage>), String> + Sync,
    E: Fn(&QualityPair, &RgbImage, Method) -> Result<RgbImage, String> + Sync,
    G: Fn() + Sync,
{
    let per_pair: Vec<Result<Vec<QualityScores>, Skipped>> = pairs
        .par_iter()
        .map(|p| {
            let skipped = |reason: String| Skipped {
                name: p.image.clone(),
                reason,
            };
            let result = (|| {
                let (img, reference) = load(p).map_err(skipped)?;
                methods
                    .iter()
                    .map(|&m| {
                        let out = enhance(p, &img, m).map_err(|e| skipped(format!("{m}: {e}")))?;
                        quality::score(&out, reference.as_ref())
                            .map_err(|e| skipped(format!("{m}: {e}")))
                    })
                    .collect::<Result<Vec<_>, Skipped>>()
            })();
            progress();
            result
        })
        .collect();
    let mut skipped = Vec::new();
    let mut scored = Vec::new();
    for r in per_pair {
        match r {
            Ok(s) => scored.push(s),
            Err(s) => skipped.push(s),
        }
    }
    let results = methods
        .iter()
        .enumerate()
        .filter_map(|(i, &m)| {
            let column: Vec<QualityScores> = scored.iter().map(|row| row[i]).collect();
            quality::mean(&column).map(|q| (m, q))
        })
        .collect();
    QualityReport {
        pairs: scored.len(),
        skipped,
        with_reference: pairs.iter().any(|p| p.reference.is_some()),
        results,
    }
}

/// A score as printed: four decimals, `∞` for an infinite PSNR.
fn cell(v: f64) -> String {
    if v == f64::INFINITY {
        "∞".to_string()
    } else {
        format!("{v:.4}")
    }
}

/// How a table column reads its score.
type Column = fn(&QualityScores) -> f64;

/// The table in Markdown: one row per method, columns `psnr`, `ssim` (with references),
/// `uiqm`, `uciqe`; the best of each column in bold (higher is better for all four) when
/// there are several rows; then the number of pairs and one line per skipped file.
pub fn markdown(report: &QualityReport) -> String {
    let mut cols: Vec<(&str, Column)> = Vec::new();
    if report.with_reference {
        cols.push(("psnr", |q| q.psnr.unwrap_or(f64::NAN)));
        cols.push(("ssim", |q| q.ssim.unwrap_or(f64::NAN)));
    }
    cols.push(("uiqm", |q| q.uiqm));
    cols.push(("uciqe", |q| q.uciqe));
    let mut out = String::from("| method |");
    for (name, _) in &cols {
        out.push_str(&format!(" {name} |"));
    }
    out.push_str("\n|---|");
    out.push_str(&"---:|".repeat(cols.len()));
    out.push('\n');
    let best: Vec<Option<String>> = cols
        .iter()
        .map(|(_, f)| {
            (report.results.len() > 1)
                .then(|| report.results.iter().map(|(_, q)| f(q)).reduce(f64::max))
                .flatten()
                .map(cell)
        })
        .collect();
    for (method, q) in &report.results {
        out.push_str(&format!("| {method} |"));
        for ((_, f), b) in cols.iter().zip(&best) {
            let c = cell(f(q));
            if b.as_deref() == Some(c.as_str()) {
                out.push_str(&format!(" **{c}** |"));
            } else {
                out.push_str(&format!(" {c} |"));
            }
        }
        out.push('\n');
    }
    out.push_str(&format!(
        "\n{} images scored (means over images), {} skipped\n",
        report.pairs,
        report.skipped.len()
    ));
    for s in &report.skipped {
        out.push_str(&format!("- skipped {}: {}\n", s.name, s.reason));
    }
    out
}

/// The JSON form `{"pairs", "skipped", "results": {"<method>": {"psnr", "ssim", "uiqm",
/// "uciqe"}}}`, pretty-printed (an infinite PSNR is `null`).
pub fn json(report: &QualityReport) -> String {
    serde_json::to_string_pretty(report).expect("a report serialises")
}
