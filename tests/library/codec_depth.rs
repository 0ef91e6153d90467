//! Depth encodings (png16, exr, npy, colormap) and the depth/ground-truth readers: every
//! encoding round-trips through `decode_depth`, the files are what other tools expect, and
//! malformed or oversized inputs are refused with the right error.

use std::io::Cursor;
use std::time::{Duration, Instant};

use aquadepth::ErrorKind;
use aquadepth::codec::{
    CodecError, DEFAULT_GT_SCALE, DecodeLimits, DepthFormat, DepthMeta, decode_depth, encode_depth,
    png16_scale, read_depth_file,
};
use aquadepth::depth::DepthMap;
use exr::prelude::{ReadChannels, ReadLayers};

fn limits() -> DecodeLimits {
    DecodeLimits::default()
}

/// A smooth map with a few awkward values mixed in.
fn map(w: u32, h: u32) -> DepthMap {
    let data = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            0.05 + 0.9 * ((x * 0.37).sin() * 0.5 + 0.5) * (y + 1.0) / h as f32
        })
        .collect();
    DepthMap::new(w, h, data)
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn err_of<T: std::fmt::Debug>(r: Result<T, CodecError>) -> CodecError {
    match r {
        Ok(v) => panic!("expected an error, got {v:?}"),
        Err(e) => e,
    }
}

#[test]
fn png16_round_trips_exactly_on_the_grid() {
    let range_max = 10.0f32;
    let levels: Vec<u16> = vec![
        0, 1, 2, 1000, 32767, 32768, 65534, 65535, 12345, 54321, 7, 9,
    ];
    let data: Vec<f32> = levels
        .iter()
        .map(|&k| (f64::from(k) * png16_scale(range_max)) as f32)
        .collect();
    let m = DepthMap::new(4, 3, data.clone());
    let bytes = encode_depth(
        &m,
        DepthFormat::Png16,
        &DepthMeta::inverse_relative("test", range_max),
    )
    .unwrap();
    let back = decode_depth(&bytes, png16_scale(range_max), &limits()).unwrap();
    assert_eq!((back.width, back.height), (4, 3));
    assert_eq!(bits(&back.data), bits(&data));
    // An independent reader sees a 16-bit gray PNG holding exactly those levels.
    let img = image::load_from_memory(&bytes).unwrap();
    assert_eq!(img.color(), image::ColorType::L16);
    assert_eq!(img.into_luma16().into_raw(), levels);
}

#[test]
fn png16_quantises_clamps_and_zeroes_non_finite() {
    let range_max = 2.0f32;
    let data = vec![
        0.3,
        1.0,
        2.0,
        2.5,
        -1.0,
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
    ];
    let m = DepthMap::new(8, 1, data.clone());
    let bytes = encode_depth(
        &m,
        DepthFormat::Png16,
        &DepthMeta::inverse_relative("test", range_max),
    )
    .unwrap();
    let levels = image::load_from_memory(&bytes)
        .unwrap()
        .into_luma16()
        .into_raw();
    assert_eq!(levels, vec![9830, 32768, 65535, 65535, 0, 0, 0, 0]); // 0.15·65535 = 9830.25
    let back = decode_depth(&bytes, png16_scale(range_max), &limits()).unwrap();
    let step = png16_scale(range_max) as f32;
    assert!((back.data[0] - 0.3).abs() <= step / 2.0);
    assert_eq!(back.data[2], 2.0);
    assert_eq!(back.data[3], 2.0);
    assert_eq!(&back.data[4..], &[0.0; 4]);
    // The whole map comes back within half a step.
    let m = map(64, 32);
    let bytes = encode_depth(
        &m,
        DepthFormat::Png16,
        &DepthMeta::inverse_relative("test", 1.0),
    )
    .unwrap();
    let back = decode_depth(&bytes, DEFAULT_GT_SCALE, &limits()).unwrap();
    for (a, b) in m.data.iter().zip(&back.data) {
        assert!((a - b).abs() <= 0.5 / 65535.0 + 1e-7, "{a} vs {b}");
    }
}

