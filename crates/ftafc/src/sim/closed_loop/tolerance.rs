//! The tolerances of the error coordinates: how tightly each fast error `z_i` is integrated,
//! set by what it does to `u` ([`U_TOLERANCE`]) and bounded below by what rounding lets it
//! resolve ([`rounding_floor`]).

/// In error coordinates the local error of `u` is held to `U_TOLERANCE (atol + rtol |u|)`
/// through the tolerances of the `z_i`. Measured at the default tolerances against error-form
/// runs at rtol 1e-10 (Example 1) and 1e-9 (Example 2), the largest error of `u` after `T0` over
/// every row as a share of its range, and the steps: 300 gives 2.9e-4 / 1.3e-4 in 1058 / 1033
/// steps (99 % of the rows within 7.8e-5 / 9.1e-5); 200 gives 2.2e-4 / 8.7e-5 in 1143 / 1143;
/// 100 gives 6.5e-5 / 1.4e-4 in 1370 / 1376. The third-order example: 7.6e-4 at 300 and 7.0e-4 at
/// 100, from single rows inside long steps (99 % within 2.3e-4 and 1.4e-4). Before Newton's
/// first ratio stopped counting as divergence (see the integrator), 1000 had given 9.2e-4 /
/// 8.0e-4.
pub const U_TOLERANCE: f64 = 300.0;

/// No scaled tolerance (of a `z_i`) goes below `ROUNDING_FLOOR` times the rounding floor of its
/// component:
/// `eps sum_j |J_kj| |y_j| / |J_kk|`, what rounding the other components (each by `eps |y_j|`)
/// moves the component's fast equilibrium by. A `z_i` slaved to `x_1` through a large gain
/// cannot be computed more finely than that; a tolerance near it makes the error estimate sit
/// at a noise floor of about 1 whatever the step, and the steps collapse (Example 2 at rtol
/// 1e-10: 641365 steps).
pub(crate) const ROUNDING_FLOOR: f64 = 100.0;

/// The rounding floor of component `k` at `y` for the row-major `m x m` Jacobian `jac`:
/// [`ROUNDING_FLOOR`] `eps sum_j |J_kj| |y_j| / |J_kk|` (0 where `J_kk` vanishes).
pub(crate) fn rounding_floor(jac: &[f64], y: &[f64], k: usize) -> f64 {
    let m = y.len();
    let row = &jac[k * m..(k + 1) * m];
    let diag = row[k].abs();
    let spread: f64 = row.iter().zip(y).map(|(j, v)| (j * v).abs()).sum();
    if crate::value::is_positive(diag) {
        ROUNDING_FLOOR * f64::EPSILON * spread / diag
    } else {
        0.0
    }
}
