//! Fast path for the commonest camera TIFF: 8-bit grey or RGB, chunky, in LZW-compressed
//! strips, with or without the horizontal predictor (FLSea's frames are this). Everything
//! else, and any file this path finds odd, goes to the general `tiff` decoder, which then
//! gives the error a user sees; so this path only has to be right on good files and safe on
//! bad ones.
//!
//! Why hand-written: `weezl`'s LZW decoder was about three quarters of a 968×608 TIFF's
//! decode time and put the general path at 1.1–1.4× Pillow's (libtiff). This decoder uses the
//! fact that every LZW string is an earlier string of the output plus one byte: its table
//! holds only where each string starts in the output and how long it is, so decoding a code
//! is one short copy from earlier output (16 bytes at a time) instead of a walk down a chain
//! of prefixes.

use std::io::Cursor;

use tiff::decoder::Decoder;
use tiff::tags::Tag;

use super::DecodeLimits;
use super::decode::{check_alloc, check_dims};

/// TIFF compression code of LZW, and predictor codes (TIFF 6.0 §13, §14).
const COMPRESSION_LZW: u64 = 5;
const PREDICTOR_NONE: u64 = 1;
const PREDICTOR_HORIZONTAL: u64 = 2;
/// Longest copy done as one 16-byte move; the output keeps that much slack.
const COPY: usize = 16;

/// A decoded image: `samples` 8-bit samples a pixel (1 grey, 3 RGB), rows top to bottom.
pub(crate) struct Decoded {
    pub width: u32,
    pub height: u32,
    pub samples: usize,
    pub buf: Vec<u8>,
}

/// Decode `bytes` if it is a TIFF this path handles (see the module doc), else `None`. An
/// image over `limits` (counting `extra_per_pixel` bytes the caller allocates afterwards) is
/// also `None`, before anything is allocated, for the general decoder to refuse by name.
pub(crate) fn decode(bytes: &[u8], limits: &DecodeLimits, extra_per_pixel: u64) -> Option<Decoded> {
    let layout = Layout::read(bytes)?;
    let (w, h) = (u64::from(layout.width), u64::from(layout.height));
    check_dims(w, h, limits, "TIFF image").ok()?;
    let len = layout.stride.checked_mul(layout.height as usize)?;
    let alloc = (len as u64).saturating_add(extra_per_pixel.saturating_mul(w * h));
    check_alloc(alloc, limits, "TIFF image").ok()?;
    if u64::from(layout.rows_per_strip) * (layout.offsets.len() as u64) < u64::from(layout.height) {
        return None;
    }
    let mut buf = vec![0u8; len + COPY];
    let rows_per_strip = layout.rows_per_strip as usize;
    for (i, (&off, &n)) in layout.offsets.iter().zip(&layout.counts).enumerate() {
        let first_row = i.checked_mul(rows_per_strip)?;
        if first_row >= layout.height as usize {
            break;
        }
        let rows = rows_per_strip.min(layout.height as usize - first_row);
        let (start, end) = (
            first_row * layout.stride,
            (first_row + rows) * layout.stride,
        );
        let src =
            bytes.get(usize::try_from(off).ok()?..usize::try_from(off.checked_add(n)?).ok()?)?;
        // The strip decodes into its rows; the slack after them is the next strip's (or the
        // buffer's), written over later.
        let written = lzw_decode(src, &mut buf[start..], end - start)?;
        if written < end - start {
            return None; // short strip: let the general decoder report it
        }
    }
    buf.truncate(len);
    if layout.horizontal_predictor {
        for row in buf.chunks_exact_mut(layout.stride) {
            undo_horizontal_predictor(row, layout.samples);
        }
    }
    Some(Decoded {
        width: layout.width,
        height: layout.height,
        samples: layout.samples,
        buf,
    })
}

/// The tags this path needs, and the checks that it handles the file.
struct Layout {
    width: u32,
    height: u32,
    samples: usize,
    stride: usize,
    rows_per_strip: u32,
    horizontal_predictor: bool,
    offsets: Vec<u64>,
    counts: Vec<u64>,
}

