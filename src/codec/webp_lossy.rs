//! Fast path for the commonest camera WebP: a simple lossy file (`RIFF….WEBPVP8 `, one VP8
//! key frame, no alpha, no metadata), decoded by libwebp (the `libwebp-sys` crate builds it
//! from its vendored source; nothing is fetched). Every other WebP — lossless (VP8L), alpha,
//! animation, the extended (VP8X) header — and any file libwebp refuses goes to the pure-Rust
//! `image-webp` decoder, which then gives the error a user sees; so this path only has to be
//! right on good files and safe on bad ones.
//!
//! Why C here and nowhere else: `image-webp`'s VP8 decoder (scalar arithmetic decoding, loop
//! filter, IDCT) put lossy WebP at 1.2–1.8× Pillow's decode time, and Pillow is libwebp.
//! Matching it means libwebp's SIMD code. The attack surface is kept to its VP8 key-frame
//! decoder, the most exercised part of the library (it has been fuzzed by OSS-Fuzz for years;
//! CVE-2023-4863 was in the lossless Huffman tables, which this path never reaches: VP8L
//! files go to `image-webp`). The frame size is read by hand and checked against the limits
//! before anything is allocated, and libwebp writes only into the buffer we hand it, whose
//! size it is told.

use super::DecodeLimits;
use super::decode::{check_alloc, check_dims};

/// A decoded image: 8-bit RGB, rows top to bottom.
pub(crate) struct Decoded {
    pub width: u32,
    pub height: u32,
    pub buf: Vec<u8>,
}

/// Decode `bytes` if it is a simple lossy WebP (see the module doc), else `None`. An image
/// over `limits` (counting `extra_per_pixel` bytes the caller allocates afterwards) is also
/// `None`, before anything is allocated, for the general decoder to refuse by name.
pub(crate) fn decode(bytes: &[u8], limits: &DecodeLimits, extra_per_pixel: u64) -> Option<Decoded> {
    let (width, height) = simple_lossy_size(bytes)?;
    let (w, h) = (u64::from(width), u64::from(height));
    check_dims(w, h, limits, "WebP image").ok()?;
    let len = usize::try_from(w * h * 3).ok()?;
    check_alloc(
        (len as u64).saturating_add(extra_per_pixel.saturating_mul(w * h)),
        limits,
        "WebP image",
    )
    .ok()?;
    let stride = i32::try_from(w * 3).ok()?;
    // libwebp reads the header itself; a disagreement with ours means an odd file.
    let (mut lw, mut lh) = (0i32, 0i32);
    // SAFETY: `bytes` is a live slice and its length is passed with it; the out-pointers are
    // two live i32s. WebPGetInfo only reads the header.
    let ok = unsafe { libwebp_sys::WebPGetInfo(bytes.as_ptr(), bytes.len(), &mut lw, &mut lh) };
    if ok == 0 || u64::try_from(lw).ok() != Some(w) || u64::try_from(lh).ok() != Some(h) {
        return None;
    }
    let mut buf = vec![0u8; len];
    // SAFETY: the output buffer is `len` = stride × height bytes and libwebp is told both
    // (it refuses, returning null, if they do not fit the frame); the input is only read.
    let out = unsafe {
        libwebp_sys::WebPDecodeRGBInto(bytes.as_ptr(), bytes.len(), buf.as_mut_ptr(), len, stride)
    };
    if out.is_null() {
        return None;
    }
    Some(Decoded { width, height, buf })
}

