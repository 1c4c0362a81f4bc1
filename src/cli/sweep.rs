//! `quadapt sweep FILE [--shard I/N]`, `quadapt sweep merge` and
//! `quadapt sweep table`.

use crate::sweep::firmware::{self, FirmwareCampaign};
use crate::sweep::{merge, preamble, preamble_of, run_shard, AnyCampaign, Campaign, Shard};
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};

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
    /// Worker threads of an offline campaign (default 0 = all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Firmware campaigns: flights at once, each its own firmware process
    /// and instance number (default 1; a firmware runs in real time, so at
    /// most about half the cores).
    #[arg(long)]
    pub parallel: Option<usize>,
    /// Firmware campaigns: where each run's directory goes (logs, the
    /// firmware's console); default runs/<campaign name>.
    #[arg(long)]
    pub runs: Option<PathBuf>,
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
    /// The markdown table of a firmware campaign's merged table: a line per
    /// vehicle and case (median of the repeats), grouped by firmware.
    Table {
        /// The merged table (or one shard's).
        merged: PathBuf,
        /// Where the markdown goes (default: stdout).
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

fn read(p: &Path) -> anyhow::Result<String> {
    std::fs::read_to_string(p).with_context(|| format!("read {}", p.display()))
}

pub fn run(args: SweepArgs) -> anyhow::Result<()> {
    match &args.merge {
        Some(SweepCommand::Merge { parts, out }) => {
            let mut texts = Vec::new();
            for p in parts {
                texts.push((p.display().to_string(), read(p)?));
            }
            let merged = merge(&texts)?;
            let runs = merged.lines().count().saturating_sub(2);
            write_out(out, &merged)?;
            eprintln!("merged {} parts: {runs} runs", parts.len());
            return Ok(());
        }
        Some(SweepCommand::Table { merged, out }) => {
            let rows = firmware::read_rows(&read(merged)?).with_context(|| merged.display().to_string())?;
            return write_out(out, &crate::sweep::table::markdown(&rows));
        }
        None => {}
    }
    let Some(file) = &args.file else {
        bail!("give a campaign file (quadapt sweep FILE), `quadapt sweep merge PARTS...` or `quadapt sweep table MERGED`");
    };
    let text = read(file)?;
    let shard = Shard::parse(&args.shard)?;
    match AnyCampaign::parse(&text, file)? {
        AnyCampaign::Offline(c) => {
            if args.parallel.is_some() || args.runs.is_some() {
                bail!("--parallel and --runs are for firmware campaigns (kind = \"firmware\"); an offline campaign takes --threads");
            }
            run_offline(&args, &c, &text, shard)
        }
        AnyCampaign::Firmware(c) => {
            if args.threads.is_some() {
                bail!("--threads is for offline campaigns; a firmware campaign takes --parallel (flights at once)");
            }
            run_firmware(&args, &c, &text, shard)
        }
    }
}

fn run_offline(args: &SweepArgs, campaign: &Campaign, text: &str, shard: Shard) -> anyhow::Result<()> {
    let mine = (0..campaign.total_runs()).filter(|i| shard.holds(*i)).count() as u64;
    // Live on a terminal, a plain line every 10 % or 5 s otherwise, with
    // the time left at the pace so far.
    let counter = super::progress::RunCounter::new(mine, "runs");
    let table = run_shard(campaign, shard, args.threads.unwrap_or(0), &|n| counter.done(n))?;
    let took = counter.finish();
    super::progress::line(&format!(
        "  {mine} runs of {} (shard {}/{}) in {:.2} s",
        campaign.total_runs(),
        shard.index,
        shard.count,
        took.as_secs_f64()
    ));
    write_out(&args.out, &(preamble(campaign, text, shard) + &table))
}

fn run_firmware(args: &SweepArgs, campaign: &FirmwareCampaign, text: &str, shard: Shard) -> anyhow::Result<()> {
    let mine = campaign.shard_runs(shard).len() as u64;
    let runs = args.runs.clone().unwrap_or_else(|| PathBuf::from("runs").join(&campaign.name));
    let parallel = args.parallel.unwrap_or(1);
    if parallel == 0 {
        bail!("--parallel 0: give at least 1 flight at once");
    }
    super::progress::line(&format!(
        "  {mine} firmware flights of {} (shard {}/{}), {parallel} at once, run directories in {}",
        campaign.total_runs(),
        shard.index,
        shard.count,
        runs.display()
    ));
    let counter = super::progress::RunCounter::new(mine, "flights");
    let table = firmware::run_shard(campaign, shard, parallel, &runs, &|n| counter.done(n))?;
    let took = counter.finish();
    let failed = firmware::read_rows(&table).map_or(0, |rows| rows.iter().filter(|r| !r.completed).count());
    super::progress::line(&format!(
        "  {mine} flights in {:.0} s, {failed} did not complete (their rows say why)",
        took.as_secs_f64()
    ));
    write_out(
        &args.out,
        &(preamble_of(&campaign.name, text, campaign.total_runs(), shard) + &table),
    )
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    #[test]
    fn the_command_line_is_consistent_and_sweep_takes_a_file_or_merge() {
        crate::cli::Cli::command().debug_assert();
        let parse = |args: &[&str]| crate::cli::Cli::try_parse_from_args(args);
        assert!(parse(&["sweep", "c.toml", "--shard", "1/4"]).is_ok());
        assert!(parse(&["sweep", "c.toml", "--shard", "1/4", "--parallel", "2", "--runs", "r"]).is_ok());
        assert!(parse(&["sweep", "merge", "a.csv", "b.csv", "--out", "m.csv"]).is_ok());
        assert!(parse(&["sweep", "merge"]).is_err(), "merge needs parts");
        assert!(parse(&["sweep", "table", "m.csv"]).is_ok());
        assert!(parse(&["bench", "faults", "--short", "--check"]).is_ok());
        assert!(parse(&["bench", "--repeats", "3"]).is_ok());
    }
}