impl Layout {
    fn read(bytes: &[u8]) -> Option<Layout> {
        let mut d = Decoder::new(Cursor::new(bytes)).ok()?;
        let tag = |d: &mut Decoder<_>, t: Tag| d.find_tag_unsigned::<u64>(t).ok().flatten();
        let (width, height) = d.dimensions().ok()?;
        if width == 0 || height == 0 || tag(&mut d, Tag::Compression)? != COMPRESSION_LZW {
            return None;
        }
        let samples = tag(&mut d, Tag::SamplesPerPixel).unwrap_or(1);
        let photometric = tag(&mut d, Tag::PhotometricInterpretation)?;
        // Grey with black at zero, or RGB; no alpha or other extra samples.
        if !matches!((samples, photometric), (1, 1) | (3, 2)) {
            return None;
        }
        let bits = d.find_tag_unsigned_vec::<u64>(Tag::BitsPerSample).ok()??;
        if bits.len() != samples as usize || bits.iter().any(|&b| b != 8) {
            return None;
        }
        if tag(&mut d, Tag::PlanarConfiguration).unwrap_or(1) != 1
            || tag(&mut d, Tag::SampleFormat).unwrap_or(1) != 1
            || tag(&mut d, Tag::Orientation).unwrap_or(1) != 1
            || tag(&mut d, Tag::FillOrder).unwrap_or(1) != 1
            || tag(&mut d, Tag::TileWidth).is_some()
            || d.find_tag(Tag::ExtraSamples).ok()?.is_some()
        {
            return None;
        }
        let horizontal_predictor = match tag(&mut d, Tag::Predictor).unwrap_or(PREDICTOR_NONE) {
            PREDICTOR_NONE => false,
            PREDICTOR_HORIZONTAL => true,
            _ => return None,
        };
        let rows_per_strip = tag(&mut d, Tag::RowsPerStrip)
            .unwrap_or(u64::from(height))
            .clamp(1, u64::from(height));
        let offsets = d.find_tag_unsigned_vec::<u64>(Tag::StripOffsets).ok()??;
        let counts = d
            .find_tag_unsigned_vec::<u64>(Tag::StripByteCounts)
            .ok()??;
        if offsets.len() != counts.len() {
            return None;
        }
        let samples = samples as usize;
        Some(Layout {
            width,
            height,
            samples,
            stride: (width as usize).checked_mul(samples)?,
            rows_per_strip: rows_per_strip as u32,
            horizontal_predictor,
            offsets,
            counts,
        })
    }
}

/// Horizontal differencing undone: each sample adds the same sample of the pixel before.
/// The running pixel stays in registers (reading it back from the row made every byte wait
/// for the store of the one three before it).
fn undo_horizontal_predictor(row: &mut [u8], samples: usize) {
    match samples {
        3 => {
            let mut p = [0u8; 3];
            for px in row.chunks_exact_mut(3) {
                for (s, v) in p.iter_mut().zip(px.iter_mut()) {
                    *s = s.wrapping_add(*v);
                    *v = *s;
                }
            }
        }
        _ => {
            let mut p = 0u8;
            for v in row.iter_mut() {
                p = p.wrapping_add(*v);
                *v = p;
            }
        }
    }
}

