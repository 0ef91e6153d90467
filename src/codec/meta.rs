//! The self-description aquadepth writes into its depth files (SPEC §2, Encodings) and reads
//! back: PNG `tEXt` chunks and OpenEXR header attributes with the same keys and values.
//!
//! Keys (all values ASCII text):
//! - `Software` (PNG; EXR's standard `software` attribute): `aquadepth <version>`;
//! - `aquadepth:version`, `aquadepth:format` (`png16`, `exr`, `colormap`);
//! - `aquadepth:convention` (`metric` | `inverse-relative`) and `aquadepth:unit` (`m` for
//!   metric maps, `relative` for inverse-relative ones);
//! - `aquadepth:model`, and when known `aquadepth:enhance`, `aquadepth:refine`;
//! - png16 only, exactly one of `aquadepth:png16-max` (the depth value that 65535 stands for:
//!   `d = v / 65535 · max`, relative maps) or `aquadepth:png16-per-count` (depth units per
//!   count: `d = v · step`, metres per count for metric maps);
//! - colormap only: `aquadepth:colormap` (`inferno`), `aquadepth:colormap-min` and
//!   `aquadepth:colormap-max` (the values at the dark and the bright end, in `aquadepth:unit`).
//!
//! Numbers are written in Rust's shortest round-trip form, so they parse back bit-exactly.

use multiversion::multiversion;

use super::CodecError;
use crate::depth::Convention;

/// Prefix of every aquadepth key.
pub const KEY_PREFIX: &str = "aquadepth:";
const CONVENTION: &str = "aquadepth:convention";
const PNG16_MAX: &str = "aquadepth:png16-max";
const PNG16_PER_COUNT: &str = "aquadepth:png16-per-count";

/// The png16 step of a metric map: millimetres (0.001 m per count), so 65535 is 65.535 m.
pub const METRIC_PNG16_METRES_PER_COUNT: f64 = 0.001;

/// How png16 counts map to depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Png16Scale {
    /// `u16 = round(clamp(d / max, 0, 1)·65535)`: `max` is the value 65535 stands for (relative
    /// maps; `X-Depth-Scale`).
    FullScale(f32),
    /// `u16 = round(clamp(d / step, 0, 65535))`: depth units per count (metric maps: metres).
    PerCount(f64),
}

/// `v.round_ties_even()` for `0 ≤ v < 2⁵²` (NaN stays NaN): adding and removing 2⁵² leaves
/// no fraction bits, so the addition itself rounds, to nearest with ties to even (IEEE's
/// default mode). Bit-identical to `round_ties_even`, which on the baseline x86-64 target
/// (no SSE4.1 `roundsd`) is a libm call per sample; this is two additions.
#[inline(always)]
pub(crate) fn round_ties_even_small(v: f64) -> f64 {
    (v + SHIFT_2_52) - SHIFT_2_52
}

/// 2⁵²: adding it to `0 ≤ v < 2⁵²` leaves no fraction bits.
const SHIFT_2_52: f64 = 4_503_599_627_370_496.0;

/// `round_ties_even(v)` as an integer, for `0 ≤ v ≤ 65535`: the low mantissa bits of
/// `v + 2⁵²` (see [`round_ties_even_small`]). A float-to-int `as` cast saturates, and LLVM
/// does a saturating cast one lane at a time; this keeps the loops below vectorised.
#[inline(always)]
pub(crate) fn rounded_u16(v: f64) -> u16 {
    (v + SHIFT_2_52).to_bits() as u16
}

/// All ones for a finite sample, zero otherwise (a select, not a branch).
#[inline(always)]
pub(crate) fn finite_mask(d: f32) -> u16 {
    if d.is_finite() { u16::MAX } else { 0 }
}

