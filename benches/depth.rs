//! Depth mathematics on one thread (issue 3 item 9: prior + guided filter on a 640×480 frame
//! ≤ 3 ms). Run: `cargo bench --bench depth`; figures are written down in docs/depth.md.

use aquadepth::depth::guided::{GuidedParams, guided_filter};
use aquadepth::depth::prior::prior;
use aquadepth::depth::resize::{downsample2x2_mean, resize_map};
use aquadepth::depth::rmi::{luma_map, prepare_input};
use aquadepth::depth::{DepthMap, InputSpace};
use criterion::{Criterion, criterion_group, criterion_main};
use image::RgbImage;
use std::hint::black_box;

/// A deterministic textured frame with a blue-green cast (no fixtures on disk).
fn frame(w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        let t = ((x * 7 + y * 13) % 64) as u8;
        image::Rgb([20 + t / 2, 90 + t, 110 + (y % 97) as u8])
    })
}

fn benches(c: &mut Criterion) {
    let img = frame(640, 480);
    let mut g = c.benchmark_group("depth_640x480");
    g.bench_function("prior+guided", |b| {
        b.iter(|| {
            let img = black_box(&img);
            let raw = prior(img);
            guided_filter(&luma_map(img), &raw, GuidedParams::default()).unwrap()
        })
    });
    g.bench_function("prior", |b| b.iter(|| prior(black_box(&img))));
    let raw = prior(&img);
    let guide = luma_map(&img);
    g.bench_function("guided_r4", |b| {
        b.iter(|| guided_filter(black_box(&guide), black_box(&raw), GuidedParams::default()))
    });
    g.bench_function("guided_r16", |b| {
        b.iter(|| {
            guided_filter(
                black_box(&guide),
                black_box(&raw),
                GuidedParams {
                    radius: 16,
                    eps: 0.01,
                },
            )
        })
    });
    g.finish();

    let mut g = c.benchmark_group("depth_model_io");
    let big = frame(1280, 960);
    g.bench_function("prepare_input_1280x960_to_640x480_rmi", |b| {
        b.iter(|| prepare_input(black_box(&big), InputSpace::Rmi, 640, 480).unwrap())
    });
    let small = DepthMap::new(320, 240, vec![0.5; 320 * 240]);
    g.bench_function("resize_320x240_to_640x480", |b| {
        b.iter(|| resize_map(black_box(&small), 640, 480).unwrap())
    });
    g.bench_function("downsample2x2_640x480", |b| {
        b.iter(|| downsample2x2_mean(black_box(&raw)))
    });
    g.finish();
}

criterion_group!(group, benches);
criterion_main!(group);
