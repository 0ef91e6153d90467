//! The `seathru` request (SPEC §8), shared by the CLI and the server: a range source turned
//! into a metric range map at the image's size, then [`crate::enhance::seathru`] on it.
//!
//! Range sources, exactly one per request ([`RangeInput`]):
//! - **depth**: a metric depth map (EXR, float TIFF, `.npy` in metres; png16 with its own
//!   aquadepth metadata or a stated `depth_scale` in metres per count). A file whose own
//!   metadata says `inverse-relative` is refused: a relative map needs `range_min`/`range_max`.
//!   Another size is resized to the image by a validity-weighted bilinear filter (samples
//!   without range do not pull their neighbours towards zero; an output pixel with less than
//!   half of its weight on valid samples has no range), and the original size is reported.
//! - **points**: range points (SPEC §7 formats and `points_frame`) completed into a dense map
//!   by §7's method (default `robust`) on the native `prior`'s relative map of the image
//!   (enhanced with `fusion`, guided refinement: the `/depth` defaults).
//! - **relative**: the native `prior`'s relative map (inverse-relative: larger = nearer)
//!   mapped to metres as inverse depth, linearly between the map's 1st and 99th percentiles:
//!   `1/z = 1/range_max + (d − d_1)/(d_99 − d_1)·(1/range_min − 1/range_max)`, clamped to
//!   `[range_min, range_max]`. Labelled approximate: the shape is the prior's guess.
//!
//! Why the native prior for points and relative: it is always available (no weights), runs
//! at the input resolution in a few milliseconds, and keeps a `seathru` request one CPU job.
//!
//! Video ([`FitCache`], used by `/stream`): a stream keeps its last fit and applies it to the
//! next frames; it refits every [`REFIT_FRAMES`] frames, or at once when the scene changes:
//! when any channel's mean linear value of the frame moves by more than [`SCENE_CHANGE`]
//! (relative) from the frame the model was fitted on. A reused frame costs the range map and
//! the apply step only.

use crate::codec::{self, DecodeLimits, DepthReadOptions};
use crate::depth::resize::resize_plane;
use crate::depth::{Convention, DepthMap};
use crate::enhance::seathru::{self, SeathruModel};
use crate::error::{Error, ErrorKind, Result};
use crate::pipeline::{DepthOptions, PointsInput, PointsReport, metric_from_relative};
use image::RgbImage;

/// Where a request's range comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum RangeInput {
    /// Depth-file bytes; `scale` is metres per count for integer files without metadata.
    Depth {
        bytes: bytes::Bytes,
        scale: Option<f64>,
    },
    /// Range points.
    Points(PointsInput),
    /// The relative map between these ranges (metres).
    Relative { min: f32, max: f32 },
}

impl RangeInput {
    /// `depth`, `points` or `relative`.
    pub fn name(&self) -> &'static str {
        match self {
            RangeInput::Depth { .. } => "depth",
            RangeInput::Points(_) => "points",
            RangeInput::Relative { .. } => "relative",
        }
    }

    /// The one source among the request's (`None` for each it lacks); zero or several is
    /// refused naming them (422 with none, 400 with several).
    pub fn choose(
        depth: Option<(bytes::Bytes, Option<f64>)>,
        points: Option<PointsInput>,
        range: Option<(f32, f32)>,
    ) -> Result<RangeInput> {
        let mut given = Vec::new();
        if let Some((bytes, scale)) = depth {
            given.push(RangeInput::Depth { bytes, scale });
        }
        if let Some(p) = points {
            given.push(RangeInput::Points(p));
        }
        if let Some((min, max)) = range {
            given.push(RangeInput::Relative { min, max });
        }
        match given.len() {
            0 => Err(Error::new(
                ErrorKind::Unprocessable,
                crate::enhance::NEEDS_RANGE,
            )),
            1 => Ok(given.pop().expect("one")),
            _ => Err(Error::bad_parameter(format!(
                "give exactly one range source for seathru, got {}",
                given
                    .iter()
                    .map(RangeInput::name)
                    .collect::<Vec<_>>()
                    .join(" and ")
            ))),
        }
    }
}

