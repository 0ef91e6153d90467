//! Codec costs on a 640×480 frame (the UDepth input size): image decode/encode with the
//! chosen settings next to the alternatives they were chosen over, and every depth encoding
//! and reader. The frame is a synthetic underwater scene (clean texture seen through water,
//! I = J·exp(−β z) + B·(1 − exp(−β z)), plus sensor noise) so PNG sees photo-like entropy.
//!
//! With `CODEC_BENCH_FRAME=path/to/real/frame` it also measures, on the prior + guided map of
//! that frame (what `/depth` encodes by default), the EXR compressions and PNG row filters the
//! depth encoders were chosen from, and the service's PNG encoders next to them, printing each
//! one's size.
//!
//! `cargo bench --bench codec` (`CODEC_BENCH_FRAME=../shared/data/flsea-dev/rgb/0003.tiff
//! cargo bench --bench codec -- alternatives`)

use std::hint::black_box;
use std::time::Duration;

use aquadepth::codec::{
    DEFAULT_GT_SCALE, DecodeLimits, DepthFormat, DepthMeta, ImageFormat, decode_depth, decode_rgb8,
    encode_depth, encode_image,
};
use aquadepth::depth::DepthMap;
use criterion::{Criterion, criterion_group, criterion_main};
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder, RgbImage};

const W: u32 = 640;
const H: u32 = 480;

/// Deterministic noise in [-1, 1].
fn noise(i: u32) -> f32 {
    let mut x = i.wrapping_mul(0x9E37_79B9) ^ 0x85EB_CA6B;
    x ^= x >> 15;
    x = x.wrapping_mul(0x2C1B_3C6D);
    x ^= x >> 12;
    (x & 0xFFFF) as f32 / 32767.5 - 1.0
}

fn scene() -> (RgbImage, DepthMap) {
    let beta = [0.45f32, 0.12, 0.08];
    let back = [0.05f32, 0.45, 0.55];
    let mut depth = Vec::with_capacity((W * H) as usize);
    let img = RgbImage::from_fn(W, H, |x, y| {
        let (u, v) = (x as f32 / W as f32, y as f32 / H as f32);
        // Seabed receding towards the top, with a rock in front.
        let rock = ((u - 0.6).powi(2) + (v - 0.7).powi(2)).sqrt() < 0.15;
        let z = if rock { 1.5 } else { 1.0 + 8.0 * (1.0 - v) };
        depth.push(z);
        let tex = 0.5 + 0.25 * (u * 40.0).sin() * (v * 30.0).cos() + 0.15 * noise(x * 7 + y * 7919);
        let clean = [tex * 0.9, tex * 0.8, tex * 0.6];
        let mut px = [0u8; 3];
        for c in 0..3 {
            let t = (-beta[c] * z).exp();
            let i = clean[c] * t + back[c] * (1.0 - t) + 0.01 * noise(x + y * W + c as u32 * 7);
            px[c] = (i.clamp(0.0, 1.0) * 255.0).round() as u8;
        }
        image::Rgb(px)
    });
    (img, DepthMap::new(W, H, depth))
}

fn png_with(img: &RgbImage, c: CompressionType, f: FilterType) -> Vec<u8> {
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, c, f)
        .write_image(img.as_raw(), W, H, ExtendedColorType::Rgb8)
        .unwrap();
    out
}

