//! `quadapt fly` (work in progress).

#[derive(Debug, clap::Args)]
pub struct FlyArgs {}

pub fn run(_args: FlyArgs) -> anyhow::Result<()> {
    anyhow::bail!("`quadapt fly` is not built yet")
}
