//! Sparse range points (SPEC §7): the type, the CSV and JSON parsers, the mapping from a
//! declared capture frame to the map's pixels, and the measurement knobs that corrupt a set
//! of points deterministically (`--points-outliers`, `--points-noise`, `--points-keep`).
//!
//! Pure functions: the caller reads the bytes and passes them in.
//!
//! Conventions:
//! - `row` and `column` are float pixel coordinates in the frame the points were taken in
//!   (the uploaded image's pixels unless a `points_frame=WxH` says otherwise). Mapping to a
//!   map of `w × h` multiplies: `x = column·w/W`, `y = row·h/H` (FLSea's feature files are
//!   sampled that way: the ground truth at `(row·608/240, column·968/320)` equals the feature
//!   depth to 0.1 %, better than with half-pixel centres).
//! - A point is *usable* when its three numbers are finite, its depth is > 0 and it lies in
//!   `[0, W) × [0, H)` of its frame; the rest are dropped and counted by reason.

use std::fmt;
use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Largest number of points one request may carry (a 640×480 frame has 307 200 pixels; a
/// feature tracker gives hundreds). Keeps a hostile file from costing unbounded work.
pub const MAX_POINTS: usize = 100_000;

/// One range measurement: pixel `row`, `column` (floats) and metric `depth` (metres).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Point {
    pub row: f64,
    pub column: f64,
    pub depth: f64,
}

/// Why points could not be parsed or used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PointsError {
    /// The file is not CSV with a `row,column,depth` header nor a JSON array of points (400).
    #[error("points: {0}")]
    Malformed(String),
    /// A parameter (`points_frame`, a knob) is out of range (400).
    #[error("{0}")]
    BadParameter(String),
    /// Parsed, but fewer usable points than the method needs (422).
    #[error("{0}")]
    TooFew(String),
}

impl PointsError {
    pub fn kind(&self) -> crate::ErrorKind {
        match self {
            PointsError::Malformed(_) | PointsError::BadParameter(_) => {
                crate::ErrorKind::BadParameter
            }
            PointsError::TooFew(_) => crate::ErrorKind::Unprocessable,
        }
    }
}

impl From<PointsError> for crate::error::Error {
    fn from(e: PointsError) -> Self {
        crate::error::Error::new(e.kind(), e.to_string())
    }
}

/// The declared frame of the points' coordinates (`points_frame=WxH`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
}

impl FromStr for Frame {
    type Err = PointsError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || {
            PointsError::BadParameter(format!(
                "points_frame must be WIDTHxHEIGHT, each 1 to 9999 (e.g. 320x240), got '{s}'"
            ))
        };
        // Exactly `FRAME_PATTERN`: 1–4 digits without a leading zero on each side.
        let dim = |t: &str| -> Option<u32> {
            let ok = (1..=4).contains(&t.len())
                && t.bytes().all(|b| b.is_ascii_digit())
                && !t.starts_with('0');
            ok.then(|| t.parse().ok()).flatten()
        };
        let (w, h) = s.split_once(['x', 'X', '×']).ok_or_else(bad)?;
        let (Some(width), Some(height)) = (dim(w), dim(h)) else {
            return Err(bad());
        };
        Ok(Frame { width, height })
    }
}

impl fmt::Display for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

/// Parse a points file: JSON when its first non-blank byte is `[`, CSV otherwise (a
/// multipart part's content type is only a hint; the bytes decide).
pub fn parse(bytes: &[u8]) -> Result<Vec<Point>, PointsError> {
    let text = std::str::from_utf8(bytes)
        .map_err(|_| PointsError::Malformed("the file is not UTF-8 text".into()))?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    match text.trim_start().as_bytes().first() {
        None => Err(PointsError::Malformed("the file is empty".into())),
        Some(b'[') => parse_json(text),
        Some(_) => parse_csv(text),
    }
}

/// JSON: `[{"row": r, "column": c, "depth": d}, …]` (other keys are refused so that a
/// misspelt `colum` is caught). `null` numbers (how NaN is usually written) are allowed
/// and later dropped as non-finite.
pub fn parse_json(text: &str) -> Result<Vec<Point>, PointsError> {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Raw {
        row: Option<f64>,
        column: Option<f64>,
        depth: Option<f64>,
    }
    let raw: Vec<Raw> = serde_json::from_str(text).map_err(|e| {
        PointsError::Malformed(format!(
            "not a JSON array of {{\"row\", \"column\", \"depth\"}} objects: {e}"
        ))
    })?;
    check_count(raw.len())?;
    Ok(raw
        .into_iter()
        .map(|r| Point {
            row: r.row.unwrap_or(f64::NAN),
            column: r.column.unwrap_or(f64::NAN),
            depth: r.depth.unwrap_or(f64::NAN),
        })
        .collect())
}

