//! `quadapt sweep` through the CLI: a 40-run campaign split in 4 shards
//! (as a Slurm array or an indexed Job would run it) merges into the table
//! of the unsharded run, byte for byte; the merge refuses a missing shard.
use crate::common;

use std::process::Command;

fn quadapt(args: &[&str]) -> std::process::Output {
    Command::new(common::quadapt_bin()).args(args).output().expect("run quadapt")
}

#[test]
fn four_shards_merged_equal_the_unsharded_campaign() {
    let dir = tempfile::tempdir().unwrap();
    // The shipped 1 000-run campaign, cut to 20 draws x 2 cases of 10 s.
    let text = std::fs::read_to_string(common::root().join("examples/campaigns/mc-1000.toml"))
        .unwrap()
        .replace("runs = 500", "runs = 20")
        .replace("duration_s = 60.0", "duration_s = 10.0");
    let campaign = dir.path().join("c.toml");
    std::fs::write(&campaign, text).unwrap();
    let c = campaign.to_str().unwrap();
    let path = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    let out = quadapt(&["sweep", c, "--out", &path("whole.csv")]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for k in 0..4 {
        let out = quadapt(&[
            "sweep",
            c,
            "--shard",
            &format!("{k}/4"),
            "--threads",
            "1",
            "--out",
            &path(&format!("p{k}.csv")),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let parts: Vec<String> = [2, 0, 3, 1].iter().map(|k| path(&format!("p{k}.csv"))).collect();
    let mut args = vec!["sweep", "merge"];
    args.extend(parts.iter().map(String::as_str));
    let merged = path("merged.csv");
    args.extend(["--out", &merged]);
    let out = quadapt(&args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let whole = std::fs::read_to_string(path("whole.csv")).unwrap();
    assert_eq!(whole.lines().count(), 2 + 40);
    assert_eq!(std::fs::read_to_string(&merged).unwrap(), whole);
    // Three of four shards: refused, and said why.
    let out = quadapt(&["sweep", "merge", &parts[0], &parts[1], &parts[2]]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("missing runs"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A device as --out is written to, not replaced by a file.
    let out = quadapt(&["sweep", c, "--shard", "0/4", "--out", "/dev/null"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        assert!(std::fs::metadata("/dev/null").unwrap().file_type().is_char_device());
    }
    // A bad shard is refused before anything runs.
    let out = quadapt(&["sweep", c, "--shard", "4/4"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--shard 4/4"));
}