#[test]
fn png16_range_max_must_be_positive() {
    for bad in [0.0, -1.0, f32::NAN, f32::INFINITY] {
        let e = err_of(encode_depth(
            &map(2, 2),
            DepthFormat::Png16,
            &DepthMeta::inverse_relative("test", bad),
        ));
        assert_eq!(e.kind(), ErrorKind::BadParameter, "{bad}: {e}");
    }
}

#[test]
fn exr_round_trips_bit_exactly_with_one_z_channel() {
    let mut m = map(33, 17);
    m.data[5] = f32::NAN;
    m.data[6] = f32::INFINITY;
    m.data[7] = -3.5;
    m.data[8] = 1e-30;
    let bytes = encode_depth(
        &m,
        DepthFormat::Exr,
        &DepthMeta::inverse_relative("test", 1.0),
    )
    .unwrap();
    assert!(bytes.starts_with(&[0x76, 0x2F, 0x31, 0x01]));
    let back = decode_depth(&bytes, DEFAULT_GT_SCALE, &limits()).unwrap();
    assert_eq!((back.width, back.height), (33, 17));
    assert_eq!(bits(&back.data), bits(&m.data));
    // Read it with the exr crate directly: exactly one float32 channel named Z.
    let img = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .all_layers()
        .all_attributes()
        .from_buffered(Cursor::new(&bytes))
        .unwrap();
    assert_eq!(img.layer_data.len(), 1);
    let layer = &img.layer_data[0];
    assert_eq!((layer.size.0, layer.size.1), (33, 17));
    assert_eq!(layer.channel_data.list.len(), 1);
    let ch = &layer.channel_data.list[0];
    assert_eq!(ch.name.to_string(), "Z");
    match &ch.sample_data {
        exr::prelude::FlatSamples::F32(v) => assert_eq!(bits(v), bits(&m.data)),
        other => panic!("expected f32 samples, got {other:?}"),
    }
    assert_eq!(
        layer.encoding.compression,
        exr::prelude::Compression::Uncompressed
    );
}

#[test]
fn npy_round_trips_with_numpys_exact_header() {
    let mut m = map(3, 2);
    m.data[0] = f32::NAN;
    m.data[1] = -0.0;
    let bytes = encode_depth(
        &m,
        DepthFormat::Npy,
        &DepthMeta::inverse_relative("test", 1.0),
    )
    .unwrap();
    // numpy.save(f, np.zeros((2, 3), '<f4')) writes this 128-byte header.
    let dict = b"{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }";
    let mut header = b"\x93NUMPY\x01\x00\x76\x00".to_vec();
    header.extend_from_slice(dict);
    header.resize(127, b' ');
    header.push(b'\n');
    assert_eq!(&bytes[..128], &header[..]);
    assert_eq!(bytes.len(), 128 + 6 * 4);
    let le: Vec<u8> = m.data.iter().flat_map(|v| v.to_le_bytes()).collect();
    assert_eq!(&bytes[128..], &le[..]);
    let back = decode_depth(&bytes, DEFAULT_GT_SCALE, &limits()).unwrap();
    assert_eq!((back.width, back.height), (3, 2));
    assert_eq!(bits(&back.data), bits(&m.data));
    let m = map(640, 480);
    let bytes = encode_depth(
        &m,
        DepthFormat::Npy,
        &DepthMeta::inverse_relative("test", 1.0),
    )
    .unwrap();
    assert_eq!(bytes.len(), 128 + 640 * 480 * 4);
    assert_eq!(
        decode_depth(&bytes, DEFAULT_GT_SCALE, &limits()).unwrap(),
        m
    );
}

fn inferno(t: f64) -> [u8; 3] {
    let c = colorous::INFERNO.eval_continuous(t);
    [c.r, c.g, c.b]
}