fn benches(c: &mut Criterion) {
    // As the binary does (src/memory.rs): reuse freed pages instead of faulting in new ones.
    aquadepth::memory::retain_freed_memory();
    let (img, depth) = scene();
    let limits = DecodeLimits::default();

    let mut g = c.benchmark_group("encode_640x480");
    for (name, format) in [
        ("png_chosen_paeth_own_deflate", ImageFormat::Png),
        ("jpeg_q90", ImageFormat::Jpeg),
    ] {
        let size = encode_image(&img, format).unwrap().len();
        eprintln!("{name}: {size} bytes");
        g.bench_function(name, |b| {
            b.iter(|| encode_image(black_box(&img), format).unwrap())
        });
    }
    // The alternatives the PNG settings were chosen over: the `png` crate's fdeflate with
    // Paeth (the encoder before `codec::deflate`), and the `image` crate's settings.
    let raw = img.as_raw();
    let name = "png_fdeflate_paeth";
    let fdeflate = |d: &[u8]| {
        png_filtered(
            d,
            W,
            H,
            png::ColorType::Rgb,
            png::BitDepth::Eight,
            png::Filter::Paeth,
        )
    };
    eprintln!("{name}: {} bytes", fdeflate(raw).len());
    g.bench_function(name, |b| b.iter(|| fdeflate(black_box(raw))));
    for (name, comp, filt) in [
        (
            "png_default_adaptive",
            CompressionType::Default,
            FilterType::Adaptive,
        ),
        (
            "png_fast_nofilter",
            CompressionType::Fast,
            FilterType::NoFilter,
        ),
        (
            "png_fast_adaptive",
            CompressionType::Fast,
            FilterType::Adaptive,
        ),
        ("png_fast_up", CompressionType::Fast, FilterType::Up),
        ("png_fast_sub", CompressionType::Fast, FilterType::Sub),
    ] {
        eprintln!("{name}: {} bytes", png_with(&img, comp, filt).len());
        g.bench_function(name, |b| b.iter(|| png_with(black_box(&img), comp, filt)));
    }
    g.finish();

    let mut g = c.benchmark_group("decode_640x480");
    for (name, format) in [("png", ImageFormat::Png), ("jpeg", ImageFormat::Jpeg)] {
        let bytes = encode_image(&img, format).unwrap();
        g.bench_function(name, |b| {
            b.iter(|| decode_rgb8(black_box(&bytes), &limits).unwrap())
        });
    }
    g.finish();

    let mut g = c.benchmark_group("depth_640x480");
    for &f in DepthFormat::ALL {
        let bytes = encode_depth(&depth, f, &DepthMeta::inverse_relative("test", 10.0)).unwrap();
        eprintln!("depth {f}: {} bytes", bytes.len());
        g.bench_function(format!("encode_{f}"), |b| {
            b.iter(|| {
                encode_depth(
                    black_box(&depth),
                    f,
                    &DepthMeta::inverse_relative("test", 10.0),
                )
                .unwrap()
            })
        });
        if f != DepthFormat::Colormap {
            g.bench_function(format!("decode_{f}"), |b| {
                b.iter(|| decode_depth(black_box(&bytes), DEFAULT_GT_SCALE, &limits).unwrap())
            });
        }
    }
    g.finish();
}

/// EXR of `map` with `compression` over scanline blocks, as the encoder writes it otherwise.
fn exr_with(map: &DepthMap, compression: exr::prelude::Compression) -> Vec<u8> {
    use exr::prelude::*;
    let channel = AnyChannel::new("Z", FlatSamples::F32(map.data.clone()));
    let encoding = Encoding {
        compression,
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    let layer = Layer::new(
        (map.width as usize, map.height as usize),
        LayerAttributes::default(),
        encoding,
        AnyChannels::sort(SmallVec::from_vec(vec![channel])),
    );
    let mut out = std::io::Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .non_parallel()
        .to_buffered(&mut out)
        .unwrap();
    out.into_inner()
}

/// PNG of raw samples with `filter` and the `png` crate's fastest DEFLATE (`fdeflate`), the
/// setting the filter was chosen with.
fn png_filtered(
    data: &[u8],
    w: u32,
    h: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    filter: png::Filter,
) -> Vec<u8> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, w, h);
    enc.set_color(color);
    enc.set_depth(depth);
    enc.set_deflate_compression(png::DeflateCompression::FdeflateUltraFast);
    enc.set_filter(filter);
    let mut wr = enc.write_header().unwrap();
    wr.write_image_data(data).unwrap();
    wr.finish().unwrap();
    out
}

