//! Codecs, in one place: image bytes → 8-bit RGB under explicit limits, images and depth maps
//! → bytes, and depth/mask readers for evaluation.
//!
//! Decisions (where SPEC is silent):
//! - **Sniffing**: the format always comes from the magic bytes, never from a file name or a
//!   `Content-Type`; anything else is [`CodecError::Unsupported`] (415) with a message naming
//!   what was wrong ("truncated PNG", "not a PNG/JPEG/TIFF/WebP image: the data looks like
//!   text", ...).
//! - **Limits first**: PNG's IHDR and JPEG's frame header are parsed by hand, other headers by
//!   the decoder, and the size is checked against [`DecodeLimits`] before any pixel buffer is
//!   allocated ([`CodecError::TooLarge`], 422). `image::Limits` (width, height, allocation)
//!   are passed to the decoder as well. Decoding runs inside `catch_unwind`.
//! - **LZW TIFF fast path**: 8-bit grey/RGB LZW strips (FLSea's frames) are decoded by
//!   `tiff_lzw`; any other TIFF, and any file that path finds odd, by the `tiff` crate.
//! - **Lossy WebP fast path**: a simple lossy WebP (one VP8 key frame, no alpha, no VP8X
//!   header) is decoded by libwebp (`webp_lossy`, the only C decoder here, for speed; why it
//!   is safe enough is in its module doc); lossless, alpha, animated or extended WebP, and
//!   any file libwebp refuses, by the pure-Rust `image-webp`.
//! - **Truncation**: a JPEG must reach its end-of-image marker (the JPEG decoder would
//!   otherwise fill a cut-off scan with grey and succeed); a PNG that fails and lacks IEND is
//!   reported as truncated.
//! - **8-bit RGB**: gray is expanded, alpha is dropped (not composited), 16-bit samples are
//!   rounded: `round(v·255/65535)`; float TIFF samples are clamped to [0, 1]. The EXIF/TIFF
//!   orientation tag is applied, because outputs carry no metadata.
//! - **Image encoding**: PNG with the Paeth filter on every row and the image data compressed
//!   by `deflate` (literals and zero runs, a Huffman code per row band, bands in parallel),
//!   JPEG at quality 90 ([`JPEG_QUALITY`]).
//! - **Self-describing outputs**: every depth encoder takes a [`DepthMeta`] (convention,
//!   model, enhancement, refinement, png16 scale); PNG outputs carry it as `tEXt` chunks, EXR
//!   outputs as header attributes (keys in [`meta`]). [`read_depth`] uses it.
//! - **png16**: [`Png16Scale::FullScale`] (relative maps: `u16 = round(clamp(d / max, 0,
//!   1)·65535)`) or [`Png16Scale::PerCount`] (metric maps: `u16 = round(clamp(d / step, 0,
//!   65535))`, millimetres by default), in f64, ties to even (as numpy rounds); NaN and ±∞ → 0
//!   (the "no data" level).
//! - **exr**: one float32 channel `Z`, raw values, uncompressed ([`EXR_ENCODING`]), written
//!   single-threaded.
//! - **npy**: format 1.0, `<f4`, C order, shape (H, W), header exactly as `numpy.save`
//!   writes it (padded to 64 bytes, with numpy's spare room for growing axis 0).
//! - **colormap**: 8-bit RGB PNG, inferno (`colorous`) over the map's own finite min..max,
//!   min → dark; a constant map and non-finite pixels get the colour for 0.
//! - **Depth readers**: integer samples (8 or 16 bit) are counts × a scale in every
//!   container; float samples are raw. [`read_depth`] takes the scale from the file's
//!   aquadepth metadata or the caller, refuses a contradiction between the two
//!   ([`CodecError::Contradicts`], 422), and refuses to guess when there is neither
//!   ([`CodecError::NeedsParameter`], 422, naming the parameter). A depth PNG must be gray; a
//!   depth TIFF must have one channel.

mod decode;
mod deflate;
mod depth_encode;
mod depth_read;
mod encode;
pub mod meta;
mod npy;
mod sniff;
mod tiff_lzw;
mod webp_lossy;