/// Check `range_min`/`range_max` as a pair (400 on a bad value); `None` when neither is given.
pub fn range_pair(min: Option<f32>, max: Option<f32>) -> Result<Option<(f32, f32)>> {
    match (min, max) {
        (None, None) => Ok(None),
        (Some(a), Some(b)) => {
            if !(a.is_finite() && b.is_finite() && a > 0.0 && a < b && b <= seathru::MAX_RANGE) {
                return Err(Error::bad_parameter(format!(
                    "range_min and range_max must satisfy 0 < range_min < range_max ≤ {} (metres), got {a} and {b}",
                    seathru::MAX_RANGE
                )));
            }
            Ok(Some((a, b)))
        }
        _ => Err(Error::bad_parameter(
            "range_min and range_max go together (metres, for the model's relative map)",
        )),
    }
}

/// What the range of a restoration was.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RangeReport {
    /// `depth`, `points` or `relative`.
    pub source: &'static str,
    /// The map is a guess of shape scaled to a stated span (source `relative`).
    pub approximate: bool,
    /// The depth map's own size when it was resized to the image.
    pub resized_from: Option<[u32; 2]>,
    /// Points used / rejected / dropped (source `points`).
    pub points: Option<PointsSummary>,
}

/// The points part of a [`RangeReport`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PointsSummary {
    pub method: &'static str,
    pub used: usize,
    pub rejected: usize,
    pub dropped: usize,
}

impl From<&PointsReport> for PointsSummary {
    fn from(r: &PointsReport) -> Self {
        PointsSummary {
            method: r.method.name(),
            used: r.used,
            rejected: r.rejected,
            dropped: r.dropped.total(),
        }
    }
}

/// The restored frame with its model and range report.
#[derive(Debug, Clone)]
pub struct Restored {
    pub image: RgbImage,
    pub model: SeathruModel,
    pub range: RangeReport,
    /// Whether this frame was fitted (false: a cached model was applied).
    pub refitted: bool,
    /// Time to make the range map, to fit, and to apply.
    pub range_time: std::time::Duration,
    pub fit_time: std::time::Duration,
    pub apply_time: std::time::Duration,
}

impl Restored {
    /// The `X-Restore-Fit` JSON: the range report and the fit summary in one object.
    pub fn fit_json(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(self.model.summary()).unwrap_or_default();
        if let serde_json::Value::Object(m) = &mut v {
            m.insert(
                "source".into(),
                serde_json::to_value(&self.range).unwrap_or_default(),
            );
            m.insert("refitted".into(), self.refitted.into());
        }
        v
    }
}

/// The metric range map of `img` from `input`, at the image's size.
pub fn range_map(
    img: &RgbImage,
    input: &RangeInput,
    limits: &DecodeLimits,
) -> Result<(DepthMap, RangeReport)> {
    let (w, h) = img.dimensions();
    let mut report = RangeReport {
        source: input.name(),
        approximate: false,
        resized_from: None,
        points: None,
    };
    let map = match input {
        RangeInput::Depth { bytes, scale } => {
            let opts = DepthReadOptions {
                scale: *scale,
                scale_param: "depth_scale",
                convention: None,
                convention_param: "depth",
            };
            let file = codec::read_depth(bytes, &opts, limits)?;
            if file.convention == Some(Convention::InverseRelative) {
                return Err(Error::new(
                    ErrorKind::Unprocessable,
                    "the depth part is a relative (inverse-relative) map; seathru needs metres: \
                     send a metric map, points, or range_min and range_max",
                ));
            }
            let map = file.map;
            if (map.width, map.height) != (w, h) {
                report.resized_from = Some([map.width, map.height]);
                resize_valid(&map, w, h)
            } else {
                map
            }
        }
        RangeInput::Points(points) => {
            let p = relative_prior(img)?;
            let (p, r) = metric_from_relative(img, p, points)?;
            report.points = Some(PointsSummary::from(&r));
            p.map
        }
        RangeInput::Relative { min, max } => {
            report.approximate = true;
            relative_to_metric(&relative_prior(img)?.map, *min, *max)
        }
    };
    Ok((map, report))
}

/// The native prior with the `/depth` defaults, at the image's size.
fn relative_prior(img: &RgbImage) -> Result<crate::pipeline::Prediction> {
    crate::pipeline::native_prior(
        img,
        &DepthOptions {
            model: Some(crate::pipeline::PRIOR.into()),
            ..DepthOptions::default()
        },
    )
}

