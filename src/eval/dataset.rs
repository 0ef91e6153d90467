//! The dataset mode behind Table I (SPEC §6): pair images with ground truth by file-name stem,
//! then, for every pair and every enhancement method, predict depth and score it; report the
//! mean over images per method.
//!
//! No I/O here: the caller lists the folders and injects how to load a pair and how to
//! predict, so the runner is tested with synthetic predictors and the CLI plugs in the shared
//! pipeline.

use super::{EvalOptions, Metrics, evaluate, mean};
use crate::codec::Mask;
use crate::depth::{Convention, DepthMap};
use crate::enhance::Method;
use rayon::prelude::*;
use serde::Serialize;
use serde::ser::SerializeMap;
use std::collections::BTreeMap;

/// Extensions (lower case) accepted as camera images.
pub const IMAGE_EXTENSIONS: [&str; 6] = ["png", "jpg", "jpeg", "tif", "tiff", "webp"];
/// Extensions (lower case) accepted as ground truth.
pub const GT_EXTENSIONS: [&str; 5] = ["png", "tif", "tiff", "exr", "npy"];
/// Suffixes a ground-truth stem may carry after the image's stem, longest first:
/// FLSea's `<ts>_SeaErra_abs_depth.tif` and `NNNN_depth.tif`; USOD10K uses the bare stem.
pub const GT_SUFFIXES: [&str; 3] = ["_SeaErra_abs_depth", "_abs_depth", "_depth"];

/// The default `--compare` list: the raw image and the methods of the paper's Table I.
pub const DEFAULT_METHODS: [Method; 5] = [
    Method::None,
    Method::Whitebalance,
    Method::Ghe,
    Method::Unsharp,
    Method::Fusion,
];

/// An image and its ground truth, by file name (relative to their folders).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Pair {
    pub stem: String,
    pub image: String,
    pub gt: String,
}

/// A file or pair left out, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Skipped {
    pub name: String,
    pub reason: String,
}

/// The result of [`pair_by_stem`].
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Pairing {
    /// Sorted by image name.
    pub pairs: Vec<Pair>,
    /// Images with no (or more than one) matching ground truth.
    pub unmatched: Vec<Skipped>,
}

/// Split `name` into (stem, lower-case extension).
fn split_ext(name: &str) -> Option<(&str, String)> {
    let (stem, ext) = name.rsplit_once('.')?;
    (!stem.is_empty()).then(|| (stem, ext.to_ascii_lowercase()))
}

/// The image stem a ground-truth file name answers to.
fn gt_key(name: &str) -> Option<String> {
    let (stem, ext) = split_ext(name)?;
    if !GT_EXTENSIONS.contains(&ext.as_str()) {
        return None;
    }
    let key = GT_SUFFIXES
        .iter()
        .find_map(|s| stem.strip_suffix(s).filter(|k| !k.is_empty()))
        .unwrap_or(stem);
    Some(key.to_string())
}

/// Pair image file names with ground-truth file names by stem: `0003.tiff` ↔ `0003_depth.tif`,
/// `<ts>.tiff` ↔ `<ts>_SeaErra_abs_depth.tif`, `x.png` ↔ `x.png`. Files with other
/// extensions are ignored; an image with no match, or with several, is reported in
/// `unmatched`; ground truth without an image is ignored (evaluating a subset is normal).
pub fn pair_by_stem(images: &[String], gts: &[String]) -> Pairing {
    let mut by_key: BTreeMap<String, Vec<&String>> = BTreeMap::new();
    for gt in gts {
        if let Some(k) = gt_key(gt) {
            by_key.entry(k).or_default().push(gt);
        }
    }
    let mut images: Vec<&String> = images
        .iter()
        .filter(|n| split_ext(n).is_some_and(|(_, e)| IMAGE_EXTENSIONS.contains(&e.as_str())))
        .collect();
    images.sort();
    let mut out = Pairing::default();
    for image in images {
        let (stem, _) = split_ext(image).expect("filtered above");
        match by_key.get(stem).map(Vec::as_slice) {
            Some([gt]) => out.pairs.push(Pair {
                stem: stem.to_string(),
                image: image.clone(),
                gt: (*gt).clone(),
            }),
            Some(many) => out.unmatched.push(Skipped {
                name: image.clone(),
                reason: format!(
                    "ambiguous ground truth: {}",
                    many.iter()
                        .map(|s| s.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }),
            None => out.unmatched.push(Skipped {
                name: image.clone(),
                reason: "no ground truth".to_string(),
            }),
        }
    }
    out
}

/// The guide mask (`refine=mask`) of image stem `stem` among the file names of a masks
/// folder: `S.<ext>` or `S_mask.<ext>` with an image extension (USOD10K ships `masks/S.png`
/// beside `images/S.png`). None, or more than one, is an error naming them.
pub fn mask_for(stem: &str, names: &[String]) -> Result<String, String> {
    let found: Vec<&String> = names
        .iter()
        .filter(|n| {
            split_ext(n).is_some_and(|(s, e)| {
                IMAGE_EXTENSIONS.contains(&e.as_str())
                    && (s == stem || s.strip_suffix("_mask") == Some(stem))
            })
        })
        .collect();
    match found.as_slice() {
        [one] => Ok((*one).clone()),
        [] => Err(format!(
            "no mask for {stem} ({stem}.png or {stem}_mask.png, any image type)"
        )),
        many => Err(format!(
            "ambiguous mask for {stem}: {}",
            many.iter()
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )),
    }
}

/// Pairing when images and ground truth share one folder: only files with a ground-truth
/// suffix (`NNNN_depth.tif`, …) can be ground truth — a file cannot be its own — and those that
/// pair with an image are not also treated as images.
pub fn pair_in_one_folder(files: &[String]) -> Pairing {
    let suffixed: Vec<String> = files
        .iter()
        .filter(|f| {
            split_ext(f).is_some_and(|(stem, _)| {
                GT_SUFFIXES
                    .iter()
                    .any(|s| stem.strip_suffix(s).is_some_and(|k| !k.is_empty()))
            })
        })
        .cloned()
        .collect();
    let mut out = pair_by_stem(files, &suffixed);
    let used: std::collections::BTreeSet<String> = out.pairs.iter().map(|p| p.gt.clone()).collect();
    out.unmatched.retain(|s| !used.contains(&s.name));
    out
}

/// What the loader gives for one pair: the camera image (of whatever type the predictor
/// reads), the ground truth and an optional mask.
pub struct Sample<I> {
    pub image: I,
    pub gt: DepthMap,
    pub mask: Option<Mask>,
}

/// A depth map and what its values mean.
pub struct Prediction {
    pub map: DepthMap,
    pub convention: Convention,
}

/// Per-method means over the evaluated pairs, in the order the methods were asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetReport {
    /// Pairs whose scores are in the means (every method scored on each of them).
    pub pairs: usize,
    pub skipped: Vec<Skipped>,
    /// `(method, mean over the pairs)`; empty when no pair could be evaluated.
    pub results: Vec<(Method, Metrics)>,
    /// Per entry of `results`, in the same order: the far-capped pixels (`alignment.capped`)
    /// summed over the pairs.
    pub capped: Vec<u64>,
}

impl Serialize for DatasetReport {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        // `results` is an object keyed by method in the requested order, which a map type
        // would not keep.
        struct Results<'a>(&'a [(Method, Metrics)]);
        impl Serialize for Results<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let mut m = s.serialize_map(Some(self.0.len()))?;
                for (method, metrics) in self.0 {
                    m.serialize_entry(method.name(), metrics)?;
                }
                m.end()
            }
        }
        struct Capped<'a>(&'a [(Method, Metrics)], &'a [u64]);
        impl Serialize for Capped<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let mut m = s.serialize_map(Some(self.0.len()))?;
                for ((method, _), n) in self.0.iter().zip(self.1) {
                    m.serialize_entry(method.name(), n)?;
                }
                m.end()
            }
        }
        let mut m = s.serialize_map(Some(4))?;
        m.serialize_entry("pairs", &self.pairs)?;
        m.serialize_entry("skipped", &self.skipped)?;
        m.serialize_entry("results", &Results(&self.results))?;
        m.serialize_entry("capped", &Capped(&self.results, &self.capped))?;
        m.end()
    }
}

