//! The scenario parser on arbitrary text: an error or a scenario, never a panic. A scenario
//! that loads is also checked (all rules, assumption check).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(p) = ftafc::scenario::parse(text, "fuzz.toml") {
            let _ = ftafc::scenario::rules(&p);
            let _ = ftafc::scenario::finish(p);
        }
    }
});
