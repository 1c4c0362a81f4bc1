//! `quadapt sim`, `check-config`, `plot`.

use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct SimArgs {}

#[derive(Debug, clap::Args)]
pub struct CheckConfigArgs {
    pub file: PathBuf,
}

#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    pub run_dir: PathBuf,
}

pub fn run(_a: SimArgs) -> anyhow::Result<()> {
    anyhow::bail!("not yet")
}
pub fn check_config(_a: CheckConfigArgs) -> anyhow::Result<()> {
    anyhow::bail!("not yet")
}
pub fn plot(_a: PlotArgs) -> anyhow::Result<()> {
    anyhow::bail!("not yet")
}
