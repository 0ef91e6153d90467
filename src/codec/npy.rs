//! NumPy `.npy` writing (format 1.0, byte-for-byte as `numpy.save` writes a C-order
//! little-endian float32 array) and reading of single-channel 2-D arrays.

use super::CodecError;

const MAGIC: &[u8] = b"\x93NUMPY";
/// numpy pads the header so the data starts on a 64-byte boundary.
const ARRAY_ALIGN: usize = 64;
/// numpy leaves room after the dict so the first axis can grow to this many digits in place.
const GROWTH_AXIS_MAX_DIGITS: usize = 21;

/// The `.npy` v1.0 header for a C-order `<f4` array of shape `(height, width)`, exactly as
/// numpy ≥ 1.23 writes it: the dict, spare spaces for growing axis 0, then spaces and a
/// newline up to a multiple of 64 bytes (numpy always pads: 1..=64 spaces).
pub(crate) fn header_f32(height: u32, width: u32) -> Vec<u8> {
    let mut dict =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({height}, {width}), }}");
    let axis0 = height.to_string().len();
    dict.extend(std::iter::repeat_n(
        ' ',
        GROWTH_AXIS_MAX_DIGITS.saturating_sub(axis0),
    ));
    let hlen = dict.len() + 1; // + '\n'
    let padlen = ARRAY_ALIGN - (MAGIC.len() + 2 + 2 + hlen) % ARRAY_ALIGN;
    let total_hlen = hlen + padlen;
    let mut out = Vec::with_capacity(10 + total_hlen);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    // Shape digits are bounded (u32), so the header always fits format 1.0's u16 length.
    out.extend_from_slice(&(total_hlen as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', padlen));
    out.push(b'\n');
    out
}

/// Encode `data` (row-major, `height × width`) as a `.npy` file.
pub(crate) fn write_f32(height: u32, width: u32, data: &[f32]) -> Vec<u8> {
    let mut out = header_f32(height, width);
    out.reserve(data.len() * 4);
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Element types we read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Dtype {
    F4,
    F8,
    U2,
    U1,
}

impl Dtype {
    pub(crate) fn size(self) -> usize {
        match self {
            Dtype::F4 => 4,
            Dtype::F8 => 8,
            Dtype::U2 => 2,
            Dtype::U1 => 1,
        }
    }
}

/// A parsed header: element type and byte order, layout, 2-D shape, and where data starts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Header {
    pub dtype: Dtype,
    pub big_endian: bool,
    pub fortran_order: bool,
    pub height: usize,
    pub width: usize,
    pub data_offset: usize,
}

fn bad(msg: impl std::fmt::Display) -> CodecError {
    CodecError::Unsupported(format!("invalid .npy file: {msg}"))
}

/// Parse the header (format 1.0, 2.0 or 3.0). The shape must be 2-D once unit axes at either
/// end are dropped: `(H, W)`, `(H, W, 1)`, `(1, H, W)`, `(1, 1, H, W)`.
pub(crate) fn parse_header(bytes: &[u8]) -> Result<Header, CodecError> {
    if !bytes.starts_with(MAGIC) {
        return Err(bad("missing magic"));
    }
    if bytes.len() < 10 {
        return Err(CodecError::Unsupported(
            "truncated .npy file: header cut off".into(),
        ));
    }
    let (hlen, start): (usize, usize) = match bytes[6] {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(CodecError::Unsupported(
                    "truncated .npy file: header cut off".into(),
                ));
            }
            let n = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
            (n as usize, 12)
        }
        v => return Err(bad(format!("unknown format version {v}.{}", bytes[7]))),
    };
    let end = start
        .checked_add(hlen)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| CodecError::Unsupported("truncated .npy file: header cut off".into()))?;
    let text = std::str::from_utf8(&bytes[start..end]).map_err(|_| bad("header is not text"))?;
    let dict = parse_dict(text)?;
    let mut descr = None;
    let mut fortran = None;
    let mut shape = None;
    for (k, v) in dict {
        match (k.as_str(), v) {
            ("descr", Value::Str(s)) => descr = Some(s),
            ("fortran_order", Value::Bool(b)) => fortran = Some(b),
            ("shape", Value::Tuple(t)) => shape = Some(t),
            (k, _) => return Err(bad(format!("unexpected header entry {k:?}"))),
        }
    }
    let descr = descr.ok_or_else(|| bad("header has no 'descr'"))?;
    let fortran_order = fortran.ok_or_else(|| bad("header has no 'fortran_order'"))?;
    let shape = shape.ok_or_else(|| bad("header has no 'shape'"))?;
    let (order, code) = match descr.as_bytes().first() {
        Some(b'<' | b'>' | b'|' | b'=') => (descr.as_bytes()[0], &descr[1..]),
        _ => (b'|', descr.as_str()),
    };
    let dtype = match code {
        "f4" => Dtype::F4,
        "f8" => Dtype::F8,
        "u2" => Dtype::U2,
        "u1" | "B" => Dtype::U1,
        _ => {
            return Err(CodecError::Unsupported(format!(
                "unsupported .npy dtype {descr:?}: expected float32, float64, uint16 or uint8"
            )));
        }
    };
    let big_endian = order == b'>' || (order == b'=' && cfg!(target_endian = "big"));
    let mut dims: &[usize] = &shape;
    while dims.len() > 2 && dims[0] == 1 {
        dims = &dims[1..];
    }
    while dims.len() > 2 && dims[dims.len() - 1] == 1 {
        dims = &dims[..dims.len() - 1];
    }
    if dims.len() != 2 {
        return Err(CodecError::Unsupported(format!(
            ".npy array has shape {shape:?}: a depth map must be (H, W) or (H, W, 1)"
        )));
    }
    Ok(Header {
        dtype,
        big_endian,
        fortran_order,
        height: dims[0],
        width: dims[1],
        data_offset: end,
    })
}

