//! Runs the paper's Example 1 (docs/method.md §9) and prints the headline metrics.
//!
//! `cargo run --release -p ftafc --example paper_example_1 [radau5|bdf|tr-bdf2|esdirk34]`
//! (diffsol's `bdf`, `tr-bdf2`, `esdirk34` with `--features diffsol`; the default is Radau IIA,
//! the method `ftafc run` uses).
//!
//! It runs the built-in scenario (`ftafc::scenario::paper::example_1`, the file
//! `examples/paper-example-1.toml`) through [`ftafc::Scenario::simulate_with`], whose closed
//! loop the library has already compiled. A program with a plant type of its own builds it with
//! `ftafc::Simulation::new(&design, &plant, &reference, ...)` instead (the crate's doc), which
//! compiles the closed loop again for that type.

use ftafc::{Method, SimulationOptions};

fn main() {
    env_logger::init();
    let method = std::env::args()
        .nth(1)
        .and_then(|s| Method::from_name(&s))
        .filter(|m| {
            m.available() || {
                eprintln!("{} needs --features diffsol; running radau5", m.name());
                false
            }
        })
        .unwrap_or(Method::Radau5);
    let scn = ftafc::scenario::paper::example_1();
    let design = &scn.design;
    let newton_tolerance = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(scn.options.newton_tolerance);
    // The scenario file's own settings (horizon, output step, tolerances), as `ftafc run`.
    let options = SimulationOptions {
        method,
        newton_tolerance,
        ..scn.options.clone()
    };
    let start = std::time::Instant::now();
    let traj = scn.simulate_with(options).expect("run starts");
    let wall = start.elapsed().as_secs_f64();
    let t0 = design.performance().t0();
    let max_z1_after = traj
        .samples
        .iter()
        .filter(|s| s.t >= t0)
        .map(|s| s.z[0].abs())
        .fold(0.0, f64::max);
    let max_u = traj.samples.iter().map(|s| s.u.abs()).fold(0.0, f64::max);
    let min_x2 = traj.samples.iter().map(|s| s.x[1]).fold(f64::MAX, f64::min);
    println!("method {}: stop {:?}", method.name(), traj.stop);
    println!(
        "samples {} last t {}",
        traj.samples.len(),
        traj.samples.last().unwrap().t
    );
    println!("max |z1| after T0 = {max_z1_after:e}, max |u| = {max_u:e}, min x2 = {min_x2}");
    println!("{:?}", traj.stats);
    println!("wall {wall:.3} s");
    let us: Vec<f64> = traj
        .samples
        .iter()
        .filter(|s| s.t > t0 + 1.0)
        .map(|s| s.u)
        .collect();
    let jump = us
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max);
    println!("largest u jump between output points after T0+1: {jump:e}");
}
