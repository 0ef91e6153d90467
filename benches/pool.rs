//! Pool overhead (issue 3 item 9: submit → result, minus the work itself, ≤ 0.2 ms at idle).
//!
//! Pairs measured in the same run so that their difference is the pool's cost:
//! - `cpu/direct` vs `cpu/pool_blocking` vs `cpu/pool_async`: a trivial closure called in
//!   place vs through a one-worker `CpuPool` (queue, thread hand-off, oneshot reply).
//! - `cpu/pool_overhead_700us_job`: submit → result minus the job's own duration, for a job
//!   that keeps its thread busy for 700 µs (about the prior's run), without ONNX Runtime.
//! - `prior_onnx/session_run` vs `prior_onnx/pool_blocking` vs `prior_onnx/pool_async`: one
//!   `ModelSession::run` on the committed prior model vs the same run through a one-worker
//!   `SessionPool` (no batching). The input copy is made outside the timed part in all three.
//!
//! - `prior_onnx/pool_overhead(_async)`: per request, the caller's submit → result time minus
//!   the run time the worker measured around `session.run` — the pool's own cost, directly.
//!
//! Needs ONNX Runtime for the `prior_onnx` group (scripts/install-ort.sh).
//! Run: `cargo bench --bench pool`.

use std::hint::black_box;
use std::time::{Duration, Instant};

use aquadepth::engine::registry::{EMBEDDED_PRIOR_ONNX, embedded_prior_manifest};
use aquadepth::engine::{CpuPool, ModelSession, ModelSource, PoolConfig, SessionPool, runtime};
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};

fn far() -> Instant {
    Instant::now() + Duration::from_secs(60)
}

/// The trivial job: the pool's cost is everything around it.
fn trivial() -> u64 {
    black_box(1u64) + 1
}

fn cpu(c: &mut Criterion) {
    let pool = CpuPool::new("bench-cpu", 1, 32).unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let mut g = c.benchmark_group("cpu");
    g.bench_function("direct", |b| b.iter(|| black_box(trivial())));
    g.bench_function("pool_blocking", |b| {
        b.iter(|| black_box(pool.run_blocking(far(), trivial).unwrap()))
    });
    g.bench_function("pool_async", |b| {
        b.iter(|| black_box(rt.block_on(pool.run(far(), trivial)).unwrap()))
    });
    // A job as long as the prior's run (busy for 700 µs): the pool's cost is submit → result
    // minus the job's own measured duration. Compared with the trivial job above, it shows what
    // waking a thread that has idled for a while costs on this machine, without ONNX Runtime.
    g.bench_function("pool_overhead_700us_job", |b| {
        b.iter_custom(|iters| {
            let mut overhead = Duration::ZERO;
            for _ in 0..iters {
                let t0 = Instant::now();
                let busy = pool
                    .run_blocking(far(), || {
                        let start = Instant::now();
                        while start.elapsed() < Duration::from_micros(700) {
                            std::hint::spin_loop();
                        }
                        start.elapsed()
                    })
                    .unwrap();
                overhead += t0.elapsed().saturating_sub(busy);
            }
            overhead
        })
    });
    g.finish();
}

fn prior_onnx(c: &mut Criterion) {
    if let Err(e) = runtime::ensure() {
        panic!("the prior_onnx benchmarks need ONNX Runtime: {e}");
    }
    let manifest = embedded_prior_manifest();
    let source = ModelSource::Static(EMBEDDED_PRIOR_ONNX);
    let mut session = ModelSession::load(&manifest, &source, 1).unwrap();
    let config = PoolConfig {
        workers: Some(1),
        intra_threads: Some(1),
        queue_capacity: 8,
        max_batch: 1,
        ..PoolConfig::default()
    };
    let pool = SessionPool::new(manifest.clone(), source, &config).unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    // A mid-grey RMI frame; the values do not change the work.
    let input = vec![0.5f32; manifest.input_len()];
    let mut g = c.benchmark_group("prior_onnx");
    g.sample_size(40);
    g.bench_function("session_run", |b| {
        b.iter_batched(
            || input.clone(),
            |v| black_box(session.run(&v, 1).unwrap()),
            BatchSize::LargeInput,
        )
    });
    g.bench_function("pool_blocking", |b| {
        b.iter_batched(
            || input.clone(),
            |v| black_box(pool.infer_blocking(v, far()).unwrap()),
            BatchSize::LargeInput,
        )
    });
    g.bench_function("pool_async", |b| {
        b.iter_batched(
            || input.clone(),
            |v| black_box(rt.block_on(pool.infer(v, far())).unwrap()),
            BatchSize::LargeInput,
        )
    });
    // Submit → result minus the session run, measured per request: the run time is what the
    // worker measured around `session.run`, so the run's own variance drops out.
    g.bench_function("pool_overhead", |b| {
        b.iter_custom(|iters| {
            let mut overhead = Duration::ZERO;
            for _ in 0..iters {
                let v = input.clone();
                let t0 = Instant::now();
                let inf = pool.infer_blocking(v, far()).unwrap();
                overhead += t0.elapsed().saturating_sub(inf.run_time);
                black_box(inf);
            }
            overhead
        })
    });
    g.bench_function("pool_overhead_async", |b| {
        b.iter_custom(|iters| {
            let mut overhead = Duration::ZERO;
            for _ in 0..iters {
                let v = input.clone();
                let t0 = Instant::now();
                let inf = rt.block_on(pool.infer(v, far())).unwrap();
                overhead += t0.elapsed().saturating_sub(inf.run_time);
                black_box(inf);
            }
            overhead
        })
    });
    g.finish();
}

criterion_group! {
    name = group;
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4));
    targets = cpu, prior_onnx
}
criterion_main!(group);
