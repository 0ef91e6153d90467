//! `aquadepth enhance`.

#[derive(Debug, clap::Args)]
pub struct EnhanceArgs {}

pub fn run(_args: EnhanceArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
