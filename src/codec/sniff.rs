//! Format sniffing from magic bytes, and the hand-rolled header checks that run before any
//! decoder: the PNG IHDR (so a header claiming a huge image is refused even when the file
//! stops right after it) and the JPEG marker structure (the JPEG decoder fills a truncated
//! scan with grey instead of failing, so truncation has to be detected here).

use super::CodecError;

/// What the first bytes say a file is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Sniffed {
    Png,
    Jpeg,
    Tiff,
    WebP,
    Exr,
    Npy,
}

impl Sniffed {
    pub(crate) fn name(self) -> &'static str {
        match self {
            Sniffed::Png => "PNG",
            Sniffed::Jpeg => "JPEG",
            Sniffed::Tiff => "TIFF",
            Sniffed::WebP => "WebP",
            Sniffed::Exr => "OpenEXR",
            Sniffed::Npy => "NumPy .npy",
        }
    }
}

const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

/// Identify the container from its magic bytes; `None` when it is none of ours.
pub(crate) fn sniff(bytes: &[u8]) -> Option<Sniffed> {
    if bytes.starts_with(PNG_MAGIC) {
        Some(Sniffed::Png)
    } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some(Sniffed::Jpeg)
    } else if bytes.starts_with(b"II*\0")
        || bytes.starts_with(b"MM\0*")
        || bytes.starts_with(b"II+\0")
        || bytes.starts_with(b"MM\0+")
    {
        Some(Sniffed::Tiff)
    } else if bytes.len() >= 12 && &bytes[0..4] == b"RIFF" && &bytes[8..12] == b"WEBP" {
        Some(Sniffed::WebP)
    } else if bytes.starts_with(&[0x76, 0x2F, 0x31, 0x01]) {
        Some(Sniffed::Exr)
    } else if bytes.starts_with(b"\x93NUMPY") {
        Some(Sniffed::Npy)
    } else {
        None
    }
}

/// The error for bytes that are not any format in `expected`, saying what they look like
/// instead when that is recognisable (helps a user who sent the wrong file).
pub(crate) fn not_supported(bytes: &[u8], expected: &str) -> CodecError {
    if bytes.is_empty() {
        return CodecError::Unsupported(format!("empty input (zero bytes): expected {expected}"));
    }
    let other = if bytes.starts_with(b"GIF87a") || bytes.starts_with(b"GIF89a") {
        Some("a GIF image")
    } else if bytes.starts_with(b"BM") && bytes.len() >= 14 {
        Some("a BMP image")
    } else if bytes.len() >= 12 && &bytes[4..8] == b"ftyp" {
        Some("an ISO-BMFF file (HEIC/AVIF/MP4)")
    } else if bytes.starts_with(b"%PDF") {
        Some("a PDF document")
    } else if let Some(s) = sniff(bytes) {
        return CodecError::Unsupported(format!(
            "{} data is not accepted here: expected {expected}",
            s.name()
        ));
    } else if looks_like_text(bytes) {
        Some("text")
    } else {
        None
    };
    match other {
        Some(what) => {
            CodecError::Unsupported(format!("not {expected}: the data looks like {what}"))
        }
        None => CodecError::Unsupported(format!(
            "not {expected}: unrecognised leading bytes {}",
            hex_prefix(bytes)
        )),
    }
}

fn looks_like_text(bytes: &[u8]) -> bool {
    let head = &bytes[..bytes.len().min(512)];
    // Valid UTF-8 (a character cut at the 512-byte edge is fine) without control bytes.
    let utf8 = match std::str::from_utf8(head) {
        Ok(_) => true,
        Err(e) => e.error_len().is_none(),
    };
    utf8 && head
        .iter()
        .all(|&b| b >= 0x20 && b != 0x7F || matches!(b, b'\n' | b'\r' | b'\t'))
}

fn hex_prefix(bytes: &[u8]) -> String {
    let mut s = String::new();
    for b in bytes.iter().take(8) {
        s.push_str(&format!("{b:02x}"));
    }
    if bytes.len() > 8 {
        s.push('…');
    }
    s
}

/// Header facts that can be read without a decoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct PngHeader {
    pub width: u32,
    pub height: u32,
    pub bit_depth: u8,
    pub color_type: u8,
}

