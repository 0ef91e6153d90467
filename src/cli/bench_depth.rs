//! `aquadepth bench depth`.

#[derive(Debug, clap::Args)]
pub struct BenchDepthArgs {}

pub fn run(_args: BenchDepthArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
