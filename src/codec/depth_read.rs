//! Depth-map and ground-truth readers: 16/8-bit gray PNG, single-channel TIFF (float32,
//! float64, float16, uint16, uint8; any compression the `tiff` crate reads, LZW included),
//! OpenEXR and `.npy`, sniffed from the bytes and read under the same limits as images.
//!
//! Integer samples (8 or 16 bit) are scaled the same way whatever the container: counts ×
//! the scale, which is the caller's ([`decode_depth`](super::decode_depth)), or, for
//! [`read_depth`](super::read_depth), the file's own aquadepth metadata or the caller's stated
//! scale, checked against each other; with neither the read fails naming the parameter. Float
//! samples are taken as they are (non-finite values stay non-finite, for the evaluation to
//! exclude).

use std::io::Cursor;

use exr::prelude::{FlatSamples, ReadChannels, ReadLayers};
use image::ColorType;

use super::decode::{self, check_alloc, check_dims, guarded};
use super::meta::StoredMeta;
use super::sniff::{self, Sniffed};
use super::{CodecError, DecodeLimits, DepthFile, DepthReadOptions, npy};
use crate::depth::DepthMap;

/// What [`decode_depth`](super::decode_depth) accepts, as worded in error messages.
const DEPTH_FORMATS: &str = "a depth map (16/8-bit gray PNG, single-channel TIFF, OpenEXR or .npy)";

/// Relative tolerance within which a stated scale agrees with the file's own: users type
/// rounded values (`1.5259e-5` for 1/65535); a real contradiction is off by orders of magnitude.
const SCALE_AGREEMENT: f64 = 1e-3;

/// Where the factor for integer samples comes from.
enum ScaleRule<'a> {
    /// The caller's, metadata not consulted ([`decode_depth`](super::decode_depth)).
    Raw(f64),
    /// The file's metadata and/or the caller's stated scale ([`read_depth`](super::read_depth)).
    Resolve { stated: Option<f64>, param: &'a str },
}

impl ScaleRule<'_> {
    /// The factor for `bits`-bit integer samples of a `container` file whose aquadepth
    /// metadata is `meta`.
    fn factor(
        &self,
        meta: Option<&StoredMeta>,
        container: &str,
        bits: u32,
    ) -> Result<f64, CodecError> {
        let (stated, param) = match self {
            ScaleRule::Raw(s) => return Ok(*s),
            ScaleRule::Resolve { stated, param } => (*stated, *param),
        };
        let own = meta.map(StoredMeta::png16).transpose()?.flatten();
        match (own, stated) {
            (Some(own), Some(s)) => {
                let f = own.depth_per_count();
                if (s - f).abs() > SCALE_AGREEMENT * f {
                    return Err(CodecError::Contradicts(format!(
                        "{param} = {s} contradicts the file's own aquadepth metadata, which says \
                         {f} per count ({own:?}); leave {param} out to use the file's"
                    )));
                }
                Ok(f)
            }
            (Some(own), None) => Ok(own.depth_per_count()),
            (None, Some(s)) => Ok(s),
            (None, None) if meta.is_some() => Err(CodecError::Unsupported(format!(
                "this {container} has aquadepth metadata but no png16 scale \
                 (aquadepth:png16-max or aquadepth:png16-per-count)"
            ))),
            (None, None) => Err(CodecError::NeedsParameter(format!(
                "this {container} holds {bits}-bit integer samples and no aquadepth metadata, so \
                 its unit is unknown: give {param} (depth per count, e.g. 0.001 for millimetres \
                 or 1/256 = 0.00390625 for KITTI-style files)"
            ))),
        }
    }
}

fn check_scale(scale: f64, name: &str) -> Result<(), CodecError> {
    if scale.is_finite() && scale > 0.0 {
        Ok(())
    } else {
        Err(CodecError::BadParameter(format!(
            "{name} must be a positive finite number, got {scale}"
        )))
    }
}

/// See [`decode_depth`](super::decode_depth).
pub(crate) fn decode_depth(
    bytes: &[u8],
    scale: f64,
    limits: &DecodeLimits,
) -> Result<DepthMap, CodecError> {
    check_scale(scale, "gt_scale")?;
    Ok(decode(bytes, &ScaleRule::Raw(scale), limits)?.0)
}

