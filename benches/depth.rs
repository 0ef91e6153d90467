//! Depth mathematics on one thread (issue 3 item 9: prior + guided filter on a 640×480 frame
//! ≤ 3 ms). Run: `cargo bench --bench depth`; figures are written down in docs/depth.md.
//!
//! Every case is measured twice: `wall/…` in wall-clock time (criterion's default) and
//! `cpu/…` in the benchmark thread's own CPU time (`CLOCK_THREAD_CPUTIME_ID`), which does not
//! count the time the thread spent waiting for a core. On a shared, oversubscribed machine
//! the second is the figure that reflects the code; on a quiet one the two agree.

use aquadepth::depth::guided::{GuidedParams, guided_filter};
use aquadepth::depth::prior::{prior, prior_and_luma};
use aquadepth::depth::resize::{downsample2x2_mean, resize_map};
use aquadepth::depth::rmi::{luma_map, prepare_input};
use aquadepth::depth::{DepthMap, InputSpace};
use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{Criterion, criterion_group, criterion_main};
use image::RgbImage;
use std::hint::black_box;

/// CPU time of the calling thread.
struct ThreadCpu;

fn thread_cpu_ns() -> u64 {
    aquadepth::cpu_time::thread_cpu_ns().expect("clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed")
}

static WALL: WallTime = WallTime;

impl Measurement for ThreadCpu {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, start: u64) -> u64 {
        thread_cpu_ns() - start
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        // Nanoseconds, like wall time.
        WALL.formatter()
    }
}

/// A deterministic textured frame with a blue-green cast (no fixtures on disk).
fn frame(w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        let t = ((x * 7 + y * 13) % 64) as u8;
        image::Rgb([20 + t / 2, 90 + t, 110 + (y % 97) as u8])
    })
}

fn cases<M: Measurement>(c: &mut Criterion<M>, prefix: &str) {
    let img = frame(640, 480);
    let mut g = c.benchmark_group(format!("{prefix}/depth_640x480"));
    // What the native `prior` backend does per frame with `refine=guided` (the target).
    g.bench_function("prior+guided", |b| {
        b.iter(|| {
            let (raw, guide) = prior_and_luma(black_box(&img));
            guided_filter(&guide, &raw, GuidedParams::default()).unwrap()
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

    let mut g = c.benchmark_group(format!("{prefix}/depth_model_io"));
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

fn wall(c: &mut Criterion) {
    // As the binary does (src/memory.rs): reuse freed pages instead of faulting in new ones.
    aquadepth::memory::retain_freed_memory();
    cases(c, "wall");
}

fn cpu(c: &mut Criterion<ThreadCpu>) {
    cases(c, "cpu");
}

criterion_group!(wall_group, wall);
criterion_group! {
    name = cpu_group;
    config = Criterion::default().with_measurement(ThreadCpu);
    targets = cpu
}
criterion_main!(wall_group, cpu_group);
