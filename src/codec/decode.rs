//! Image decoding under limits: sniff the container from its bytes, read and check the header
//! size before any pixel buffer exists, decode into the decoder's native layout inside
//! `catch_unwind`, then reduce to what the caller needs (8-bit RGB, or a validity mask).

use std::io::Cursor;
use std::panic::{AssertUnwindSafe, catch_unwind};

use image::metadata::Orientation;
use image::{ColorType, DynamicImage, GrayImage, ImageDecoder, ImageError, ImageReader, RgbImage};

use super::sniff::{self, Sniffed};
use super::{CodecError, DecodeLimits, Mask};

/// What [`decode_rgb8`](super::decode_rgb8) accepts, as worded in error messages.
pub(crate) const IMAGE_FORMATS: &str = "a PNG/JPEG/TIFF/WebP image";
const IMAGE_KINDS: &[Sniffed] = &[Sniffed::Png, Sniffed::Jpeg, Sniffed::Tiff, Sniffed::WebP];

/// A decoded image in the decoder's own sample layout (16-bit and float samples in native
/// byte order, as `image` hands them out).
pub(crate) struct Native {
    pub width: u32,
    pub height: u32,
    pub color: ColorType,
    pub buf: Vec<u8>,
    pub orientation: Orientation,
    pub format: Sniffed,
}

/// Refuse a zero-size image (415) or one over the pixel limit (422).
pub(crate) fn check_dims(
    w: u64,
    h: u64,
    limits: &DecodeLimits,
    what: &str,
) -> Result<(), CodecError> {
    if w == 0 || h == 0 {
        return Err(CodecError::Unsupported(format!(
            "{what} has zero size ({w}×{h})"
        )));
    }
    let pixels = w.saturating_mul(h);
    if pixels > limits.max_pixels {
        return Err(CodecError::TooLarge(format!(
            "{what} is {w}×{h} = {pixels} pixels, over the limit of {} pixels",
            limits.max_pixels
        )));
    }
    Ok(())
}

/// Refuse an allocation over the decoder memory limit (422).
pub(crate) fn check_alloc(bytes: u64, limits: &DecodeLimits, what: &str) -> Result<(), CodecError> {
    if bytes > limits.max_alloc_bytes {
        return Err(CodecError::TooLarge(format!(
            "{what} needs {bytes} bytes to decode, over the limit of {} bytes",
            limits.max_alloc_bytes
        )));
    }
    Ok(())
}

/// The same limits in `image`'s terms, so its decoders enforce them as well.
fn image_limits(limits: &DecodeLimits) -> image::Limits {
    let side = u32::try_from(limits.max_pixels).unwrap_or(u32::MAX);
    let mut l = image::Limits::default();
    l.max_image_width = Some(side);
    l.max_image_height = Some(side);
    l.max_alloc = Some(limits.max_alloc_bytes);
    l
}

/// Run decoder code so that a panic inside it becomes an error instead of unwinding into
/// the caller (a malformed upload must never take a worker down).
pub(crate) fn guarded<T>(
    what: &str,
    f: impl FnOnce() -> Result<T, CodecError>,
) -> Result<T, CodecError> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let msg = payload
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Err(CodecError::Unsupported(format!(
                "corrupt {what}: the decoder failed ({msg})"
            )))
        }
    }
}

