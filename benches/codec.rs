//! Codec costs on a 640×480 frame (the UDepth input size): image decode/encode with the
//! chosen settings next to the alternatives they were chosen over, and every depth encoding
//! and reader. The frame is a synthetic underwater scene (clean texture seen through water,
//! I = J·exp(−β z) + B·(1 − exp(−β z)), plus sensor noise) so PNG sees photo-like entropy.
//!
//! `cargo bench --bench codec`

use std::hint::black_box;
use std::time::Duration;

use aquadepth::codec::{
    DEFAULT_GT_SCALE, DecodeLimits, DepthFormat, ImageFormat, decode_depth, decode_rgb8,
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
        ("png_chosen_fast_paeth", ImageFormat::Png),
        ("jpeg_q90", ImageFormat::Jpeg),
    ] {
        let size = encode_image(&img, format).unwrap().len();
        eprintln!("{name}: {size} bytes");
        g.bench_function(name, |b| {
            b.iter(|| encode_image(black_box(&img), format).unwrap())
        });
    }
    // The alternatives the PNG settings were chosen over.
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
        let bytes = encode_depth(&depth, f, 10.0).unwrap();
        eprintln!("depth {f}: {} bytes", bytes.len());
        g.bench_function(format!("encode_{f}"), |b| {
            b.iter(|| encode_depth(black_box(&depth), f, 10.0).unwrap())
        });
        if f != DepthFormat::Colormap {
            g.bench_function(format!("decode_{f}"), |b| {
                b.iter(|| decode_depth(black_box(&bytes), DEFAULT_GT_SCALE, &limits).unwrap())
            });
        }
    }
    g.finish();
}

criterion_group! {
    name = group;
    config = Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    targets = benches
}
criterion_main!(group);
