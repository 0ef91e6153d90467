//! The enhancement pipeline of the source paper (SPEC §1): plain functions over 8-bit RGB
//! buffers, one file per step.
//!
//! `none` → `compensate` → `whitebalance` → (`ghe` | `unsharp`) → `fusion`; each method name
//! stops the pipeline at its step.

use image::RgbImage;
use std::fmt;
use std::str::FromStr;

/// Where the pipeline stops (SPEC §1 table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    None,
    Compensate,
    Whitebalance,
    Ghe,
    Unsharp,
    Fusion,
}

impl Method {
    pub const ALL: [Method; 6] = [
        Method::None,
        Method::Compensate,
        Method::Whitebalance,
        Method::Ghe,
        Method::Unsharp,
        Method::Fusion,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Method::None => "none",
            Method::Compensate => "compensate",
            Method::Whitebalance => "whitebalance",
            Method::Ghe => "ghe",
            Method::Unsharp => "unsharp",
            Method::Fusion => "fusion",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = EnhanceError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| EnhanceError::UnknownMethod(s.to_string()))
    }
}

/// Parameters of the pipeline (SPEC §1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnhanceParams {
    pub method: Method,
    /// Gaussian σ of the unsharp step (default 2.0); must be finite and ≥ 0.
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
    #[error(
        "unknown enhancement method '{0}' (expected one of none, compensate, whitebalance, ghe, unsharp, fusion)"
    )]
    UnknownMethod(String),
    #[error("sigma must be a finite number ≥ 0, got {0}")]
    InvalidSigma(f32),
    #[error("alpha must lie in (0, 0.5), got {0}")]
    InvalidAlpha(f32),
}

impl EnhanceError {
    pub fn kind(&self) -> crate::ErrorKind {
        crate::ErrorKind::BadParameter
    }
}

impl From<EnhanceError> for crate::error::Error {
    fn from(e: EnhanceError) -> Self {
        crate::error::Error::new(e.kind(), e.to_string())
    }
}

impl EnhanceParams {
    pub fn validate(&self) -> Result<(), EnhanceError> {
        if !self.sigma.is_finite() || self.sigma < 0.0 {
            return Err(EnhanceError::InvalidSigma(self.sigma));
        }
        if !(self.alpha > 0.0 && self.alpha < 0.5) {
            return Err(EnhanceError::InvalidAlpha(self.alpha));
        }
        Ok(())
    }
}

/// Run the pipeline up to `params.method` on one thread.
pub fn enhance(img: &RgbImage, params: &EnhanceParams) -> Result<RgbImage, EnhanceError> {
    params.validate()?;
    let _ = img;
    todo!("enhancement pipeline")
}