#[test]
fn colormap_spans_inferno_over_the_maps_own_range() {
    let data = vec![3.0, 5.0, 4.0, f32::NAN, 7.0, 3.0];
    let m = DepthMap::new(3, 2, data);
    let bytes = encode_depth(
        &m,
        DepthFormat::Colormap,
        &DepthMeta::inverse_relative("test", 1.0),
    )
    .unwrap();
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png).unwrap();
    assert_eq!(img.color(), image::ColorType::Rgb8);
    let img = img.into_rgb8();
    assert_eq!(img.get_pixel(0, 0).0, inferno(0.0)); // min
    assert_eq!(img.get_pixel(1, 1).0, inferno(1.0)); // max
    assert_eq!(img.get_pixel(2, 1).0, inferno(0.0));
    assert_eq!(img.get_pixel(0, 1).0, inferno(0.0)); // NaN → the colour for 0
    assert_eq!(img.get_pixel(1, 0).0, inferno(128.0 / 255.0)); // halfway: index 127.5 → 128
    assert_ne!(inferno(0.0), inferno(1.0));
}

#[test]
fn colormap_of_a_constant_map_is_the_colour_for_zero() {
    let m = DepthMap::new(4, 4, vec![0.42; 16]);
    let img = image::load_from_memory(
        &encode_depth(
            &m,
            DepthFormat::Colormap,
            &DepthMeta::inverse_relative("test", 1.0),
        )
        .unwrap(),
    )
    .unwrap()
    .into_rgb8();
    assert!(img.pixels().all(|p| p.0 == inferno(0.0)));
    let m = DepthMap::new(2, 1, vec![f32::NAN, f32::INFINITY]);
    let img = image::load_from_memory(
        &encode_depth(
            &m,
            DepthFormat::Colormap,
            &DepthMeta::inverse_relative("test", 1.0),
        )
        .unwrap(),
    )
    .unwrap()
    .into_rgb8();
    assert!(img.pixels().all(|p| p.0 == inferno(0.0)));
}

#[test]
fn empty_maps_are_not_encoded() {
    for &f in DepthFormat::ALL {
        let e = err_of(encode_depth(
            &DepthMap::new(0, 5, vec![]),
            f,
            &DepthMeta::inverse_relative("test", 1.0),
        ));
        assert!(matches!(e, CodecError::Unusable(_)), "{f}: {e:?}");
    }
}

#[test]
fn depth_format_names_types_and_extensions() {
    for (name, f, ct) in [
        ("png16", DepthFormat::Png16, "image/png"),
        ("exr", DepthFormat::Exr, "image/x-exr"),
        ("npy", DepthFormat::Npy, "application/x-npy"),
        ("colormap", DepthFormat::Colormap, "image/png"),
    ] {
        assert_eq!(name.parse::<DepthFormat>().unwrap(), f);
        assert_eq!(f.to_string(), name);
        assert_eq!(f.content_type(), ct);
    }
    let e = "tiff".parse::<DepthFormat>().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::BadParameter);
    assert!(e.to_string().contains("png16, exr, npy, colormap"), "{e}");
    assert_eq!(
        DepthFormat::from_extension("a/b.png"),
        Some(DepthFormat::Png16)
    );
    assert_eq!(DepthFormat::from_extension("b.EXR"), Some(DepthFormat::Exr));
    assert_eq!(DepthFormat::from_extension("b.npy"), Some(DepthFormat::Npy));
    assert_eq!(DepthFormat::from_extension("b.tif"), None);
    assert_eq!(DepthFormat::from_extension("noext"), None);
}

fn gray_png(data: &[u8], w: u32, h: u32, color: image::ExtendedColorType) -> Vec<u8> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(data, w, h, color)
        .unwrap();
    out
}