pub use depth_encode::{EXR_ENCODING, colormap_rgb, png16_level, png16_scale};
pub use encode::JPEG_QUALITY;
pub use meta::{DepthMeta, METRIC_PNG16_METRES_PER_COUNT, Png16Scale, StoredMeta};

/// The png16 step of a relative map written with full scale 1.0: 1/65535 per count. Not a
/// default: integer files without metadata need their scale stated.
pub const DEFAULT_GT_SCALE: f64 = 1.0 / 65535.0;

use std::path::Path;

use crate::depth::{Convention, DepthMap};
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
    /// A caller-supplied parameter is invalid (e.g. a non-positive `gt_scale`, an unknown
    /// format name).
    #[error("{0}")]
    BadParameter(String),
    /// A file could not be read (CLI convenience readers only).
    #[error("{0}")]
    Io(String),
    /// The file cannot be read without a parameter the caller did not give (e.g. the scale
    /// of an integer depth file without metadata); the message names it (422).
    #[error("{0}")]
    NeedsParameter(String),
    /// A stated parameter contradicts the file's own metadata (422).
    #[error("{0}")]
    Contradicts(String),
}

impl CodecError {
    pub fn kind(&self) -> crate::ErrorKind {
        use crate::ErrorKind::*;
        match self {
            CodecError::Unsupported(_) => UnsupportedMedia,
            CodecError::TooLarge(_)
            | CodecError::Unusable(_)
            | CodecError::NeedsParameter(_)
            | CodecError::Contradicts(_) => Unprocessable,
            CodecError::Encode(_) => Internal,
            CodecError::BadParameter(_) | CodecError::Io(_) => BadParameter,
        }
    }
}

impl From<CodecError> for crate::error::Error {
    fn from(e: CodecError) -> Self {
        crate::error::Error::new(e.kind(), e.to_string())
    }
}

/// Output image formats of `/enhance` (names case-insensitive; `jpg` is accepted for `jpeg`).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    utoipa::ToSchema,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::Display,
    strum::VariantNames,
)]
#[serde(rename_all = "lowercase")]
#[strum(
    serialize_all = "lowercase",
    ascii_case_insensitive,
    parse_err_ty = CodecError,
    parse_err_fn = unknown_image_format
)]
pub enum ImageFormat {
    Png,
    #[strum(to_string = "jpeg", serialize = "jpg")]
    Jpeg,
}

fn unknown_image_format(s: &str) -> CodecError {
    CodecError::BadParameter(format!(
        "unknown image format {s:?}: expected one of {}",
        crate::names::comma_list::<ImageFormat>()
    ))
}

impl ImageFormat {
    /// The name used in query strings and flags.
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// The MIME type of the encoded bytes.
    pub fn content_type(self) -> &'static str {
        match self {
            ImageFormat::Png => "image/png",
            ImageFormat::Jpeg => "image/jpeg",
        }
    }

    /// The usual file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            ImageFormat::Png => "png",
            ImageFormat::Jpeg => "jpg",
        }
    }

    /// The format an output path asks for by its extension (`.png`, `.jpg`, `.jpeg`; any case).
    pub fn from_extension(path: impl AsRef<Path>) -> Option<ImageFormat> {
        let ext = path.as_ref().extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "png" => Some(ImageFormat::Png),
            "jpg" | "jpeg" => Some(ImageFormat::Jpeg),
            _ => None,
        }
    }

    /// The format a MIME type names (`image/png`, `image/jpeg`; parameters ignored).
    pub fn from_content_type(mime: &str) -> Option<ImageFormat> {
        let essence = mime
            .split(';')
            .next()
            .unwrap_or("")
            .trim()
            .to_ascii_lowercase();
        match essence.as_str() {
            "image/png" => Some(ImageFormat::Png),
            "image/jpeg" | "image/jpg" => Some(ImageFormat::Jpeg),
            _ => None,
        }
    }
}