/// Resize a map whose samples may lack range, without letting those pull valid ones.
fn resize_valid(map: &DepthMap, w: u32, h: u32) -> DepthMap {
    let ok = seathru::has_range;
    let vals: Vec<f32> = map
        .data
        .iter()
        .map(|&z| if ok(z) { z } else { 0.0 })
        .collect();
    let wts: Vec<f32> = map
        .data
        .iter()
        .map(|&z| if ok(z) { 1.0 } else { 0.0 })
        .collect();
    let (sw, sh, dw, dh) = (
        map.width as usize,
        map.height as usize,
        w as usize,
        h as usize,
    );
    let v = resize_plane(&vals, sw, sh, dw, dh);
    let k = resize_plane(&wts, sw, sh, dw, dh);
    let data = v
        .iter()
        .zip(&k)
        .map(|(&v, &k)| if k >= 0.5 { v / k } else { 0.0 })
        .collect();
    DepthMap::new(w, h, data)
}

/// Inverse-relative map → metres between `min` and `max` (see the module docs).
pub fn relative_to_metric(rel: &DepthMap, min: f32, max: f32) -> DepthMap {
    let mut finite: Vec<f32> = rel.data.iter().copied().filter(|v| v.is_finite()).collect();
    let lo = seathru::quantile(&mut finite, 0.01);
    let hi = seathru::quantile(&mut finite, 0.99);
    let (inv_far, inv_near) = (1.0 / max, 1.0 / min);
    let span = hi - lo;
    let data = rel
        .data
        .iter()
        .map(|&d| {
            let t = if span > 1e-9 && d.is_finite() {
                ((d - lo) / span).clamp(0.0, 1.0)
            } else {
                0.5
            };
            (1.0 / (inv_far + t * (inv_near - inv_far))).clamp(min, max)
        })
        .collect();
    DepthMap::new(rel.width, rel.height, data)
}

/// Frames a stream applies one fit to before it refits.
pub const REFIT_FRAMES: u64 = 30;
/// Relative change of a channel's mean linear value that counts as a new scene.
pub const SCENE_CHANGE: f64 = 0.15;

/// The last fit of a stream, shared by its frames.
#[derive(Debug, Default)]
pub struct FitCache {
    inner: std::sync::Mutex<Option<CachedFit>>,
}

#[derive(Debug, Clone)]
struct CachedFit {
    model: SeathruModel,
    /// Frames applied since the fit.
    uses: u64,
    signature: [f64; 3],
}

/// Mean linear value per channel over every 8th pixel of every 8th row.
fn signature(img: &RgbImage) -> [f64; 3] {
    let lin = crate::eval::quality::srgb_table();
    let (mut sum, mut n) = ([0.0f64; 3], 0usize);
    for y in (0..img.height()).step_by(8) {
        for x in (0..img.width()).step_by(8) {
            let p = img.get_pixel(x, y).0;
            for c in 0..3 {
                sum[c] += lin[p[c] as usize];
            }
            n += 1;
        }
    }
    sum.map(|v| v / n.max(1) as f64)
}

impl FitCache {
    /// The cached model if it may serve a frame of this signature (and counts the use).
    fn reuse(&self, sig: &[f64; 3]) -> Option<SeathruModel> {
        let mut guard = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let cached = guard.as_mut()?;
        let changed = (0..3).any(|c| {
            let (a, b) = (cached.signature[c], sig[c]);
            (a - b).abs() > SCENE_CHANGE * a.max(b).max(1e-4)
        });
        if changed || cached.uses >= REFIT_FRAMES {
            return None;
        }
        cached.uses += 1;
        Some(cached.model.clone())
    }

    fn store(&self, model: SeathruModel, signature: [f64; 3]) {
        let mut guard = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        *guard = Some(CachedFit {
            model,
            uses: 1,
            signature,
        });
    }
}

/// The whole restoration of one decoded frame: range map, fit, apply.
pub fn restore(img: &RgbImage, input: &RangeInput, limits: &DecodeLimits) -> Result<Restored> {
    restore_with(img, input, limits, None)
}