/// See [`read_depth`](super::read_depth).
pub(crate) fn read_depth(
    bytes: &[u8],
    opts: &DepthReadOptions<'_>,
    limits: &DecodeLimits,
) -> Result<DepthFile, CodecError> {
    if let Some(s) = opts.scale {
        check_scale(s, opts.scale_param)?;
    }
    let rule = ScaleRule::Resolve {
        stated: opts.scale,
        param: opts.scale_param,
    };
    let (map, meta) = decode(bytes, &rule, limits)?;
    let own = meta
        .as_ref()
        .map(StoredMeta::convention)
        .transpose()?
        .flatten();
    let convention = match (opts.convention, own) {
        (Some(stated), Some(own)) if stated != own => {
            return Err(CodecError::Contradicts(format!(
                "{} is {} but the file's own aquadepth metadata says its values are {}",
                opts.convention_param,
                stated.name(),
                own.name()
            )));
        }
        (stated, own) => stated.or(own),
    };
    Ok(DepthFile {
        map,
        convention,
        meta,
    })
}

/// Sniff and read, scaling integer samples by `rule`; also the file's aquadepth metadata (PNG
/// text chunks, EXR attributes), if any.
fn decode(
    bytes: &[u8],
    rule: &ScaleRule<'_>,
    limits: &DecodeLimits,
) -> Result<(DepthMap, Option<StoredMeta>), CodecError> {
    match sniff::sniff(bytes) {
        Some(Sniffed::Png) => {
            let meta = StoredMeta::from_pairs(sniff::png_text_chunks(bytes));
            let map = png(bytes, rule, meta.as_ref(), limits)?;
            Ok((map, meta))
        }
        Some(Sniffed::Tiff) => {
            guarded("TIFF depth map", || tiff(bytes, rule, limits)).map(|m| (m, None))
        }
        Some(Sniffed::Exr) => guarded("OpenEXR depth map", || exr(bytes, limits)),
        Some(Sniffed::Npy) => {
            guarded(".npy depth map", || npy(bytes, rule, limits)).map(|m| (m, None))
        }
        _ => Err(sniff::not_supported(bytes, DEPTH_FORMATS)),
    }
}

fn png(
    bytes: &[u8],
    rule: &ScaleRule<'_>,
    meta: Option<&StoredMeta>,
    limits: &DecodeLimits,
) -> Result<DepthMap, CodecError> {
    // Output is 4 bytes per pixel besides the decoded buffer.
    let n = decode::decode_native(bytes, limits, &[Sniffed::Png], DEPTH_FORMATS, 4)?;
    let data: Vec<f32> = match n.color {
        ColorType::L16 => {
            let k = rule.factor(meta, "16-bit PNG", 16)?;
            n.buf
                .chunks_exact(2)
                .map(|s| (f64::from(u16::from_ne_bytes([s[0], s[1]])) * k) as f32)
                .collect()
        }
        ColorType::L8 => {
            let k = rule.factor(meta, "8-bit PNG", 8)?;
            n.buf.iter().map(|&v| (f64::from(v) * k) as f32).collect()
        }
        ColorType::Rgb8 if meta.is_some_and(|m| m.get("aquadepth:colormap").is_some()) => {
            return Err(CodecError::Unsupported(
                "this PNG is an aquadepth colormap (colours for people, not depth values): \
                 ask /depth for png16, exr or npy"
                    .into(),
            ));
        }
        other => {
            return Err(CodecError::Unsupported(format!(
                "a depth PNG must be single-channel gray (8 or 16 bit); this one is {}",
                color_name(other)
            )));
        }
    };
    Ok(DepthMap::new(n.width, n.height, data))
}

fn color_name(c: ColorType) -> &'static str {
    match c {
        ColorType::La8 | ColorType::La16 => "gray + alpha",
        ColorType::Rgb8 | ColorType::Rgb16 | ColorType::Rgb32F => "RGB",
        ColorType::Rgba8 | ColorType::Rgba16 | ColorType::Rgba32F => "RGBA",
        _ => "another layout",
    }
}

fn tiff_err(e: tiff::TiffError) -> CodecError {
    match e {
        tiff::TiffError::LimitsExceeded => {
            CodecError::TooLarge("TIFF depth map is over the decoder memory limit".into())
        }
        tiff::TiffError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            CodecError::Unsupported(format!("truncated TIFF: {io}"))
        }
        tiff::TiffError::UnsupportedError(u) => {
            CodecError::Unsupported(format!("unsupported kind of TIFF: {u}"))
        }
        other => CodecError::Unsupported(format!("corrupt TIFF: {other}")),
    }
}

