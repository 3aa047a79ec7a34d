//! One module per subcommand, named after it: each parses nothing (clap does, in `main.rs`),
//! loads its inputs, calls the library, prints and writes its outputs.

pub mod check;
pub mod compare;
pub mod eval;
pub mod export;
pub mod feasibility;
pub mod implementable;
pub mod plot;
pub mod report;
pub mod reproduce;
pub mod run;
pub mod sweep;
pub mod tune;
