//! `quadapt bench`: medians.

pub fn perf(_repeats: usize, _json: bool, _out: &Option<std::path::PathBuf>) -> anyhow::Result<()> {
    anyhow::bail!("todo")
}
