//! Any text as a scenario file: loading, the rules of `ftafc check` and one controller
//! evaluation never panic, hang or overflow the stack; errors carry a location.
#![no_main]

use ftafc::scenario;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match scenario::parse(text, "fuzz.toml") {
        Err(e) => assert!(e.line >= 1 && e.column >= 1),
        Ok(p) => {
            let _ = scenario::rules(&p);
            let _ = scenario::assumption_checks(&p);
            if let Ok(s) = scenario::finish(p) {
                let n = s.design.order();
                let mut yd = vec![0.0; n + 1];
                ftafc::Reference::derivatives(&s.reference, 0.0, &mut yd);
                let _ = s.design.evaluate(0.0, &s.x0, &yd, &s.state0);
            }
        }
    }
});