#[test]
fn png_ground_truth_scales() {
    let g8 = gray_png(&[0, 51, 255], 3, 1, image::ExtendedColorType::L8);
    // 8-bit samples are counts × the scale like 16-bit ones (no implicit ÷ 255).
    let d = decode_depth(&g8, 1.0 / 255.0, &limits()).unwrap();
    assert_eq!(d.data, vec![0.0, 0.2, 1.0]);
    // 16-bit millimetres with gt_scale 0.001 → metres.
    let mm: Vec<u8> = [0u16, 1500, 65535]
        .iter()
        .flat_map(|v| v.to_ne_bytes())
        .collect();
    let g16 = gray_png(&mm, 3, 1, image::ExtendedColorType::L16);
    let d = decode_depth(&g16, 0.001, &limits()).unwrap();
    assert_eq!(d.data, vec![0.0, 1.5, 65.535]);
    let d = decode_depth(&g16, DEFAULT_GT_SCALE, &limits()).unwrap();
    assert_eq!(d.data[2], 1.0);
    let rgb = gray_png(&[1, 2, 3], 1, 1, image::ExtendedColorType::Rgb8);
    let e = err_of(decode_depth(&rgb, DEFAULT_GT_SCALE, &limits()));
    assert_eq!(e.kind(), ErrorKind::UnsupportedMedia);
    assert!(e.to_string().contains("gray"), "{e}");
}

#[test]
fn gt_scale_must_be_positive() {
    let g8 = gray_png(&[0, 51, 255], 3, 1, image::ExtendedColorType::L8);
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = err_of(decode_depth(&g8, bad, &limits()));
        assert_eq!(e.kind(), ErrorKind::BadParameter);
    }
}

fn tiff_bytes<C: tiff::encoder::colortype::ColorType>(
    w: u32,
    h: u32,
    data: &[C::Inner],
    compression: tiff::encoder::Compression,
) -> Vec<u8>
where
    [C::Inner]: tiff::encoder::TiffValue,
{
    let mut c = Cursor::new(Vec::new());
    tiff::encoder::TiffEncoder::new(&mut c)
        .unwrap()
        .with_compression(compression)
        .write_image::<C>(w, h, data)
        .unwrap();
    c.into_inner()
}

#[test]
fn float_tiff_reads_raw_including_lzw() {
    use tiff::encoder::{Compression, colortype};
    let m = map(37, 11);
    for (name, comp) in [
        ("none", Compression::Uncompressed),
        ("lzw", Compression::Lzw),
    ] {
        let b = tiff_bytes::<colortype::Gray32Float>(37, 11, &m.data, comp);
        let d = decode_depth(&b, DEFAULT_GT_SCALE, &limits()).unwrap();
        assert_eq!(d, m, "{name}");
    }
    let f64s: Vec<f64> = m.data.iter().map(|&v| f64::from(v)).collect();
    let b = tiff_bytes::<colortype::Gray64Float>(37, 11, &f64s, Compression::Lzw);
    assert_eq!(decode_depth(&b, DEFAULT_GT_SCALE, &limits()).unwrap(), m);
}

#[test]
fn integer_tiffs_scale_like_pngs() {
    use tiff::encoder::{Compression, colortype};
    let b = tiff_bytes::<colortype::Gray16>(2, 1, &[1500, 65535], Compression::Lzw);
    assert_eq!(
        decode_depth(&b, 0.001, &limits()).unwrap().data,
        vec![1.5, 65.535]
    );
    // LZW with the horizontal-differencing predictor.
    let mut c = Cursor::new(Vec::new());
    tiff::encoder::TiffEncoder::new(&mut c)
        .unwrap()
        .with_compression(Compression::Lzw)
        .with_predictor(tiff::encoder::Predictor::Horizontal)
        .write_image::<colortype::Gray16>(3, 1, &[100, 200, 150])
        .unwrap();
    assert_eq!(
        decode_depth(c.get_ref(), 0.01, &limits()).unwrap().data,
        vec![1.0, 2.0, 1.5]
    );
    // 8-bit samples are counts × the scale too.
    let b = tiff_bytes::<colortype::Gray8>(2, 1, &[51, 255], Compression::Uncompressed);
    assert_eq!(
        decode_depth(&b, 0.01, &limits()).unwrap().data,
        vec![0.51, 2.55]
    );
    let b = tiff_bytes::<colortype::RGB8>(1, 1, &[1, 2, 3], Compression::Uncompressed);
    let e = err_of(decode_depth(&b, DEFAULT_GT_SCALE, &limits()));
    assert!(e.to_string().contains("one channel"), "{e}");
}

