//! Helpers every test module shares: the repository's example files and scenarios.

use ftafc::Design;
use ftafc::Trajectory;
use ftafc::scenario::{self, Scenario};
use std::path::{Path, PathBuf};

/// A path relative to this crate's folder (`tests/data/...`, `../../examples/...`).
pub fn crate_path(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// The text of `examples/<name>`.
pub fn example_text(name: &str) -> String {
    std::fs::read_to_string(crate_path("../../examples").join(name)).unwrap()
}

/// `examples/<name>`, loaded.
pub fn example(name: &str) -> Scenario {
    scenario::load(&example_text(name), name).unwrap_or_else(|e| panic!("{e}"))
}

/// A scenario file given relative to this crate's folder, loaded.
pub fn load(rel: &str) -> Scenario {
    let text = std::fs::read_to_string(crate_path(rel)).unwrap();
    scenario::load(&text, rel).unwrap_or_else(|e| panic!("{e}"))
}

/// A scenario text, loaded.
pub fn load_text(text: &str) -> Scenario {
    scenario::load(text, "t.toml").unwrap_or_else(|e| panic!("{e}"))
}

/// The scenario's closed loop with its own settings.
pub fn run(s: &Scenario) -> Trajectory {
    s.simulate().unwrap()
}

/// The design of the paper's Example 1 (docs/method.md §9).
pub fn example1() -> Design {
    ftafc::plant::PaperExample1::paper_design()
}