/// Read the IHDR chunk, which the PNG standard requires to come first.
pub(crate) fn png_header(bytes: &[u8]) -> Result<PngHeader, CodecError> {
    // signature (8) + length (4) + "IHDR" (4) + 13 data bytes + CRC (4)
    if bytes.len() < 33 {
        return Err(CodecError::Unsupported(format!(
            "truncated PNG: {} bytes end inside the IHDR header (33 needed)",
            bytes.len()
        )));
    }
    let len = u32::from_be_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if &bytes[12..16] != b"IHDR" || len != 13 {
        return Err(CodecError::Unsupported(
            "corrupt PNG: the first chunk is not a 13-byte IHDR".into(),
        ));
    }
    let crc = u32::from_be_bytes([bytes[29], bytes[30], bytes[31], bytes[32]]);
    if crc32(&bytes[12..29]) != crc {
        return Err(CodecError::Unsupported(
            "corrupt PNG: IHDR checksum mismatch".into(),
        ));
    }
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    Ok(PngHeader {
        width: be(16),
        height: be(20),
        bit_depth: bytes[24],
        color_type: bytes[25],
    })
}

/// Walk the chunk list up to IEND: a PNG whose last chunk is cut off, or that stops before
/// IEND, is truncated even when its pixel data happens to be complete. Bytes after IEND are
/// ignored, as every PNG reader does.
pub(crate) fn png_chunks_complete(bytes: &[u8]) -> Result<(), CodecError> {
    let mut pos = 8;
    loop {
        if pos == bytes.len() {
            return Err(CodecError::Unsupported(
                "truncated PNG: the file ends before its IEND chunk".into(),
            ));
        }
        if pos + 8 > bytes.len() {
            return Err(CodecError::Unsupported(
                "truncated PNG: the file ends inside a chunk header".into(),
            ));
        }
        let len = u32::from_be_bytes([bytes[pos], bytes[pos + 1], bytes[pos + 2], bytes[pos + 3]]);
        let kind = &bytes[pos + 4..pos + 8];
        let end = (pos as u64) + 12 + u64::from(len);
        if end > bytes.len() as u64 {
            return Err(CodecError::Unsupported(format!(
                "truncated PNG: the file ends inside its {} chunk",
                String::from_utf8_lossy(kind)
            )));
        }
        if kind == b"IEND" {
            return Ok(());
        }
        pos = end as usize;
    }
}

/// The `tEXt` chunks of a PNG as (keyword, text), Latin-1 decoded, in file order. Malformed
/// or cut-off chunk structure just ends the list: the decoder reports it. Walks chunk headers
/// only (no decompression), so it costs nothing next to decoding.
pub(crate) fn png_text_chunks(bytes: &[u8]) -> impl Iterator<Item = (String, String)> + '_ {
    let mut pos = 8usize;
    std::iter::from_fn(move || {
        loop {
            let header = bytes.get(pos..pos.checked_add(8)?)?;
            let len = u32::from_be_bytes([header[0], header[1], header[2], header[3]]) as usize;
            let kind = [header[4], header[5], header[6], header[7]];
            let body = bytes.get(pos + 8..(pos + 8).checked_add(len)?)?;
            pos = pos + 12 + len;
            match &kind {
                b"IEND" => return None,
                b"tEXt" => {
                    let nul = body.iter().position(|&b| b == 0)?;
                    let latin1 = |b: &[u8]| b.iter().map(|&c| char::from(c)).collect::<String>();
                    return Some((latin1(&body[..nul]), latin1(&body[nul + 1..])));
                }
                _ => {}
            }
        }
    })
}

