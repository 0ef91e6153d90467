//! Image encoding: PNG (the `png` crate directly, for its text chunks) with fast DEFLATE and
//! the Paeth filter, JPEG at quality 90.

use image::codecs::jpeg::JpegEncoder;
use image::{ExtendedColorType, ImageEncoder, RgbImage};

use super::{CodecError, ImageFormat};

/// JPEG quality of `/enhance?format=jpeg` and `.jpg` outputs: 90 keeps restored colour
/// gradients free of visible blocking at about a third of the size of quality 100.
pub const JPEG_QUALITY: u8 = 90;

/// PNG DEFLATE: `fdeflate`'s ultra-fast path. On the USOD10K 640×480 frames zlib's default
/// level made files only 9 % smaller at about 40× the encode time.
pub const PNG_COMPRESSION: png::DeflateCompression = png::DeflateCompression::FdeflateUltraFast;

/// PNG row filter of 8-bit RGB images (`/enhance`, `colormap`): Paeth on every row. On real
/// 640×480 frames it gives the same size as the adaptive per-row choice (+0.4 %) in about 0.7×
/// the time; Sub/Up are faster still but 13 % larger (`cargo bench --bench codec`, and by hand
/// on the USOD10K samples).
pub const PNG_FILTER: png::Filter = png::Filter::Paeth;

/// Encode raw samples as PNG (16-bit samples big-endian, as PNG stores them) with `filter`,
/// the project's DEFLATE setting, and `text` as `tEXt` chunks before the image data.
pub(crate) fn png(
    data: &[u8],
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    filter: png::Filter,
    text: &[(String, String)],
) -> Result<Vec<u8>, CodecError> {
    let err = |e: png::EncodingError| CodecError::Encode(format!("PNG: {e}"));
    let mut out = Vec::with_capacity(data.len() / 2 + 1024);
    let mut enc = png::Encoder::new(&mut out, width, height);
    enc.set_color(color);
    enc.set_depth(depth);
    enc.set_deflate_compression(PNG_COMPRESSION);
    enc.set_filter(filter);
    for (k, v) in text {
        enc.add_text_chunk(k.clone(), v.clone()).map_err(err)?;
    }
    let mut w = enc.write_header().map_err(err)?;
    w.write_image_data(data).map_err(err)?;
    w.finish().map_err(err)?;
    Ok(out)
}

/// See [`encode_image`](super::encode_image).
pub(crate) fn encode_image(img: &RgbImage, format: ImageFormat) -> Result<Vec<u8>, CodecError> {
    let (w, h) = img.dimensions();
    match format {
        ImageFormat::Png => png(
            img.as_raw(),
            w,
            h,
            png::ColorType::Rgb,
            png::BitDepth::Eight,
            PNG_FILTER,
            &[],
        ),
        ImageFormat::Jpeg => {
            let mut out = Vec::with_capacity(img.len() / 8 + 1024);
            JpegEncoder::new_with_quality(&mut out, JPEG_QUALITY)
                .write_image(img.as_raw(), w, h, ExtendedColorType::Rgb8)
                .map_err(|e| CodecError::Encode(format!("JPEG: {e}")))?;
            Ok(out)
        }
    }
}
