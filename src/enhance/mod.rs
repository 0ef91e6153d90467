//! The enhancement pipeline of the source paper (SPEC §1): plain functions over 8-bit RGB
//! buffers, one file per step.
//!
//! `none` → `compensate` → `whitebalance` → (`ghe` | `unsharp`) → `fusion`; each method name
//! stops the pipeline at its step. `ancuti` branches off after `whitebalance` into the full
//! multi-scale fusion of Ancuti et al. 2018 ([`ancuti`]), beyond the paper's table.
//!
//! A run makes three passes over the frame: (A) joint (channel, green) histograms, from which
//! steps 1 and 2 become exact lookup tables; (B) those tables applied, giving the 8-bit step-2
//! image and its V histogram; (C) per output row, the separable Gaussian of step 3b, the
//! equalisation table of step 3a and the fusion of step 4. [`enhance_with_pool`] splits every
//! pass by rows over a rayon pool; histograms are integer counts and every output row is
//! computed by the same code, so its result is bit-identical to [`enhance`].
//!
//! Decisions where SPEC §1 is silent:
//! - Rounding to 8 bits is half up everywhere (`floor(x + 0.5)`; the equalisation LUT and the
//!   `V'/V` scaling use exact integer arithmetic). numpy's `round` is half-to-even; the two
//!   differ by one level on exact halves only.
//! - Step 2: after `q1` is clamped to 0.5, `q2 = 1 − q1`, so the levels never cross. A channel
//!   whose mean is 0 gets ratio +∞ (so `q1 = 0.5`); an all-black frame gets ratio 1. When
//!   `s2 ≤ s1` (the channel is constant between its levels) there is nothing to stretch and
//!   the step-1 value is only rounded, so a constant or gray frame is not blown to 0 or 255.
//! - Step 3a: bins below the first non-empty one hold no pixel and map to 0.
//! - σ is limited to [0, [`MAX_SIGMA`]] (radius ≤ 256 px) so one request cannot buy unbounded
//!   CPU time; a frame with no pixels is returned unchanged.

use image::RgbImage;
use rayon::prelude::*;

pub mod ancuti;
pub mod compensate;
pub mod fusion;
pub mod ghe;
pub mod seathru;
pub mod synthetic;
pub mod unsharp;
pub mod whitebalance;

use compensate::{Compensation, MAX_BAND_PIXELS, PairHistograms, Step1Tables};
use whitebalance::{PairLuts, WhiteBalance};

/// Largest accepted σ: radius 256 px, already ~30× the default's cost. A blur wider than that
/// only averages a frame towards its mean, and an unbounded σ would let one request buy
/// unbounded CPU time.
pub const MAX_SIGMA: f32 = 64.0;

/// Where the pipeline stops (SPEC §1 table).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    utoipa::ToSchema,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::Display,
    strum::VariantNames,
    strum::VariantArray,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase", parse_err_ty = EnhanceError, parse_err_fn = unknown_method)]
pub enum Method {
    None,
    Compensate,
    Whitebalance,
    Ghe,
    Unsharp,
    Fusion,
    /// Ancuti et al. 2018's colour balance with constants that hold on voted-reference data
    /// it was not tuned on: red-only compensation, then the white balance with saturation
    /// [`ancuti::BALANCE_ALPHA`] (docs/enhancement.md, "Choosing `ancuti`").
    Ancuti,
    /// The full multi-scale fusion of Ancuti et al. 2018 on the white-balanced image
    /// ([`ancuti::fuse`]): more local contrast, lower PSNR against voted references.
    Ancuti2018,
    /// Depth-aware restoration (SPEC §8, [`seathru`]): needs a range source, so it is not a
    /// step of [`enhance`]; the pipeline runs it with the request's range.
    Seathru,
}

impl Method {
    /// Every method, in pipeline order.
    pub const ALL: &'static [Method] = <Method as strum::VariantArray>::VARIANTS;

    /// The methods [`enhance`] runs on an image alone: all but `seathru`, which needs range.
    pub const GLOBAL: &'static [Method] = &[
        Method::None,
        Method::Compensate,
        Method::Whitebalance,
        Method::Ghe,
        Method::Unsharp,
        Method::Fusion,
        Method::Ancuti,
        Method::Ancuti2018,
    ];

    /// Whether the method needs the frame's range (`seathru`).
    pub fn needs_range(self) -> bool {
        self == Method::Seathru
    }

    pub fn name(self) -> &'static str {
        self.into()
    }
}

