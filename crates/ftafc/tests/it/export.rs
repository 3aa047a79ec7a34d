//! The generated C against the library: compiled with the strictest flags, evaluated at random
//! admissible (and inadmissible) points for n = 2, 3, 4 and each control direction, its
//! compiled reference against automatic differentiation, and its closed loop against the
//! sampled simulator. Needs a C compiler (`$CC`, else `cc`).

use ftafc::export::{self, Options, Precision, ReferenceMode};
use ftafc::scenario::Scenario;
use ftafc::{ControllerState, Reference, StopReason};
use rand::{Rng, SeedableRng};
use std::path::Path;
use std::process::Command;

fn cc() -> String {
    std::env::var("CC")
        .ok()
        .filter(|c| !c.is_empty())
        .unwrap_or_else(|| "cc".into())
}

fn compile(dir: &Path, args: &[&str]) {
    let out = Command::new(cc())
        .current_dir(dir)
        .args(args)
        .output()
        .expect("a C compiler (set CC, or install cc)");
    assert!(
        out.status.success(),
        "{} {}:\n{}",
        cc(),
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Writes the harness `main` into `dir`, compiles each of `sources` with the strict flags and
/// links them with it into `dir/h`.
fn build(dir: &Path, main: &str, sources: &[&str]) {
    std::fs::write(dir.join("main.c"), main).unwrap();
    for src in sources {
        let mut args = ftafc::export::STRICT_FLAGS.to_vec();
        args.extend(["-c", src]);
        compile(dir, &args);
    }
    let mut args = vec!["-O2", "-o", "h", "main.c"];
    args.extend(sources);
    args.push("-lm");
    compile(dir, &args);
}

fn write(dir: &Path, f: &export::CFiles) {
    std::fs::write(dir.join(&f.header_name), &f.header).unwrap();
    std::fs::write(dir.join(&f.source_name), &f.source).unwrap();
}

/// A scenario of order `n` (a chain with the input gain of `sign`, `direction` as given).
fn scenario(n: usize, direction: &str, sign: &str, implementation: &str) -> Scenario {
    let mut f: Vec<String> = (1..n)
        .map(|i| format!("\"x{} + 0.1*sin(x{i})\"", i + 1))
        .collect();
    f.push(format!("\"-x{n} + {sign}(1 + 0.1*x1^2)*u\""));
    let kc = ["3.0", "100.0", "1e6", "1e14"];
    let ones = vec!["1.0"; n].join(", ");
    let text = format!(
        "name = \"export-{n}\"\n[plant]\nf = [{}]\ninitial_state = [{}]\n\
         [reference]\ny = \"0.5*sin(t) + 0.1*cos(2*t)^2\"\n[constraints]\nk = [{}]\n\
         [performance]\nlambda = {}\nmu0 = 1.0\nmu_t0 = 0.1\ntau = 2.0\n\
         [controller]\ndirection = \"{direction}\"\nk = [{ones}]\na = [{ones}]\nbeta = [{ones}]\n\
         sigma = [{}]\ntheta0 = [{}]\n[controller.fuzzy]\ncenters_per_state = 5\n\
         {implementation}\n[simulation]\nt_end = 3.0\noutput_step = 0.01\n",
        f.join(", "),
        vec!["0.0"; n].join(", "),
        kc[..n].join(", "),
        0.9 / (n as f64 + 1.0),
        vec!["0.5"; n].join(", "),
        vec!["0.1"; n].join(", "),
    );
    let p = ftafc::scenario::parse(&text, "export.toml").unwrap();
    ftafc::scenario::finish(p).unwrap()
}

/// The evaluation harness: reads `t x[n] yd[n+1] theta[n] zeta` per line, prints the status,
/// fault index, u, thetahat', zeta', e, alpha and z.
fn harness(p: &str) -> String {
    let up = p.to_ascii_uppercase();
    format!(
        r#"#include <stdio.h>
#include "{p}.h"
#define N {up}_N
int main(void)
{{
    double v;
    for (;;) {{
        {p}_real t, x[N], yd[N + 1], th[N], zeta;
        {p}_output o;
        int i, st;
        if (scanf("%lf", &v) != 1) return 0;
        t = ({p}_real)v;
        for (i = 0; i < N; ++i) {{ if (scanf("%lf", &v) != 1) return 2; x[i] = ({p}_real)v; }}
        for (i = 0; i <= N; ++i) {{ if (scanf("%lf", &v) != 1) return 2; yd[i] = ({p}_real)v; }}
        for (i = 0; i < N; ++i) {{ if (scanf("%lf", &v) != 1) return 2; th[i] = ({p}_real)v; }}
        if (scanf("%lf", &v) != 1) return 2;
        zeta = ({p}_real)v;
        st = {p}_evaluate(t, x, yd, th, zeta, &o);
        printf("%d %d %.17g", st, (int)o.fault_index, (double)o.u);
        for (i = 0; i < N; ++i) printf(" %.17g", (double)o.theta_dot[i]);
        printf(" %.17g %.17g", (double)o.zeta_dot, (double)o.e);
        for (i = 0; i + 1 < N; ++i) printf(" %.17g", (double)o.alpha[i]);
        for (i = 0; i < N; ++i) printf(" %.17g", (double)o.z[i]);
        printf("\n");
    }}
}}
"#
    )
}

/// Random points: most admissible (walked up the recursion, `x_i = alpha_{i-1} + z_i` with
/// small `z_i`), some not (a state beyond its constraint, `x1` out of the funnel).
/// `t`, `x`, `y_d^(0..n)`, `thetahat`, `zeta`.
type Point = (f64, Vec<f64>, Vec<f64>, Vec<f64>, f64);

fn points(s: &Scenario, count: usize, seed: u64) -> Vec<Point> {
    let d = &s.design;
    let n = d.order();
    let unknown = d.direction() == ftafc::Direction::Unknown;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    while out.len() < count {
        let t = rng.random_range(0.0..3.0);
        let yd: Vec<f64> = (0..=n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let theta: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..2.0)).collect();
        let zeta = if unknown {
            rng.random_range(-2.0..2.0)
        } else {
            0.0
        };
        let mu = d.performance().value(t);
        let mut x = vec![0.0; n];
        x[0] = yd[0] + rng.random_range(-0.8..0.8) * mu;
        let st = ControllerState::new(&theta, zeta).unwrap();
        let mut ok = true;
        for i in 1..n {
            let mut probe = x.clone();
            probe[i] = 0.0;
            match d.evaluate(t, &probe, &yd, &st) {
                Ok(o) => x[i] = o.alpha()[i - 1] + rng.random_range(-0.2..0.2),
                Err(_) => ok = false,
            }
        }
        if !ok {
            continue;
        }
        match out.len() % 10 {
            // A state beyond its constraint, or x1 out of the funnel (or of its constraint).
            7 => {
                let i = rng.random_range(0..n);
                x[i] = d.k_c()[i] * 1.01;
            }
            8 => x[0] = yd[0] + 1.2 * mu,
            _ => {}
        }
        out.push((t, x, yd, theta, zeta));
    }
    out
}

#[test]
fn generated_c_matches_the_library_at_random_points() {
    let dir = tempfile::tempdir().unwrap();
    let imp = "[implementation]\nsample_time = 1e-3\n";
    let cases = [
        (2, "positive", ""),
        (2, "negative", "-"),
        (2, "unknown", ""),
        (3, "positive", ""),
        (3, "negative", "-"),
        (3, "unknown", "-"),
        (4, "positive", ""),
        (4, "negative", "-"),
        (4, "unknown", ""),
    ];
    for (n, direction, sign) in cases {
        let s = scenario(n, direction, sign, imp);
        let o = Options {
            prefix: format!("c{n}{}", &direction[..3]),
            precision: Precision::F64,
            reference: ReferenceMode::Input,
        };
        let files = export::controller(&s, &o).unwrap();
        let w = dir.path().join(&o.prefix);
        std::fs::create_dir_all(&w).unwrap();
        write(&w, &files);
        build(&w, &harness(&o.prefix), &[files.source_name.as_str()]);
        let pts = points(&s, 1000, n as u64);
        let engine = s.design.with_evaluator(ftafc::Evaluator::Engine);
        let mut input = String::new();
        for (t, x, yd, th, z) in &pts {
            let v: Vec<String> = std::iter::once(t)
                .chain(x)
                .chain(yd)
                .chain(th)
                .chain([z])
                .map(|v| format!("{v:e}"))
                .collect();
            input.push_str(&v.join(" "));
            input.push('\n');
        }
        let out = run_with_input(&w.join("h"), &input);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines.len(), pts.len());
        let (mut worst, mut faults) = (0.0f64, 0);
        for ((t, x, yd, th, z), line) in pts.iter().zip(&lines) {
            let c: Vec<f64> = line
                .split_whitespace()
                .map(|v| v.parse().unwrap())
                .collect();
            let st = ControllerState::from_raw(th, *z);
            // The engine's evaluation (what the board runs; the nested dual numbers of the
            // reference path round in another order, and agree with it to the rounding bounds
            // of the engine's own tests).
            match engine.evaluate(*t, x, yd, &st) {
                Err(f) => {
                    faults += 1;
                    assert_eq!(
                        (c[0] as i32, c[1] as i32),
                        export::fault_code(&f),
                        "n = {n} {direction}: {f} at t = {t}, x = {x:?}"
                    );
                }
                Ok(ev) => {
                    assert_eq!(c[0], 0.0, "n = {n} {direction}: C fails at {x:?}: {line}");
                    let mut want = vec![ev.u];
                    want.extend(ev.theta_dot());
                    want.extend([ev.zeta_dot, ev.e]);
                    want.extend(&ev.alpha()[..n - 1]);
                    want.extend(ev.z());
                    for (k, (&got, &w)) in c[2..].iter().zip(&want).enumerate() {
                        let rel = (got - w).abs() / w.abs().max(1e-300);
                        worst = worst.max(if got == w { 0.0 } else { rel });
                        assert!(
                            got == w || rel <= 1e-12,
                            "n = {n} {direction}, output {k}: C {got} vs library {w} (rel {rel:e}) at t = {t}, x = {x:?}"
                        );
                    }
                }
            }
        }
        assert!(
            faults >= 150,
            "n = {n}: only {faults} inadmissible points were tried"
        );
        eprintln!("n = {n} {direction}: worst relative difference {worst:e}, {faults} faults");
    }
}

