//! The paper's two examples (docs/method.md §9), from the scenario files bundled with ftafc: the
//! one source of their constants, for `ftafc reproduce`, the tests and the library's examples.

use super::{Scenario, load};

/// The text of `examples/paper-example-1.toml`.
pub const EXAMPLE_1: &str = include_str!("../../../../examples/paper-example-1.toml");

/// The text of `examples/paper-example-2.toml`.
pub const EXAMPLE_2: &str = include_str!("../../../../examples/paper-example-2.toml");

/// Example 1: the second-order non-affine plant with a known control direction.
pub fn example_1() -> Scenario {
    load(EXAMPLE_1, "<built-in paper-example-1.toml>").expect("the bundled example loads")
}

/// Example 2: the inverted pendulum under the Nussbaum controller.
pub fn example_2() -> Scenario {
    load(EXAMPLE_2, "<built-in paper-example-2.toml>").expect("the bundled example loads")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::design::Direction;

    #[test]
    fn the_bundled_examples_hold_the_constants_of_docs_method_9() {
        let e1 = example_1().design;
        let p = e1.performance();
        assert_eq!((p.lambda, p.mu0, p.mu_t0, p.tau), (0.3, 1.0, 0.05, 1.0));
        assert_eq!(e1.k_c(), [3.2, 8.0]);
        assert_eq!(e1.direction(), Direction::Positive);
        let e2 = example_2().design;
        assert_eq!(e2.performance().mu_t0, 0.01);
        assert_eq!(e2.k_c(), [1.2, 3.5]);
        assert_eq!(e2.direction(), Direction::Unknown);
    }
}
