//! `aquadepth openapi`.

#[derive(Debug, clap::Args)]
pub struct OpenapiArgs {}

pub fn run(_args: OpenapiArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