/// [`Png16Scale::levels_be`]'s loop, in plain arithmetic on every lane: the same division,
/// clamp and rounding as [`Png16Scale::level`], so the result is identical (tested). Compiled
/// for AVX2 besides the baseline and chosen at run time (`multiversion`).
#[multiversion(targets("x86_64+avx2"))]
fn levels_be_impl(scale: Png16Scale, data: &[f32], out: &mut [u8]) {
    match scale {
        Png16Scale::FullScale(max) => {
            let max = f64::from(max);
            for (o, &d) in out.chunks_exact_mut(2).zip(data) {
                let v = (f64::from(d) / max).clamp(0.0, 1.0) * 65535.0;
                o.copy_from_slice(&(rounded_u16(v) & finite_mask(d)).to_be_bytes());
            }
        }
        Png16Scale::PerCount(step) => {
            for (o, &d) in out.chunks_exact_mut(2).zip(data) {
                let v = (f64::from(d) / step).clamp(0.0, 65535.0);
                o.copy_from_slice(&(rounded_u16(v) & finite_mask(d)).to_be_bytes());
            }
        }
    }
}

impl Png16Scale {
    /// Depth units per count, the factor a reader multiplies the counts by.
    pub fn depth_per_count(self) -> f64 {
        match self {
            Png16Scale::FullScale(max) => f64::from(max) / 65535.0,
            Png16Scale::PerCount(step) => step,
        }
    }

    /// The png16 level of `d`; non-finite → 0 (the "no data" level). Ties round to even, as
    /// numpy's `round` does.
    #[inline]
    pub fn level(self, d: f32) -> u16 {
        let v = match self {
            Png16Scale::FullScale(max) => (f64::from(d) / f64::from(max)).clamp(0.0, 1.0) * 65535.0,
            Png16Scale::PerCount(step) => (f64::from(d) / step).clamp(0.0, 65535.0),
        };
        if d.is_finite() {
            round_ties_even_small(v) as u16
        } else {
            0
        }
    }

    /// [`level`](Self::level) of every sample, as big-endian bytes (PNG's order) into `out`
    /// (two bytes a sample).
    pub fn levels_be(self, data: &[f32], out: &mut [u8]) {
        assert_eq!(out.len(), 2 * data.len(), "two bytes a sample");
        levels_be_impl(self, data, out);
    }

    fn is_valid(self) -> bool {
        let v = self.depth_per_count();
        v.is_finite() && v > 0.0
    }
}

/// What an encoded depth map says about itself (see the module doc for the keys).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMeta {
    pub convention: Convention,
    /// The model that produced the map.
    pub model: String,
    /// The enhancement applied before the model, when known.
    pub enhance: Option<String>,
    /// The refinement applied, when known.
    pub refine: Option<String>,
    /// The png16 quantisation (ignored by the other formats).
    pub png16: Png16Scale,
    /// The map's smallest and largest finite value, when the caller already has them (the
    /// pipeline does, for the response); the colour map's scale, computed from the map when
    /// `None`.
    pub finite_range: Option<(f32, f32)>,
}

impl DepthMeta {
    /// A description with the conventional png16 scale: full scale 1.0 for inverse-relative
    /// maps (the UDepth/prior range), millimetres for metric ones.
    pub fn new(convention: Convention, model: impl Into<String>) -> Self {
        let png16 = match convention {
            Convention::InverseRelative => Png16Scale::FullScale(1.0),
            Convention::Metric => Png16Scale::PerCount(METRIC_PNG16_METRES_PER_COUNT),
        };
        DepthMeta {
            convention,
            model: model.into(),
            enhance: None,
            refine: None,
            png16,
            finite_range: None,
        }
    }

    /// An inverse-relative map whose png16 full scale (the value 65535 stands for) is `max`.
    pub fn inverse_relative(model: impl Into<String>, max: f32) -> Self {
        DepthMeta {
            png16: Png16Scale::FullScale(max),
            ..DepthMeta::new(Convention::InverseRelative, model)
        }
    }

    /// A metric map (metres; png16 in millimetres).
    pub fn metric(model: impl Into<String>) -> Self {
        DepthMeta::new(Convention::Metric, model)
    }

    /// Reject a png16 scale that cannot quantise anything.
    pub(crate) fn check_png16(&self) -> Result<(), CodecError> {
        if self.png16.is_valid() {
            Ok(())
        } else {
            Err(CodecError::BadParameter(format!(
                "png16 scale must be a positive finite number, got {:?}",
                self.png16
            )))
        }
    }

