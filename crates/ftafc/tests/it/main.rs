//! The library's integration tests, in one test binary (one link at opt-level 3 instead of
//! eleven), with the helpers they share in `common`.

mod common;

mod bad_inputs;
mod conditioning;
mod conformance;
mod error_coordinates;
mod export;
mod faults;
mod feasibility;
mod golden;
mod gradients;
mod independent;
mod jacobian;
mod properties;
mod sampled;
mod scenarios;
mod tune;