/// Decode `bytes` (one of `kinds`) into its native layout. `extra_per_pixel` is what the
/// caller will allocate per pixel afterwards; it counts against the memory limit too.
pub(crate) fn decode_native(
    bytes: &[u8],
    limits: &DecodeLimits,
    kinds: &[Sniffed],
    expected: &str,
    extra_per_pixel: u64,
) -> Result<Native, CodecError> {
    let format = match sniff::sniff(bytes) {
        Some(f) if kinds.contains(&f) => f,
        _ => return Err(sniff::not_supported(bytes, expected)),
    };
    let what = format!("{} image", format.name());
    // Headers we can read by hand are checked before a decoder even starts.
    match format {
        Sniffed::Png => {
            let h = sniff::png_header(bytes)?;
            check_dims(h.width.into(), h.height.into(), limits, &what)?;
            sniff::png_chunks_complete(bytes)?;
        }
        Sniffed::Jpeg => {
            let (w, h) = sniff::jpeg_structure(bytes)?;
            check_dims(w.into(), h.into(), limits, &what)?;
        }
        _ => {}
    }
    let image_format = match format {
        Sniffed::Png => image::ImageFormat::Png,
        Sniffed::Jpeg => image::ImageFormat::Jpeg,
        Sniffed::Tiff => image::ImageFormat::Tiff,
        Sniffed::WebP => image::ImageFormat::WebP,
        Sniffed::Exr | Sniffed::Npy => return Err(sniff::not_supported(bytes, expected)),
    };
    guarded(&what, || {
        // Fast paths for the commonest camera files; `None` hands the file to `image`.
        let fast = match format {
            Sniffed::Tiff => super::tiff_lzw::decode(bytes, limits, extra_per_pixel).map(|d| {
                let color = if d.samples == 3 {
                    ColorType::Rgb8
                } else {
                    ColorType::L8
                };
                (d.width, d.height, color, d.buf)
            }),
            Sniffed::WebP => super::webp_lossy::decode(bytes, limits, extra_per_pixel)
                .map(|d| (d.width, d.height, ColorType::Rgb8, d.buf)),
            _ => None,
        };
        if let Some((width, height, color, buf)) = fast {
            return Ok(Native {
                width,
                height,
                color,
                buf,
                orientation: Orientation::NoTransforms,
                format,
            });
        }
        let err = |e| map_image_error(e, format, bytes);
        let mut reader = ImageReader::with_format(Cursor::new(bytes), image_format);
        reader.limits(image_limits(limits));
        let mut decoder = reader.into_decoder().map_err(err)?;
        let (width, height) = decoder.dimensions();
        check_dims(width.into(), height.into(), limits, &what)?;
        let total = decoder.total_bytes();
        let extra = extra_per_pixel.saturating_mul(u64::from(width) * u64::from(height));
        check_alloc(total.saturating_add(extra), limits, &what)?;
        // Orientation metadata is advisory: an unreadable EXIF block must not fail the image.
        let orientation = decoder.orientation().unwrap_or(Orientation::NoTransforms);
        let color = decoder.color_type();
        let len = usize::try_from(total)
            .map_err(|_| CodecError::TooLarge(format!("{what} does not fit in memory")))?;
        let mut buf = vec![0u8; len];
        decoder.read_image(&mut buf).map_err(err)?;
        Ok(Native {
            width,
            height,
            color,
            buf,
            orientation,
            format,
        })
    })
}

/// Turn an `image` error into ours, saying plainly whether the file looks cut short.
pub(crate) fn map_image_error(e: ImageError, format: Sniffed, bytes: &[u8]) -> CodecError {
    let name = format.name();
    match e {
        ImageError::Limits(l) => {
            CodecError::TooLarge(format!("{name} image is over the decoder limits: {l}"))
        }
        ImageError::Unsupported(u) => {
            CodecError::Unsupported(format!("unsupported kind of {name} image: {u}"))
        }
        other => {
            let eof = matches!(&other, ImageError::IoError(io)
                if io.kind() == std::io::ErrorKind::UnexpectedEof);
            let truncated = eof
                || (format == Sniffed::WebP
                    && riff_declared_len(bytes).is_some_and(|n| bytes.len() < n));
            if truncated {
                CodecError::Unsupported(format!("truncated {name}: {other}"))
            } else {
                CodecError::Unsupported(format!("corrupt {name}: {other}"))
            }
        }
    }
}

fn riff_declared_len(bytes: &[u8]) -> Option<usize> {
    let n = u32::from_le_bytes(bytes.get(4..8)?.try_into().ok()?);
    usize::try_from(n).ok()?.checked_add(8)
}

/// How to read one sample of a native buffer as a number.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Sample {
    U8,
    U16,
    F32,
}

impl Sample {
    fn size(self) -> usize {
        match self {
            Sample::U8 => 1,
            Sample::U16 => 2,
            Sample::F32 => 4,
        }
    }
}

/// (channels, sample kind) of a native layout, or an error for layouts we do not handle.
fn layout(color: ColorType, what: &str) -> Result<(usize, Sample), CodecError> {
    Ok(match color {
        ColorType::L8 => (1, Sample::U8),
        ColorType::La8 => (2, Sample::U8),
        ColorType::Rgb8 => (3, Sample::U8),
        ColorType::Rgba8 => (4, Sample::U8),
        ColorType::L16 => (1, Sample::U16),
        ColorType::La16 => (2, Sample::U16),
        ColorType::Rgb16 => (3, Sample::U16),
        ColorType::Rgba16 => (4, Sample::U16),
        ColorType::Rgb32F => (3, Sample::F32),
        ColorType::Rgba32F => (4, Sample::F32),
        other => {
            return Err(CodecError::Unsupported(format!(
                "unsupported pixel layout {other:?} in {what}"
            )));
        }
    })
}

