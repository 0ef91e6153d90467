//! Codecs, in one place: image bytes → 8-bit RGB under explicit limits, images and depth maps
//! → bytes, and depth/mask readers for evaluation.

use crate::depth::DepthMap;
use image::RgbImage;

/// Limits every decoder runs under. A file that would exceed them is refused before the
/// pixel buffer is allocated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecodeLimits {
    /// Largest width × height accepted.
    pub max_pixels: u64,
    /// Largest allocation a decoder may make, in bytes.
    pub max_alloc_bytes: u64,
}

impl Default for DecodeLimits {
    fn default() -> Self {
        DecodeLimits {
            max_pixels: 7680 * 4320,
            max_alloc_bytes: 1 << 30,
        }
    }
}

/// Why bytes could not be turned into an image or back.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    /// Not an image in a supported format, or corrupt/truncated.
    #[error("{0}")]
    Unsupported(String),
    /// Decodable, but over a limit (pixels or memory).
    #[error("{0}")]
    TooLarge(String),
    /// Decodable, but unusable (e.g. an empty image).
    #[error("{0}")]
    Unusable(String),
    /// Encoding failed (an internal fault).
    #[error("encoding failed: {0}")]
    Encode(String),
}

impl CodecError {
    pub fn kind(&self) -> crate::ErrorKind {
        use crate::ErrorKind::*;
        match self {
            CodecError::Unsupported(_) => UnsupportedMedia,
            CodecError::TooLarge(_) | CodecError::Unusable(_) => Unprocessable,
            CodecError::Encode(_) => Internal,
        }
    }
}

impl From<CodecError> for crate::error::Error {
    fn from(e: CodecError) -> Self {
        crate::error::Error::new(e.kind(), e.to_string())
    }
}

/// Output image formats of `/enhance`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageFormat {
    Png,
    Jpeg,
}

/// Depth encodings (SPEC §2 table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthFormat {
    Png16,
    Exr,
    Npy,
    Colormap,
}

/// Decode PNG/JPEG/TIFF/WebP bytes into 8-bit RGB under `limits`.
pub fn decode_rgb8(bytes: &[u8], limits: &DecodeLimits) -> Result<RgbImage, CodecError> {
    let _ = (bytes, limits);
    todo!()
}

/// Encode an 8-bit RGB image.
pub fn encode_image(img: &RgbImage, format: ImageFormat) -> Result<Vec<u8>, CodecError> {
    let _ = (img, format);
    todo!()
}

/// Encode a depth map; `range_max` is the png16 scale (`u16 = round(clamp(d / range_max, 0, 1)·65535)`).
pub fn encode_depth(
    map: &DepthMap,
    format: DepthFormat,
    range_max: f32,
) -> Result<Vec<u8>, CodecError> {
    let _ = (map, format, range_max);
    todo!()
}

/// Read a depth map or ground truth (16-bit PNG × `gt_scale`, 8-bit PNG / 255, float32 TIFF,
/// OpenEXR, `.npy`), sniffing the format from the bytes.
pub fn decode_depth(
    bytes: &[u8],
    gt_scale: f64,
    limits: &DecodeLimits,
) -> Result<DepthMap, CodecError> {
    let _ = (bytes, gt_scale, limits);
    todo!()
}

/// A validity mask: non-zero pixels of an 8-bit image are valid.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    pub valid: Vec<bool>,
}

/// Read an 8-bit mask image.
pub fn decode_mask(bytes: &[u8], limits: &DecodeLimits) -> Result<Mask, CodecError> {
    let _ = (bytes, limits);
    todo!()
}