/// Decode one TIFF LZW stream (MSB-first codes of 9–12 bits, clear 256, end 257, the code
/// width growing one code early) into `out[..want]`. `out` has [`COPY`] bytes of slack after
/// `want`, which may be overwritten. Returns the bytes written (at most `want`), or `None` for
/// a malformed stream.
fn lzw_decode(src: &[u8], out: &mut [u8], want: usize) -> Option<usize> {
    const CLEAR: u32 = 256;
    const END: u32 = 257;
    const FIRST: u32 = 258;
    const MAX_CODES: usize = 4096;
    // A string: where it starts in `out`, and its length.
    let mut start = vec![0u32; MAX_CODES];
    let mut len = vec![0u16; MAX_CODES];
    debug_assert!(out.len() >= want + COPY);
    let (mut acc, mut nbits, mut at) = (0u64, 0u32, 0usize);
    let (mut width, mut next) = (9u32, FIRST);
    // The previous code's string, which the next code's entry extends by one byte.
    let mut prev: Option<(usize, usize)> = None;
    let mut pos = 0usize;
    while pos < want {
        if nbits < width {
            // Refill to at least 57 bits (or the end of the data), most significant first.
            while nbits <= 56 && at < src.len() {
                acc |= u64::from(src[at]) << (56 - nbits);
                at += 1;
                nbits += 8;
            }
            if nbits < width {
                break;
            }
        }
        let code = (acc >> (64 - width)) as u32;
        acc <<= width;
        nbits -= width;
        if code == CLEAR {
            (width, next, prev) = (9, FIRST, None);
            continue;
        }
        if code == END {
            break;
        }
        // The code's string: `l` bytes that read forward from `s` (for the string being
        // defined, the previous string and then its own first byte, which lands at `pos`).
        let (s, l) = if code < CLEAR {
            out[pos] = code as u8;
            (pos, 1)
        } else if code < next {
            (
                start[code as usize] as usize,
                usize::from(len[code as usize]),
            )
        } else if code == next {
            let (ps, pl) = prev?;
            (ps, pl + 1)
        } else {
            return None;
        };
        if pos + l > want {
            // More data than the strip holds: keep what fits, as libtiff does (a cut string
            // never reaches its own start, and the slack after `want` takes the 16-byte move).
            copy_earlier(out, s, want - pos, pos);
            return Some(want);
        }
        if code >= CLEAR {
            copy_earlier(out, s, l, pos);
        }
        if let Some((ps, pl)) = prev
            && (next as usize) < MAX_CODES
        {
            // Previous string plus this one's first byte, which follows it in `out`.
            start[next as usize] = ps as u32;
            len[next as usize] = (pl + 1) as u16;
            next += 1;
            if next + 1 >= 1 << width && width < 12 {
                width += 1;
            }
        }
        prev = Some((pos, l));
        pos += l;
    }
    Some(pos.min(want))
}