/// Patch a little-endian baseline TIFF's ImageWidth/ImageLength (SHORT or LONG) in place.
fn patch_tiff_size(b: &mut [u8], w: u32, h: u32) {
    assert_eq!(&b[..4], b"II*\0");
    let ifd = u32::from_le_bytes(b[4..8].try_into().unwrap()) as usize;
    let n = u16::from_le_bytes([b[ifd], b[ifd + 1]]) as usize;
    for i in 0..n {
        let e = ifd + 2 + 12 * i;
        let tag = u16::from_le_bytes([b[e], b[e + 1]]);
        let ty = u16::from_le_bytes([b[e + 2], b[e + 3]]);
        let v = if tag == 256 {
            w
        } else if tag == 257 {
            h
        } else {
            continue;
        };
        match ty {
            3 => b[e + 8..e + 10].copy_from_slice(&(v as u16).to_le_bytes()),
            4 => b[e + 8..e + 12].copy_from_slice(&v.to_le_bytes()),
            _ => panic!("unexpected type {ty}"),
        }
    }
}

#[test]
fn oversized_headers_are_refused_quickly() {
    use tiff::encoder::{Compression, colortype};
    let t = Instant::now();
    // TIFF claiming 60000×60000 float32.
    let mut b = tiff_bytes::<colortype::Gray32Float>(2, 2, &[1.0; 4], Compression::Uncompressed);
    patch_tiff_size(&mut b, 60000, 60000);
    let e = err_of(decode_depth(&b, DEFAULT_GT_SCALE, &limits()));
    assert!(matches!(e, CodecError::TooLarge(_)), "{e:?}");
    // .npy claiming 60000×60000 with no data behind it.
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    let dict = "{'descr': '<f4', 'fortran_order': False, 'shape': (60000, 60000), }\n";
    npy.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    npy.extend_from_slice(dict.as_bytes());
    let e = err_of(decode_depth(&npy, DEFAULT_GT_SCALE, &limits()));
    assert!(matches!(e, CodecError::TooLarge(_)), "{e:?}");
    // EXR whose data window is patched to 60000×60000.
    let mut exr = encode_depth(
        &map(4, 4),
        DepthFormat::Exr,
        &DepthMeta::inverse_relative("test", 1.0),
    )
    .unwrap();
    let key = b"dataWindow\0box2i\0";
    let at = exr.windows(key.len()).position(|w| w == key).unwrap() + key.len() + 4;
    exr[at + 8..at + 12].copy_from_slice(&59999i32.to_le_bytes());
    exr[at + 12..at + 16].copy_from_slice(&59999i32.to_le_bytes());
    let e = err_of(decode_depth(&exr, DEFAULT_GT_SCALE, &limits()));
    assert!(matches!(e, CodecError::TooLarge(_)), "{e:?}");
    // A 16-bit PNG over a tight pixel limit.
    let png = encode_depth(
        &map(10, 10),
        DepthFormat::Png16,
        &DepthMeta::inverse_relative("test", 1.0),
    )
    .unwrap();
    let tight = DecodeLimits {
        max_pixels: 99,
        ..limits()
    };
    let e = err_of(decode_depth(&png, DEFAULT_GT_SCALE, &tight));
    assert!(matches!(e, CodecError::TooLarge(_)), "{e:?}");
    assert!(t.elapsed() < Duration::from_secs(2));
}