/// 16 → 8 bits with rounding: `round(v·255/65535)` = `round(v/257)`; 257 is odd, so there are
/// no ties and `(v + 128) / 257` is exact.
#[inline]
pub(crate) fn u16_to_u8(v: u16) -> u8 {
    ((u32::from(v) + 128) / 257) as u8
}

/// Float samples (TIFF) are taken as [0, 1]: clamped, scaled to 255 and rounded; NaN → 0.
#[inline]
fn f32_to_u8(v: f32) -> u8 {
    if v.is_nan() {
        0
    } else {
        (v.clamp(0.0, 1.0) * 255.0).round() as u8
    }
}

#[inline]
fn sample_u8(s: &[u8], kind: Sample) -> u8 {
    match kind {
        Sample::U8 => s[0],
        Sample::U16 => u16_to_u8(u16::from_ne_bytes([s[0], s[1]])),
        Sample::F32 => f32_to_u8(f32::from_ne_bytes([s[0], s[1], s[2], s[3]])),
    }
}

/// Reduce a native image to 8-bit RGB: gray expanded, alpha dropped (not composited),
/// deeper samples rounded to 8 bits. 8-bit RGB is passed through without a copy.
pub(crate) fn native_to_rgb8(n: Native) -> Result<RgbImage, CodecError> {
    let what = format!("{} image", n.format.name());
    let (channels, kind) = layout(n.color, &what)?;
    let pixels = n.width as usize * n.height as usize;
    let mut buf = n.buf;
    let data = match (channels, kind) {
        (3, Sample::U8) => buf,
        (4, Sample::U8) => {
            // In place: pixel i moves from 4i to 3i, never over bytes not yet read.
            for i in 0..pixels {
                buf.copy_within(4 * i..4 * i + 3, 3 * i);
            }
            buf.truncate(3 * pixels);
            buf
        }
        _ => {
            let bps = kind.size();
            let mut out = Vec::with_capacity(3 * pixels);
            for px in buf.chunks_exact(channels * bps) {
                if channels < 3 {
                    let v = sample_u8(&px[..bps], kind);
                    out.extend_from_slice(&[v, v, v]);
                } else {
                    for c in 0..3 {
                        out.push(sample_u8(&px[c * bps..(c + 1) * bps], kind));
                    }
                }
            }
            out
        }
    };
    let img = RgbImage::from_raw(n.width, n.height, data)
        .ok_or_else(|| CodecError::Unsupported(format!("{what}: decoder returned short data")))?;
    Ok(orient_rgb(img, n.orientation))
}

/// Apply the file's orientation tag, so that the pixels come out the way the photo is shown
/// (outputs carry no EXIF, so leaving it would turn results sideways).
fn orient_rgb(img: RgbImage, o: Orientation) -> RgbImage {
    if o == Orientation::NoTransforms {
        return img;
    }
    let mut d = DynamicImage::ImageRgb8(img);
    d.apply_orientation(o);
    d.into_rgb8()
}

/// See [`decode_rgb8`](super::decode_rgb8).
pub(crate) fn decode_rgb8(bytes: &[u8], limits: &DecodeLimits) -> Result<RgbImage, CodecError> {
    // Gray and 16-bit inputs need a 3-byte-per-pixel output buffer besides the decoded one.
    let native = decode_native(bytes, limits, IMAGE_KINDS, IMAGE_FORMATS, 3)?;
    native_to_rgb8(native)
}

/// A mask file decoded in its native layout, with its name for messages and its layout.
fn decode_mask_native(
    bytes: &[u8],
    limits: &DecodeLimits,
    extra_per_pixel: u64,
) -> Result<(Native, String, usize, Sample), CodecError> {
    let n = decode_native(
        bytes,
        limits,
        IMAGE_KINDS,
        "a PNG/JPEG/TIFF/WebP mask image",
        extra_per_pixel,
    )?;
    let what = format!("{} mask", n.format.name());
    let (channels, kind) = layout(n.color, &what)?;
    Ok((n, what, channels, kind))
}

/// One 8-bit value per pixel as a grey image, turned the way the file's orientation says.
fn oriented_gray(n: &Native, values: Vec<u8>, what: &str) -> Result<GrayImage, CodecError> {
    let mut gray = GrayImage::from_raw(n.width, n.height, values)
        .ok_or_else(|| CodecError::Unsupported(format!("{what}: decoder returned short data")))?;
    if n.orientation != Orientation::NoTransforms {
        let mut d = DynamicImage::ImageLuma8(gray);
        d.apply_orientation(n.orientation);
        gray = d.into_luma8();
    }
    Ok(gray)
}