fn alternatives(c: &mut Criterion) {
    let Ok(path) = std::env::var("CODEC_BENCH_FRAME") else {
        return;
    };
    aquadepth::memory::retain_freed_memory();
    let img = aquadepth::codec::read_rgb8_file(&path, &DecodeLimits::default()).unwrap();
    let (raw, guide) = aquadepth::depth::prior::prior_and_luma(&img);
    let map = aquadepth::depth::guided::guided_filter(&guide, &raw, Default::default()).unwrap();
    let (w, h) = (map.width, map.height);
    let mut g = c.benchmark_group(format!("alternatives_{w}x{h}"));
    use exr::prelude::Compression as C;
    for (name, comp) in [
        ("exr_none", C::Uncompressed),
        ("exr_rle", C::RLE),
        ("exr_zip1", C::ZIP1),
        ("exr_zip16", C::ZIP16),
        ("exr_piz", C::PIZ),
    ] {
        eprintln!("{name}: {} bytes", exr_with(&map, comp).len());
        g.bench_function(name, |b| b.iter(|| exr_with(black_box(&map), comp)));
    }
    // png16 and colormap samples exactly as the encoders make them.
    let scale = aquadepth::codec::Png16Scale::FullScale(1.0);
    let be: Vec<u8> = map
        .data
        .iter()
        .flat_map(|&d| scale.level(d).to_be_bytes())
        .collect();
    let cmap = encode_depth(
        &map,
        DepthFormat::Colormap,
        &DepthMeta::inverse_relative("bench", 1.0),
    )
    .unwrap();
    let rgb = image::load_from_memory(&cmap)
        .unwrap()
        .into_rgb8()
        .into_raw();
    let frame = img.as_raw().clone();
    use png::{BitDepth, ColorType, Filter};
    for (fname, filter) in [
        ("none", Filter::NoFilter),
        ("sub", Filter::Sub),
        ("up", Filter::Up),
        ("avg", Filter::Avg),
        ("paeth", Filter::Paeth),
        ("adaptive", Filter::Adaptive),
    ] {
        for (what, data, color, depth, iw, ih) in [
            ("png16", &be, ColorType::Grayscale, BitDepth::Sixteen, w, h),
            ("colormap", &rgb, ColorType::Rgb, BitDepth::Eight, w, h),
            (
                "frame_rgb",
                &frame,
                ColorType::Rgb,
                BitDepth::Eight,
                img.width(),
                img.height(),
            ),
        ] {
            let name = format!("{what}_{fname}");
            eprintln!(
                "{name}: {} bytes",
                png_filtered(data, iw, ih, color, depth, filter).len()
            );
            g.bench_function(&name, |b| {
                b.iter(|| png_filtered(black_box(data), iw, ih, color, depth, filter))
            });
        }
    }
    // The service's encoders on the same map and frame (Paeth and `codec::deflate`; the
    // depth rows include quantising the map, which the rows above had done beforehand).
    let meta = DepthMeta::inverse_relative("bench", 1.0);
    for (name, format) in [
        ("png16_service", DepthFormat::Png16),
        ("colormap_service", DepthFormat::Colormap),
    ] {
        eprintln!(
            "{name}: {} bytes",
            encode_depth(&map, format, &meta).unwrap().len()
        );
        g.bench_function(name, |b| {
            b.iter(|| encode_depth(black_box(&map), format, &meta).unwrap())
        });
    }
    eprintln!(
        "frame_rgb_service: {} bytes",
        encode_image(&img, ImageFormat::Png).unwrap().len()
    );
    g.bench_function("frame_rgb_service", |b| {
        b.iter(|| encode_image(black_box(&img), ImageFormat::Png).unwrap())
    });
    g.finish();
}

criterion_group! {
    name = group;
    config = Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    targets = benches, alternatives
}
criterion_main!(group);