/// CSV with the header `row,column,depth` (columns in any order, names case-insensitive,
/// extra columns ignored). Blank lines are skipped; a row with a missing or non-numeric field
/// is an error naming its line (`nan`, `inf` parse and are later dropped as non-finite).
pub fn parse_csv(text: &str) -> Result<Vec<Point>, PointsError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines
        .next()
        .ok_or_else(|| PointsError::Malformed("the file is empty".into()))?;
    let names: Vec<String> = header
        .split(',')
        .map(|s| s.trim().trim_matches('"').to_ascii_lowercase())
        .collect();
    let col = |name: &str| {
        names.iter().position(|n| n == name).ok_or_else(|| {
            PointsError::Malformed(format!(
                "the CSV header must name the columns row,column,depth; got '{}'",
                header.trim()
            ))
        })
    };
    let (ir, ic, id) = (col("row")?, col("column")?, col("depth")?);
    let mut out = Vec::new();
    for (n, line) in lines {
        check_count(out.len() + 1)?;
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |i: usize, name: &str| -> Result<f64, PointsError> {
            let f = fields.get(i).ok_or_else(|| {
                PointsError::Malformed(format!("line {}: no {name} value", n + 1))
            })?;
            f.parse::<f64>().map_err(|_| {
                PointsError::Malformed(format!("line {}: {name} '{f}' is not a number", n + 1))
            })
        };
        out.push(Point {
            row: get(ir, "row")?,
            column: get(ic, "column")?,
            depth: get(id, "depth")?,
        });
    }
    Ok(out)
}

fn check_count(n: usize) -> Result<(), PointsError> {
    if n > MAX_POINTS {
        return Err(PointsError::Malformed(format!(
            "more than {MAX_POINTS} points in one file"
        )));
    }
    Ok(())
}

/// A usable point in map pixel coordinates (`x` = column, `y` = row, pixel centres at
/// integers) with its depth in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapPoint {
    pub x: f64,
    pub y: f64,
    pub depth: f64,
}

/// How many points were dropped before any method saw them, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Dropped {
    /// A coordinate or the depth was NaN or infinite.
    pub non_finite: usize,
    /// Depth ≤ 0.
    pub non_positive: usize,
    /// Outside `[0, W) × [0, H)` of the points' frame.
    pub out_of_frame: usize,
}

impl Dropped {
    pub fn total(&self) -> usize {
        self.non_finite + self.non_positive + self.out_of_frame
    }
}

/// Map points from `frame` (`None` = already in the map's pixels) to a `width × height` map,
/// dropping and counting unusable ones.
pub fn to_map(
    points: &[Point],
    frame: Option<Frame>,
    width: u32,
    height: u32,
) -> (Vec<MapPoint>, Dropped) {
    let (fw, fh) = frame.map_or((width, height), |f| (f.width, f.height));
    let mut dropped = Dropped::default();
    let mut out = Vec::with_capacity(points.len());
    for p in points {
        if !(p.row.is_finite() && p.column.is_finite() && p.depth.is_finite()) {
            dropped.non_finite += 1;
        } else if p.depth <= 0.0 {
            dropped.non_positive += 1;
        } else if !(0.0..f64::from(fw)).contains(&p.column)
            || !(0.0..f64::from(fh)).contains(&p.row)
        {
            dropped.out_of_frame += 1;
        } else {
            out.push(MapPoint {
                // Multiply first: exact for integer coordinates.
                x: p.column * f64::from(width) / f64::from(fw),
                y: p.row * f64::from(height) / f64::from(fh),
                depth: p.depth,
            });
        }
    }
    (out, dropped)
}

/// Measurement knobs (`--points-keep`, `--points-outliers`, `--points-noise`,
/// `--points-seed`), applied in that order to the loaded points before any method sees them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Perturb {
    /// Keep a random subset of this many points (all when there are fewer).
    pub keep: Option<usize>,
    /// This fraction of the (kept) points, rounded, gets its depth multiplied by a factor drawn
    /// uniformly from [0.3, 3].
    pub outliers: f64,
    /// Multiplicative noise: every depth × `exp(noise·n)`, `n` standard normal (a relative
    /// error of about ±`noise`, never a negative depth).
    pub noise: f64,
    pub seed: u64,
}

