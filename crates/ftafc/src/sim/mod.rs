//! Simulation of the closed loop: the loop itself in error coordinates (docs/method.md §5a), plant coordinates (§5) or sampled (§5b), the sampled-data settings, and the integrators (Radau IIA; Dormand-Prince 5(4) for the plant between samples).

pub mod closed_loop;
pub(crate) mod dopri;
pub mod implementation;
pub(crate) mod radau;
