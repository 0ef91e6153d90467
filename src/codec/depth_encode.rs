//! Depth-map encodings (SPEC §2 table): png16, exr, npy, colormap, each PNG/EXR carrying the
//! map's description ([`super::meta`]).

use std::io::Cursor;

use exr::prelude::{
    AnyChannel, AnyChannels, AttributeValue, Encoding, FlatSamples, Image, Layer, LayerAttributes,
    SmallVec, Text, WritableImage,
};

use super::meta::{self, DepthMeta, Png16Scale};
use super::{CodecError, DepthFormat, encode, npy};
use crate::depth::DepthMap;

/// EXR compression: none, in scanline blocks. Lossless, so values come back bit-exact; a
/// float depth map is mantissa noise to a compressor: on a 968×608 FLSea map ZIP16 saved 8.7 %
/// for ~200× the time, RLE nothing (`docs/benchmarks.md`, "Encoder settings").
pub const EXR_ENCODING: Encoding = Encoding::UNCOMPRESSED;

/// Row filter of png16 maps: Paeth, the smallest file (as small as adaptive) at no measured
/// cost over Sub/Up (`docs/benchmarks.md`, "Encoder settings").
pub const PNG16_FILTER: png::Filter = png::Filter::Paeth;

/// Row filter of colormap PNGs: Paeth, for the same reason.
pub const COLORMAP_FILTER: png::Filter = png::Filter::Paeth;

/// The png16 step in depth units per grey level: `range_max / 65535`. Reading a png16 file
/// back with this as `gt_scale` recovers the depth (to within half a step).
pub fn png16_scale(range_max: f32) -> f64 {
    Png16Scale::FullScale(range_max).depth_per_count()
}

/// The png16 quantiser: `round(clamp(d / range_max, 0, 1)·65535)`, non-finite → 0. Ties
/// round to even, as IEEE arithmetic and numpy's `round` do, so an independent numpy
/// implementation produces identical files.
#[inline]
pub fn png16_level(d: f32, range_max: f32) -> u16 {
    Png16Scale::FullScale(range_max).level(d)
}

/// See [`encode_depth`](super::encode_depth).
pub(crate) fn encode_depth(
    map: &DepthMap,
    format: DepthFormat,
    meta: &DepthMeta,
) -> Result<Vec<u8>, CodecError> {
    let n = map.width as usize * map.height as usize;
    if n == 0 {
        return Err(CodecError::Unusable(format!(
            "cannot encode an empty {}×{} depth map",
            map.width, map.height
        )));
    }
    if map.data.len() != n {
        return Err(CodecError::Encode(format!(
            "depth map holds {} values for {}×{}",
            map.data.len(),
            map.width,
            map.height
        )));
    }
    match format {
        DepthFormat::Png16 => png16(map, meta),
        DepthFormat::Exr => exr(map, meta),
        DepthFormat::Npy => Ok(npy::write_f32(map.height, map.width, &map.data)),
        DepthFormat::Colormap => colormap(map, meta),
    }
}

/// PNG text chunks: `Software`, then the aquadepth entries.
fn png_text(entries: Vec<(String, String)>) -> Vec<(String, String)> {
    let mut text = vec![("Software".to_string(), meta::software())];
    text.extend(entries);
    text
}

fn png16(map: &DepthMap, meta: &DepthMeta) -> Result<Vec<u8>, CodecError> {
    meta.check_png16()?;
    let scale = meta.png16;
    // PNG stores 16-bit samples big-endian.
    let mut buf = Vec::with_capacity(map.data.len() * 2);
    for &d in &map.data {
        buf.extend_from_slice(&scale.level(d).to_be_bytes());
    }
    encode::png(
        &buf,
        map.width,
        map.height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        PNG16_FILTER,
        &png_text(meta.entries("png16", None)),
    )
}