/// Score every pair with every method and average per method.
///
/// A pair is skipped (and reported) when it cannot be loaded, when any method's prediction
/// fails, or when any method's evaluation fails (e.g. ground truth with no valid pixel): the
/// means of all methods are then over the same images, so the rows are comparable. The
/// prediction's own convention overrides `opts.pred_convention`. Pairs run in parallel;
/// `progress` is called once per finished pair.
pub fn run<I, L, P, G>(
    pairs: &[Pair],
    methods: &[Method],
    opts: &EvalOptions,
    load: L,
    predict: P,
    progress: G,
) -> DatasetReport
where
    L: Fn(&Pair) -> Result<Sample<I>, String> + Sync,
    P: Fn(&I, Method) -> Result<Prediction, String> + Sync,
    G: Fn() + Sync,
{
    let per_pair: Vec<Result<Vec<(Metrics, u64)>, Skipped>> = pairs
        .par_iter()
        .map(|pair| {
            let skipped = |reason: String| Skipped {
                name: pair.image.clone(),
                reason,
            };
            let result = (|| {
                let sample = load(pair).map_err(skipped)?;
                methods
                    .iter()
                    .map(|&method| {
                        let pred = predict(&sample.image, method)
                            .map_err(|e| skipped(format!("{method}: {e}")))?;
                        let o = EvalOptions {
                            pred_convention: pred.convention,
                            ..*opts
                        };
                        evaluate(&pred.map, &sample.gt, sample.mask.as_ref(), &o)
                            .map(|e| (e.metrics, e.alignment.capped))
                            .map_err(|e| skipped(format!("{method}: {e}")))
                    })
                    .collect::<Result<Vec<(Metrics, u64)>, Skipped>>()
            })();
            progress();
            result
        })
        .collect();

    let mut skipped = Vec::new();
    let mut scored: Vec<Vec<(Metrics, u64)>> = Vec::new();
    for r in per_pair {
        match r {
            Ok(m) => scored.push(m),
            Err(s) => skipped.push(s),
        }
    }
    let (results, capped) = methods
        .iter()
        .enumerate()
        .filter_map(|(i, &method)| {
            let column: Vec<Metrics> = scored.iter().map(|row| row[i].0).collect();
            let capped = scored.iter().map(|row| row[i].1).sum::<u64>();
            mean(&column).map(|m| ((method, m), capped))
        })
        .unzip();
    DatasetReport {
        pairs: scored.len(),
        skipped,
        results,
        capped,
    }
}

#[cfg(test)]
mod mask_pairing_tests {
    use super::mask_for;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn a_mask_pairs_by_stem_or_stem_mask() {
        let n = names(&["00002.png", "00012_mask.jpg", "00022.txt", "000222.png"]);
        assert_eq!(mask_for("00002", &n).unwrap(), "00002.png");
        assert_eq!(mask_for("00012", &n).unwrap(), "00012_mask.jpg");
        let e = mask_for("00022", &n).unwrap_err();
        assert!(e.starts_with("no mask for 00022"), "{e}");
        let e = mask_for("a", &names(&["a.png", "a_mask.png"])).unwrap_err();
        assert_eq!(e, "ambiguous mask for a: a.png, a_mask.png");
    }
}
