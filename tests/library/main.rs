//! Library-level integration tests: codecs, depth, the engine (ONNX Runtime, pools, queues),
//! enhancement and evaluation, plus the offline CLI. One test binary (instead of one per file)
//! so the suite links once; nextest still runs every test in its own process.

mod codec_depth;
mod codec_fuzz;
mod codec_image;
mod codec_meta;
mod depth_cli;
mod depth_mask;
mod depth_math;
mod depth_onnx;
mod depth_pipeline;
mod depth_points;
mod depth_support;
mod engine_manifest;
mod engine_metrics;
mod engine_onnx;
mod engine_priority;
mod engine_queue;
mod engine_runtime;
mod engine_support;
mod enhance_cli;
mod enhance_props;
mod enhance_quality;
mod enhance_scene;
mod enhance_seathru;
mod enhance_steps;
mod eval_cap;
mod eval_cli;
mod eval_dataset;
mod eval_math;
mod eval_support;