/// Depth encodings (SPEC §2 table; names case-insensitive).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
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
#[strum(
    serialize_all = "lowercase",
    ascii_case_insensitive,
    parse_err_ty = CodecError,
    parse_err_fn = unknown_depth_format
)]
pub enum DepthFormat {
    Png16,
    Exr,
    Npy,
    Colormap,
}

fn unknown_depth_format(s: &str) -> CodecError {
    CodecError::BadParameter(format!(
        "unknown depth format {s:?}: expected one of {}",
        crate::names::comma_list::<DepthFormat>()
    ))
}

impl DepthFormat {
    /// Every format, in the order error messages list them.
    pub const ALL: &'static [DepthFormat] = <DepthFormat as strum::VariantArray>::VARIANTS;

    /// The name used in query strings and flags.
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// The MIME type of the encoded bytes.
    pub fn content_type(self) -> &'static str {
        match self {
            DepthFormat::Png16 | DepthFormat::Colormap => "image/png",
            DepthFormat::Exr => "image/x-exr",
            DepthFormat::Npy => "application/x-npy",
        }
    }

    /// The usual file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            DepthFormat::Png16 | DepthFormat::Colormap => "png",
            DepthFormat::Exr => "exr",
            DepthFormat::Npy => "npy",
        }
    }

    /// The format an output path implies: `.png` → png16, `.exr`, `.npy` (any case). A
    /// colour-mapped PNG has to be asked for by name.
    pub fn from_extension(path: impl AsRef<Path>) -> Option<DepthFormat> {
        let ext = path.as_ref().extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "png" => Some(DepthFormat::Png16),
            "exr" => Some(DepthFormat::Exr),
            "npy" => Some(DepthFormat::Npy),
            _ => None,
        }
    }
}

/// Decode PNG/JPEG/TIFF/WebP bytes into 8-bit RGB under `limits`.
///
/// The format is sniffed from the bytes. Gray is expanded, alpha dropped, 16-bit samples
/// rounded (`round(v·255/65535)`), the orientation tag applied. Errors: not an image, corrupt
/// or truncated, zero-size → [`CodecError::Unsupported`]; over `limits` →
/// [`CodecError::TooLarge`], decided from the header before pixel memory is allocated.
pub fn decode_rgb8(bytes: &[u8], limits: &DecodeLimits) -> Result<RgbImage, CodecError> {
    decode::decode_rgb8(bytes, limits)
}

/// Read an image file with [`decode_rgb8`] (CLI convenience); files larger than the
/// allocation limit are refused before they are read.
pub fn read_rgb8_file(
    path: impl AsRef<Path>,
    limits: &DecodeLimits,
) -> Result<RgbImage, CodecError> {
    let bytes = read_file(path.as_ref(), limits)?;
    decode_rgb8(&bytes, limits)
}

/// Encode an 8-bit RGB image: PNG (Paeth filter, `deflate` compression) or JPEG (quality 90).
pub fn encode_image(img: &RgbImage, format: ImageFormat) -> Result<Vec<u8>, CodecError> {
    encode::encode_image(img, format)
}

/// Encode a depth map (SPEC §2 table) with its description. `meta.png16` is the png16
/// quantisation (non-finite → 0); `exr` and `npy` store the raw f32 values; `colormap` is
/// inferno over the map's own finite min..max. PNG and EXR outputs carry `meta` (see
/// [`meta`]); npy carries nothing.
pub fn encode_depth(
    map: &DepthMap,
    format: DepthFormat,
    meta: &DepthMeta,
) -> Result<Vec<u8>, CodecError> {
    depth_encode::encode_depth(map, format, meta)
}

/// Read a depth map, sniffing the format from the bytes, with the caller's `scale` for
/// integer samples and any metadata ignored: 8/16-bit gray PNG, single-channel TIFF (float as
/// is; uint16/uint8 × `scale`), OpenEXR (channel `Z`, else a single channel, else `Y`, else
/// `R`), `.npy` (`<f4`, `<f8`, `<u2`, `u1`; shape (H, W) or (H, W, 1); integers × `scale`).
/// Under `limits`, like images. Evaluation reads files with [`read_depth`] instead.
pub fn decode_depth(
    bytes: &[u8],
    scale: f64,
    limits: &DecodeLimits,
) -> Result<DepthMap, CodecError> {
    depth_read::decode_depth(bytes, scale, limits)
}

