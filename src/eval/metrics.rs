//! The standard monocular-depth metrics of SPEC §3, computed in f64 over pixels that are
//! already valid, aligned and clipped (see [`super::evaluate`]).

use serde::{Deserialize, Serialize};

/// One image's scores (or a mean over images). Serialised with flat keys, e.g.
/// `{"abs_rel": 0.12, ..., "valid_pixels": 4096}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// `mean(|g − p| / g)`
    pub abs_rel: f64,
    /// `mean((g − p)² / g)`
    pub sq_rel: f64,
    /// `sqrt(mean((g − p)²))`, in the ground truth's unit
    pub rmse: f64,
    /// `sqrt(mean((ln g − ln p)²))`
    pub rmse_log: f64,
    /// `mean(|log10 g − log10 p|)`
    pub log10: f64,
    /// `100 · sqrt(mean(e²) − mean(e)²)`, `e = ln p − ln g`
    pub silog: f64,
    /// share of pixels with `max(g/p, p/g) < 1.25`
    pub delta1: f64,
    /// … `< 1.25²`
    pub delta2: f64,
    /// … `< 1.25³`
    pub delta3: f64,
    /// Pixels that entered the metrics; for a mean over images, the sum over the images.
    pub valid_pixels: u64,
}

/// The metric names in Table-I column order, as they appear in JSON.
pub const METRIC_NAMES: [&str; 9] = [
    "abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "silog", "delta1", "delta2", "delta3",
];

impl Metrics {
    /// The nine scores in [`METRIC_NAMES`] order.
    pub fn values(&self) -> [f64; 9] {
        [
            self.abs_rel,
            self.sq_rel,
            self.rmse,
            self.rmse_log,
            self.log10,
            self.silog,
            self.delta1,
            self.delta2,
            self.delta3,
        ]
    }

    /// Whether larger is better for the metric at `index` in [`METRIC_NAMES`] (the δ
    /// accuracies); for the others smaller is better.
    pub fn higher_is_better(index: usize) -> bool {
        index >= 6
    }

    pub(crate) fn all_finite(&self) -> bool {
        self.values().iter().all(|v| v.is_finite())
    }
}

/// Metrics over paired ground truth `g` and prediction `p` (equal lengths, every value finite
/// and > 0). `None` when there is no pair.
pub fn compute(g: &[f64], p: &[f64]) -> Option<Metrics> {
    assert_eq!(g.len(), p.len(), "ground truth and prediction must pair up");
    let n = g.len();
    if n == 0 {
        return None;
    }
    let nf = n as f64;
    let (mut abs_rel, mut sq_rel, mut sq, mut sq_log, mut log10, mut sum_e) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let mut within = [0u64; 3];
    let thresholds = [1.25, 1.25 * 1.25, 1.25 * 1.25 * 1.25];
    for (&g, &p) in g.iter().zip(p) {
        let d = g - p;
        abs_rel += d.abs() / g;
        sq_rel += d * d / g;
        sq += d * d;
        let e = p.ln() - g.ln();
        sq_log += e * e;
        sum_e += e;
        log10 += (g.log10() - p.log10()).abs();
        let ratio = (g / p).max(p / g);
        for (count, t) in within.iter_mut().zip(thresholds) {
            if ratio < t {
                *count += 1;
            }
        }
    }
    // silog's variance term in two passes: mathematically mean(e²) − mean(e)², without the
    // cancellation of that form when the log error is nearly constant.
    let mean_e = sum_e / nf;
    let var_e = g
        .iter()
        .zip(p)
        .map(|(&g, &p)| (p.ln() - g.ln() - mean_e).powi(2))
        .sum::<f64>()
        / nf;
    Some(Metrics {
        abs_rel: abs_rel / nf,
        sq_rel: sq_rel / nf,
        rmse: (sq / nf).sqrt(),
        rmse_log: (sq_log / nf).sqrt(),
        log10: log10 / nf,
        silog: 100.0 * var_e.max(0.0).sqrt(),
        delta1: within[0] as f64 / nf,
        delta2: within[1] as f64 / nf,
        delta3: within[2] as f64 / nf,
        valid_pixels: n as u64,
    })
}

/// The mean over images (SPEC §3: metrics per image, then the mean): each score is the
/// unweighted mean of the images' scores, so every image counts the same whatever its number of
/// valid pixels; `valid_pixels` is the sum over the images. `None` for no image.
pub fn mean(items: &[Metrics]) -> Option<Metrics> {
    if items.is_empty() {
        return None;
    }
    let n = items.len() as f64;
    let avg = |f: fn(&Metrics) -> f64| items.iter().map(f).sum::<f64>() / n;
    Some(Metrics {
        abs_rel: avg(|m| m.abs_rel),
        sq_rel: avg(|m| m.sq_rel),
        rmse: avg(|m| m.rmse),
        rmse_log: avg(|m| m.rmse_log),
        log10: avg(|m| m.log10),
        silog: avg(|m| m.silog),
        delta1: avg(|m| m.delta1),
        delta2: avg(|m| m.delta2),
        delta3: avg(|m| m.delta3),
        valid_pixels: items.iter().map(|m| m.valid_pixels).sum(),
    })
}
