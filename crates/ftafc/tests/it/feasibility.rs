//! Feasibility and gain design (docs/method.md §8).

use crate::common::example_text as example;
use ftafc::feasibility::{Omega, Problem, Settings, default_omega};
use ftafc::scenario;
use ftafc::{Design, Simulation};

fn settings(n: usize) -> Settings {
    Settings {
        k_bounds: vec![[0.01, 50.0]; n - 1],
        samples: 512,
        verify_samples: 4096,
        seed: 1,
        margin: 1e-6,
    }
}

fn omega_of(s: &ftafc::scenario::Scenario) -> Omega {
    let a = ftafc::assumptions::reference_bounds(&s.reference, s.options.t_end, s.design.order());
    default_omega(&s.design, a[..s.design.order()].to_vec(), s.state0.theta())
}

/// `sup |alpha_1|` at gain `k1` with the same sampling as the verification.
fn sup_at(d: &Design, om: &Omega, k1: f64, s: &Settings) -> f64 {
    let mut g = d.k().to_vec();
    g[0] = k1;
    let d = d.with_gains(&g).unwrap();
    Problem::new(&d, om)
        .sup(&d, 1, s.verify_samples, s.seed ^ 0xA5A5_5A5A_1234_5678)
        .0
}

/// The design with gains `K_1..K_{n-1}`, after checking that every `sup |alpha_m|` over a
/// fresh sample of `om` (another seed than the search's) stays below `k_c(m+1)`.
fn holds_on_a_fresh_sample(design: &Design, om: &Omega, gains: &[f64]) -> Design {
    let mut g = design.k().to_vec();
    g[..gains.len()].copy_from_slice(gains);
    let d = design.with_gains(&g).unwrap();
    let p = Problem::new(&d, om);
    for m in 1..d.order() {
        let (sup, _) = p.sup(&d, m, 8192, 987654321);
        assert!(sup < d.k_c()[m], "alpha{m}: {sup} >= {}", d.k_c()[m]);
    }
    d
}

#[test]
fn n2_set_mode_equals_bisection_on_k1() {
    // Boxes on e small enough that the terms without K1 stay below k_c2 at T0.
    for (f, e_max) in [
        ("paper-example-1.toml", 0.05),
        ("paper-example-2.toml", 0.005),
    ] {
        let s = scenario::load(&example(f), f).unwrap();
        let mut om = omega_of(&s);
        om.e_max = e_max;
        let mut st = settings(2);
        st.k_bounds = vec![[0.01, 2000.0]];
        let rep = Problem::new(&s.design, &om).solve(&st);
        assert!(rep.verified, "{f}: {rep:?}");
        let kc2 = s.design.k_c()[1];
        let (mut lo, mut hi) = (st.k_bounds[0][0], st.k_bounds[0][1]);
        assert!(sup_at(&s.design, &om, lo, &st) < kc2);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if sup_at(&s.design, &om, mid, &st) < kc2 {
                lo = mid
            } else {
                hi = mid
            }
        }
        let k1 = rep.gains[0];
        eprintln!(
            "{f}: set mode K1 = {k1}, bisection {lo}; sup {} < {kc2}; {} evaluations, {} rounds",
            rep.constraints[0].sup, rep.evaluations, rep.rounds
        );
        assert!(
            (k1 - lo).abs() <= 1e-4 * lo,
            "{f}: set mode {k1} vs bisection {lo}"
        );
        assert!(rep.constraints[0].margin >= 0.0);
    }
}

#[test]
fn seeded_runs_are_deterministic() {
    let s = scenario::load(&example("paper-example-1.toml"), "e").unwrap();
    let om = omega_of(&s);
    let a = Problem::new(&s.design, &om).solve(&settings(2));
    let b = Problem::new(&s.design, &om).solve(&settings(2));
    assert_eq!(a, b);
}