enum Value {
    Str(String),
    Bool(bool),
    Tuple(Vec<usize>),
}

/// A parser for the Python-literal dict numpy writes (`{'k': v, ...}` with string, bool and
/// int-tuple values); anything else is refused rather than guessed at.
fn parse_dict(text: &str) -> Result<Vec<(String, Value)>, CodecError> {
    let s = text.trim();
    let inner = s
        .strip_prefix('{')
        .and_then(|r| r.strip_suffix('}'))
        .ok_or_else(|| bad("header is not a dict"))?;
    let mut out = Vec::new();
    let mut rest = inner.trim_start();
    while !rest.is_empty() {
        let (key, r) = parse_str(rest)?;
        let r = r
            .trim_start()
            .strip_prefix(':')
            .ok_or_else(|| bad("expected ':' in header"))?;
        let r = r.trim_start();
        let (val, r) = if r.starts_with('\'') || r.starts_with('"') {
            let (v, r) = parse_str(r)?;
            (Value::Str(v), r)
        } else if let Some(r) = r.strip_prefix("True") {
            (Value::Bool(true), r)
        } else if let Some(r) = r.strip_prefix("False") {
            (Value::Bool(false), r)
        } else if let Some(r) = r.strip_prefix('(') {
            let close = r.find(')').ok_or_else(|| bad("unclosed shape tuple"))?;
            let mut dims = Vec::new();
            for part in r[..close].split(',') {
                let part = part.trim();
                if part.is_empty() {
                    continue;
                }
                let part = part.strip_suffix('L').unwrap_or(part);
                dims.push(
                    part.parse::<usize>()
                        .map_err(|_| bad(format!("bad dimension {part:?}")))?,
                );
            }
            (Value::Tuple(dims), &r[close + 1..])
        } else {
            return Err(bad("unsupported value in header"));
        };
        out.push((key, val));
        let r = r.trim_start();
        rest = match r.strip_prefix(',') {
            Some(r) => r.trim_start(),
            None if r.is_empty() => r,
            None => return Err(bad("expected ',' in header")),
        };
    }
    Ok(out)
}

