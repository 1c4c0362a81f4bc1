//! Every loader of user files: bridge config, vehicle profile, mission,
//! fault file, campaign. Refused with an error or accepted; never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let p = Path::new("fuzz.toml");
    let _ = quadapt::config::companion::CompanionConfig::parse(text, p);
    let _ = quadapt::config::Profile::parse(text, p);
    let _ = quadapt::mission::Mission::parse(text, p);
    let _ = quadapt::sitl::faults::FaultConfig::parse(text, p);
    if let Ok(c) = quadapt::sweep::Campaign::parse(text, p) {
        for i in 0..c.total_runs().min(4) {
            let _ = c.run_params(i);
        }
    }
});