fn exr(map: &DepthMap, meta: &DepthMeta) -> Result<Vec<u8>, CodecError> {
    let channel = AnyChannel::new("Z", FlatSamples::F32(map.data.clone()));
    let mut attributes = LayerAttributes {
        software_name: Text::new_or_none(meta::software()),
        ..LayerAttributes::default()
    };
    for (k, v) in meta.entries("exr", None) {
        // Entries are ASCII (see `meta`), so the conversion cannot fail.
        if let (Some(k), Some(v)) = (Text::new_or_none(&k), Text::new_or_none(&v)) {
            attributes.other.insert(k, AttributeValue::Text(v));
        }
    }
    let layer = Layer::new(
        (map.width as usize, map.height as usize),
        attributes,
        EXR_ENCODING,
        AnyChannels::sort(SmallVec::from_vec(vec![channel])),
    );
    let mut out = Cursor::new(Vec::with_capacity(map.data.len() * 4 + 4096));
    // Single-threaded: request work already runs on a bounded CPU pool sized to the cores.
    Image::from_layer(layer)
        .write()
        .non_parallel()
        .to_buffered(&mut out)
        .map_err(|e| CodecError::Encode(format!("EXR: {e}")))?;
    Ok(out.into_inner())
}

/// 256-entry inferno table: output is 8-bit, so finer steps would not change a pixel.
fn inferno_lut() -> [[u8; 3]; 256] {
    let mut lut = [[0u8; 3]; 256];
    for (i, e) in lut.iter_mut().enumerate() {
        let c = colorous::INFERNO.eval_continuous(i as f64 / 255.0);
        *e = [c.r, c.g, c.b];
    }
    lut
}

/// Inferno over the map's own finite min..max (min → the dark end). A constant map, and
/// every non-finite pixel, gets the colour for 0. The text chunks state the colour scale.
fn colormap(map: &DepthMap, meta: &DepthMeta) -> Result<Vec<u8>, CodecError> {
    let lut = inferno_lut();
    let (lo, hi) = map.finite_range().unwrap_or((0.0, 0.0));
    let span = f64::from(hi) - f64::from(lo);
    let mut rgb = Vec::with_capacity(map.data.len() * 3);
    for &d in &map.data {
        let idx = if d.is_finite() && span > 0.0 {
            ((f64::from(d) - f64::from(lo)) / span * 255.0)
                .round_ties_even()
                .clamp(0.0, 255.0) as usize
        } else {
            0
        };
        rgb.extend_from_slice(&lut[idx]);
    }
    encode::png(
        &rgb,
        map.width,
        map.height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        COLORMAP_FILTER,
        &png_text(meta.entries("colormap", Some((lo, hi)))),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png16_levels_follow_the_spec_formula() {
        assert_eq!(png16_level(0.0, 1.0), 0);
        assert_eq!(png16_level(1.0, 1.0), 65535);
        assert_eq!(png16_level(2.0, 1.0), 65535);
        assert_eq!(png16_level(-0.5, 1.0), 0);
        assert_eq!(png16_level(f32::NAN, 1.0), 0);
        assert_eq!(png16_level(f32::INFINITY, 1.0), 0);
        assert_eq!(png16_level(f32::NEG_INFINITY, 1.0), 0);
        assert_eq!(png16_level(0.5, 1.0), 32768); // 32767.5: tie to even
        assert_eq!(png16_level(5.0, 10.0), 32768);
        assert_eq!(png16_level(1.5, 5.0), 19660); // 19660.5: tie to even (numpy agrees)
        assert_eq!(png16_level(1.0 / 65535.0, 1.0), 1);
        assert_eq!(png16_level(0.4999 / 65535.0, 1.0), 0);
    }

    #[test]
    fn lut_endpoints_are_inferno_endpoints() {
        let lut = inferno_lut();
        let c0 = colorous::INFERNO.eval_continuous(0.0);
        let c1 = colorous::INFERNO.eval_continuous(1.0);
        assert_eq!(lut[0], [c0.r, c0.g, c0.b]);
        assert_eq!(lut[255], [c1.r, c1.g, c1.b]);
    }
}