    /// The key/value pairs of a file of `format` (`png16`, `exr`, `colormap`); `colour_range`
    /// is the colormap's (min, max).
    pub(crate) fn entries(
        &self,
        format: &str,
        colour_range: Option<(f32, f32)>,
    ) -> Vec<(String, String)> {
        let mut e: Vec<(String, String)> = vec![
            ("aquadepth:version".into(), env!("CARGO_PKG_VERSION").into()),
            ("aquadepth:format".into(), format.into()),
            (CONVENTION.into(), self.convention.name().into()),
            (
                "aquadepth:unit".into(),
                match self.convention {
                    Convention::Metric => "m",
                    Convention::InverseRelative => "relative",
                }
                .into(),
            ),
            ("aquadepth:model".into(), ascii(&self.model)),
        ];
        if let Some(m) = &self.enhance {
            e.push(("aquadepth:enhance".into(), ascii(m)));
        }
        if let Some(r) = &self.refine {
            e.push(("aquadepth:refine".into(), ascii(r)));
        }
        if format == "png16" {
            e.push(match self.png16 {
                Png16Scale::FullScale(max) => (PNG16_MAX.into(), max.to_string()),
                Png16Scale::PerCount(step) => (PNG16_PER_COUNT.into(), step.to_string()),
            });
        }
        if let Some((lo, hi)) = colour_range {
            e.push(("aquadepth:colormap".into(), "inferno".into()));
            e.push(("aquadepth:colormap-min".into(), lo.to_string()));
            e.push(("aquadepth:colormap-max".into(), hi.to_string()));
        }
        e
    }
}

/// `Software` value of every file aquadepth writes.
pub(crate) fn software() -> String {
    format!("aquadepth {}", env!("CARGO_PKG_VERSION"))
}

/// tEXt is Latin-1 and EXR text is bytes: keep what we write plain ASCII.
fn ascii(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_graphic() || c == ' ' {
                c
            } else {
                '?'
            }
        })
        .collect()
}

/// The aquadepth description found in a file (PNG text chunks or EXR attributes).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StoredMeta {
    /// Every `aquadepth:*` entry, in file order.
    pub entries: Vec<(String, String)>,
}

impl StoredMeta {
    /// Collect the `aquadepth:*` entries of `pairs`; `None` when there are none (not an
    /// aquadepth file).
    pub(crate) fn from_pairs(pairs: impl IntoIterator<Item = (String, String)>) -> Option<Self> {
        let entries: Vec<(String, String)> = pairs
            .into_iter()
            .filter(|(k, _)| k.starts_with(KEY_PREFIX))
            .collect();
        (!entries.is_empty()).then_some(StoredMeta { entries })
    }

    /// The value of `key` (first occurrence).
    pub fn get(&self, key: &str) -> Option<&str> {
        self.entries
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// The stated convention.
    pub fn convention(&self) -> Result<Option<Convention>, CodecError> {
        match self.get(CONVENTION) {
            None => Ok(None),
            Some("metric") => Ok(Some(Convention::Metric)),
            Some("inverse-relative") => Ok(Some(Convention::InverseRelative)),
            Some(other) => Err(CodecError::Unsupported(format!(
                "the file's {CONVENTION} is {other:?}: expected metric or inverse-relative"
            ))),
        }
    }

    /// The stated png16 scale, if any.
    pub fn png16(&self) -> Result<Option<Png16Scale>, CodecError> {
        let num = |key: &str, v: &str| -> Result<f64, CodecError> {
            match v.trim().parse::<f64>() {
                Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
                _ => Err(CodecError::Unsupported(format!(
                    "the file's {key} is {v:?}: expected a positive number"
                ))),
            }
        };
        match (self.get(PNG16_MAX), self.get(PNG16_PER_COUNT)) {
            (None, None) => Ok(None),
            (Some(m), None) => Ok(Some(Png16Scale::FullScale(num(PNG16_MAX, m)? as f32))),
            (None, Some(s)) => Ok(Some(Png16Scale::PerCount(num(PNG16_PER_COUNT, s)?))),
            (Some(_), Some(_)) => Err(CodecError::Unsupported(format!(
                "the file states both {PNG16_MAX} and {PNG16_PER_COUNT}; expected one"
            ))),
        }
    }
}