fn parse_str(s: &str) -> Result<(String, &str), CodecError> {
    let q = s
        .chars()
        .next()
        .filter(|&c| c == '\'' || c == '"')
        .ok_or_else(|| bad("expected a quoted key"))?;
    let body = &s[1..];
    let close = body
        .find(q)
        .ok_or_else(|| bad("unterminated string in header"))?;
    Ok((body[..close].to_owned(), &body[close + 1..]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_matches_numpy_byte_for_byte() {
        // numpy 2.4: np.save(f, np.zeros((2, 3), '<f4')) → a 128-byte header.
        let h = header_f32(2, 3);
        assert_eq!(h.len(), 128);
        let dict = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }";
        let mut want = b"\x93NUMPY\x01\x00\x76\x00".to_vec();
        want.extend_from_slice(dict.as_bytes());
        want.extend(std::iter::repeat_n(b' ', 128 - 10 - dict.len() - 1));
        want.push(b'\n');
        assert_eq!(h, want);
        // 640×480 also lands on 128 bytes; header length 0x76 = 118.
        let h = header_f32(480, 640);
        assert_eq!(h.len(), 128);
        assert_eq!(&h[8..10], &[0x76, 0]);
        assert!(h.starts_with(b"\x93NUMPY\x01\x00\x76\x00{'descr': '<f4', 'fortran_order': False, 'shape': (480, 640), }"));
    }

    #[test]
    fn headers_are_always_aligned_and_parse_back() {
        for (h, w) in [
            (1, 1),
            (9, 10),
            (99999, 7),
            (u32::MAX, u32::MAX),
            (1234567, 1),
        ] {
            let b = header_f32(h, w);
            assert_eq!(b.len() % 64, 0, "{h}×{w}");
            assert_eq!(*b.last().unwrap(), b'\n');
            let p = parse_header(&b).unwrap();
            assert_eq!((p.height, p.width), (h as usize, w as usize));
            assert_eq!(p.dtype, Dtype::F4);
            assert!(!p.big_endian && !p.fortran_order);
            assert_eq!(p.data_offset, b.len());
        }
    }

    #[test]
    fn parses_other_writers_headers() {
        let mk = |dict: &str| {
            let mut b = b"\x93NUMPY\x01\x00".to_vec();
            b.extend_from_slice(&(dict.len() as u16).to_le_bytes());
            b.extend_from_slice(dict.as_bytes());
            b
        };
        let p = parse_header(&mk(
            "{'shape': (1, 1, 4, 5), 'fortran_order': True, 'descr': '>f8'}\n",
        ))
        .unwrap();
        assert_eq!(
            (p.height, p.width, p.dtype, p.big_endian, p.fortran_order),
            (4, 5, Dtype::F8, true, true)
        );
        let p = parse_header(&mk(
            "{\"descr\": \"|u1\", \"fortran_order\": False, \"shape\": (3, 2, 1)}",
        ))
        .unwrap();
        assert_eq!((p.height, p.width, p.dtype), (3, 2, Dtype::U1));
        assert!(
            parse_header(&mk(
                "{'descr': '<i4', 'fortran_order': False, 'shape': (3, 2), }"
            ))
            .is_err()
        );
        assert!(
            parse_header(&mk(
                "{'descr': '<f4', 'fortran_order': False, 'shape': (3, 2, 2), }"
            ))
            .is_err()
        );
        assert!(
            parse_header(&mk(
                "{'descr': '<f4', 'fortran_order': False, 'shape': (6,), }"
            ))
            .is_err()
        );
        assert!(parse_header(&mk("{'descr': '<f4', 'shape': (3, 2), }")).is_err());
        assert!(parse_header(&mk("[1, 2]")).is_err());
        assert!(parse_header(b"\x93NUMPY\x01\x00\xff\xff{").is_err());
    }
}