fn run_with_input(exe: &Path, input: &str) -> String {
    use std::io::Write as _;
    let mut child = Command::new(exe)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let input = input.to_string();
    let feeder = std::thread::spawn(move || stdin.write_all(input.as_bytes()));
    let out = child.wait_with_output().unwrap();
    feeder.join().unwrap().unwrap();
    assert!(out.status.success());
    String::from_utf8(out.stdout).unwrap()
}

/// Every function of the expression language in a compiled reference: the C's truncated Taylor
/// series against nested dual numbers, for y_d^(0..n), in double and float (the latter compiled
/// with the strict flags too).
#[test]
fn compiled_reference_derivatives_match_automatic_differentiation() {
    let dir = tempfile::tempdir().unwrap();
    let y = "0.3*sin(t) + 0.2*cos(2*t)*exp(-0.1*t) + 0.05*tan(0.3*t) + 0.1*atan(t - 1) \
             + 0.02*sinh(0.5*t) - 0.01*cosh(0.4*t) + 0.1*tanh(t - 2) + 0.05*asinh(t) \
             + 0.01*acosh(t + 1.5) + 0.1*atanh(0.2*sin(t)) + 0.1*asin(0.3*cos(t)) \
             + 0.1*acos(0.2*sin(t)) + 0.05*ln(t + 2) + 0.01*log10(t + 3) + 0.1*sqrt(t + 1) \
             + 0.01*(t + 1)^3 - 0.02*(t + 2)^-2 + 0.05*(t + 1)^1.5 + 0.01*2^(0.1*t) \
             + 0.01*abs(t - 1.5) + 0.01*min(t, 2) - 0.01*max(t, 1) + 0.01*atan2(t, 2)";
    for n in [2usize, 4] {
        let mut s = scenario(n, "positive", "", "[implementation]\nsample_time = 1e-3\n");
        s.reference = ftafc::reference::ReferenceModel::Expression(
            ftafc::reference::ExprReference::new(y, &[]).unwrap(),
        );
        for precision in [Precision::F64, Precision::F32] {
            let o = Options {
                prefix: format!("r{n}{}", precision.name()),
                precision,
                reference: ReferenceMode::Compiled,
            };
            let files = export::controller(&s, &o).unwrap();
            let w = dir.path().join(&o.prefix);
            std::fs::create_dir_all(&w).unwrap();
            write(&w, &files);
            let p = &o.prefix;
            let main = format!(
                "#include <stdio.h>\n#include \"{p}.h\"\nint main(void)\n{{\n    double v;\n    \
                 while (scanf(\"%lf\", &v) == 1) {{\n        {p}_real yd[{n} + 1];\n        int j;\n        \
                 {p}_reference(({p}_real)v, yd);\n        for (j = 0; j <= {n}; ++j) printf(\"%.17g \", (double)yd[j]);\n        \
                 printf(\"\\n\");\n    }}\n    return 0;\n}}\n"
            );
            build(&w, &main, &[files.source_name.as_str()]);
            let ts: Vec<f64> = (0..200).map(|k| 0.017 * k as f64).collect();
            let input: String = ts.iter().map(|t| format!("{t:e}\n")).collect();
            let out = run_with_input(&w.join("h"), &input);
            let tol = if precision == Precision::F64 {
                1e-12
            } else {
                1e-4
            };
            for (t, line) in ts.iter().zip(out.lines()) {
                let got: Vec<f64> = line
                    .split_whitespace()
                    .map(|v| v.parse().unwrap())
                    .collect();
                let mut want = vec![0.0; n + 1];
                s.reference.derivatives(*t, &mut want);
                for j in 0..=n {
                    let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
                    assert!(
                        (got[j] - want[j]).abs() <= tol * scale,
                        "{}: y_d^({j})({t}) = {} in C, {} by AD",
                        precision.name(),
                        got[j],
                        want[j]
                    );
                }
            }
        }
    }
}

