//! aquadepth: colour restoration, depth estimation and depth evaluation for underwater
//! camera frames, served over HTTP and usable from the command line.
//!
//! Dependencies point one way:
//! `enhance`, `depth`, `eval` (pure mathematics over buffers, no I/O, no async) ←
//! `codec` (bytes ↔ buffers, under limits) ← `engine` (ONNX Runtime, manifests, bounded pools) ←
//! `pipeline` (the operations the CLI and the server share) ← `source` (live camera feeds
//! through ffmpeg, processed by the pipeline) ← `http` ← `client` (which shares the server's
//! wire types and the feed reader), `cli`.

pub mod cli;
pub mod client;
pub mod codec;
pub mod config;
pub mod cpu_time;
pub mod depth;
pub mod engine;
pub mod enhance;
pub mod error;
pub mod eval;
pub mod http;
pub mod memory;
pub mod names;
pub mod pipeline;
pub mod restore;
pub mod source;

pub use error::ErrorKind;