/// Range of the gross-outlier factor (issue 11: "depth × U(0.3, 3)").
pub const OUTLIER_FACTOR: (f64, f64) = (0.3, 3.0);

impl Perturb {
    pub fn validate(&self) -> Result<(), PointsError> {
        if !(0.0..=1.0).contains(&self.outliers) {
            return Err(PointsError::BadParameter(format!(
                "points outliers must be a fraction in [0, 1], got {}",
                self.outliers
            )));
        }
        if !(self.noise.is_finite() && self.noise >= 0.0) {
            return Err(PointsError::BadParameter(format!(
                "points noise must be a finite number ≥ 0, got {}",
                self.noise
            )));
        }
        Ok(())
    }

    /// Whether this changes anything.
    pub fn is_identity(&self) -> bool {
        self.keep.is_none() && self.outliers == 0.0 && self.noise == 0.0
    }

    /// Apply the knobs; deterministic for a given seed and input order. `salt` (e.g. a hash of
    /// the file name) gives every file of a dataset its own draw under one seed.
    pub fn apply(&self, points: &[Point], salt: u64) -> Vec<Point> {
        let mut rng =
            ChaCha8Rng::seed_from_u64(self.seed ^ salt.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut pts: Vec<Point> = points.to_vec();
        if let Some(k) = self.keep
            && k < pts.len()
        {
            // Partial Fisher–Yates, then back to file order.
            let mut idx: Vec<usize> = (0..pts.len()).collect();
            for i in 0..k {
                let j = rng.random_range(i..idx.len());
                idx.swap(i, j);
            }
            let mut chosen = idx[..k].to_vec();
            chosen.sort_unstable();
            pts = chosen.into_iter().map(|i| points[i]).collect();
        }
        let n_out = (self.outliers * pts.len() as f64).round() as usize;
        if n_out > 0 {
            let mut idx: Vec<usize> = (0..pts.len()).collect();
            for i in 0..n_out {
                let j = rng.random_range(i..idx.len());
                idx.swap(i, j);
                let f = rng.random_range(OUTLIER_FACTOR.0..=OUTLIER_FACTOR.1);
                pts[idx[i]].depth *= f;
            }
        }
        if self.noise > 0.0 {
            for p in &mut pts {
                p.depth *= (self.noise * standard_normal(&mut rng)).exp();
            }
        }
        pts
    }
}

/// Box–Muller: one standard normal draw from two uniforms.
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1], so ln is finite
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A stable 64-bit salt from a name (FNV-1a), for [`Perturb::apply`].
pub fn salt_of(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_parses_and_rejects() {
        assert_eq!(
            "320x240".parse::<Frame>().unwrap(),
            Frame {
                width: 320,
                height: 240
            }
        );
        assert!("320".parse::<Frame>().is_err());
        assert!("0x240".parse::<Frame>().is_err());
        // Exactly the OpenAPI pattern: no spaces, signs, leading zeros or more than 4 digits.
        for bad in [
            " 320x240",
            "+320x240",
            "0320x240",
            "10000x240",
            "320x",
            "320x240 ",
        ] {
            assert!(bad.parse::<Frame>().is_err(), "{bad:?}");
        }
        assert_eq!("9999×1".parse::<Frame>().unwrap().width, 9999);
        assert!("axb".parse::<Frame>().is_err());
    }

    #[test]
    fn perturb_is_deterministic_and_counts() {
        let pts: Vec<Point> = (0..100)
            .map(|i| Point {
                row: i as f64,
                column: 1.0,
                depth: 2.0,
            })
            .collect();
        let p = Perturb {
            keep: Some(50),
            outliers: 0.2,
            noise: 0.0,
            seed: 7,
        };
        let a = p.apply(&pts, 1);
        assert_eq!(a, p.apply(&pts, 1));
        assert_ne!(a, p.apply(&pts, 2));
        assert_eq!(a.len(), 50);
        assert_eq!(a.iter().filter(|q| q.depth != 2.0).count(), 10);
        assert!(a.windows(2).all(|w| w[0].row < w[1].row));
    }
}
