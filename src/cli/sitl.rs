//! `quadapt sitl` (work in progress).

#[derive(Debug, clap::Args)]
pub struct SitlArgs {}

pub fn run(_args: SitlArgs) -> anyhow::Result<()> {
    anyhow::bail!("`quadapt sitl` is not built yet")
}
