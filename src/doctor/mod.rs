//! `quadapt doctor`: every reason an offboard flight would fail, found
//! before take-off, each with its fix.
//!
//! - [`probe`]: the only part with I/O. It connects as the bridge would
//!   (same link, same identity: the vehicle's system id, component 191),
//!   never arms and never changes modes, and gathers an [`Observation`]:
//!   link counters, heartbeats, parameters, stream rates, TIMESYNC round
//!   trips, STATUSTEXTs;
//! - [`checks`]: pure rules from an observation (and the config and the
//!   mission) to one [`Check`] per line, PASS / WARN / FAIL with the fix;
//! - parameter values and command results in words are
//!   [`crate::codec::words`], shared with the backend's refusals.

pub mod ardrone;
pub mod checks;
pub mod probe;
pub mod truth;

pub use checks::evaluate;
pub use probe::{probe, Observation, ProbeOptions};

use serde::Serialize;

/// The outcome of one check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum Verdict {
    Pass,
    Warn,
    Fail,
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Verdict::Pass => "PASS",
            Verdict::Warn => "WARN",
            Verdict::Fail => "FAIL",
        })
    }
}

/// One line of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    /// Stable identifier, `group.name` (e.g. `px4.MAV_FWDEXTSP`).
    pub id: String,
    pub verdict: Verdict,
    /// What was found, in words.
    pub detail: String,
    /// The exact fix (parameter and value, wiring, command); present for every non-pass.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fix: Option<String>,
}

impl Check {
    pub fn pass(id: impl Into<String>, detail: impl Into<String>) -> Check {
        Check {
            id: id.into(),
            verdict: Verdict::Pass,
            detail: detail.into(),
            fix: None,
        }
    }

    pub fn warn(id: impl Into<String>, detail: impl Into<String>, fix: impl Into<String>) -> Check {
        Check {
            id: id.into(),
            verdict: Verdict::Warn,
            detail: detail.into(),
            fix: Some(fix.into()),
        }
    }

    pub fn fail(id: impl Into<String>, detail: impl Into<String>, fix: impl Into<String>) -> Check {
        Check {
            id: id.into(),
            verdict: Verdict::Fail,
            detail: detail.into(),
            fix: Some(fix.into()),
        }
    }
}

/// Every check of one run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Report {
    pub checks: Vec<Check>,
}

impl Report {
    pub fn failed(&self) -> usize {
        self.checks.iter().filter(|c| c.verdict == Verdict::Fail).count()
    }

    pub fn warned(&self) -> usize {
        self.checks.iter().filter(|c| c.verdict == Verdict::Warn).count()
    }

    pub fn get(&self, id: &str) -> Option<&Check> {
        self.checks.iter().find(|c| c.id == id)
    }

    /// One line per check, the fix indented under each non-pass.
    pub fn to_text(&self) -> String {
        let width = self.checks.iter().map(|c| c.id.len()).max().unwrap_or(0);
        let mut out = String::new();
        for c in &self.checks {
            out.push_str(&format!("{}  {:width$}  {}\n", c.verdict, c.id, c.detail));
            if let Some(fix) = &c.fix {
                out.push_str(&format!("      {:width$}  fix: {fix}\n", ""));
            }
        }
        out.push_str(&format!(
            "{} checks: {} passed, {} warnings, {} failed\n",
            self.checks.len(),
            self.checks.len() - self.failed() - self.warned(),
            self.warned(),
            self.failed()
        ));
        out
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_counts_and_prints_every_fix() {
        let r = Report {
            checks: vec![
                Check::pass("link.frames", "ok"),
                Check::warn("link.rtt", "slow", "faster link"),
                Check::fail("px4.MAV_FWDEXTSP", "0", "param set MAV_FWDEXTSP 1"),
            ],
        };
        assert_eq!((r.failed(), r.warned()), (1, 1));
        let t = r.to_text();
        assert!(t.contains("FAIL  px4.MAV_FWDEXTSP"), "{t}");
        assert!(t.contains("fix: param set MAV_FWDEXTSP 1"), "{t}");
        assert!(t.ends_with("3 checks: 1 passed, 1 warnings, 1 failed\n"), "{t}");
        let j: serde_json::Value = serde_json::from_str(&r.to_json()).unwrap();
        assert_eq!(j["checks"][2]["verdict"], "FAIL");
        assert!(j["checks"][0].get("fix").is_none());
    }
}
