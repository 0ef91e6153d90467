//! Criterion benchmarks of the enhancement pipeline (SPEC §1).
//!
//! Frames are the project's own synthetic underwater scenes, so the benchmarks run anywhere.
//! `AQUADEPTH_BENCH_IMAGES=a.png,b.jpg` adds real frames (decoded once, outside the timing).
//! Targets (issue 2): fusion on 640×480 ≤ 4 ms on one thread, 3840×2160 ≤ 120 ms, linear in
//! pixels, scaling with threads on large frames.

use aquadepth::enhance::{EnhanceParams, Method, enhance, enhance_with_pool, synthetic};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;

fn params(method: Method) -> EnhanceParams {
    EnhanceParams {
        method,
        ..Default::default()
    }
}

/// Every method on one 640×480 frame, one thread.
fn methods(c: &mut Criterion) {
    // As the binary does (src/memory.rs): reuse freed pages instead of faulting in new ones.
    aquadepth::memory::retain_freed_memory();
    let img = synthetic::example_frame(640, 480);
    let mut g = c.benchmark_group("enhance_640x480");
    g.throughput(Throughput::Elements(640 * 480));
    for &m in Method::ALL {
        g.bench_function(m.name(), |b| {
            b.iter(|| enhance(black_box(&img), &params(m)).unwrap())
        });
    }
    g.finish();
}

/// Fusion cost against frame size, one thread: should be linear in pixels.
fn sizes(c: &mut Criterion) {
    let mut g = c.benchmark_group("fusion_size");
    g.sample_size(10).measurement_time(Duration::from_secs(4));
    for (w, h) in [
        (320, 240),
        (640, 480),
        (1280, 720),
        (1920, 1080),
        (3840, 2160),
    ] {
        let img = synthetic::example_frame(w, h);
        g.throughput(Throughput::Elements(u64::from(w * h)));
        g.bench_with_input(
            BenchmarkId::from_parameter(format!("{w}x{h}")),
            &img,
            |b, img| b.iter(|| enhance(black_box(img), &params(Method::Fusion)).unwrap()),
        );
    }
    g.finish();
}

/// Fusion on a 3840×2160 frame with 1, 2, … threads (up to the machine's cores).
fn threads(c: &mut Criterion) {
    let img = synthetic::example_frame(3840, 2160);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut g = c.benchmark_group("fusion_3840x2160_threads");
    g.sample_size(10).measurement_time(Duration::from_secs(4));
    g.throughput(Throughput::Elements(3840 * 2160));
    let mut counts: Vec<usize> = vec![1, 2, 4, 8, 16];
    counts.retain(|&t| t <= cores);
    for t in counts {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .unwrap();
        g.bench_with_input(BenchmarkId::from_parameter(t), &img, |b, img| {
            b.iter(|| enhance_with_pool(black_box(img), &params(Method::Fusion), &pool).unwrap())
        });
    }
    g.finish();
}

/// Real frames named by `AQUADEPTH_BENCH_IMAGES`, fusion, one thread.
fn real(c: &mut Criterion) {
    let Ok(list) = std::env::var("AQUADEPTH_BENCH_IMAGES") else {
        return;
    };
    let mut g = c.benchmark_group("fusion_real");
    g.sample_size(10).measurement_time(Duration::from_secs(4));
    for path in list.split(',').filter(|p| !p.is_empty()) {
        let bytes = std::fs::read(path).expect("readable image");
        let img = aquadepth::codec::decode_rgb8(&bytes, &Default::default()).expect("decodable");
        let name = std::path::Path::new(path)
            .file_name()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        g.throughput(Throughput::Elements(u64::from(img.width() * img.height())));
        g.bench_with_input(BenchmarkId::from_parameter(name), &img, |b, img| {
            b.iter(|| enhance(black_box(img), &params(Method::Fusion)).unwrap())
        });
    }
    g.finish();
}

criterion_group!(group, methods, sizes, threads, real);
criterion_main!(group);
