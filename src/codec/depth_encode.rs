//! Depth-map encodings (SPEC §2 table): png16, exr, npy, colormap, each PNG/EXR carrying the
//! map's description ([`super::meta`]).

use std::io::Cursor;

use exr::prelude::{
    AnyChannel, AnyChannels, AttributeValue, Encoding, FlatSamples, Image, Layer, LayerAttributes,
    SmallVec, Text, WritableImage,
};
use multiversion::multiversion;

use super::meta::{self, DepthMeta, Png16Scale};
use super::{CodecError, DepthFormat, encode, npy};
use crate::depth::DepthMap;

/// EXR compression: none, in scanline blocks. Lossless, so values come back bit-exact; a
/// float depth map is mantissa noise to a compressor: on a 968×608 FLSea map ZIP16 saved 8.7 %
/// for ~200× the time, RLE nothing (`docs/benchmarks.md`, "Encoder settings").
pub const EXR_ENCODING: Encoding = Encoding::UNCOMPRESSED;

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
    let w = map.width as usize;
    encode::png_rows(
        map.width,
        map.height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &png_text(meta.entries("png16", None)),
        |y, out| meta.png16.levels_be(&map.data[y * w..(y + 1) * w], out),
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

/// The colour-table index of every sample over `lo..hi`:
/// `round_ties_even(clamp((d − lo)·(255/(hi − lo)), 0, 255))`, 0 for a non-finite sample or
/// when `hi ≤ lo` (rounding a value clamped to [0, 255] equals clamping the rounded value,
/// so this is exact; f64, so no sample lands on the other side of a rounding tie).
/// Compiled for AVX2 besides the baseline and chosen at run time (`multiversion`).
#[multiversion(targets("x86_64+avx2"))]
pub(crate) fn colormap_indices(data: &[f32], lo: f32, hi: f32) -> Vec<u8> {
    colormap_indices_impl(data, lo, hi)
}

/// Plain arithmetic on every lane (no branch, no saturating cast), so it vectorises.
#[inline(always)]
fn colormap_indices_impl(data: &[f32], lo: f32, hi: f32) -> Vec<u8> {
    let (lo64, span) = (f64::from(lo), f64::from(hi) - f64::from(lo));
    if span.is_nan() || span <= 0.0 {
        return vec![0; data.len()];
    }
    let per_unit = 255.0 / span;
    data.iter()
        .map(|&d| {
            let t = ((f64::from(d) - lo64) * per_unit).clamp(0.0, 255.0);
            (meta::rounded_u16(t) & meta::finite_mask(d)) as u8
        })
        .collect()
}

/// Inferno over the map's own finite min..max (min → the dark end; taken from
/// `meta.finite_range` when the caller has it). A constant map, and every non-finite pixel,
/// gets the colour for 0. The text chunks state the colour scale.
fn colormap(map: &DepthMap, meta: &DepthMeta) -> Result<Vec<u8>, CodecError> {
    let lut = inferno_lut();
    let (lo, hi) = meta
        .finite_range
        .or_else(|| map.finite_range())
        .unwrap_or((0.0, 0.0));
    let idx = colormap_indices(&map.data, lo, hi);
    let w = map.width as usize;
    encode::png_rows(
        map.width,
        map.height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &png_text(meta.entries("colormap", Some((lo, hi)))),
        |y, out| {
            for (o, &i) in out.chunks_exact_mut(3).zip(&idx[y * w..(y + 1) * w]) {
                o.copy_from_slice(&lut[usize::from(i)]);
            }
        },
    )
}

/// The map as an inferno RGB image over its own finite min..max, as the `colormap` encoding
/// draws it (for viewers that get frames as PNG or JPEG).
pub fn colormap_rgb(map: &DepthMap) -> image::RgbImage {
    let lut = inferno_lut();
    let (lo, hi) = map.finite_range().unwrap_or((0.0, 0.0));
    let idx = colormap_indices(&map.data, lo, hi);
    let mut data = Vec::with_capacity(idx.len() * 3);
    for &i in &idx {
        data.extend_from_slice(&lut[usize::from(i)]);
    }
    image::RgbImage::from_raw(map.width, map.height, data).expect("3 bytes a pixel")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colormap_rgb_draws_what_the_colormap_encoding_draws() {
        let data: Vec<f32> = (0..48)
            .map(|i| if i == 5 { f32::NAN } else { i as f32 * 0.3 })
            .collect();
        let map = DepthMap::new(8, 6, data);
        let png = colormap(&map, &DepthMeta::inverse_relative("test", 4.0)).unwrap();
        let decoded = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(colormap_rgb(&map), decoded);
    }

    #[test]
    fn fast_rounding_is_round_ties_even() {
        let mut cases = vec![
            0.0,
            0.5,
            1.5,
            2.5,
            254.5,
            255.0,
            65534.5,
            65535.0,
            1e-300,
            0.49999999999999994,
        ];
        let mut x = 0.123_f64;
        for _ in 0..100_000 {
            x = (x * 7919.0 + 0.377).fract();
            cases.push(x * 65535.0);
            cases.push((x * 65535.0).floor() + 0.5);
        }
        for v in cases {
            assert_eq!(meta::round_ties_even_small(v), v.round_ties_even(), "{v}");
        }
        assert!(meta::round_ties_even_small(f64::NAN).is_nan());
    }

    #[test]
    fn bulk_levels_equal_the_per_sample_quantiser() {
        let data: Vec<f32> = (0..5000)
            .map(|i| match i % 7 {
                0 => f32::NAN,
                1 => f32::INFINITY,
                2 => -1.0,
                _ => i as f32 * 0.37,
            })
            .collect();
        for scale in [Png16Scale::FullScale(1000.0), Png16Scale::PerCount(0.001)] {
            let mut out = vec![0u8; data.len() * 2];
            scale.levels_be(&data, &mut out);
            for (o, &d) in out.chunks_exact(2).zip(&data) {
                assert_eq!(u16::from_be_bytes([o[0], o[1]]), scale.level(d), "{d}");
            }
        }
    }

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
    fn bulk_colour_indices_equal_the_per_sample_formula() {
        let data: Vec<f32> = (0..20_000)
            .map(|i| match i % 11 {
                0 => f32::NAN,
                1 => f32::NEG_INFINITY,
                2 => -3.0,
                3 => 1e9,
                // Exact ties of (d − lo)/span·255 and their neighbours.
                4 => 0.25 + (i % 256) as f32 / 255.0 * 2.0 + 1.0 / 510.0 * 2.0,
                _ => 0.25 + (i as f32 * 0.618_034).fract() * 2.0,
            })
            .collect();
        let (lo, hi) = (0.25f32, 2.25f32);
        let (lo64, span) = (f64::from(lo), f64::from(hi) - f64::from(lo));
        let want: Vec<u8> = data
            .iter()
            .map(|&d| {
                let t = ((f64::from(d) - lo64) * (255.0 / span)).clamp(0.0, 255.0);
                if d.is_finite() {
                    t.round_ties_even() as u8
                } else {
                    0
                }
            })
            .collect();
        assert_eq!(colormap_indices(&data, lo, hi), want);
        assert_eq!(colormap_indices_impl(&data, lo, hi), want);
        assert!(colormap_indices(&data, 1.0, 1.0).iter().all(|&i| i == 0));
    }

    #[test]
    fn a_given_range_is_the_maps_own() {
        let data: Vec<f32> = (0..64 * 9)
            .map(|i| {
                if i % 7 == 0 {
                    f32::NAN
                } else {
                    (i as f32 * 0.37).sin() + 2.0
                }
            })
            .collect();
        let map = DepthMap::new(64, 9, data);
        let meta = DepthMeta::inverse_relative("test", 4.0);
        let given = DepthMeta {
            finite_range: map.finite_range(),
            ..meta.clone()
        };
        let computed = colormap(&map, &meta).unwrap();
        assert_eq!(colormap(&map, &given).unwrap(), computed);
        // And it is what the scale follows: another range gives another image.
        let other = DepthMeta {
            finite_range: Some((0.0, 4.0)),
            ..meta
        };
        assert_ne!(colormap(&map, &other).unwrap(), computed);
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
