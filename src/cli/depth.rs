//! `aquadepth depth`.

#[derive(Debug, clap::Args)]
pub struct DepthArgs {}

pub fn run(_args: DepthArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
