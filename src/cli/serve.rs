//! `aquadepth serve`.

pub fn run(_cfg: crate::config::ServeConfig) -> anyhow::Result<()> {
    anyhow::bail!("not implemented yet")
}
