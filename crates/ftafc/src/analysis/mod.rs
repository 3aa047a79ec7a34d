//! What is checked about a design before and after a run: Assumption 1 on the constraint box, the conditioning of the loop, feasible gains (docs/method.md §8), and the sampling of the set they hold on.

pub mod actuation;
pub mod assumptions;
pub mod conditioning;
pub mod feasibility;
pub(crate) mod sampling;
