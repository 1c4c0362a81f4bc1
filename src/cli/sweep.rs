//! `quadapt sweep FILE [--shard I/N]` and `quadapt sweep merge`.

use crate::sweep::{merge, preamble, run_shard, Campaign, Shard};
use anyhow::{bail, Context};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    pub merge: Option<SweepCommand>,
    /// The campaign file (examples/campaigns/*.toml).
    pub file: Option<PathBuf>,
    /// Run only shard I of N (0-based: a Slurm array task id or a
    /// Kubernetes JOB_COMPLETION_INDEX); the runs with index % N == I.
    #[arg(long, default_value = "0/1")]
    pub shard: String,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Where the shard's table goes (default: stdout).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, clap::Subcommand)]
pub enum SweepCommand {
    /// Merge shard tables into the campaign's table (refuses gaps, repeats and mixed campaigns).
    Merge {
        /// The shard tables.
        #[arg(required = true)]
        parts: Vec<PathBuf>,
        /// Where the merged table goes (default: stdout).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

fn write_out(out: &Option<PathBuf>, text: &str) -> anyhow::Result<()> {
    match out {
        Some(p) => {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
            }
            // A device or a pipe (/dev/null, /dev/stdout) is written to, never
            // renamed over.
            if std::fs::metadata(p).is_ok_and(|m| !m.is_file()) {
                return std::fs::write(p, text).with_context(|| format!("write {}", p.display()));
            }
            // A file is written whole, then renamed: a killed job leaves no half table.
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let tmp = p.with_file_name(format!(".{name}.partial"));
            std::fs::write(&tmp, text).with_context(|| format!("write {}", tmp.display()))?;
            std::fs::rename(&tmp, p).with_context(|| format!("rename to {}", p.display()))?;
            Ok(())
        }
        None => {
            print!("{text}");
            Ok(())
        }
    }
}

pub fn run(args: SweepArgs) -> anyhow::Result<()> {
    if let Some(SweepCommand::Merge { parts, out }) = &args.merge {
        let mut texts = Vec::new();
        for p in parts {
            texts.push((
                p.display().to_string(),
                std::fs::read_to_string(p).with_context(|| format!("read {}", p.display()))?,
            ));
        }
        let merged = merge(&texts)?;
        let runs = merged.lines().count().saturating_sub(2);
        write_out(out, &merged)?;
        eprintln!("merged {} parts: {runs} runs", parts.len());
        return Ok(());
    }
    let Some(file) = &args.file else {
        bail!("give a campaign file (quadapt sweep FILE) or `quadapt sweep merge PARTS...`");
    };
    let text = std::fs::read_to_string(file).with_context(|| format!("read {}", file.display()))?;
    let campaign = Campaign::parse(&text, file)?;
    let shard = Shard::parse(&args.shard)?;
    let mine = (0..campaign.total_runs()).filter(|i| shard.holds(*i)).count() as u64;
    // Live on a terminal, a plain line every 10 % or 5 s otherwise, with
    // the time left at the pace so far.
    let counter = super::progress::RunCounter::new(mine, "runs");
    let table = run_shard(&campaign, shard, args.threads, &|n| counter.done(n))?;
    let took = counter.finish();
    super::progress::line(&format!(
        "  {mine} runs of {} (shard {}/{}) in {:.2} s",
        campaign.total_runs(),
        shard.index,
        shard.count,
        took.as_secs_f64()
    ));
    write_out(&args.out, &(preamble(&campaign, &text, shard) + &table))
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    #[test]
    fn the_command_line_is_consistent_and_sweep_takes_a_file_or_merge() {
        crate::cli::Cli::command().debug_assert();
        let parse = |args: &[&str]| crate::cli::Cli::try_parse_from_args(args);
        assert!(parse(&["sweep", "c.toml", "--shard", "1/4"]).is_ok());
        assert!(parse(&["sweep", "merge", "a.csv", "b.csv", "--out", "m.csv"]).is_ok());
        assert!(parse(&["sweep", "merge"]).is_err(), "merge needs parts");
        assert!(parse(&["bench", "faults", "--short", "--check"]).is_ok());
        assert!(parse(&["bench", "--repeats", "3"]).is_ok());
    }
}
