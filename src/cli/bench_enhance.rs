//! `aquadepth bench enhance`.

#[derive(Debug, clap::Args)]
pub struct BenchEnhanceArgs {}

pub fn run(_args: BenchEnhanceArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
