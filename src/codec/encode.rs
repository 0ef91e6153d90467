//! Image encoding: PNG with fast compression and adaptive filtering, JPEG at quality 90.

use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder, RgbImage};

use super::{CodecError, ImageFormat};

/// JPEG quality of `/enhance?format=jpeg` and `.jpg` outputs: 90 keeps restored colour
/// gradients free of visible blocking at about a third of the size of quality 100.
pub const JPEG_QUALITY: u8 = 90;

/// PNG DEFLATE level. `Fast` (the `fdeflate` fast path) costs a small fraction of the
/// enhancement on a 640×480 frame; `Default` costs several times more for ~10 % smaller files.
pub const PNG_COMPRESSION: CompressionType = CompressionType::Fast;

/// PNG row filter: adaptive (per-row choice) is what makes fast DEFLATE compress photos well.
pub const PNG_FILTER: FilterType = FilterType::Adaptive;

/// Encode raw samples as PNG with the project's settings.
pub(crate) fn png(
    data: &[u8],
    width: u32,
    height: u32,
    color: ExtendedColorType,
) -> Result<Vec<u8>, CodecError> {
    let mut out = Vec::with_capacity(data.len() / 2 + 1024);
    PngEncoder::new_with_quality(&mut out, PNG_COMPRESSION, PNG_FILTER)
        .write_image(data, width, height, color)
        .map_err(|e| CodecError::Encode(format!("PNG: {e}")))?;
    Ok(out)
}

/// See [`encode_image`](super::encode_image).
pub(crate) fn encode_image(img: &RgbImage, format: ImageFormat) -> Result<Vec<u8>, CodecError> {
    let (w, h) = img.dimensions();
    match format {
        ImageFormat::Png => png(img.as_raw(), w, h, ExtendedColorType::Rgb8),
        ImageFormat::Jpeg => {
            let mut out = Vec::with_capacity(img.len() / 8 + 1024);
            JpegEncoder::new_with_quality(&mut out, JPEG_QUALITY)
                .write_image(img.as_raw(), w, h, ExtendedColorType::Rgb8)
                .map_err(|e| CodecError::Encode(format!("JPEG: {e}")))?;
            Ok(out)
        }
    }
}