fn tiff(bytes: &[u8], rule: &ScaleRule<'_>, limits: &DecodeLimits) -> Result<DepthMap, CodecError> {
    let what = "TIFF depth map";
    let mut limit = tiff::decoder::Limits::default();
    let max = usize::try_from(limits.max_alloc_bytes).unwrap_or(usize::MAX);
    limit.decoding_buffer_size = max;
    limit.intermediate_buffer_size = max;
    limit.ifd_value_size = limit.ifd_value_size.min(max);
    let mut dec = tiff::decoder::Decoder::new(Cursor::new(bytes))
        .map_err(tiff_err)?
        .with_limits(limit);
    let (w, h) = dec.dimensions().map_err(tiff_err)?;
    check_dims(w.into(), h.into(), limits, what)?;
    let bits = match dec.colortype().map_err(tiff_err)? {
        tiff::ColorType::Gray(bits) => bits,
        other => {
            return Err(CodecError::Unsupported(format!(
                "a depth TIFF must have one channel; this one is {other:?}"
            )));
        }
    };
    let pixels = u64::from(w) * u64::from(h);
    // Decoded samples plus the f32 output.
    check_alloc(pixels * (u64::from(bits).div_ceil(8) + 4), limits, what)?;
    let data: Vec<f32> = match dec.read_image().map_err(tiff_err)? {
        tiff::decoder::DecodingResult::F32(v) => v,
        tiff::decoder::DecodingResult::F64(v) => v.into_iter().map(|x| x as f32).collect(),
        tiff::decoder::DecodingResult::F16(v) => v.into_iter().map(|x| x.to_f32()).collect(),
        tiff::decoder::DecodingResult::U16(v) => {
            let k = rule.factor(None, "16-bit TIFF", 16)?;
            v.into_iter().map(|x| (f64::from(x) * k) as f32).collect()
        }
        tiff::decoder::DecodingResult::U8(v) if bits == 8 => {
            let k = rule.factor(None, "8-bit TIFF", 8)?;
            v.into_iter().map(|x| (f64::from(x) * k) as f32).collect()
        }
        _ => {
            return Err(CodecError::Unsupported(format!(
                "unsupported depth TIFF sample type ({bits}-bit): expected float32/64/16, \
                 uint16 or uint8"
            )));
        }
    };
    if data.len() != pixels as usize {
        return Err(CodecError::Unsupported(format!(
            "corrupt TIFF: {} samples for {w}×{h}",
            data.len()
        )));
    }
    Ok(DepthMap::new(w, h, data))
}

/// Which channel of an EXR holds depth: `Z`, else one `*.Z` (a layered file), else the only
/// channel, else `Y`, else `R`.
fn pick_channel(names: &[String]) -> Option<usize> {
    let find = |n: &str| names.iter().position(|c| c == n);
    let dotted: Vec<usize> = (0..names.len())
        .filter(|&i| names[i].ends_with(".Z"))
        .collect();
    find("Z")
        .or(if dotted.len() == 1 {
            Some(dotted[0])
        } else {
            None
        })
        .or(if names.len() == 1 { Some(0) } else { None })
        .or_else(|| find("Y"))
        .or_else(|| find("R"))
}

fn exr_err(e: exr::error::Error) -> CodecError {
    match e {
        exr::error::Error::NotSupported(m) => {
            CodecError::Unsupported(format!("unsupported kind of OpenEXR: {m}"))
        }
        exr::error::Error::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            CodecError::Unsupported(format!("truncated OpenEXR: {io}"))
        }
        other => CodecError::Unsupported(format!("corrupt OpenEXR: {other}")),
    }
}

fn exr(bytes: &[u8], limits: &DecodeLimits) -> Result<(DepthMap, Option<StoredMeta>), CodecError> {
    let what = "OpenEXR depth map";
    // Headers first: every layer's size and channel count against the limits.
    let meta =
        exr::meta::MetaData::read_from_buffered(Cursor::new(bytes), false).map_err(exr_err)?;
    for h in &meta.headers {
        let (w, hh) = (h.layer_size.0 as u64, h.layer_size.1 as u64);
        check_dims(w, hh, limits, what)?;
        let channels = h.channels.list.len() as u64;
        check_alloc(w * hh * 4 * (channels + 1), limits, what)?;
    }
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(Cursor::new(bytes))
        .map_err(exr_err)?;
    let text =
        |attrs: &std::collections::HashMap<exr::prelude::Text, exr::prelude::AttributeValue>| {
            attrs
                .iter()
                .filter_map(|(k, v)| match v {
                    exr::prelude::AttributeValue::Text(t) => Some((k.to_string(), t.to_string())),
                    _ => None,
                })
                .collect::<Vec<_>>()
        };
    let mut pairs = text(&image.layer_data.attributes.other);
    pairs.extend(text(&image.attributes.other));
    let meta = StoredMeta::from_pairs(pairs);
    let layer = image.layer_data;
    let (w, h) = (layer.size.0, layer.size.1);
    let names: Vec<String> = layer
        .channel_data
        .list
        .iter()
        .map(|c| c.name.to_string())
        .collect();
    let idx = pick_channel(&names).ok_or_else(|| {
        CodecError::Unsupported(format!(
            "OpenEXR has no depth channel: expected Z (or a single channel, Y or R), found {}",
            names.join(", ")
        ))
    })?;
    let ch = &layer.channel_data.list[idx];
    if ch.sampling.0 != 1 || ch.sampling.1 != 1 {
        return Err(CodecError::Unsupported(format!(
            "OpenEXR channel {} is subsampled; depth must be full resolution",
            names[idx]
        )));
    }
    let data: Vec<f32> = match &ch.sample_data {
        FlatSamples::F32(v) => v.clone(),
        FlatSamples::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
        FlatSamples::U32(v) => v.iter().map(|&x| x as f32).collect(),
    };
    let (wu, hu) = (
        u32::try_from(w).map_err(|_| CodecError::TooLarge("OpenEXR too wide".into()))?,
        u32::try_from(h).map_err(|_| CodecError::TooLarge("OpenEXR too tall".into()))?,
    );
    if data.len() != w * h {
        return Err(CodecError::Unsupported(format!(
            "corrupt OpenEXR: {} samples for {w}×{h}",
            data.len()
        )));
    }
    Ok((DepthMap::new(wu, hu, data), meta))
}