/// Copy the `l` bytes that read forward from `out[s]` to `out[pos..]` (`s < pos`; they
/// overlap `pos` only for the string being defined, whose last byte is its first). Short
/// strings move as one 16-byte block, which is the same when `s + l ≤ pos`; the bytes past
/// `l` are garbage that later output overwrites.
#[inline(always)]
fn copy_earlier(out: &mut [u8], s: usize, l: usize, pos: usize) {
    if s + l <= pos && l <= COPY && pos + COPY <= out.len() {
        let block: [u8; COPY] = out[s..s + COPY].try_into().expect("16 bytes");
        out[pos..pos + COPY].copy_from_slice(&block);
    } else if s + l <= pos {
        out.copy_within(s..s + l, pos);
    } else {
        // The string being defined: `s + l == pos + 1`.
        out.copy_within(s..s + l - 1, pos);
        out[pos + l - 1] = out[s];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Image-like rows: ramps, flat stretches and noise, so LZW builds long and short strings.
    fn rows(width: usize, height: usize, samples: usize, seed: u32) -> Vec<u8> {
        let mut x = seed.max(1);
        (0..width * height * samples)
            .map(|i| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                let px = i / samples;
                if (px / 37).is_multiple_of(4) {
                    90
                } else {
                    ((px % width) as u32 / 3 + (x & 3) + (i % samples) as u32 * 40) as u8
                }
            })
            .collect()
    }

    /// A TIFF written by the `tiff` crate's encoder (weezl's LZW), strips of `rows_per_strip`.
    fn tiff_file(
        data: &[u8],
        w: u32,
        h: u32,
        samples: usize,
        predictor: bool,
        rows_per_strip: u32,
    ) -> Vec<u8> {
        use tiff::encoder::{TiffEncoder, colortype};
        let mut out = Cursor::new(Vec::new());
        let mut enc = TiffEncoder::new(&mut out).unwrap();
        if predictor {
            enc = enc.with_predictor(tiff::tags::Predictor::Horizontal);
        }
        let mut enc = enc.with_compression(tiff::encoder::Compression::Lzw);
        match samples {
            1 => {
                let mut img = enc.new_image::<colortype::Gray8>(w, h).unwrap();
                img.rows_per_strip(rows_per_strip).unwrap();
                img.write_data(data).unwrap();
            }
            _ => {
                let mut img = enc.new_image::<colortype::RGB8>(w, h).unwrap();
                img.rows_per_strip(rows_per_strip).unwrap();
                img.write_data(data).unwrap();
            }
        }
        out.into_inner()
    }

    #[test]
    fn lzw_strips_decode_to_the_written_pixels() {
        for (w, h, samples) in [
            (97, 41, 3),
            (640, 24, 3),
            (33, 17, 1),
            (1, 1, 3),
            (5000, 3, 1),
        ] {
            let data = rows(w, h, samples, (w * h) as u32);
            for predictor in [false, true] {
                for rps in [1, 2, 7, h as u32] {
                    let file = tiff_file(&data, w as u32, h as u32, samples, predictor, rps);
                    let d =
                        decode(&file, &DecodeLimits::default(), 0).expect("the fast path takes it");
                    assert_eq!(
                        (d.width, d.height, d.samples),
                        (w as u32, h as u32, samples)
                    );
                    assert!(
                        d.buf == data,
                        "{w}×{h}×{samples}, predictor {predictor}, rows/strip {rps}"
                    );
                }
            }
        }
    }

    #[test]
    fn long_runs_and_full_code_tables_decode() {
        // One flat colour (strings up to thousands of bytes) and noise (the table fills and
        // the encoder clears it) in the same strip.
        let (w, h) = (3000usize, 20usize);
        let mut data = vec![7u8; w * h * 3];
        let mut x = 5u32;
        for v in data[w * 30..].iter_mut() {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
            *v = (x >> 16) as u8;
        }
        let file = tiff_file(&data, w as u32, h as u32, 3, false, h as u32);
        assert!(
            decode(&file, &DecodeLimits::default(), 0)
                .expect("decodes")
                .buf
                == data
        );
    }

    #[test]
    fn other_layouts_and_broken_files_are_left_to_the_general_decoder() {
        let data = rows(64, 16, 3, 3);
        let good = tiff_file(&data, 64, 16, 3, true, 4);
        // Uncompressed.
        let mut out = Cursor::new(Vec::new());
        tiff::encoder::TiffEncoder::new(&mut out)
            .unwrap()
            .write_image::<tiff::encoder::colortype::RGB8>(64, 16, &data)
            .unwrap();
        assert!(decode(&out.into_inner(), &DecodeLimits::default(), 0).is_none());
        // Over the pixel or memory limit (with what the caller allocates after).
        let limits = |max_pixels, max_alloc_bytes| DecodeLimits {
            max_pixels,
            max_alloc_bytes,
        };
        assert!(decode(&good, &limits(64 * 16, 64 * 16 * 3), 0).is_some());
        assert!(decode(&good, &limits(64 * 16 - 1, u64::MAX), 0).is_none());
        assert!(decode(&good, &limits(u64::MAX, 64 * 16 * 3 - 1), 0).is_none());
        assert!(decode(&good, &limits(u64::MAX, 64 * 16 * 4 - 1), 1).is_none());
        // Cut short anywhere, or with its compressed data scrambled: never a panic, and never
        // a full image from too little data.
        for cut in (8..good.len()).step_by(97) {
            let _ = decode(&good[..cut], &DecodeLimits::default(), 0);
        }
        let mut scrambled = good.clone();
        for b in scrambled[8..600].iter_mut().step_by(3) {
            *b ^= 0x5A;
        }
        let _ = decode(&scrambled, &DecodeLimits::default(), 0);
        // Random damage anywhere in the file.
        let mut x = 77u32;
        for _ in 0..300 {
            let mut bad = good.clone();
            for _ in 0..1 + x % 4 {
                x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                let at = (x >> 8) as usize % bad.len();
                bad[at] = (x >> 24) as u8;
            }
            if let Some(d) = decode(&bad, &DecodeLimits::default(), 0) {
                assert_eq!(
                    d.buf.len(),
                    d.width as usize * d.height as usize * d.samples
                );
            }
        }
        // A stream of codes that are never defined.
        let mut out = vec![0u8; 64 + COPY];
        assert_eq!(lzw_decode(&[0x80, 0x7F, 0xFF, 0xFF], &mut out, 64), None);
    }
}