/// CRC-32 (ISO-HDLC, as PNG uses), bitwise: only ever run over a 17-byte header.
pub(crate) fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// Walk the JPEG marker segments from SOI to EOI: returns the frame size from the first
/// SOF marker, or an error when the file ends before EOI (truncated) or has no frame header.
/// Entropy-coded data is skipped by scanning for the next real marker (`FF` not followed by
/// a stuffed `00`, a restart marker or fill), so progressive files with many scans work too.
pub(crate) fn jpeg_structure(bytes: &[u8]) -> Result<(u32, u32), CodecError> {
    let truncated = |at: &str| {
        CodecError::Unsupported(format!(
            "truncated JPEG: the data ends {at} before the end-of-image marker"
        ))
    };
    let mut dims: Option<(u32, u32)> = None;
    let mut pos = 2; // after SOI
    let n = bytes.len();
    loop {
        // Tolerate stray bytes between segments (libjpeg does too): skip to the next FF.
        match bytes[pos.min(n)..].iter().position(|&b| b == 0xFF) {
            Some(off) => pos += off,
            None => return Err(truncated("between segments")),
        }
        while pos < n && bytes[pos] == 0xFF {
            pos += 1;
        }
        if pos >= n {
            return Err(truncated("between segments"));
        }
        let marker = bytes[pos];
        pos += 1;
        match marker {
            0xD9 => break,
            0x00 | 0x01 | 0xD0..=0xD8 => continue,
            _ => {}
        }
        if pos + 2 > n {
            return Err(truncated("inside a segment header"));
        }
        let len = usize::from(u16::from_be_bytes([bytes[pos], bytes[pos + 1]]));
        if len < 2 {
            return Err(CodecError::Unsupported(format!(
                "corrupt JPEG: segment FF{marker:02X} has length {len}"
            )));
        }
        if pos + len > n {
            return Err(truncated("inside a segment"));
        }
        let is_sof = matches!(marker, 0xC0..=0xCF) && !matches!(marker, 0xC4 | 0xC8 | 0xCC);
        if is_sof && dims.is_none() {
            if len < 8 {
                return Err(CodecError::Unsupported(
                    "corrupt JPEG: short frame header".into(),
                ));
            }
            let h = u16::from_be_bytes([bytes[pos + 3], bytes[pos + 4]]);
            let w = u16::from_be_bytes([bytes[pos + 5], bytes[pos + 6]]);
            dims = Some((u32::from(w), u32::from(h)));
        }
        pos += len;
        if marker == 0xDA {
            // Entropy-coded scan: find the next marker that is not stuffing/restart/fill.
            loop {
                match bytes[pos..].iter().position(|&b| b == 0xFF) {
                    None => return Err(truncated("inside the compressed image data")),
                    Some(off) => pos += off,
                }
                if pos + 1 >= n {
                    return Err(truncated("inside the compressed image data"));
                }
                match bytes[pos + 1] {
                    0x00 | 0xD0..=0xD7 | 0xFF => pos += 1,
                    _ => break,
                }
            }
        }
    }
    dims.ok_or_else(|| CodecError::Unsupported("corrupt JPEG: no frame header (SOF)".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_the_png_reference_value() {
        // The CRC of the IEND chunk type is fixed by the standard: AE 42 60 82.
        assert_eq!(crc32(b"IEND"), 0xAE42_6082);
    }

    #[test]
    fn sniffs_every_magic() {
        assert_eq!(sniff(PNG_MAGIC), Some(Sniffed::Png));
        assert_eq!(sniff(&[0xFF, 0xD8, 0xFF, 0xE0]), Some(Sniffed::Jpeg));
        assert_eq!(sniff(b"II*\0...."), Some(Sniffed::Tiff));
        assert_eq!(sniff(b"MM\0*...."), Some(Sniffed::Tiff));
        assert_eq!(sniff(b"RIFF\0\0\0\0WEBPVP8 "), Some(Sniffed::WebP));
        assert_eq!(
            sniff(&[0x76, 0x2F, 0x31, 0x01, 2, 0, 0, 0]),
            Some(Sniffed::Exr)
        );
        assert_eq!(sniff(b"\x93NUMPY\x01\x00"), Some(Sniffed::Npy));
        assert_eq!(sniff(b"hello"), None);
        assert_eq!(sniff(b""), None);
    }

    #[test]
    fn text_is_named_as_text() {
        let e = not_supported(b"{\"hello\": 1}\n", "a PNG/JPEG/TIFF/WebP image");
        assert!(e.to_string().contains("looks like text"), "{e}");
        let e = not_supported(&[0u8, 1, 2, 3], "a PNG/JPEG/TIFF/WebP image");
        assert!(e.to_string().contains("00010203"), "{e}");
        let e = not_supported(b"", "a PNG/JPEG/TIFF/WebP image");
        assert!(e.to_string().contains("zero bytes"), "{e}");
    }

    #[test]
    fn jpeg_walk_finds_sof_and_requires_eoi() {
        // SOI, SOF0 (8-bit, 2×3, 1 component), SOS with two data bytes incl. stuffing, EOI.
        let mut j = vec![0xFF, 0xD8];
        j.extend([0xFF, 0xC0, 0, 11, 8, 0, 2, 0, 3, 1, 1, 0x11, 0]);
        j.extend([0xFF, 0xDA, 0, 8, 1, 1, 0, 0, 63, 0]);
        j.extend([0x12, 0xFF, 0x00, 0x34, 0xFF, 0xD0, 0x56]);
        let mut full = j.clone();
        full.extend([0xFF, 0xD9]);
        assert_eq!(jpeg_structure(&full), Ok((3, 2)));
        let e = jpeg_structure(&j).unwrap_err();
        assert!(e.to_string().contains("truncated JPEG"), "{e}");
        // Cut inside the SOF segment.
        let e = jpeg_structure(&full[..8]).unwrap_err();
        assert!(e.to_string().contains("truncated JPEG"), "{e}");
    }
}