/// Width and height of a simple lossy WebP: the RIFF header, a first chunk `VP8 ` and, in it,
/// a VP8 key frame's start code and 14-bit sizes (RFC 6386 §9.1; the top two bits of each
/// size are an upscaling hint, which decoders ignore). `None` for anything else.
fn simple_lossy_size(bytes: &[u8]) -> Option<(u32, u32)> {
    if bytes.len() < 30
        || &bytes[0..4] != b"RIFF"
        || &bytes[8..12] != b"WEBP"
        || &bytes[12..16] != b"VP8 "
    {
        return None;
    }
    let frame = &bytes[20..];
    // Key frame: bit 0 of the frame tag is 0; then the start code 9d 01 2a.
    if frame[0] & 1 != 0 || frame[3..6] != [0x9d, 0x01, 0x2a] {
        return None;
    }
    let width = u32::from(u16::from_le_bytes([frame[6], frame[7]]) & 0x3fff);
    let height = u32::from(u16::from_le_bytes([frame[8], frame[9]]) & 0x3fff);
    Some((width, height))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A lossy WebP of `rgb` (w×h) at `quality`, from libwebp's own encoder.
    fn encode_lossy(rgb: &[u8], w: u32, h: u32, quality: f32) -> Vec<u8> {
        let mut out: *mut u8 = std::ptr::null_mut();
        // SAFETY: `rgb` holds w×h×3 bytes (asserted); libwebp allocates `out`, freed below
        // after copying.
        assert_eq!(rgb.len(), (w * h * 3) as usize);
        let n = unsafe {
            libwebp_sys::WebPEncodeRGB(
                rgb.as_ptr(),
                w as i32,
                h as i32,
                (w * 3) as i32,
                quality,
                &mut out,
            )
        };
        assert!(
            n > 0 && !out.is_null(),
            "libwebp could not encode the fixture"
        );
        let v = unsafe { std::slice::from_raw_parts(out, n) }.to_vec();
        unsafe { libwebp_sys::WebPFree(out.cast()) };
        v
    }

    fn scene(w: u32, h: u32) -> Vec<u8> {
        let mut v = Vec::with_capacity((w * h * 3) as usize);
        for y in 0..h {
            for x in 0..w {
                let z = (x + 2 * y) as f32 / (w + 2 * h) as f32;
                let t = (-2.0 * z).exp();
                v.push((40.0 * t + 10.0 * (1.0 - t)) as u8);
                v.push((150.0 * t + 120.0 * (1.0 - t) + ((x * 7 + y * 3) % 23) as f32) as u8);
                v.push((200.0 * t + 160.0 * (1.0 - t)) as u8);
            }
        }
        v
    }

    fn image_webp_rgb(bytes: &[u8]) -> Vec<u8> {
        image::load_from_memory_with_format(bytes, image::ImageFormat::WebP)
            .unwrap()
            .to_rgb8()
            .into_raw()
    }

    #[test]
    fn reads_the_size_of_a_simple_lossy_file_and_nothing_else() {
        let f = encode_lossy(&scene(97, 61), 97, 61, 80.0);
        assert_eq!(simple_lossy_size(&f), Some((97, 61)));
        assert_eq!(simple_lossy_size(&f[..29]), None);
        let mut lossless = f.clone();
        lossless[12..16].copy_from_slice(b"VP8L");
        assert_eq!(simple_lossy_size(&lossless), None);
        let mut inter = f.clone();
        inter[20] |= 1; // an interframe cannot start a file
        assert_eq!(simple_lossy_size(&inter), None);
        let mut no_start_code = f;
        no_start_code[23] = 0;
        assert_eq!(simple_lossy_size(&no_start_code), None);
    }

    #[test]
    fn decodes_like_image_webp() {
        // Both decoders follow RFC 6386 and libwebp's fancy upsampling: the pixels are identical.
        for (w, h) in [(97, 61), (640, 480), (33, 1)] {
            let f = encode_lossy(&scene(w, h), w, h, 90.0);
            let d = decode(&f, &DecodeLimits::default(), 0).expect("simple lossy WebP");
            assert_eq!((d.width, d.height), (w, h));
            let reference = image_webp_rgb(&f);
            let worst = d
                .buf
                .iter()
                .zip(&reference)
                .map(|(a, b)| a.abs_diff(*b))
                .max();
            assert_eq!(worst, Some(0), "{w}x{h}: the decoders differ");
        }
    }

    #[test]
    fn refuses_over_the_limits_before_decoding() {
        let f = encode_lossy(&scene(64, 48), 64, 48, 80.0);
        let tight = DecodeLimits {
            max_pixels: 64 * 48 - 1,
            ..DecodeLimits::default()
        };
        assert!(decode(&f, &tight, 0).is_none());
        let alloc = DecodeLimits {
            max_alloc_bytes: 64 * 48 * 3 + 64 * 48 * 8 - 1,
            ..DecodeLimits::default()
        };
        assert!(decode(&f, &alloc, 8).is_none());
        assert!(decode(&f, &alloc, 0).is_some());
    }

    #[test]
    fn leaves_cut_or_corrupt_files_to_the_general_decoder() {
        let f = encode_lossy(&scene(64, 48), 64, 48, 80.0);
        for cut in [30, f.len() / 2, f.len() - 1] {
            assert!(
                decode(&f[..cut], &DecodeLimits::default(), 0).is_none(),
                "cut at {cut}"
            );
        }
        // Garbled token data: libwebp either refuses or decodes something, never more than
        // the buffer it was given (the fuzz test in tests/library drives this much harder).
        let mut garbled = f.clone();
        for b in &mut garbled[60..] {
            *b = b.wrapping_mul(31).wrapping_add(7);
        }
        if let Some(d) = decode(&garbled, &DecodeLimits::default(), 0) {
            assert_eq!((d.width, d.height, d.buf.len()), (64, 48, 64 * 48 * 3));
        }
    }
}