fn unknown_method(s: &str) -> EnhanceError {
    EnhanceError::UnknownMethod {
        name: s.to_owned(),
        expected: crate::names::comma_list::<Method>(),
    }
}

/// Parameters of the pipeline (SPEC §1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnhanceParams {
    pub method: Method,
    /// Gaussian σ of the unsharp step, and of `ancuti`'s sharpened input (default 2.0); must be
    /// finite and ≥ 0.
    pub sigma: f32,
    /// Saturation fraction of the white balance (default 0.005); must lie in (0, 0.5).
    pub alpha: f32,
    /// Compensate the blue channel as well as the red one (default true).
    pub compensate_blue: bool,
}

impl Default for EnhanceParams {
    fn default() -> Self {
        EnhanceParams {
            method: Method::Fusion,
            sigma: 2.0,
            alpha: 0.005,
            compensate_blue: true,
        }
    }
}

/// Invalid enhancement parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnhanceError {
    #[error("unknown enhancement method '{name}' (expected one of {expected})")]
    UnknownMethod { name: String, expected: String },
    #[error("sigma must be a finite number in [0, 64], got {0}")]
    InvalidSigma(f32),
    #[error("alpha must lie in (0, 0.5), got {0}")]
    InvalidAlpha(f32),
    #[error("image too large to enhance: {0} pixels (at most 4294967295)")]
    TooLarge(u64),
    #[error("{}", NEEDS_RANGE)]
    NeedsRange,
}

/// What a `seathru` request without range is told.
pub const NEEDS_RANGE: &str = "method seathru needs a range source: a 'depth' part (a metric depth map), \
     a 'points' part (range points), or range_min and range_max (metres, for the model's relative map)";

impl EnhanceError {
    pub fn kind(&self) -> crate::ErrorKind {
        match self {
            EnhanceError::TooLarge(_) | EnhanceError::NeedsRange => crate::ErrorKind::Unprocessable,
            _ => crate::ErrorKind::BadParameter,
        }
    }
}

impl From<EnhanceError> for crate::error::Error {
    fn from(e: EnhanceError) -> Self {
        crate::error::Error::new(e.kind(), e.to_string())
    }
}

impl EnhanceParams {
    pub fn validate(&self) -> Result<(), EnhanceError> {
        if !(self.sigma.is_finite() && (0.0..=MAX_SIGMA).contains(&self.sigma)) {
            return Err(EnhanceError::InvalidSigma(self.sigma));
        }
        if !(self.alpha > 0.0 && self.alpha < 0.5) {
            return Err(EnhanceError::InvalidAlpha(self.alpha));
        }
        Ok(())
    }
}

/// Run the pipeline up to `params.method` on the calling thread.
///
/// An image with no pixels is returned as it is (there is nothing to enhance).
pub fn enhance(img: &RgbImage, params: &EnhanceParams) -> Result<RgbImage, EnhanceError> {
    run(img, params, Exec::Seq)
}

/// Run the pipeline with its passes split by rows over `pool`; the result is identical to
/// [`enhance`]'s. Worth it for large frames; the CPU pool of a server would rather run
/// several small frames side by side with [`enhance`].
pub fn enhance_with_pool(
    img: &RgbImage,
    params: &EnhanceParams,
    pool: &rayon::ThreadPool,
) -> Result<RgbImage, EnhanceError> {
    run(img, params, Exec::Pool(pool))
}

/// Sequential or pooled execution of row bands.
#[derive(Clone, Copy)]
enum Exec<'a> {
    Seq,
    Pool(&'a rayon::ThreadPool),
}

impl Exec<'_> {
    /// Rows per band when the work is split into about `per_thread` bands per thread.
    fn rows_per_band(self, width: usize, height: usize, per_thread: usize) -> usize {
        let max_rows = (MAX_BAND_PIXELS / width.max(1)).max(1);
        let rows = match self {
            Exec::Seq => height,
            Exec::Pool(p) => height.div_ceil(p.current_num_threads() * per_thread),
        };
        rows.clamp(1, max_rows)
    }

    fn map_bands<T, F>(self, data: &[u8], band_len: usize, f: F) -> Vec<T>
    where
        T: Send,
        F: Fn(usize, &[u8]) -> T + Sync + Send,
    {
        match self {
            Exec::Seq => data
                .chunks(band_len)
                .enumerate()
                .map(|(i, c)| f(i, c))
                .collect(),
            Exec::Pool(p) => p.install(|| {
                data.par_chunks(band_len)
                    .enumerate()
                    .map(|(i, c)| f(i, c))
                    .collect()
            }),
        }
    }

    fn map_bands_mut<T, F>(self, data: &mut [u8], band_len: usize, f: F) -> Vec<T>
    where
        T: Send,
        F: Fn(usize, &mut [u8]) -> T + Sync + Send,
    {
        match self {
            Exec::Seq => data
                .chunks_mut(band_len)
                .enumerate()
                .map(|(i, c)| f(i, c))
                .collect(),
            Exec::Pool(p) => p.install(|| {
                data.par_chunks_mut(band_len)
                    .enumerate()
                    .map(|(i, c)| f(i, c))
                    .collect()
            }),
        }
    }
}