#[test]
fn n3_gains_hold_on_a_fresh_sample_and_in_the_loop() {
    let text = example("third-order.toml");
    let s = scenario::load(&text, "t").unwrap();
    let mut om = omega_of(&s);
    om.e_max = 0.02;
    om.z_max = 0.01;
    let mut st = settings(3);
    st.k_bounds = vec![[0.1, 20.0]; 2];
    let rep = Problem::new(&s.design, &om).solve(&st);
    assert!(rep.verified, "{rep:?}");
    let d = holds_on_a_fresh_sample(&s.design, &om, &rep.gains);
    eprintln!(
        "n=3 gains {:?}: {:?}",
        rep.gains,
        rep.constraints.iter().map(|c| c.sup).collect::<Vec<_>>()
    );
    let mut opts = s.options.clone();
    opts.t_end = 6.0;
    let t = Simulation::new(&d, &s.plant, &s.reference, &s.x0, s.state0, opts)
        .run()
        .unwrap();
    assert!(t.completed(), "{:?}", t.stop);
    let m = t.metrics();
    assert!(
        m.constraint_margin.iter().all(|&c| c > 0.0)
            && m.virtual_control_margin.iter().all(|&c| c > 0.0)
    );
}

/// A fourth-order flexible-joint arm (pure-feedback: non-affine in x3 and x4).
const FLEX_JOINT: &str = r#"name = "flex-joint"
[plant]
f = ["x2",
     "-a1*sin(x1) - b1*(x1 - x3) - 0.1*x2 + 0.05*tanh(x3)",
     "x4 + 0.1*sin(x4)",
     "b2*(x1 - x3) - 0.2*x4 + (2 + 0.5*cos(x1))*u"]
disturbance = ["0", "0.05*sin(2*t)", "0", "0.1*cos(t)"]
constants = { a1 = 2.0, b1 = 1.5, b2 = 3.0 }
initial_state = [0.0, 0.0, 0.0, 0.0]
[reference]
y = "0.5*sin(0.5*t)"
[constraints]
k = [1.5, 10.0, 100.0, 20000.0]
[performance]
lambda = 0.2
mu0 = 1.0
mu_t0 = 1.0
tau = 1.0
[controller]
direction = "positive"
k = [1.0, 1.0, 1.0, 1.0]
a = [1.0, 1.0, 1.0, 1.0]
beta = [1.0, 1.0, 1.0, 1.0]
sigma = [1.0, 1.0, 1.0, 1.0]
theta0 = [0.0, 0.0, 0.0, 0.0]
[feasibility]
k_bounds = [[0.01, 100.0], [0.01, 100.0], [0.01, 100.0]]
[simulation]
t_end = 10.0
"#;

/// On [`FLEX_JOINT`], COBYLA's candidate for the first working set lies outside it (its linear
/// models meet the cliff where a lower virtual control leaves its constraint and alpha is
/// undefined): the set mode used to keep the lower bounds of every gain, verified, and report
/// them as the largest feasible gains; the simulate mode kept the file's gains (every run of
/// COBYLA's steps of 10 stopped). Both now go as far towards COBYLA's answer as the working set
/// (the runs) allow, and the set mode goes on from there.
#[test]
fn n4_gains_leave_their_start_when_the_constraints_allow() {
    let s = scenario::load(FLEX_JOINT, "fj.toml").unwrap();
    let om = omega_of(&s);
    let mut st = settings(4);
    st.k_bounds = vec![[0.01, 100.0]; 3];
    st.margin = 0.05;
    let rep = Problem::new(&s.design, &om).solve(&st);
    assert!(rep.verified && !rep.infeasible, "{rep:?}");
    assert!(
        rep.gains.iter().all(|&k| k > 1.0),
        "still at the lower bounds: {:?}",
        rep.gains
    );
    holds_on_a_fresh_sample(&s.design, &om, &rep.gains);
    // By runs: above the file's gains, every run of them completed with the margins.
    let f = ftafc::scenario::feasibility::find(&s, ftafc::scenario::feasibility::Mode::Simulate)
        .unwrap();
    let sim = f.simulated.expect("a simulate report");
    assert!(sim.all_completed, "{sim:?}");
    assert!(sim.gains.iter().sum::<f64>() > 3.5, "{:?}", sim.gains);
    assert!(
        sim.state_margins
            .iter()
            .chain(&sim.alpha_margins)
            .all(|&m| m > 0.0),
        "{sim:?}"
    );
}
