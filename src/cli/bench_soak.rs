//! `quadapt bench soak` and `quadapt bench scale`.

#[derive(Debug, clap::Args)]
pub struct SoakArgs {}

#[derive(Debug, clap::Args)]
pub struct ScaleArgs {}

pub fn soak(_a: SoakArgs) -> anyhow::Result<()> {
    anyhow::bail!("todo")
}

pub fn scale(_a: ScaleArgs) -> anyhow::Result<()> {
    anyhow::bail!("todo")
}
