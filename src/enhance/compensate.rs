//! Step 1 (SPEC §1): compensate the red (and optionally the blue) channel from the green one,
//! `C' = C + (mean_G − mean_C)(1 − C)·G`, clamped to [0, 1].
//!
//! The step-1 value of a red sample depends only on the pixel's (R, G) pair, and a blue one
//! only on (B, G). So the joint histograms of those pairs (2 × 65 536 counts) describe the
//! float step-1 image *exactly*: its means and its exact order statistics (step 2) come from
//! them, and the whole step is a table lookup, whatever the frame size.

use image::RgbImage;

/// Number of (channel, green) pairs: index `(c << 8) | g`.
pub const PAIRS: usize = 256 * 256;

/// Joint histograms of the (R, G) and (B, G) pairs of an image.
///
/// Counts are `u32` (half the cache footprint and allocation of `u64`), so one histogram
/// covers at most [`MAX_PIXELS`] pixels; [`super::enhance`] refuses larger frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PairHistograms {
    /// `rg[(r << 8) | g]`: number of pixels with red `r` and green `g`.
    pub rg: Vec<u32>,
    /// `bg[(b << 8) | g]`: number of pixels with blue `b` and green `g`.
    pub bg: Vec<u32>,
    /// Number of pixels counted.
    pub pixels: u64,
}

/// Most pixels a frame may have for the pipeline's `u32` counters.
pub const MAX_PIXELS: u64 = u32::MAX as u64;

/// Most pixels one band of the V histogram counts in `u32` before widening.
pub(crate) const MAX_BAND_PIXELS: usize = 1 << 30;

impl PairHistograms {
    pub fn empty() -> Self {
        PairHistograms {
            rg: vec![0; PAIRS],
            bg: vec![0; PAIRS],
            pixels: 0,
        }
    }

    /// Count interleaved RGB samples (`px.len()` a multiple of 3, at most [`MAX_PIXELS`]
    /// pixels).
    pub fn from_pixels(px: &[u8]) -> Self {
        assert!(
            (px.len() / 3) as u64 <= MAX_PIXELS,
            "too many pixels for u32 counts"
        );
        let mut out = PairHistograms::empty();
        for p in px.chunks_exact(3) {
            let g = p[1] as usize;
            out.rg[((p[0] as usize) << 8) | g] += 1;
            out.bg[((p[2] as usize) << 8) | g] += 1;
        }
        out.pixels = (px.len() / 3) as u64;
        out
    }

    /// Add another band's counts.
    pub fn merge(&mut self, other: &PairHistograms) {
        for (a, b) in self.rg.iter_mut().zip(&other.rg) {
            *a += b;
        }
        for (a, b) in self.bg.iter_mut().zip(&other.bg) {
            *a += b;
        }
        self.pixels += other.pixels;
    }

    /// Marginal histogram of one channel (0 = R, 1 = G, 2 = B).
    pub fn marginal(&self, channel: usize) -> [u64; 256] {
        let mut h = [0u64; 256];
        match channel {
            0 | 2 => {
                let src = if channel == 0 { &self.rg } else { &self.bg };
                for (c, row) in src.chunks_exact(256).enumerate() {
                    h[c] = row.iter().map(|&n| u64::from(n)).sum();
                }
            }
            _ => {
                for row in self.rg.chunks_exact(256) {
                    for (g, n) in row.iter().enumerate() {
                        h[g] += u64::from(*n);
                    }
                }
            }
        }
        h
    }

    /// `mean_c` of SPEC §1: each channel's mean over the image, scaled to [0, 1].
    /// Exact integer sums, one division in f64.
    pub fn means(&self) -> [f64; 3] {
        let mut m = [0.0; 3];
        if self.pixels == 0 {
            return m;
        }
        for (c, slot) in m.iter_mut().enumerate() {
            let sum: u64 = self
                .marginal(c)
                .iter()
                .enumerate()
                .map(|(v, n)| v as u64 * n)
                .sum();
            *slot = sum as f64 / (255.0 * self.pixels as f64);
        }
        m
    }
}

/// The compensation formula on [0, 1] values: `c + gain·(1 − c)·g`, clamped to [0, 1],
/// where `gain = mean_G − mean_c`.
#[inline]
pub fn compensate_value(c: f32, g: f32, gain: f32) -> f32 {
    (c + gain * (1.0 - c) * g).clamp(0.0, 1.0)
}

/// An 8-bit sample scaled to [0, 1].
#[inline]
pub fn unit(v: u8) -> f32 {
    f32::from(v) / 255.0
}

/// The gains of one image: `mean_G − mean_R` and `mean_G − mean_B` (0 when blue compensation
/// is off, which leaves blue exactly unchanged).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compensation {
    pub gain_r: f32,
    pub gain_b: f32,
}

impl Compensation {
    pub fn from_means(means: [f64; 3], compensate_blue: bool) -> Self {
        let gain_b = if compensate_blue {
            (means[1] - means[2]) as f32
        } else {
            0.0
        };
        Compensation {
            gain_r: (means[1] - means[0]) as f32,
            gain_b,
        }
    }
}

/// The step-1 image scaled to 0..255 (what step 2 works on), as tables:
/// `red255[(r << 8) | g]`, `green255[g]`, `blue255[(b << 8) | g]`.
#[derive(Debug, Clone)]
pub struct Step1Tables {
    pub red255: Vec<f32>,
    pub green255: [f32; 256],
    pub blue255: Vec<f32>,
}

impl Step1Tables {
    pub fn new(comp: Compensation) -> Self {
        let units: [f32; 256] = std::array::from_fn(|v| unit(v as u8));
        let table = |gain: f32| {
            let mut t = vec![0.0f32; PAIRS];
            for (row, &c) in t.chunks_exact_mut(256).zip(&units) {
                for (slot, &g) in row.iter_mut().zip(&units) {
                    *slot = compensate_value(c, g, gain) * 255.0;
                }
            }
            t
        };
        Step1Tables {
            red255: table(comp.gain_r),
            green255: units.map(|g| g * 255.0),
            blue255: table(comp.gain_b),
        }
    }
}

/// The step-1 image of `img` in [0, 1], interleaved RGB (what `compensate` rounds to 8 bits).
pub fn compensate_f32(img: &RgbImage, compensate_blue: bool) -> Vec<f32> {
    let hist = PairHistograms::from_pixels(img.as_raw());
    let comp = Compensation::from_means(hist.means(), compensate_blue);
    let mut out = Vec::with_capacity(img.as_raw().len());
    for p in img.as_raw().chunks_exact(3) {
        let g = unit(p[1]);
        out.push(compensate_value(unit(p[0]), g, comp.gain_r));
        out.push(g);
        out.push(compensate_value(unit(p[2]), g, comp.gain_b));
    }
    out
}
