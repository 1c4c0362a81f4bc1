//! `quadapt demo` (work in progress).

#[derive(Debug, clap::Args)]
pub struct DemoArgs {}

pub fn run(_args: DemoArgs) -> anyhow::Result<()> {
    anyhow::bail!("`quadapt demo` is not built yet")
}