/// [`restore`], reusing the fit in `cache` when it may serve this frame (see the module docs).
pub fn restore_with(
    img: &RgbImage,
    input: &RangeInput,
    limits: &DecodeLimits,
    cache: Option<&FitCache>,
) -> Result<Restored> {
    use std::time::Instant;
    let t = Instant::now();
    let (range, report) = range_map(img, input, limits)?;
    let range_time = t.elapsed();
    let t = Instant::now();
    let sig = cache.map(|_| signature(img));
    let reused = match (cache, &sig) {
        (Some(c), Some(s)) => c.reuse(s),
        _ => None,
    };
    let refitted = reused.is_none();
    let model = match reused {
        Some(m) => m,
        None => {
            let m = seathru::fit(img, &range)?;
            if let (Some(c), Some(s)) = (cache, sig) {
                c.store(m.clone(), s);
            }
            m
        }
    };
    let fit_time = t.elapsed();
    let t = Instant::now();
    let image = seathru::apply(&model, img, &range)?;
    Ok(Restored {
        image,
        model,
        range: report,
        refitted,
        range_time,
        fit_time,
        apply_time: t.elapsed(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_source_names_all_three() {
        let e = RangeInput::choose(None, None, None).unwrap_err();
        assert_eq!(e.kind, ErrorKind::Unprocessable);
        for word in ["depth", "points", "range_min", "range_max"] {
            assert!(e.detail.contains(word), "{}", e.detail);
        }
    }

    #[test]
    fn two_sources_are_refused() {
        let e = RangeInput::choose(Some((bytes::Bytes::new(), None)), None, Some((1.0, 5.0)))
            .unwrap_err();
        assert_eq!(e.kind, ErrorKind::BadParameter);
        assert!(e.detail.contains("depth and relative"), "{}", e.detail);
    }

    #[test]
    fn range_pair_checks_order_and_company() {
        assert_eq!(range_pair(None, None).unwrap(), None);
        assert_eq!(range_pair(Some(1.0), Some(8.0)).unwrap(), Some((1.0, 8.0)));
        assert!(range_pair(Some(8.0), Some(1.0)).is_err());
        assert!(range_pair(Some(0.0), Some(1.0)).is_err());
        assert!(range_pair(Some(1.0), None).is_err());
        assert!(range_pair(Some(1.0), Some(f32::INFINITY)).is_err());
    }

    #[test]
    fn relative_maps_to_the_stated_span_with_nearer_larger() {
        let rel = DepthMap::new(4, 1, vec![0.1, 0.4, 0.7, 0.9]);
        let z = relative_to_metric(&rel, 1.0, 10.0);
        assert!((z.data[0] - 10.0).abs() < 1e-4 && (z.data[3] - 1.0).abs() < 1e-4);
        assert!(z.data.windows(2).all(|p| p[0] > p[1]));
    }

    #[test]
    fn a_stream_reuses_its_fit_until_the_scene_changes_or_the_interval_ends() {
        let img = crate::enhance::synthetic::example_frame(64, 48);
        let input = RangeInput::Relative { min: 1.0, max: 8.0 };
        let limits = DecodeLimits::default();
        let cache = FitCache::default();
        let first = restore_with(&img, &input, &limits, Some(&cache)).unwrap();
        assert!(first.refitted);
        let second = restore_with(&img, &input, &limits, Some(&cache)).unwrap();
        assert!(!second.refitted);
        // The reused fit gives the bytes a refit gives on the same frame.
        assert_eq!(second.image, restore(&img, &input, &limits).unwrap().image);
        // A darker scene refits at once.
        let dark = RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb(img.get_pixel(x, y).0.map(|v| v / 2))
        });
        assert!(
            restore_with(&dark, &input, &limits, Some(&cache))
                .unwrap()
                .refitted
        );
        // And after REFIT_FRAMES uses.
        let mut refits = 0;
        for _ in 0..REFIT_FRAMES {
            refits += restore_with(&dark, &input, &limits, Some(&cache))
                .unwrap()
                .refitted as u32;
        }
        assert_eq!(refits, 1);
    }

    #[test]
    fn resizing_keeps_invalid_samples_out() {
        let map = DepthMap::new(2, 1, vec![4.0, 0.0]);
        let r = resize_valid(&map, 4, 1);
        assert_eq!(r.data[0], 4.0);
        assert_eq!(r.data[1], 4.0);
        assert_eq!(r.data[3], 0.0);
    }
}
