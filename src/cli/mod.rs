//! The `aquadepth` command line: the same library calls as the server, offline.
//!
//! One file per subcommand; each defines its own arguments and a `run` function.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

pub mod bench_depth;
pub mod bench_enhance;
pub mod client;
pub mod depth;
pub mod enhance;
pub mod evaluate;
pub mod evaluate_enhance;
pub mod openapi;
pub mod serve;

use std::path::Path;

/// Names of the regular files directly in `dir`, symbolic links followed (datasets are often
/// linked in rather than copied). The dataset commands and the client pair inputs by them.
pub(crate) fn file_names(dir: &Path) -> std::io::Result<Vec<String>> {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        if std::fs::metadata(entry.path()).is_ok_and(|m| m.is_file())
            && let Some(n) = entry.file_name().to_str()
        {
            names.push(n.to_string());
        }
    }
    Ok(names)
}

/// [`file_names`], with the folder named in the error.
pub(crate) fn list(dir: &Path) -> anyhow::Result<Vec<String>> {
    use anyhow::Context;
    file_names(dir).with_context(|| format!("cannot list {}", dir.display()))
}

#[derive(Debug, Parser)]
#[command(
    name = "aquadepth",
    version,
    about = "Underwater image enhancement, depth estimation and depth evaluation"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the HTTP service.
    Serve(crate::config::ServeConfig),
    /// Enhance one image file.
    Enhance(enhance::EnhanceArgs),
    /// Estimate depth for one image file.
    Depth(depth::DepthArgs),
    /// Score depth maps against ground truth (one pair, or a whole dataset folder).
    Evaluate(evaluate::EvaluateArgs),
    /// Score enhancement methods on a folder of images (PSNR/SSIM against references, UIQM, UCIQE).
    EvaluateEnhance(evaluate_enhance::EvaluateEnhanceArgs),
    /// Measure per-frame cost in-process; prints one JSON line.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Print the OpenAPI document.
    Openapi(openapi::OpenapiArgs),
    /// Send files or folders to a running server (retries, resume, progress; JSON summary).
    Client(client::ClientArgs),
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Decode, enhance and encode one image repeatedly.
    Enhance(bench_enhance::BenchEnhanceArgs),
    /// Run the depth pipeline on one image repeatedly.
    Depth(bench_depth::BenchDepthArgs),
}

/// An error the user fixes by changing the command line (a missing or contradicting
/// parameter found only once a file is read): exit code 2, like clap's own usage errors.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Parse the command line, run the subcommand, and turn errors into a message and exit code 1
/// (2 for a [`UsageError`]).
pub fn main() -> ExitCode {
    crate::memory::retain_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Serve(cfg) => serve::run(cfg),
        Command::Enhance(args) => enhance::run(args),
        Command::Depth(args) => depth::run(args),
        Command::Evaluate(args) => evaluate::run(args),
        Command::EvaluateEnhance(args) => evaluate_enhance::run(args),
        Command::Bench(BenchCommand::Enhance(args)) => bench_enhance::run(args),
        Command::Bench(BenchCommand::Depth(args)) => bench_depth::run(args),
        Command::Openapi(args) => openapi::run(args),
        // Its own exit codes: 1 when some input failed, 2 for usage errors.
        Command::Client(args) => return client::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            if err.chain().any(|e| e.is::<UsageError>()) {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