fn npy(bytes: &[u8], rule: &ScaleRule<'_>, limits: &DecodeLimits) -> Result<DepthMap, CodecError> {
    let what = ".npy depth map";
    let hdr = npy::parse_header(bytes)?;
    let (w, h) = (hdr.width, hdr.height);
    check_dims(w as u64, h as u64, limits, what)?;
    let (wu, hu) = (
        u32::try_from(w).map_err(|_| CodecError::TooLarge(".npy array too wide".into()))?,
        u32::try_from(h).map_err(|_| CodecError::TooLarge(".npy array too tall".into()))?,
    );
    let n = w * h; // ≤ max_pixels, so no overflow
    check_alloc(n as u64 * 4, limits, what)?;
    let size = hdr.dtype.size();
    let body = &bytes[hdr.data_offset..];
    let need = n * size;
    if body.len() != need {
        return Err(CodecError::Unsupported(if body.len() < need {
            format!(
                "truncated .npy file: {} data bytes for {h}×{w} (need {need})",
                body.len()
            )
        } else {
            format!(
                "invalid .npy file: {} data bytes for {h}×{w} (expected {need})",
                body.len()
            )
        }));
    }
    let be = hdr.big_endian;
    let k = match hdr.dtype {
        npy::Dtype::U2 => rule.factor(None, ".npy of uint16", 16)?,
        npy::Dtype::U1 => rule.factor(None, ".npy of uint8", 8)?,
        npy::Dtype::F4 | npy::Dtype::F8 => 1.0,
    };
    let value = |s: &[u8]| -> f32 {
        match hdr.dtype {
            npy::Dtype::F4 => {
                let a = [s[0], s[1], s[2], s[3]];
                if be {
                    f32::from_be_bytes(a)
                } else {
                    f32::from_le_bytes(a)
                }
            }
            npy::Dtype::F8 => {
                let a = [s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7]];
                (if be {
                    f64::from_be_bytes(a)
                } else {
                    f64::from_le_bytes(a)
                }) as f32
            }
            npy::Dtype::U2 => {
                let a = [s[0], s[1]];
                let v = if be {
                    u16::from_be_bytes(a)
                } else {
                    u16::from_le_bytes(a)
                };
                (f64::from(v) * k) as f32
            }
            npy::Dtype::U1 => (f64::from(s[0]) * k) as f32,
        }
    };
    let data: Vec<f32> = if hdr.fortran_order {
        // Column-major: element (r, c) is at index c·H + r.
        let mut out = vec![0f32; n];
        for (i, s) in body.chunks_exact(size).enumerate() {
            let (c, r) = (i / h, i % h);
            out[r * w + c] = value(s);
        }
        out
    } else {
        body.chunks_exact(size).map(value).collect()
    };
    Ok(DepthMap::new(wu, hu, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exr_channel_choice() {
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        assert_eq!(pick_channel(&s(&["B", "G", "R", "Z"])), Some(3));
        assert_eq!(pick_channel(&s(&["A", "view.Depth.Z"])), Some(1));
        assert_eq!(pick_channel(&s(&["depth"])), Some(0));
        assert_eq!(pick_channel(&s(&["A", "Y"])), Some(1));
        assert_eq!(pick_channel(&s(&["B", "G", "R"])), Some(2));
        assert_eq!(pick_channel(&s(&["A", "B"])), None);
    }
}