fn npy_file(descr: &str, shape: &str, fortran: bool, data: &[u8]) -> Vec<u8> {
    let order = if fortran { "True" } else { "False" };
    let dict = format!("{{'descr': '{descr}', 'fortran_order': {order}, 'shape': {shape}, }}\n");
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    b.extend_from_slice(dict.as_bytes());
    b.extend_from_slice(data);
    b
}

#[test]
fn npy_dtypes_shapes_and_orders() {
    let f8: Vec<u8> = [0.5f64, 1.5, 2.5, 3.5, 4.5, 5.5]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let d = decode_depth(&npy_file("<f8", "(2, 3)", false, &f8), 1.0, &limits()).unwrap();
    assert_eq!(
        (d.width, d.height, d.data.clone()),
        (3, 2, vec![0.5, 1.5, 2.5, 3.5, 4.5, 5.5])
    );
    // Fortran order: memory is column by column.
    let d = decode_depth(&npy_file("<f8", "(2, 3)", true, &f8), 1.0, &limits()).unwrap();
    assert_eq!(d.data, vec![0.5, 2.5, 4.5, 1.5, 3.5, 5.5]);
    let f4be: Vec<u8> = [1.25f32, -2.0]
        .iter()
        .flat_map(|v| v.to_be_bytes())
        .collect();
    let d = decode_depth(&npy_file(">f4", "(2, 1, 1)", false, &f4be), 1.0, &limits()).unwrap();
    assert_eq!(
        (d.width, d.height, d.data.clone()),
        (1, 2, vec![1.25, -2.0])
    );
    let u2: Vec<u8> = [1500u16, 3].iter().flat_map(|v| v.to_le_bytes()).collect();
    let d = decode_depth(&npy_file("<u2", "(1, 2)", false, &u2), 0.001, &limits()).unwrap();
    assert_eq!(d.data, vec![1.5, 0.003]);
    let d = decode_depth(
        &npy_file("|u1", "(1, 2, 1)", false, &[51, 255]),
        1.0 / 255.0,
        &limits(),
    )
    .unwrap();
    assert_eq!(d.data, vec![0.2, 1.0]);
    let e = err_of(decode_depth(
        &npy_file("<f4", "(2, 3)", false, &[0; 20]),
        1.0,
        &limits(),
    ));
    assert!(e.to_string().contains("truncated .npy"), "{e}");
    let e = err_of(decode_depth(
        &npy_file("<i8", "(1, 1)", false, &[0; 8]),
        1.0,
        &limits(),
    ));
    assert!(e.to_string().contains("dtype"), "{e}");
    let e = err_of(decode_depth(
        &npy_file("<f4", "(2, 2, 3)", false, &[0; 48]),
        1.0,
        &limits(),
    ));
    assert!(e.to_string().contains("shape"), "{e}");
}

/// An EXR written by the exr crate with the given f16/f32 channels.
fn exr_with(channels: Vec<(&str, exr::prelude::FlatSamples)>, w: usize, h: usize) -> Vec<u8> {
    use exr::prelude::*;
    let list: SmallVec<[AnyChannel<FlatSamples>; 4]> = channels
        .into_iter()
        .map(|(n, s)| AnyChannel::new(n, s))
        .collect();
    let layer = Layer::new(
        (w, h),
        LayerAttributes::default(),
        Encoding::FAST_LOSSLESS,
        AnyChannels::sort(list),
    );
    let mut c = Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .to_buffered(&mut c)
        .unwrap();
    c.into_inner()
}

