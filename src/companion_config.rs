//! The bridge's configuration file (`config/*.toml`).