fn run(img: &RgbImage, params: &EnhanceParams, exec: Exec<'_>) -> Result<RgbImage, EnhanceError> {
    params.validate()?;
    if params.method == Method::Seathru {
        return Err(EnhanceError::NeedsRange);
    }
    let (w, h) = (img.width() as usize, img.height() as usize);
    if params.method == Method::None || w == 0 || h == 0 {
        return Ok(img.clone());
    }
    let pixels = w as u64 * h as u64;
    if pixels > compensate::MAX_PIXELS {
        return Err(EnhanceError::TooLarge(pixels));
    }
    if params.method == Method::Ancuti {
        // The colour balance alone: compensation and saturation are the method's own constants.
        return run(
            img,
            &EnhanceParams {
                method: Method::Whitebalance,
                compensate_blue: ancuti::BALANCE_COMPENSATE_BLUE,
                alpha: ancuti::BALANCE_ALPHA,
                ..*params
            },
            exec,
        );
    }
    if params.method == Method::Ancuti2018 {
        let wb = run(
            img,
            &EnhanceParams {
                method: Method::Whitebalance,
                ..*params
            },
            exec,
        )?;
        return Ok(ancuti::fuse(&wb, params.sigma));
    }
    let src = img.as_raw().as_slice();
    let row_len = 3 * w;

    // Pass A: one histogram pair per thread (each is 1.5 MiB of counters).
    let band = exec.rows_per_band(w, h, 1) * row_len;
    let mut bands = exec
        .map_bands(src, band, |_, px| PairHistograms::from_pixels(px))
        .into_iter();
    let mut hist = bands.next().expect("at least one row");
    for b in bands {
        hist.merge(&b);
    }
    let step1 = Step1Tables::new(Compensation::from_means(
        hist.means(),
        params.compensate_blue,
    ));

    // Pass B: steps 1 (+2) as tables, counting V of the result on the way.
    let luts = if params.method == Method::Compensate {
        PairLuts::compensate(&step1)
    } else {
        PairLuts::whitebalance(&step1, &WhiteBalance::new(&hist, &step1, params.alpha))
    };
    let mut step2 = vec![0u8; src.len()];
    let band = exec.rows_per_band(w, h, 4) * row_len;
    let vhists = exec.map_bands_mut(&mut step2, band, |i, out| {
        luts.apply(&src[i * band..i * band + out.len()], out)
    });
    if matches!(params.method, Method::Compensate | Method::Whitebalance) {
        return Ok(RgbImage::from_raw(img.width(), img.height(), step2).expect("same size"));
    }
    let mut vhist = [0u64; 256];
    for v in &vhists {
        for (a, b) in vhist.iter_mut().zip(v) {
            *a += b;
        }
    }

    // Pass C: steps 3a/3b/4 row by row.
    let table = ghe::padded_scale_table(&ghe::equalisation_lut(&vhist));
    let blur = unsharp::Blur::new(params.sigma);
    let method = params.method;
    let src2 = step2.as_slice();
    let mut out = vec![0u8; src.len()];
    let rows = exec.rows_per_band(w, h, 4);
    exec.map_bands_mut(&mut out, rows * row_len, |i, out| {
        let mut scratch = (method != Method::Ghe).then(|| unsharp::RowScratch::new(w, &blur));
        for (j, row) in out.chunks_exact_mut(row_len).enumerate() {
            let y = i * rows + j;
            let s = &src2[y * row_len..(y + 1) * row_len];
            match (method, scratch.as_mut()) {
                (Method::Unsharp, Some(sc)) => unsharp::unsharp_row(src2, w, h, y, &blur, sc, row),
                (Method::Fusion, Some(sc)) => {
                    unsharp::unsharp_row(src2, w, h, y, &blur, sc, row);
                    fusion::fuse_ghe_row(s, &table, row);
                }
                _ => ghe::ghe_row(s, &table, row),
            }
        }
    });
    Ok(RgbImage::from_raw(img.width(), img.height(), out).expect("same size"))
}