#[test]
fn exr_channel_selection_and_sample_types() {
    use exr::prelude::{FlatSamples, f16};
    let a = vec![1.0f32, 2.0, 3.0, 4.0];
    let b = vec![9.0f32, 8.0, 7.0, 6.0];
    // Z wins over colour channels.
    let bytes = exr_with(
        vec![
            ("R", FlatSamples::F32(b.clone())),
            ("Z", FlatSamples::F32(a.clone())),
        ],
        2,
        2,
    );
    assert_eq!(decode_depth(&bytes, 1.0, &limits()).unwrap().data, a);
    // Y, then R, when there is no Z.
    let bytes = exr_with(
        vec![
            ("A", FlatSamples::F32(b.clone())),
            ("Y", FlatSamples::F32(a.clone())),
        ],
        2,
        2,
    );
    assert_eq!(decode_depth(&bytes, 1.0, &limits()).unwrap().data, a);
    let bytes = exr_with(
        vec![
            ("B", FlatSamples::F32(b.clone())),
            ("G", FlatSamples::F32(b.clone())),
            ("R", FlatSamples::F32(a.clone())),
        ],
        2,
        2,
    );
    assert_eq!(decode_depth(&bytes, 1.0, &limits()).unwrap().data, a);
    // A single half-float channel of any name.
    let h: Vec<f16> = a.iter().map(|&v| f16::from_f32(v)).collect();
    let bytes = exr_with(vec![("depth", FlatSamples::F16(h))], 4, 1);
    let d = decode_depth(&bytes, 1.0, &limits()).unwrap();
    assert_eq!((d.width, d.height, d.data), (4, 1, a.clone()));
    // Two anonymous channels: no way to tell which is depth.
    let bytes = exr_with(
        vec![
            ("P", FlatSamples::F32(a.clone())),
            ("Q", FlatSamples::F32(b)),
        ],
        2,
        2,
    );
    let e = err_of(decode_depth(&bytes, 1.0, &limits()));
    assert!(e.to_string().contains("no depth channel"), "{e}");
}

#[test]
fn malformed_depth_inputs_are_unsupported() {
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("zero bytes", vec![]),
        ("text", b"depth,1,2,3\n".to_vec()),
        ("jpeg", vec![0xFF, 0xD8, 0xFF, 0xE0, 0, 16]),
        ("truncated png16", {
            let b = encode_depth(
                &map(16, 16),
                DepthFormat::Png16,
                &DepthMeta::inverse_relative("test", 1.0),
            )
            .unwrap();
            b[..b.len() / 2].to_vec()
        }),
        ("truncated exr", {
            let b = encode_depth(
                &map(16, 16),
                DepthFormat::Exr,
                &DepthMeta::inverse_relative("test", 1.0),
            )
            .unwrap();
            b[..b.len() / 2].to_vec()
        }),
        ("exr magic only", vec![0x76, 0x2F, 0x31, 0x01]),
        ("truncated tiff", {
            let m = map(16, 16);
            let b = tiff_bytes::<tiff::encoder::colortype::Gray32Float>(
                16,
                16,
                &m.data,
                tiff::encoder::Compression::Lzw,
            );
            b[..b.len() / 2].to_vec()
        }),
        ("npy magic only", b"\x93NUMPY".to_vec()),
    ];
    for (name, bytes) in cases {
        let e = err_of(decode_depth(&bytes, DEFAULT_GT_SCALE, &limits()));
        assert_eq!(e.kind(), ErrorKind::UnsupportedMedia, "{name}: {e}");
    }
}

#[test]
fn read_depth_file_reads_and_reports_missing_files() {
    let dir = tempfile::tempdir().unwrap();
    let m = map(8, 5);
    let p = dir.path().join("d.npy");
    std::fs::write(
        &p,
        encode_depth(
            &m,
            DepthFormat::Npy,
            &DepthMeta::inverse_relative("test", 1.0),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(read_depth_file(&p, DEFAULT_GT_SCALE, &limits()).unwrap(), m);
    let e = err_of(read_depth_file(
        dir.path().join("missing.exr"),
        DEFAULT_GT_SCALE,
        &limits(),
    ));
    assert!(matches!(e, CodecError::Io(_)), "{e:?}");
    assert!(e.to_string().contains("missing.exr"), "{e}");
    let tiny = DecodeLimits {
        max_alloc_bytes: 100,
        ..limits()
    };
    let e = err_of(read_depth_file(&p, DEFAULT_GT_SCALE, &tiny));
    assert!(matches!(e, CodecError::TooLarge(_)), "{e:?}");
}