/// See [`decode_mask`](super::decode_mask): a pixel is valid when any colour sample is
/// non-zero (alpha is ignored).
pub(crate) fn decode_mask(bytes: &[u8], limits: &DecodeLimits) -> Result<Mask, CodecError> {
    let (n, what, channels, kind) = decode_mask_native(bytes, limits, 2)?;
    let colour = if channels >= 3 { 3 } else { 1 };
    let bps = kind.size();
    let nonzero = |s: &[u8]| match kind {
        Sample::F32 => {
            let v = f32::from_ne_bytes([s[0], s[1], s[2], s[3]]);
            v != 0.0 && !v.is_nan()
        }
        _ => s.iter().any(|&b| b != 0),
    };
    let flags: Vec<u8> = n
        .buf
        .chunks_exact(channels * bps)
        .map(|px| u8::from((0..colour).any(|c| nonzero(&px[c * bps..(c + 1) * bps]))))
        .collect();
    let gray = oriented_gray(&n, flags, &what)?;
    let (width, height) = gray.dimensions();
    Ok(Mask {
        width,
        height,
        valid: gray.into_raw().into_iter().map(|v| v != 0).collect(),
    })
}

/// Read a guide mask for `refine=mask` (PNG/JPEG/TIFF/WebP): 8-bit grey as it is; 8-bit RGB
/// reduced to luma with BT.601 weights, rounded (`cv2.imread(…, IMREAD_GRAYSCALE)`'s
/// reduction, so a mask saved in colour gives the values the authors' code would read);
/// alpha is ignored. 16-bit and float masks are refused (422): their scale to 0–255 would be
/// a guess, and the filter's `eps` is on that scale.
pub(crate) fn decode_guide_mask(
    bytes: &[u8],
    limits: &DecodeLimits,
) -> Result<GrayImage, CodecError> {
    let (n, what, channels, kind) = decode_mask_native(bytes, limits, 1)?;
    if kind != Sample::U8 {
        return Err(CodecError::Unusable(format!(
            "{what} has {}-bit samples; refine=mask needs an 8-bit grey (or RGB) mask with \
             values 0-255",
            kind.size() * 8
        )));
    }
    let luma: Vec<u8> = if channels <= 2 {
        n.buf.chunks_exact(channels).map(|px| px[0]).collect()
    } else {
        n.buf
            .chunks_exact(channels)
            .map(|px| {
                // 0.299, 0.587, 0.114 in 14-bit fixed point, rounded (as OpenCV does).
                let y = 4899 * u32::from(px[0]) + 9617 * u32::from(px[1]) + 1868 * u32::from(px[2]);
                ((y + (1 << 13)) >> 14) as u8
            })
            .collect()
    };
    oriented_gray(&n, luma, &what)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sixteen_to_eight_bit_rounds_to_nearest() {
        assert_eq!(u16_to_u8(0), 0);
        assert_eq!(u16_to_u8(65535), 255);
        assert_eq!(u16_to_u8(128), 0); // 128/257 = 0.498
        assert_eq!(u16_to_u8(129), 1); // 129/257 = 0.502
        assert_eq!(u16_to_u8(257 * 100 + 128), 100);
        assert_eq!(u16_to_u8(257 * 100 + 129), 101);
        for v in 0..=u16::MAX {
            let exact = f64::from(v) * 255.0 / 65535.0;
            assert_eq!(f64::from(u16_to_u8(v)), exact.round(), "v = {v}");
        }
    }

    #[test]
    fn decoder_panics_become_errors() {
        let r: Result<(), _> = guarded("PNG image", || panic!("index out of bounds"));
        match r {
            Err(CodecError::Unsupported(m)) => {
                assert!(
                    m.contains("corrupt PNG image") && m.contains("index out of bounds"),
                    "{m}"
                )
            }
            other => panic!("expected Unsupported, got {other:?}"),
        }
        let r: Result<(), _> = guarded("TIFF", || std::panic::panic_any(42u8));
        assert!(matches!(r, Err(CodecError::Unsupported(_))));
        assert_eq!(guarded("x", || Ok(7)), Ok(7));
    }

    #[test]
    fn float_samples_clamp_and_round() {
        assert_eq!(f32_to_u8(f32::NAN), 0);
        assert_eq!(f32_to_u8(-1.0), 0);
        assert_eq!(f32_to_u8(2.0), 255);
        assert_eq!(f32_to_u8(0.5), 128);
    }
}