/// What a caller states about a depth file it reads with [`read_depth`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthReadOptions<'a> {
    /// Depth per count of integer samples; needed when the file has no aquadepth metadata,
    /// and must agree with it (within 0.1 %) when it has.
    pub scale: Option<f64>,
    /// How the scale is called where the caller comes from (`gt_scale`, `--pred-scale`), for
    /// error messages.
    pub scale_param: &'a str,
    /// The convention the caller states; must agree with the file's metadata.
    pub convention: Option<Convention>,
    /// How the convention is called (`pred_convention`, ...), for error messages.
    pub convention_param: &'a str,
}

/// A depth file read with [`read_depth`].
#[derive(Debug, Clone, PartialEq)]
pub struct DepthFile {
    pub map: DepthMap,
    /// The stated convention, else the file's own, else `None` (the caller's default applies).
    pub convention: Option<Convention>,
    /// The file's aquadepth metadata, when it has some.
    pub meta: Option<StoredMeta>,
}

/// Read a depth map or ground truth as [`decode_depth`] does, but with the file's own
/// aquadepth metadata (PNG `tEXt`, EXR attributes) taken into account: integer samples are
/// scaled by the file's png16 scale or `opts.scale`; with neither, a
/// [`CodecError::NeedsParameter`] naming `opts.scale_param`; a stated scale or convention
/// that contradicts the metadata is a [`CodecError::Contradicts`].
pub fn read_depth(
    bytes: &[u8],
    opts: &DepthReadOptions<'_>,
    limits: &DecodeLimits,
) -> Result<DepthFile, CodecError> {
    depth_read::read_depth(bytes, opts, limits)
}

/// Read a depth file with [`decode_depth`] (CLI convenience); files larger than the
/// allocation limit are refused before they are read.
pub fn read_depth_file(
    path: impl AsRef<Path>,
    scale: f64,
    limits: &DecodeLimits,
) -> Result<DepthMap, CodecError> {
    let bytes = read_file(path.as_ref(), limits)?;
    decode_depth(&bytes, scale, limits)
}

/// Read a mask file with [`decode_mask`] (CLI convenience).
pub fn read_mask_file(path: impl AsRef<Path>, limits: &DecodeLimits) -> Result<Mask, CodecError> {
    let bytes = read_file(path.as_ref(), limits)?;
    decode_mask(&bytes, limits)
}

/// A validity mask: non-zero pixels of an 8-bit image are valid.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    pub valid: Vec<bool>,
}

/// Read a mask image (PNG/JPEG/TIFF/WebP, gray or colour, any bit depth): a pixel is valid
/// when any colour sample is non-zero; alpha is ignored.
pub fn decode_mask(bytes: &[u8], limits: &DecodeLimits) -> Result<Mask, CodecError> {
    decode::decode_mask(bytes, limits)
}

/// Read the guide of `refine=mask`: an 8-bit grey mask as its values 0–255, an 8-bit RGB one
/// reduced to BT.601 luma; 16-bit and float masks are a 422 (see the decoder's docs).
pub fn decode_guide_mask(
    bytes: &[u8],
    limits: &DecodeLimits,
) -> Result<image::GrayImage, CodecError> {
    decode::decode_guide_mask(bytes, limits)
}

/// Read a whole file, refusing one larger than the allocation limit before reading it.
fn read_file(path: &Path, limits: &DecodeLimits) -> Result<Vec<u8>, CodecError> {
    let io = |e: std::io::Error| CodecError::Io(format!("cannot read {}: {e}", path.display()));
    let len = std::fs::metadata(path).map_err(io)?.len();
    if len > limits.max_alloc_bytes {
        return Err(CodecError::TooLarge(format!(
            "{} is {len} bytes, over the limit of {} bytes",
            path.display(),
            limits.max_alloc_bytes
        )));
    }
    std::fs::read(path).map_err(io)
}