/// The closed loop in C against the sampled simulator: the same states at every output row,
/// and the same stop (sample, status, index) where the run stops.
#[test]
fn closed_loop_in_c_reproduces_the_sampled_simulator() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        // Saturation, slew limit, one-sample delay, quantization: completes.
        (
            2,
            "positive",
            "",
            "[implementation]\nsample_time = 2e-3\nu_min = -3.0\nu_max = 3.0\nu_rate = 400.0\n\
             delay = \"one-sample\"\nquantization = [1e-5, 1e-5]\n",
        ),
        (3, "unknown", "", "[implementation]\nsample_time = 1e-3\n"),
        // A board too slow for its design: stops.
        (2, "positive", "", "[implementation]\nsample_time = 0.05\n"),
    ];
    let mut stopped = 0;
    for (case, (n, direction, sign, imp)) in cases.into_iter().enumerate() {
        let s = scenario(n, direction, sign, imp);
        let o = Options {
            prefix: format!("loop{case}"),
            precision: Precision::F64,
            reference: ReferenceMode::Compiled,
        };
        let w = dir.path().join(&o.prefix);
        std::fs::create_dir_all(&w).unwrap();
        write(&w, &export::controller(&s, &o).unwrap());
        let l = export::closed_loop(&s, &o).unwrap();
        write(&w, &l);
        let traj = s.simulate_with(s.options.clone()).unwrap();
        let p = &o.prefix;
        let main = format!(
            "#include <stdio.h>\n#include \"{p}_loop.h\"\nint main(void)\n{{\n    double t;\n    {p}_loop L;\n    \
             {p}_loop_init(&L);\n    while (scanf(\"%lf\", &t) == 1) {{\n        int i, st = {p}_loop_advance(&L, t);\n        \
             printf(\"%d %d %.17g %.17g\", st, (int)L.fault_index, L.fault_time, L.u);\n        \
             for (i = 0; i < {n}; ++i) printf(\" %.17g\", L.x[i]);\n        printf(\"\\n\");\n        \
             if (st) return 0;\n    }}\n    return 0;\n}}\n"
        );
        let controller = format!("{p}.c");
        build(&w, &main, &[l.source_name.as_str(), controller.as_str()]);
        // The simulator's output times, then (for a stopped run) the end.
        let mut times: Vec<f64> = traj.samples.iter().map(|r| r.t).collect();
        if traj.stop.is_some() {
            times.push(s.options.t_end);
        }
        let input: String = times.iter().map(|t| format!("{t:e}\n")).collect();
        let out = run_with_input(&w.join("h"), &input);
        let rows: Vec<Vec<f64>> = out
            .lines()
            .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
            .collect();
        let mut worst = 0.0f64;
        for (r, c) in traj.samples.iter().zip(&rows) {
            if c[0] != 0.0 {
                break;
            }
            for i in 0..n {
                worst = worst.max((r.x[i] - c[4 + i]).abs() / r.x[i].abs().max(1.0));
            }
        }
        assert!(worst <= 1e-9, "case {case}: states differ by {worst:e}");
        let last = rows.last().unwrap();
        match &traj.stop {
            None => assert_eq!(last[0], 0.0, "case {case}: C stopped: {last:?}"),
            Some(StopReason::Fault { t, fault }) => {
                stopped += 1;
                let (code, index) = export::fault_code(fault);
                assert_eq!(
                    (last[0] as i32, last[1] as i32),
                    (code, index),
                    "case {case}: {fault} at {t}"
                );
                // The same sample interval (t_(k-1), t_k]: the C reports a breach at the end of
                // its step or at the sample that finds it, the simulator locates it inside.
                let ts = s.options.implementation.as_ref().unwrap().sample_time;
                let interval = |t: f64| (t / ts - 1e-9).ceil();
                assert_eq!(
                    interval(last[2]),
                    interval(*t),
                    "case {case}: C stops at {}, the simulator at {t}",
                    last[2]
                );
            }
            Some(other) => panic!("case {case}: unexpected stop {other:?}"),
        }
        eprintln!("closed loop case {case}: states within {worst:e}");
    }
    assert!(stopped >= 1, "the slow board was meant to stop");
}
