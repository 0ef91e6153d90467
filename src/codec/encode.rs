//! Image encoding: PNG (the `png` crate for chunks and text, [`super::deflate`] for the image
//! data), JPEG at quality 90.

use image::codecs::jpeg::JpegEncoder;
use image::{ExtendedColorType, ImageEncoder, RgbImage};

use super::{CodecError, ImageFormat};

/// JPEG quality of `/enhance?format=jpeg` and `.jpg` outputs: 90 keeps restored colour
/// gradients free of visible blocking at about a third of the size of quality 100.
pub const JPEG_QUALITY: u8 = 90;

/// Encode raw samples as PNG (16-bit samples big-endian, as PNG stores them) with `text` as
/// `tEXt` chunks before the image data.
pub(crate) fn png(
    data: &[u8],
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    text: &[(String, String)],
) -> Result<Vec<u8>, CodecError> {
    let stride = width as usize * bytes_per_pixel(color, depth);
    if data.len() != stride * height as usize {
        return Err(CodecError::Encode(format!(
            "PNG: {} bytes for a {width}×{height} image of {stride} bytes a row",
            data.len()
        )));
    }
    png_rows(width, height, color, depth, text, |y, out| {
        out.copy_from_slice(&data[y * stride..(y + 1) * stride])
    })
}

fn bytes_per_pixel(color: png::ColorType, depth: png::BitDepth) -> usize {
    color.samples()
        * if depth == png::BitDepth::Sixteen {
            2
        } else {
            1
        }
}

/// A PNG whose raw rows `fill(y, out)` writes on demand (see [`super::deflate::paeth_zlib`]).
/// Every row is Paeth-filtered and the image data compressed by [`super::deflate`], in
/// parallel row bands when the image is large.
///
/// Paeth on every row: on real frames it gives the smallest file of the five filters (as
/// small as the adaptive per-row choice) at no measured cost over Sub/Up (`docs/benchmarks.md`,
/// "Encoder settings").
pub(crate) fn png_rows<F>(
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    text: &[(String, String)],
    fill: F,
) -> Result<Vec<u8>, CodecError>
where
    F: Fn(usize, &mut [u8]) + Sync,
{
    let err = |e: png::EncodingError| CodecError::Encode(format!("PNG: {e}"));
    let bpp = bytes_per_pixel(color, depth);
    let stride = width as usize * bpp;
    if stride == 0 || height == 0 {
        return Err(CodecError::Encode(format!("PNG: a {width}×{height} image")));
    }
    let idat = super::deflate::paeth_zlib(height as usize, stride, bpp, fill);
    let mut out = Vec::with_capacity(idat.len() + 1024);
    let mut enc = png::Encoder::new(&mut out, width, height);
    enc.set_color(color);
    enc.set_depth(depth);
    for (k, v) in text {
        enc.add_text_chunk(k.clone(), v.clone()).map_err(err)?;
    }
    let mut w = enc.write_header().map_err(err)?;
    w.write_chunk(png::chunk::IDAT, &idat).map_err(err)?;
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
