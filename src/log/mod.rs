//! Run logs: `log.csv`, `summary.json`, metrics.

pub mod tlog;
