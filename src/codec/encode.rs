//! Image encoding: PNG with fast DEFLATE and the Paeth filter, JPEG at quality 90.

use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder, RgbImage};

use super::{CodecError, ImageFormat};

/// JPEG quality of `/enhance?format=jpeg` and `.jpg` outputs: 90 keeps restored colour
/// gradients free of visible blocking at about a third of the size of quality 100.
pub const JPEG_QUALITY: u8 = 90;

/// PNG DEFLATE level: `Fast`, the `fdeflate` path. On the USOD10K 640×480 frames zlib's
/// default level made files only 9 % smaller at about 40× the encode time.
pub const PNG_COMPRESSION: CompressionType = CompressionType::Fast;

/// PNG row filter: Paeth on every row. On real 640×480 frames it gives the same size as the
/// adaptive per-row choice (+0.4 %) in about 0.7× the time; Sub/Up are faster still but
/// 13 % larger (`cargo bench --bench codec`, and by hand on the USOD10K samples).
pub const PNG_FILTER: FilterType = FilterType::Paeth;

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
