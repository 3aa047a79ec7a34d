//! The closed-loop Jacobian the stiff solver uses (forward-mode duals through the whole nested
//! controller) agrees entry by entry with Richardson-extrapolated central differences of the
//! right-hand side.

use crate::common::{derivative_agrees, richardson, row_size};
use ftafc::plant::{InvertedPendulum, PaperExample1};

/// Per-entry tolerance: relative to the difference, plus a floor relative to the row.
const REL: f64 = 1e-6;
const ABS: f64 = 1e-9;
use ftafc::reference::Sinusoid;
use ftafc::{ClosedLoop, ControllerState, Design, Simulation, SimulationOptions};

fn check<P: ftafc::Plant, R: ftafc::Reference>(lp: &ClosedLoop<P, R>, t: f64, y: &[f64]) {
    let m = lp.dim();
    let jac = lp.jacobian(t, y).unwrap();
    for c in 0..m {
        let column = richardson(1e-3 * y[c].abs().max(1e-3), |h| {
            let mut yh = y.to_vec();
            yh[c] += h;
            let mut f = vec![0.0; m];
            lp.right_hand_side(t, &yh, &mut f).ok()?;
            Some(f)
        })
        .expect("the differences stay inside the admissible set");
        for (r, &fd) in column.iter().enumerate() {
            let (ad, row) = (jac[r * m + c], row_size(&jac, m, r));
            assert!(
                derivative_agrees(ad, fd, row, REL, ABS),
                "t = {t}: J[{r}][{c}]: AD {ad:e} FD {fd:e} (row {row:e})"
            );
        }
    }
}

/// Checks the Jacobian at points of a short simulated run (before, at and after T0).
fn along_run<P: ftafc::Plant, R: ftafc::Reference>(
    d: &Design,
    p: &P,
    r: &R,
    lp: &ClosedLoop<P, R>,
    x0: &[f64],
    zeta0: f64,
) {
    let opts = SimulationOptions {
        t_end: 5.0,
        output_step: 0.25,
        ..SimulationOptions::default()
    };
    let st = ControllerState::new(&[0.2, 0.2], zeta0).unwrap();
    let traj = Simulation::new(d, p, r, x0, st, opts).run().unwrap();
    assert!(traj.completed(), "{:?}", traj.stop);
    for s in traj.samples.iter().step_by(3) {
        let mut y = vec![s.x[0], s.x[1], s.theta[0], s.theta[1]];
        if lp.dim() == 5 {
            y.push(s.zeta);
        }
        check(lp, s.t, &y);
    }
}

#[test]
fn example1_jacobian() {
    let d = ftafc::scenario::paper::example_1().design;
    let r = Sinusoid::cos(2.0, 1.0);
    let lp = ClosedLoop::new(&d, &PaperExample1, &r);
    along_run(&d, &PaperExample1, &r, &lp, &[2.5, 0.1], 0.0);
}

#[test]
fn example2_jacobian() {
    let d = ftafc::scenario::paper::example_2().design;
    let r = Sinusoid::sin(1.0, 1.0);
    let p = InvertedPendulum::default();
    let lp = ClosedLoop::new(&d, &p, &r);
    along_run(&d, &p, &r, &lp, &[0.01, 0.1], 0.8);
}
