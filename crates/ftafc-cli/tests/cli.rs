//! End-to-end runs of the `ftafc` binary.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ftafc"))
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn tmp(name: &str) -> TmpDir {
    let d = std::env::temp_dir().join(format!("ftafc-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    TmpDir(d)
}

/// A test's folder under the system's temporary directory: removed when the test passes, kept
/// for a look when it fails (a run of the suite used to leave about 200 MB behind).
struct TmpDir(PathBuf);

impl Drop for TmpDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

impl std::ops::Deref for TmpDir {
    type Target = PathBuf;
    fn deref(&self) -> &PathBuf {
        &self.0
    }
}

impl AsRef<std::path::Path> for TmpDir {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for TmpDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

/// `ftafc run FILE --out OUT`.
fn run_cli(
    file: impl AsRef<std::ffi::OsStr>,
    out: impl AsRef<std::ffi::OsStr>,
) -> std::process::Output {
    bin()
        .arg("run")
        .arg(file)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

fn summary(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// Checks that an SVG figure is drawn with finite geometry: every number in its elements'
/// attributes and every tick label that is a number is finite, no label reads NaN or inf, and
/// every polyline point lies on the canvas. Returns the number of polylines with two or more
/// points (the curves, swatches and markers).
fn assert_svg_finite(path: &Path) -> usize {
    let svg = std::fs::read_to_string(path).unwrap();
    // The canvas in the drawing's own units (its viewBox).
    let (w, h) = {
        let head = svg.lines().next().unwrap();
        let at = head.find("viewBox=\"").unwrap() + 9;
        let vb: Vec<f64> = head[at..]
            .split('"')
            .next()
            .unwrap()
            .split(' ')
            .map(|v| v.parse().unwrap())
            .collect();
        (vb[2], vb[3])
    };
    let mut curves = 0;
    let mut rest = svg.as_str();
    while let Some(start) = rest.find('<') {
        let end = rest[start..]
            .find('>')
            .map_or(rest.len(), |e| start + e + 1);
        let tag = &rest[start..end];
        // Attribute values: numbers must be finite.
        for value in tag.split('"').skip(1).step_by(2) {
            for token in value.split([' ', ',']) {
                if let Ok(v) = token.parse::<f64>() {
                    assert!(v.is_finite(), "{}: {token} in {tag}", path.display());
                }
            }
        }
        if tag.starts_with("<polyline") {
            let points = tag
                .split("points=\"")
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap();
            let xy: Vec<f64> = points
                .split([' ', ','])
                .filter(|t| !t.is_empty())
                .map(|t| t.parse::<f64>().unwrap())
                .collect();
            for p in xy.chunks(2) {
                assert!(
                    (-1.0..=w + 1.0).contains(&p[0]) && (-1.0..=h + 1.0).contains(&p[1]),
                    "{}: point {p:?} off the {w}x{h} canvas",
                    path.display()
                );
            }
            curves += usize::from(xy.len() >= 4);
        }
        // Text content up to the next element: a label (not the embedded font's CSS).
        let after = &rest[end..];
        let text = if tag.starts_with("<style") {
            ""
        } else {
            after[..after.find('<').unwrap_or(after.len())].trim()
        };
        let lower = text.to_ascii_lowercase();
        assert!(
            !lower.contains("nan")
                && lower
                    .split(|c: char| !c.is_alphanumeric())
                    .all(|w| w != "inf"),
            "{}: label {text:?}",
            path.display()
        );
        if let Ok(v) = text.replace('\u{2212}', "-").parse::<f64>() {
            assert!(v.is_finite(), "{}: tick {text}", path.display());
        }
        rest = after;
    }
    curves
}

#[test]
fn reproduce_backs_the_papers_claims() {
    let out = tmp("reproduce");
    let o = bin()
        .arg("reproduce")
        .arg("--out")
        .arg(&out)
        .args(["--format", "svg,png"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("paper's claim"), "{stdout}");
    // One report for both examples: the claims side by side (one row per claim), then each
    // run with its 6 and 7 figures.
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert_eq!(html.matches("<table id=\"claims\">").count(), 1);
    assert_eq!(html.matches("<tr class=\"claim\">").count(), 7);
    assert!(
        html.contains("paper-example-1 (measured)") && html.contains("paper-example-2 (measured)")
    );
    chromium_check(&out.join("report.html"), 13, 7);
    // `plot` redraws reproduce's figures under the paper's names, byte for byte.
    let replot = out.join("replot");
    let p = bin()
        .arg("plot")
        .arg(out.join("paper-example-1"))
        .arg("--out")
        .arg(&replot)
        .args(["--format", "svg,png"])
        .output()
        .unwrap();
    assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    for f in [
        "fig01_tracking_error.svg",
        "fig05_virtual_control_and_input.png",
    ] {
        assert!(
            std::fs::read(out.join("paper-example-1/figures").join(f)).unwrap()
                == std::fs::read(replot.join(f)).unwrap(),
            "{f} differs"
        );
    }
    for (ex, kc, mu_t0, figs) in [
        (
            "paper-example-1",
            [3.2, 8.0],
            0.05,
            &[
                "fig01_tracking_error",
                "fig02_transformed_error",
                "fig03_states",
                "fig04_adaptive_parameters",
                "fig05_virtual_control_and_input",
            ][..],
        ),
        (
            "paper-example-2",
            [1.2, 3.5],
            0.01,
            &[
                "fig06_tracking_error",
                "fig07_transformed_error",
                "fig08_states",
                "fig09_adaptive_parameters",
                "fig10_nussbaum_argument",
                "fig11_virtual_control_and_input",
            ][..],
        ),
    ] {
        let dir = out.join(ex);
        let s = summary(&dir);
        // A completed run has held its funnel and constraints by construction (every point is
        // checked); what it shows beyond that is how far inside the funnel it tracks.
        assert_eq!(s["status"], "completed", "{ex}: {s}");
        assert!((s["T0"].as_f64().unwrap() - 10.0 / 3.0).abs() < 1e-12);
        let worst = s["max_abs_z1_after_T0"].as_f64().unwrap();
        assert!(worst <= 0.1 * mu_t0, "{ex}: max |z1| after T0 = {worst}");
        assert_eq!(s["constraint_margin"].as_array().unwrap().len(), kc.len());
        for f in figs {
            for ext in ["png", "svg"] {
                let p = dir.join("figures").join(format!("{f}.{ext}"));
                let len = std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0);
                assert!(len > 10_000, "{} missing or empty", p.display());
            }
        }
        // No temporary file left behind.
        for e in std::fs::read_dir(dir.join("figures")).unwrap() {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            assert!(!name.starts_with('.'), "leftover {name}");
        }
        let csv = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
        let header = csv.lines().next().unwrap();
        let want = if ex.ends_with('1') {
            "t,x1,x2,yd,z1,mu,e,alpha1,z2,u,theta1,theta2"
        } else {
            "t,x1,x2,yd,z1,mu,e,alpha1,z2,u,theta1,theta2,zeta,N"
        };
        assert_eq!(header, want);
        assert_eq!(csv.lines().count(), 1 + 4001);
    }
}

#[test]
fn stopped_run_keeps_partial_outputs_and_exits_3() {
    let out = tmp("stopped");
    let file = root().join("crates/ftafc-cli/tests/data/leaves-constraints.toml");
    let o = run_cli(&file, &out);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let s = summary(&out);
    assert_eq!(s["status"], "stopped");
    let kind = s["stop_reason"]["kind"].as_str().unwrap();
    // alpha1 grows like e^3 as |z1| -> mu, so the virtual control leaves k_c2 before the
    // tracking error can reach the funnel boundary.
    assert_eq!(kind, "virtual_control_constraint", "{s}");
    assert_eq!(s["stop_reason"]["index"], 1);
    let t_stop = s["stop_reason"]["t"].as_f64().unwrap();
    assert!(t_stop > 0.0 && t_stop < 5.0);
    // The funnel held only as far as the run went, and the console says so.
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(s["funnel_held"], true, "{s}");
    assert!(
        stdout.contains(&format!(
            "funnel held: yes, until the stop at t = {}, settled",
            ftafc::value::Num(t_stop)
        )),
        "{stdout}"
    );
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert!(rows.len() > 2 && rows.len() < 1001, "{} rows", rows.len());
    let last_t: f64 = rows
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(last_t <= t_stop);
    assert!(!csv.contains("NaN") && !csv.contains("inf"));
}

#[test]
fn identical_input_gives_identical_bytes() {
    let file = root().join("examples/paper-example-2.toml");
    let a = tmp("det-a");
    let b = tmp("det-b");
    for d in [&a, &b] {
        let o = run_cli(&file, d);
        assert_eq!(o.status.code(), Some(0));
    }
    let ca = std::fs::read(a.join("trajectory.csv")).unwrap();
    let cb = std::fs::read(b.join("trajectory.csv")).unwrap();
    assert!(ca == cb, "trajectory.csv differs between identical runs");
    // So do conditioning.csv and every figure, SVG and PNG.
    let mut names = vec![std::path::PathBuf::from("conditioning.csv")];
    for e in std::fs::read_dir(a.join("figures")).unwrap() {
        names.push(Path::new("figures").join(e.unwrap().file_name()));
    }
    assert_eq!(
        names.len(),
        1 + 8,
        "conditioning.csv, 7 SVG (the default format), captions.md"
    );
    for f in names {
        assert!(
            std::fs::read(a.join(&f)).unwrap() == std::fs::read(b.join(&f)).unwrap(),
            "{} differs between identical runs",
            f.display()
        );
    }
}

#[test]
fn check_warns_on_example_2_sufficient_condition() {
    let file = root().join("examples/paper-example-2.toml");
    let o = bin().arg("check").arg(&file).output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{stdout}");
    let warn = stdout
        .lines()
        .find(|l| l.starts_with("warn"))
        .expect("a warning");
    assert!(
        warn.contains("A0 + mu(0) = 1 + 1.01 = 2.01 >= k_c1 = 1.2"),
        "{warn}"
    );
    assert!(!stdout.lines().any(|l| l.starts_with("fail")));
    let o = bin()
        .arg("check")
        .arg(root().join("examples/paper-example-1.toml"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0));
    assert!(
        stdout
            .lines()
            .all(|l| l.starts_with("pass") || l.starts_with("warn  sample_period")),
        "{stdout}"
    );
}

#[test]
fn check_fails_with_location() {
    let dir = tmp("checkfail");
    let text = std::fs::read_to_string(root().join("examples/paper-example-1.toml")).unwrap();
    let bad = text.replace("lambda = 0.3", "lambda = 0.6");
    let file = dir.join("bad.toml");
    std::fs::write(&file, bad).unwrap();
    let o = bin().arg("check").arg(&file).output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(2));
    let fail = stdout.lines().find(|l| l.starts_with("fail")).unwrap();
    assert!(
        fail.contains("bad.toml:15:10: performance.lambda"),
        "{fail}"
    );
    let o = run_cli(&file, dir.join("o"));
    assert_eq!(o.status.code(), Some(2));
    assert!(!dir.join("o").exists(), "nothing written on bad input");
}

#[test]
fn eval_prints_the_conformance_point() {
    let file = root().join("examples/paper-example-1.toml");
    let o = bin()
        .args(["eval"])
        .arg(&file)
        .args(["--t", "0", "--x", "2.5,0.1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
    assert!(rel(v["u"].as_f64().unwrap(), -3158.099311571694) < 1e-9);
    assert!(rel(v["alpha"][0].as_f64().unwrap(), -5.125859678240529) < 1e-9);
    assert!(rel(v["theta_dot"][1].as_f64().unwrap(), 15517.680877897476) < 1e-9);
    assert!(rel(v["e"].as_f64().unwrap(), 0.9278644034740524) < 1e-9);
    assert!(rel(v["mu"].as_f64().unwrap(), 1.05) < 1e-12);
    let o = bin()
        .args(["eval"])
        .arg(&file)
        .args(["--t", "0", "--x", "2.5"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn feasibility_set_mode_writes_json_and_applies() {
    let dir = tmp("feas");
    let applied = dir.join("applied.toml");
    let o = bin()
        .arg("feasibility")
        .arg(root().join("examples/paper-example-1.toml"))
        .arg("--out")
        .arg(&dir)
        .arg("--apply")
        .arg(&applied)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{stdout}");
    assert!(
        stdout.contains("e_max      = 0.05"),
        "prints Omega: {stdout}"
    );
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("feasibility.json")).unwrap())
            .unwrap();
    assert_eq!(v["mode"], "set");
    assert_eq!(v["verified"], true);
    let k1 = v["gains"][0].as_f64().unwrap();
    assert!(k1 > 6.4, "K1 = {k1}");
    let c = &v["constraints"][0];
    assert!(c["sup_abs_alpha"].as_f64().unwrap() < c["k_c"].as_f64().unwrap());
    let text = std::fs::read_to_string(&applied).unwrap();
    assert!(
        text.contains(&format!("k = [{k1:?}, 3.2]")) || text.contains(&format!("k = [{k1}, 3.2]")),
        "{text}"
    );
    // The applied file was verified by its own simulation, with the stated margin.
    assert_eq!(v["verified_by_simulation"], true, "{v}");
    assert_eq!(v["applied"]["held"], true);
    assert_eq!(v["settings"]["margin"], 0.05);
    assert!(c["sup_abs_alpha"].as_f64().unwrap() <= 0.95 * c["k_c"].as_f64().unwrap() + 1e-9);
    assert!(
        stdout.contains("verified by a simulation of that file"),
        "{stdout}"
    );
    // The applied file is a valid scenario and keeps its comments.
    assert!(text.starts_with("# Example 1"));
    let o = bin().arg("check").arg(&applied).output().unwrap();
    assert_eq!(o.status.code(), Some(0));
}

#[test]
fn feasibility_reports_infeasible_omega() {
    let dir = tmp("infeas");
    let o = bin()
        .arg("feasibility")
        .arg(root().join("examples/paper-example-2.toml"))
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("feasibility.json")).unwrap())
            .unwrap();
    assert_eq!(v["infeasible"], true);
    assert!(String::from_utf8_lossy(&o.stdout).contains("INFEASIBLE"));
}

#[test]
fn sampled_run_writes_applied_and_commanded_input_and_is_byte_identical() {
    let file = root().join("examples/sampled-1khz.toml");
    let run = |name: &str| {
        let out = tmp(name);
        let o = run_cli(&file, &out);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
        (out, stdout)
    };
    let (a, stdout) = run("sampled-a");
    let (b, _) = run("sampled-b");
    let csv_a = std::fs::read(a.join("trajectory.csv")).unwrap();
    assert_eq!(csv_a, std::fs::read(b.join("trajectory.csv")).unwrap());
    let text = String::from_utf8(csv_a).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    for c in ["u", "u_cmd", "xm1", "xm2"] {
        assert!(header.contains(&c), "{header:?}");
    }
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (u, cmd) = (col("u"), col("u_cmd"));
    let mut clipped = 0;
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        assert!(v[u].abs() <= 20.0, "{line}");
        if v[cmd].abs() > 20.0 {
            assert_eq!(v[u].abs(), 20.0);
            clipped += 1;
        }
    }
    assert!(clipped > 0);
    let s = summary(&a);
    assert_eq!(s["implementation"]["sample_time"], 1e-3);
    assert_eq!(s["implementation"]["noise_seed"], 7);
    let frac = s["saturated_fraction"].as_f64().unwrap();
    assert!(frac > 0.0 && frac < 1.0, "{frac}");
    assert_eq!(s["controller_samples"], 20001);
    assert!(stdout.contains("sampled at Ts = 0.001 s"), "{stdout}");
}

#[test]
fn implementable_finds_the_period_and_check_states_the_estimate() {
    let out = tmp("implementable");
    let file = root().join("examples/sampled-1khz.toml");
    let o = bin()
        .arg("implementable")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{stdout}");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("implementable.json")).unwrap())
            .unwrap();
    let ts = v["largest_sample_time"].as_f64().unwrap();
    assert!(ts >= 1e-3, "{ts}");
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs[0]["sample_time"], 0.1);
    assert!(
        runs.iter()
            .any(|r| r["holds"] == true && r["sample_time"] == ts)
    );
    let failing = v["smallest_failing_sample_time"].as_f64().unwrap();
    assert!(failing > ts && failing / ts <= 1.05);
    let stop = runs
        .iter()
        .find(|r| r["holds"] == false)
        .map(|r| r["stop_reason"]["kind"].as_str().unwrap().to_string());
    assert!(stop.is_some());
    assert!(stdout.contains("largest sample period"), "{stdout}");
    // The second answer: with actuation ok (this design saturates 6 % of its samples at
    // 1 kHz and chatters, so none of the periods tried is ok); no period is run twice.
    assert!(
        stdout.contains("largest sample period with actuation ok"),
        "{stdout}"
    );
    assert!(v["largest_sample_time_actuation_ok"].is_null(), "{v}");
    // With noise, the descent for it stops where the chattering ratio stops falling, and the
    // answer says how far it looked (not "none in [1e-7, 0.1]").
    let stopped = &v["actuation_search_stopped"];
    let at = stopped["between"][0].as_f64().unwrap();
    let ratios = &stopped["chattering_ratios"];
    assert!(
        ratios[0].as_f64().unwrap() >= ratios[1].as_f64().unwrap(),
        "{stopped}"
    );
    for (i, ts) in stopped["between"].as_array().unwrap().iter().enumerate() {
        let r = runs.iter().find(|r| r["sample_time"] == *ts).unwrap();
        assert_eq!(r["actuation_detail"]["chattering_ratio"], ratios[i], "{r}");
    }
    assert!(
        runs.iter()
            .all(|r| r["sample_time"].as_f64().unwrap() >= at)
    );
    assert!(
        stdout.contains(&format!(
            "variation <= 3x continuous): none found in [{at:.4e}, 1e-1] s (smaller periods not run"
        )) && stdout.contains("smaller periods were not run)"),
        "{stdout}"
    );
    assert!(v["reference_u_total_variation"].as_f64().unwrap() > 0.0);
    let mut times: Vec<f64> = runs
        .iter()
        .map(|r| r["sample_time"].as_f64().unwrap())
        .collect();
    times.sort_by(f64::total_cmp);
    times.dedup();
    assert_eq!(times.len(), runs.len());
    assert!(runs.iter().all(|r| r["actuation_ok"] == false));
    // The period is what it searches: an [implementation] table without sample_time is fine.
    let bare = out.join("bare.toml");
    let text = std::fs::read_to_string(&file)
        .unwrap()
        .replacen("sample_time = 1e-3\n", "", 1);
    std::fs::write(&bare, text).unwrap();
    let b = bin()
        .arg("implementable")
        .arg(&bare)
        .args(["--min", "1e-3", "--out"])
        .arg(out.join("bare"))
        .output()
        .unwrap();
    assert_eq!(
        b.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&b.stderr)
    );
    let w: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("bare/implementable.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(w["largest_sample_time"], v["largest_sample_time"]);
    // A range no run of which can be tested is bad input, not "no period holds".
    let tiny = bin()
        .arg("implementable")
        .arg(&file)
        .args(["--min", "1e-300", "--max", "1e-299", "--out"])
        .arg(out.join("tiny"))
        .output()
        .unwrap();
    assert_eq!(tiny.status.code(), Some(2));

    let c = bin().arg("check").arg(&file).output().unwrap();
    let text = String::from_utf8_lossy(&c.stdout);
    assert!(
        text.lines()
            .any(|l| l.starts_with("pass  sample_period") && l.contains("2 / max|eig(J)|")),
        "{text}"
    );
    let bad = bin()
        .arg("implementable")
        .arg(&file)
        .arg("--min")
        .arg("0.1")
        .arg("--max")
        .arg("0.01")
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
}

#[test]
fn run_warns_when_the_sample_time_is_beyond_the_estimate() {
    let dir = tmp("sampled-warn");
    let text = std::fs::read_to_string(root().join("examples/paper-example-1.toml"))
        .unwrap()
        .replacen(
            "[simulation]",
            "[implementation]\nsample_time = 1e-3\n\n[simulation]",
            1,
        );
    let file = dir.join("ex1-1khz.toml");
    std::fs::write(&file, text).unwrap();
    let o = run_cli(&file, dir.join("out"));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(3), "{stdout}");
    assert!(
        stdout.contains("WARNING: implementation.sample_time = 0.001 s is beyond"),
        "{stdout}"
    );
    let s = summary(&dir.join("out"));
    assert_eq!(s["stop_reason"]["kind"], "state_constraint");
    assert!(s["t_stop"].as_f64().unwrap() < 1e-3);
}

/// A copy of Example 1 (expression form) with `from` replaced by `to`, in `dir`.
fn variant(dir: &Path, name: &str, from: &str, to: &str) -> PathBuf {
    variant_edits(dir, name, &[(from, to)])
}

/// A copy of Example 1 (expression form) with each `(from, to)` replaced once, in `dir`.
fn variant_edits(dir: &Path, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let mut text =
        std::fs::read_to_string(root().join("examples/paper-example-1-expr.toml")).unwrap();
    for (from, to) in edits {
        assert!(text.contains(from), "{from}");
        text = text.replacen(from, to, 1);
    }
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[cfg(unix)]
#[test]
fn planted_symlinks_and_a_second_run_touch_nothing_outside_out() {
    let dir = tmp("symlink");
    let outside = dir.join("precious.txt");
    std::fs::write(&outside, "keep me").unwrap();
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    for name in [
        "summary.json",
        ".summary.json.tmp",
        "trajectory.csv",
        ".trajectory.csv.tmp",
    ] {
        std::os::unix::fs::symlink(&outside, out.join(name)).unwrap();
    }
    let file = variant(&dir, "short.toml", "t_end = 20.0", "t_end = 0.5");
    let o = run_cli(&file, &out);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(std::fs::read_to_string(&outside).unwrap(), "keep me");
    let meta = std::fs::symlink_metadata(out.join("summary.json")).unwrap();
    assert!(meta.file_type().is_file(), "the symlink itself is replaced");
    assert!(summary(&out)["status"] == "completed");
    let stray: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".ftafc-"))
        .collect();
    assert!(stray.is_empty(), "{stray:?}");

    // A folder held by another run: a clear error, nothing written.
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(out.join(".ftafc.lock"))
        .unwrap();
    lock.try_lock().unwrap();
    std::fs::remove_file(out.join("summary.json")).unwrap();
    let o = run_cli(&file, &out);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("in use by another ftafc run"));
    assert!(!out.join("summary.json").exists());
    drop(lock);

    // An --out that would overwrite the scenario itself refuses before running.
    let own = dir.join("own");
    std::fs::create_dir_all(&own).unwrap();
    let scenario = own.join("summary.json");
    std::fs::copy(&file, &scenario).unwrap();
    let before = std::fs::read(&scenario).unwrap();
    let o = run_cli(&scenario, &own);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("would overwrite the scenario file"));
    assert_eq!(std::fs::read(&scenario).unwrap(), before);
}

#[cfg(unix)]
#[test]
fn a_full_stdout_is_a_clean_error() {
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full");
    let Ok(full) = full else { return };
    let o = bin()
        .arg("check")
        .arg(root().join("examples/paper-example-1.toml"))
        .stdout(full)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("cannot write to standard output"), "{err}");
}

#[test]
fn deep_expressions_and_non_finite_derivatives_end_cleanly() {
    let dir = tmp("deep");
    let deep = format!("y = \"{}t{}\"", "(".repeat(9000), ")".repeat(9000));
    let file = variant(&dir, "deep.toml", "y = \"2*cos(t)\"", &deep);
    for args in [
        vec!["check"],
        vec!["run", "--out", "unused"],
        vec!["eval", "--t", "0", "--x", "2.5,0.1"],
    ] {
        let o = bin()
            .arg(args[0])
            .arg(&file)
            .args(&args[1..])
            .current_dir(&dir)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(
            text.contains("deep.toml:")
                && text.contains("reference.y")
                && text.contains("nested deeper"),
            "{text}"
        );
    }
    let flat = format!("y = \"2*cos(t){}\"", " + 0*t".repeat(50000));
    let file = variant(&dir, "flat.toml", "y = \"2*cos(t)\"", &flat);
    let o = bin()
        .arg("eval")
        .arg(&file)
        .args(["--t", "0", "--x", "2.5,0.1"])
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );

    // A NaN derivative at the initial point: a stop naming it, outputs and figures written.
    let nan = variant(
        &dir,
        "nan.toml",
        "\"0.1*x1 + x2\"",
        "\"0.1*x1 + x2 + 0*sqrt(x1-2.5)\"",
    );
    let out = dir.join("nan");
    // `check` (and so `run`) refuses it, at the row of f, before the run would stop at t = 0.
    let c = bin().arg("check").arg(&nan).output().unwrap();
    let said = String::from_utf8_lossy(&c.stdout);
    assert_eq!(c.status.code(), Some(2), "{said}");
    assert!(
        said.contains("nan.toml:5:6: plant.f[1]")
            && said
                .contains("plant.f[1]: the derivatives of f1 are not finite at x(0) = (2.5, 0.1)"),
        "{said}"
    );
    let refused = run_cli(&nan, &out);
    assert_eq!(refused.status.code(), Some(2));
    assert!(!out.exists());
    let o = run_forced(&nan, &out);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(summary(&out)["stop_reason"]["kind"], "non_finite");
    assert_svg_finite(&out.join("figures/stiffness.svg"));
    // Stopped at t = 0 with no conditioning point: the log-scale figure still draws.
    let abs = variant(
        &dir,
        "abs.toml",
        "\"0.1*x1 + x2\"",
        "\"0.1*x1 + x2 + 0.01*abs(x1-2.5)^0.5\"",
    );
    let out = dir.join("abs");
    let o = run_forced(&abs, &out);
    assert_eq!(o.status.code(), Some(3));
    assert!(out.join("figures/stiffness.svg").exists());
    assert_svg_finite(&out.join("figures/stiffness.svg"));
    // Constraints near f64's limit: the figures' axes stay finite.
    let big = variant_edits(
        &dir,
        "big.toml",
        &[
            ("k = [3.2, 8.0]", "k = [3.2, 1e150]"),
            ("t_end = 20.0", "t_end = 1.0"),
        ],
    );
    let out = dir.join("big");
    let o = run_cli(&big, &out);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(out.join("figures/states.svg").exists());
    // Each state's curve and its constraint lines, with finite ticks up to 1e150.
    assert!(assert_svg_finite(&out.join("figures/states.svg")) >= 4);
    assert!(
        std::fs::read_to_string(out.join("figures/states.svg"))
            .unwrap()
            .contains("1e150")
    );
}

#[test]
fn run_and_check_agree_and_small_inputs_are_validated() {
    let dir = tmp("agree");
    // An output step that gives too many rows with the default horizon: both refuse it, at its line.
    let file = variant_edits(
        &dir,
        "rows.toml",
        &[
            ("output_step = 0.005", "output_step = 1e-9"),
            ("t_end = 20.0\n", ""),
        ],
    );
    let c = bin().arg("check").arg(&file).output().unwrap();
    let r = run_cli(&file, dir.join("o"));
    assert_eq!((c.status.code(), r.status.code()), (Some(2), Some(2)));
    let line = std::fs::read_to_string(&file)
        .unwrap()
        .lines()
        .position(|l| l.contains("output_step"))
        .unwrap()
        + 1;
    let needle = format!("rows.toml:{line}:");
    assert!(String::from_utf8_lossy(&c.stdout).contains(&needle));
    assert!(String::from_utf8_lossy(&r.stderr).contains(&needle));

    // A design that `check` fails is refused by `run` unless --force: the input gain of
    // Example 1 is positive, the file says negative.
    let wrong = variant_edits(
        &dir,
        "wrong.toml",
        &[
            ("direction = \"positive\"", "direction = \"negative\""),
            ("t_end = 20.0", "t_end = 0.01"),
        ],
    );
    let c = bin().arg("check").arg(&wrong).output().unwrap();
    assert_eq!(c.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&c.stdout).contains("fail  assumption_gn"));
    let r = run_cli(&wrong, dir.join("wrong"));
    assert_eq!(r.status.code(), Some(2));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("fail  assumption_gn") && err.contains("--force"),
        "{err}"
    );
    assert!(!dir.join("wrong/summary.json").exists());
    let f = bin()
        .arg("run")
        .arg(&wrong)
        .arg("--force")
        .arg("--out")
        .arg(dir.join("wrong"))
        .output()
        .unwrap();
    // Forced, the wrong sign drives x2 to its constraint at once and the step size collapses:
    // a stop (exit 3) with what was computed written.
    assert_eq!(
        f.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&f.stderr)
    );
    let s = summary(&dir.join("wrong"));
    assert_eq!(s["stop_reason"]["kind"], "step_size_underflow");
    assert!(s["t_stop"].as_f64().unwrap() < 1e-3, "{s}");
    // Its check.json holds the gate's failed line, placed as `check` places it.
    let check: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("wrong/check.json")).unwrap())
            .unwrap();
    assert_eq!(check["complete"], false);
    let gn = &check["lines"][0];
    assert_eq!(
        (gn["status"].as_str(), gn["rule"].as_str()),
        (Some("fail"), Some("assumption_gn"))
    );
    assert!(
        String::from_utf8_lossy(&c.stdout)
            .contains(&format!("wrong.toml:{}:{}: ", gn["line"], gn["column"])),
        "{gn}"
    );

    // eval --theta is validated like theta0.
    let e = bin()
        .arg("eval")
        .arg(root().join("examples/paper-example-1.toml"))
        .args(["--t", "0", "--x", "2.5,0.1", "--theta", "-1,0.2"])
        .output()
        .unwrap();
    assert_eq!(e.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&e.stderr).contains("--theta"));

    // k_bounds of the wrong shape is an error with its line, not truncated.
    let kb = dir.join("kb.toml");
    let t = std::fs::read_to_string(root().join("examples/paper-example-1.toml")).unwrap()
        + "\n[feasibility]\nk_bounds = [[0.1, 10.0, 20.0]]\n";
    std::fs::write(&kb, &t).unwrap();
    let o = bin()
        .arg("feasibility")
        .arg(&kb)
        .arg("--out")
        .arg(dir.join("kb"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let line = t.lines().position(|l| l.starts_with("k_bounds")).unwrap() + 1;
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("kb.toml:{line}:1: feasibility.k_bounds")),
        "{err}"
    );
}

#[test]
fn stopped_runs_mark_the_stop_and_names_are_escaped() {
    let dir = tmp("marked");
    let file = dir.join("stop.toml");
    let text =
        std::fs::read_to_string(root().join("crates/ftafc/tests/data/state-constraint.toml"))
            .unwrap()
            .replacen(
                "name = \"state-constraint\"",
                "name = \"bell\\u0007name\"",
                1,
            );
    std::fs::write(&file, text).unwrap();
    let out = dir.join("o");
    let r = run_cli(&file, &out);
    assert_eq!(
        r.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(stdout.contains("bell\\u{7}name"), "{stdout}");
    assert!(!stdout.contains('\u{7}'));
    let svg = std::fs::read_to_string(out.join("figures/states.svg")).unwrap();
    assert!(svg.contains("stopped at t ="), "the stop is marked");
    assert!(!svg.contains('\u{7}'));
}

/// A short Example 1 (2 s) in `dir`, and a sweep file over it with `body`.
fn sweep_files(dir: &Path, body: &str) -> PathBuf {
    let base = std::fs::read_to_string(root().join("examples/paper-example-1.toml"))
        .unwrap()
        .replacen("t_end = 20.0", "t_end = 2.0", 1);
    std::fs::write(dir.join("base.toml"), base).unwrap();
    let file = dir.join("sweep.toml");
    std::fs::write(&file, format!("base = \"base.toml\"\n{body}")).unwrap();
    file
}

fn sweep_cli(file: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    bin()
        .arg("sweep")
        .arg(file)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

/// `runs.csv` without its last column (`wall_time_s`).
fn runs_without_wall(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("runs.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string() + "\n")
        .collect()
}

const GRID: &str =
    "[grid]\n\"performance.mu_t0\" = [0.05, 0.1, 0.2]\n\"controller.k[1]\" = [4.0, 6.4, 8.0]\n";

#[test]
fn sweep_grid_rows_are_the_single_runs() {
    let dir = tmp("sweep-grid");
    let file = sweep_files(&dir, GRID);
    let out = dir.join("o");
    let o = sweep_cli(&file, &out, &["--jobs", "2"]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let csv = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 10);
    let header: Vec<&str> = lines[0].split(',').collect();
    assert_eq!(
        &header[..4],
        &["index", "performance.mu_t0", "controller.k[1]", "status"]
    );
    let base = std::fs::read_to_string(dir.join("base.toml")).unwrap();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    for (i, line) in lines[1..].iter().enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f[0], i.to_string());
        let mu: f64 = f[1].parse().unwrap();
        let k1: f64 = f[2].parse().unwrap();
        assert_eq!(mu, [0.05, 0.1, 0.2][i / 3]);
        assert_eq!(k1, [4.0, 6.4, 8.0][i % 3]);
        // The row is the single run of the same scenario.
        use ftafc::sweep::{Value, apply};
        let text = apply(
            &base,
            &[
                ("performance.mu_t0".into(), Value::Num(mu)),
                ("controller.k[1]".into(), Value::Num(k1)),
            ],
        )
        .unwrap();
        let s = ftafc::scenario::load(&text, "one.toml").unwrap();
        let t = s.simulate().unwrap();
        let m = t.metrics();
        assert_eq!(f[col("status")], "completed");
        assert_eq!(f[col("max_abs_u")], format!("{:?}", m.max_abs_u));
        assert_eq!(
            f[col("constraint_margin_x2")],
            format!("{:?}", m.constraint_margin[1])
        );
        assert_eq!(f[col("steps")], t.stats.steps.to_string());
    }
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(v["counts"]["completed"], 9);
    assert_eq!(v["base_sha256"].as_str().unwrap().len(), 64);
    let map = std::fs::read_to_string(out.join("figures/map_max_abs_z1_after_T0.svg")).unwrap();
    assert!(map.contains("performance.mu_t0") && map.contains("9 of 9 runs held the funnel"));
}

#[test]
fn sweep_shards_jobs_and_resume_give_the_same_rows() {
    let dir = tmp("sweep-shards");
    let file = sweep_files(
        &dir,
        &format!(
            "{GRID}[random]\nsamples = 2\nseed = 3\n\"plant.initial_state[1]\" = {{ uniform = [2.45, 2.55] }}\n"
        ),
    );
    let one = dir.join("one");
    assert_eq!(
        sweep_cli(&file, &one, &["--jobs", "1"]).status.code(),
        Some(0)
    );
    let two = dir.join("two");
    assert_eq!(
        sweep_cli(&file, &two, &["--jobs", "2"]).status.code(),
        Some(0)
    );
    let reference = runs_without_wall(&one);
    assert_eq!(reference.lines().count(), 19);
    assert_eq!(runs_without_wall(&two), reference);
    assert!(
        two.join("figures/histograms.svg").exists(),
        "Monte Carlo: histograms"
    );
    // Two shards, merged.
    let (a, b) = (dir.join("a"), dir.join("b"));
    assert_eq!(
        sweep_cli(&file, &a, &["--shard", "1/2"]).status.code(),
        Some(0)
    );
    assert_eq!(
        sweep_cli(&file, &b, &["--shard", "2/2"]).status.code(),
        Some(0)
    );
    let merged = dir.join("merged");
    let m = bin()
        .args(["sweep", "merge"])
        .arg(&a)
        .arg(&b)
        .arg("--out")
        .arg(&merged)
        .output()
        .unwrap();
    assert_eq!(
        m.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&m.stderr)
    );
    assert_eq!(runs_without_wall(&merged), reference);
    // Killed halfway (the journal cut, the last line half-written), then resumed.
    let journal = two.join("journal.csv");
    let text = std::fs::read_to_string(&journal).unwrap();
    let kept: Vec<&str> = text.lines().take(8).collect();
    let cut = kept.join("\n") + "\n" + &text.lines().nth(8).unwrap()[..10];
    std::fs::write(&journal, cut).unwrap();
    std::fs::remove_file(two.join("runs.csv")).unwrap();
    let again = sweep_cli(&file, &two, &[]);
    assert_eq!(again.status.code(), Some(2), "a journal needs --resume");
    let resumed = sweep_cli(&file, &two, &["--resume"]);
    assert_eq!(
        resumed.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    assert!(String::from_utf8_lossy(&resumed.stderr).contains("7 already done"));
    assert_eq!(runs_without_wall(&two), reference);
}

#[test]
fn sweep_bad_inputs_exit_2_before_any_run() {
    let dir = tmp("sweep-bad");
    let cases: [(&str, &str, &str); 10] = [
        (
            "a range wider than f64",
            "[random]\nsamples = 4\n\"performance.mu_t0\" = { uniform = [-1.7e308, 1.7e308] }\n",
            "uniform [-1.7e308, 1.7e308]: the width of the range is not a finite number",
        ),
        (
            "unknown key",
            "[grid]\n\"controller.q\" = [1.0]\n",
            "controller.q",
        ),
        (
            "index beyond n",
            "[grid]\n\"controller.k[3]\" = [1.0]\n",
            "controller.k[3]",
        ),
        (
            "wrong type",
            "[grid]\n\"performance.mu_t0\" = [\"wide\"]\n",
            "performance.mu_t0",
        ),
        (
            "empty grid",
            "[grid]\n\"performance.mu_t0\" = []\n",
            "performance.mu_t0",
        ),
        (
            "lo >= hi",
            "[random]\nsamples = 4\n\"performance.mu_t0\" = { uniform = [0.2, 0.1] }\n",
            "performance.mu_t0",
        ),
        (
            "negative std",
            "[random]\nsamples = 4\n\"performance.mu_t0\" = { normal = [0.1, -1.0] }\n",
            "performance.mu_t0",
        ),
        (
            "too many runs",
            "[random]\nsamples = 20000000\n\"performance.mu_t0\" = { uniform = [0.1, 0.2] }\n",
            "20000000 runs (more than 1e7)",
        ),
        (
            "unknown table",
            "[grids]\n\"performance.mu_t0\" = [0.1]\n",
            "grids",
        ),
        (
            "a constant the base lacks",
            "[grid]\n\"plant.constants.q\" = [1.0]\n",
            "plant.constants.q",
        ),
    ];
    for (what, body, needle) in cases {
        let file = sweep_files(&dir, body);
        let out = dir.join(format!("o-{}", what.replace(' ', "-")));
        let o = sweep_cli(&file, &out, &[]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{what}: {err}");
        assert!(
            err.contains("sweep.toml") && err.contains(needle),
            "{what}: {err}"
        );
        if what != "too many runs" && what != "unknown table" {
            assert!(err.contains("sweep.toml:"), "{what}: names the line: {err}");
        }
        assert!(!out.join("journal.csv").exists(), "{what}: a run started");
    }
    // A metric that is not a column: refused before any run.
    let file = sweep_files(&dir, GRID);
    let o = sweep_cli(&file, &dir.join("o-metric"), &["--metric", "max_u"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(!dir.join("o-metric/journal.csv").exists());
    // A value the scenario's rules refuse is a row of its own, not the end of the sweep.
    let file = sweep_files(&dir, "[grid]\n\"performance.mu_t0\" = [-0.1, 0.1]\n");
    let out = dir.join("o-rules");
    let o = sweep_cli(&file, &out, &[]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let csv = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert!(
        rows[0].starts_with("0,-0.1,refused,refused: performance.mu_t0: "),
        "{}",
        rows[0]
    );
    assert!(rows[1].starts_with("1,0.1,completed,"));
    // A base that does not parse.
    std::fs::write(dir.join("base.toml"), "[plant\n").unwrap();
    std::fs::write(
        dir.join("sweep.toml"),
        format!("base = \"base.toml\"\n{GRID}"),
    )
    .unwrap();
    let o = sweep_cli(&dir.join("sweep.toml"), &dir.join("o-base"), &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("base.toml:"));
}

// ---- Figures, `plot`, `compare` and the report ----

/// Drawing units per written unit of a figure (its `viewBox` width over its `width`, which
/// may be in points).
fn svg_scale(svg: &str) -> f64 {
    let head = &svg[svg.find("<svg ").unwrap()..];
    let head = &head[..head.find('>').unwrap()];
    let attr = |name: &str| -> String {
        let key = format!(" {name}=\"");
        let p = head.find(&key).unwrap() + key.len();
        head[p..p + head[p..].find('"').unwrap()].to_string()
    };
    let w: f64 = attr("width").trim_end_matches("pt").parse().unwrap();
    let vb: Vec<f64> = attr("viewBox")
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    vb[2] / w
}

/// The text of a `<text>` element's content: its sub- and superscript `tspan`s written back
/// as `_{..}` and `^{..}`, the hat's circumflex as the combining U+0302 (`θ̂`), other tags
/// dropped, entities decoded.
fn text_content(raw: &str) -> String {
    let mut out = String::new();
    let mut stack: Vec<&str> = Vec::new();
    let mut rest = raw;
    while let Some(i) = rest.find('<') {
        out.push_str(&rest[..i]);
        let end = i + rest[i..].find('>').unwrap();
        let tag = &rest[i..=end];
        if tag.starts_with("</") {
            out.push_str(stack.pop().unwrap_or(""));
        } else if tag.contains("baseline-shift=\"sub\"") {
            out.push_str("_{");
            stack.push("}");
        } else if tag.contains("baseline-shift=\"super\"") {
            out.push_str("^{");
            stack.push("}");
        } else {
            stack.push("");
        }
        rest = &rest[end + 1..];
    }
    out.push_str(rest);
    out.trim()
        .replace('\u{2c6}', "\u{302}")
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&amp;", "&")
}

/// A tick label as a number: `−0.5`, `2.5`, `10⁻³`, `−1.5×10⁵`.
fn tick_number(s: &str) -> Option<f64> {
    let s = s.replace('\u{2212}', "-");
    let sup = |p: &str| -> Option<i32> {
        p.chars()
            .map(|c| match c {
                '\u{207b}' => Some('-'),
                '\u{b9}' => Some('1'),
                '\u{b2}' => Some('2'),
                '\u{b3}' => Some('3'),
                c if ('\u{2070}'..='\u{2079}').contains(&c) => {
                    char::from_digit(c as u32 - 0x2070, 10)
                }
                _ => None,
            })
            .collect::<Option<String>>()?
            .parse()
            .ok()
    };
    if let Some((m, p)) = s.split_once("\u{d7}10") {
        return Some(m.parse::<f64>().ok()? * 10f64.powi(sup(p)?));
    }
    for (prefix, sign) in [("-10", -1.0), ("10", 1.0)] {
        if let Some(p) = s.strip_prefix(prefix)
            && let Some(e) = sup(p).filter(|_| !p.is_empty())
        {
            return Some(sign * 10f64.powi(e));
        }
    }
    s.parse().ok()
}

/// Whether a label is a power of ten typeset (`10⁻³`, `2×10⁻⁴`).
fn is_power_label(s: &str) -> bool {
    tick_number(s).is_some()
        && s.contains("10")
        && s.chars().any(|c| {
            "\u{207b}\u{b9}\u{b2}\u{b3}\u{2070}\u{2074}\u{2075}\u{2076}\u{2077}\u{2078}\u{2079}"
                .contains(c)
        })
}

/// The text elements of a plotters SVG: `(x, y, text-anchor, text)`, positions in the
/// figure's written units (pixels or points).
fn svg_texts(svg: &str) -> Vec<(f64, f64, String, String)> {
    let k = svg_scale(svg);
    let mut out = Vec::new();
    let mut rest = svg;
    while let Some(i) = rest.find("<text ") {
        let r = &rest[i..];
        let end = r.find("</text>").unwrap();
        let el = &r[..end];
        let attr = |name: &str| -> String {
            let key = format!(" {name}=\"");
            el.find(&key)
                .map(|p| {
                    let s = &el[p + key.len()..];
                    s[..s.find('"').unwrap()].to_string()
                })
                .unwrap_or_default()
        };
        let body = text_content(&el[el.find('>').unwrap() + 1..]);
        out.push((
            attr("x").parse::<f64>().unwrap_or(f64::NAN) / k,
            attr("y").parse::<f64>().unwrap_or(f64::NAN) / k,
            attr("text-anchor"),
            body,
        ));
        rest = &r[end..];
    }
    out
}

/// The polylines of a plotters SVG: their points, in the figure's written units.
fn svg_polylines(svg: &str) -> Vec<Vec<(f64, f64)>> {
    let k = svg_scale(svg);
    svg.match_indices("<polyline ")
        .map(|(i, _)| {
            let r = &svg[i..];
            let p = r.find("points=\"").unwrap() + 8;
            let pts = &r[p..p + r[p..].find('"').unwrap()];
            pts.split_whitespace()
                .map(|xy| {
                    let (x, y) = xy.split_once(',').unwrap();
                    (x.parse::<f64>().unwrap() / k, y.parse::<f64>().unwrap() / k)
                })
                .collect()
        })
        .collect()
}

/// Width of the figures (SVG pixels) and of the legend column at their right.
const FIG_WIDTH: f64 = 1100.0;
const LEGEND_X: f64 = 1100.0 - 270.0;

fn is_number(s: &str) -> bool {
    tick_number(s).is_some()
}

fn png_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[1..4], b"PNG", "{}", path.display());
    let be = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    (be(16), be(20))
}

/// The written size of a figure (pixels, or points for a `paper` figure).
fn svg_size(svg: &str) -> (u32, u32) {
    let attr = |name: &str| -> u32 {
        let key = format!(" {name}=\"");
        let p = svg.find(&key).unwrap() + key.len();
        svg[p..p + svg[p..].find('"').unwrap()]
            .trim_end_matches("pt")
            .parse::<f64>()
            .unwrap()
            .round() as u32
    };
    (attr("width"), attr("height"))
}

/// Column `name` of a trajectory.csv.
fn csv_column(dir: &Path, name: &str) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let mut lines = text.lines();
    let h: Vec<&str> = lines.next().unwrap().split(',').collect();
    let i = h.iter().position(|c| *c == name).unwrap();
    lines
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
            (f[0], f[i])
        })
        .collect()
}

#[test]
fn figures_fix_what_a_reviewer_sent_back() {
    let out = tmp("figs");
    let (e1, e2) = (out.join("ex1"), out.join("ex2"));
    for (ex, dir) in [("paper-example-1", &e1), ("paper-example-2", &e2)] {
        let o = bin()
            .arg("run")
            .arg(root().join(format!("examples/{ex}.toml")))
            .arg("--out")
            .arg(dir)
            .args(["--format", "svg,png"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    for dir in [&e1, &e2] {
        for entry in std::fs::read_dir(dir.join("figures")).unwrap() {
            let p = entry.unwrap().path();
            if p.extension().is_none_or(|e| e != "svg") {
                continue;
            }
            let svg = std::fs::read_to_string(&p).unwrap();
            let name = p.display().to_string();
            // PNG at twice the resolution of the SVG.
            let (w, h) = svg_size(&svg);
            assert_eq!(png_size(&p.with_extension("png")), (2 * w, 2 * h), "{name}");
            let texts = svg_texts(&svg);
            let numbers: Vec<&(f64, f64, String, String)> =
                texts.iter().filter(|t| is_number(&t.3)).collect();
            assert!(!numbers.is_empty(), "{name}: no tick labels");
            for (x, _, anchor, t) in &numbers {
                // No "-0.0", no "20.0", no "100000.0": the digits a tick needs.
                let digits = t.trim_start_matches(['-', '\u{2212}']);
                assert!(
                    !(digits.len() < t.len() && digits.chars().all(|c| c == '0' || c == '.')),
                    "{name}: tick label {t}"
                );
                assert!(
                    !t.starts_with('-'),
                    "{name}: {t} has a hyphen, not a minus sign"
                );
                assert!(!t.ends_with(".0"), "{name}: tick label {t}");
                assert!(t.chars().count() <= 8, "{name}: tick label {t} is too long");
                // Every tick label inside the figure, left of the legend column.
                let half = if anchor == "middle" {
                    4.5 * t.chars().count() as f64
                } else {
                    0.0
                };
                assert!(
                    *x + half <= LEGEND_X,
                    "{name}: tick {t} at x = {x} is cut off"
                );
            }
            // The last time tick is there, whole: 20 s for the paper's horizon.
            assert!(
                numbers.iter().any(|t| t.3 == "20" && t.2 == "middle"),
                "{name}: no tick at t = 20"
            );
            // The y description sits left of its tick labels, never over them.
            for (x, y, _, t) in texts.iter().filter(|t| t.3 == "t (s)") {
                assert!(*x < LEGEND_X && *y > 100.0, "{name}: {t}");
            }
            // Legend: every entry in the legend column (off the data), and its swatch drawn in
            // the style of its curve: three dashes for a dashed one, one line for a solid one.
            let lines = svg_polylines(&svg);
            for (x, y, _, t) in texts.iter().filter(|t| t.0 > LEGEND_X && !t.3.is_empty()) {
                let swatch: Vec<&Vec<(f64, f64)>> = lines
                    .iter()
                    .filter(|l| {
                        l.len() == 2
                            && l.iter().all(|p| {
                                p.0 >= x - 40.0 && p.0 <= x - 6.0 && (p.1 - (y + 7.0)).abs() <= 1.0
                            })
                    })
                    .collect();
                let dashed = t.starts_with("±") || t == "y_{d}" || t == "μ(t)";
                // T0 is a time, not a bound: dotted, so its swatch is none of theirs.
                let dotted = t.starts_with("T₀");
                let solid = ["z₁", "|z₁|", "e", "x₁", "x₂", "u", "α₁", "ζ", "θ\u{302}₁"]
                    .contains(&t.as_str());
                if dashed {
                    assert_eq!(swatch.len(), 3, "{name}: legend '{t}' should be dashed");
                } else if dotted {
                    assert_eq!(swatch.len(), 5, "{name}: legend '{t}' should be dotted");
                } else if solid {
                    assert_eq!(swatch.len(), 1, "{name}: legend '{t}' should be solid");
                }
            }
            for label in ["z₁", "±μ(t)", "x₁", "u"] {
                for t in texts.iter().filter(|t| t.3 == label && t.2 == "start") {
                    assert!(t.0 > LEGEND_X, "{name}: legend '{label}' over the data");
                }
            }
            assert!(texts.iter().all(|t| t.0 <= FIG_WIDTH));
        }
    }
    // The tracking error after T0 is visible: a second panel with |z1| on a log axis.
    let te = std::fs::read_to_string(e1.join("figures/tracking_error.svg")).unwrap();
    let t = svg_texts(&te);
    assert!(t.iter().any(|t| t.3 == "|z₁|"), "no |z1| panel");
    assert!(t.iter().any(|t| t.3 == "10⁻³"), "no log ticks");
    // The transient of zeta (0.8 -> 1.15, no spike) is on the axis: not fitted away.
    let zeta = std::fs::read_to_string(e2.join("figures/nussbaum_argument.svg")).unwrap();
    let zt = svg_texts(&zeta);
    assert!(
        zt.iter()
            .all(|t| !t.3.contains(" at t = ") && !t.3.contains("axis fitted")),
        "{zt:?}"
    );
    let zmin = csv_column(&e2, "zeta")
        .into_iter()
        .fold(f64::INFINITY, |a, p| a.min(p.1));
    let lowest_tick = zt
        .iter()
        .filter(|t| t.0 < LEGEND_X && t.2 == "end" && is_number(&t.3))
        .map(|t| tick_number(&t.3).unwrap())
        .fold(f64::INFINITY, f64::min);
    assert!(
        lowest_tick <= zmin,
        "the axis starts at {lowest_tick} above zeta = {zmin}"
    );
    // The funnel is whole in the tracking-error panel: a tick at or below -mu(0) = -1.05.
    let lowest = t
        .iter()
        .filter(|t| t.0 < LEGEND_X && is_number(&t.3) && !is_power_label(&t.3))
        .map(|t| tick_number(&t.3).unwrap())
        .fold(f64::INFINITY, f64::min);
    assert!(
        lowest <= -1.0,
        "the funnel's lower branch is cut at {lowest}"
    );
    // Off-scale notes tell the true extreme, off the axis, with spaces around the numbers.
    let notes: Vec<String> =
        svg_texts(&std::fs::read_to_string(e1.join("figures/adaptive_parameters.svg")).unwrap())
            .into_iter()
            .map(|t| t.3)
            .filter(|t| t.contains(" at t = "))
            .collect();
    assert!(
        notes.iter().any(|n| n.contains("1.044 at t = 0.005 s")),
        "{notes:?}"
    );
    assert!(notes.iter().all(|n| !n.contains("e0at")));
    let vc = std::fs::read_to_string(e1.join("figures/virtual_control_and_input.svg")).unwrap();
    let joined: String = svg_texts(&vc).into_iter().map(|t| t.3 + " ").collect();
    assert!(joined.contains("-3158 at t = 0 s"), "{joined}");
    // The peak of u between output rows is stated (max_abs_u of summary.json).
    let m = summary(&e1)["max_abs_u"].as_f64().unwrap();
    assert!(
        joined.contains(&format!("reaches {}", m.round())),
        "{joined}"
    );
}

#[test]
fn state_names_and_units_label_every_figure() {
    let dir = tmp("labels");
    let file = variant(
        &dir,
        "named.toml",
        "initial_state = [2.5, 0.1]",
        "initial_state = [2.5, 0.1]\nstate_names = [\"position\", \"velocity\"]\nunits = [\"m\", \"m/s\"]\ninput_name = \"F\"\ninput_unit = \"N\"",
    );
    let file = {
        let t = std::fs::read_to_string(&file)
            .unwrap()
            .replace("t_end = 20.0", "t_end = 1.0");
        std::fs::write(&file, t).unwrap();
        file
    };
    let o = run_cli(&file, dir.join("out"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let read = |f: &str| std::fs::read_to_string(dir.join("out/figures").join(f)).unwrap();
    let texts = |f: &str| -> Vec<String> { svg_texts(&read(f)).into_iter().map(|t| t.3).collect() };
    let st = texts("states.svg");
    assert!(st.contains(&"position (m)".to_string()), "{st:?}");
    assert!(st.contains(&"velocity (m/s)".to_string()));
    assert!(st.contains(&"position = x₁".to_string()));
    let vc = texts("virtual_control_and_input.svg");
    assert!(vc.contains(&"F (N)".to_string()), "{vc:?}");
    assert!(vc.contains(&"α₁ (m/s)".to_string()));
    let te = texts("tracking_error.svg");
    assert!(
        te.contains(&"z₁ = position − y_{d} (m)".to_string()),
        "{te:?}"
    );
    assert!(te.contains(&"t (s)".to_string()));
    let p = &summary(&dir.join("out"))["parameters"]["plant"];
    assert_eq!(p["state_names"][1], "velocity");
    assert_eq!(p["input_unit"], "N");
    // A bad label is refused at its place.
    let bad = variant(
        &dir,
        "bad.toml",
        "initial_state = [2.5, 0.1]",
        "initial_state = [2.5, 0.1]\nunits = [\"m\"]",
    );
    let c = bin().arg("check").arg(&bad).output().unwrap();
    let s = String::from_utf8_lossy(&c.stdout);
    assert_eq!(c.status.code(), Some(2));
    assert!(
        s.contains("plant.units") && s.contains("has 1 entries, expected 2"),
        "{s}"
    );
}

#[test]
fn a_stopped_run_has_figures_of_what_it_computed() {
    let out = tmp("stopfigs");
    let o = run_cli(
        root().join("crates/ftafc-cli/tests/data/leaves-constraints.toml"),
        &out,
    );
    assert_eq!(o.status.code(), Some(3));
    let svg = std::fs::read_to_string(out.join("figures/states.svg")).unwrap();
    let texts = svg_texts(&svg);
    // The axes fit the data, not the constraint k_c2 = 1e6 far beyond it.
    assert!(
        !texts.iter().any(|t| t.3 == "1e6" || t.3 == "5e5"),
        "axis fitted to the bound"
    );
    assert!(texts.iter().any(|t| t.3.contains("(beyond the axis)")));
    assert!(texts.iter().any(|t| t.3.starts_with("stopped at t = ")));
    // The curves are drawn: polylines with the rows computed before the stop.
    let rows = csv_column(&out, "x2").len();
    assert!(rows > 20);
    let longest = svg_polylines(&svg).iter().map(Vec::len).max().unwrap();
    assert!(
        longest >= rows / 2,
        "longest curve {longest} of {rows} rows"
    );
}

#[test]
fn plot_compare_and_report() {
    let out = tmp("plot");
    let run = out.join("ex2");
    let o = bin()
        .arg("run")
        .arg(root().join("examples/paper-example-2.toml"))
        .arg("--out")
        .arg(&run)
        .arg("--report")
        .args(["--format", "svg,png"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // `plot` redraws every figure of `run`, byte for byte, from the saved files.
    let redrawn = out.join("redrawn");
    let p = bin()
        .args(["plot"])
        .arg(&run)
        .arg("--out")
        .arg(&redrawn)
        .args(["--format", "svg,png"])
        .output()
        .unwrap();
    assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    let mut n = 0;
    for e in std::fs::read_dir(run.join("figures")).unwrap() {
        let f = e.unwrap().path();
        let name = f.file_name().unwrap();
        assert_eq!(
            std::fs::read(&f).unwrap(),
            std::fs::read(redrawn.join(name)).unwrap(),
            "{} differs",
            name.to_string_lossy()
        );
        n += 1;
    }
    assert_eq!(n, 15, "7 figures, SVG and PNG, and captions.md");
    // `compare` of a run with itself: one legend entry per run in every panel.
    let cmp = out.join("cmp");
    let c = bin()
        .arg("compare")
        .arg(&run)
        .arg(&run)
        .arg("--out")
        .arg(&cmp)
        .output()
        .unwrap();
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    let svg = std::fs::read_to_string(cmp.join("figures/tracking_error.svg")).unwrap();
    let entries: Vec<String> = svg_texts(&svg)
        .into_iter()
        .filter(|t| t.0 > LEGEND_X && t.3.starts_with("paper-example-2"))
        .map(|t| t.3)
        .collect();
    assert_eq!(entries.len(), 4, "2 runs x 2 panels: {entries:?}");
    assert_ne!(entries[0], entries[1], "the two runs have distinct labels");
    let table = std::fs::read_to_string(cmp.join("compare.csv")).unwrap();
    let first = table.lines().next().unwrap();
    assert_eq!(first.split(',').count(), 3, "{first}");
    assert!(
        table
            .lines()
            .any(|l| l.starts_with("funnel_held,true,true"))
    );
    // The report: one self-contained page.
    let html = std::fs::read_to_string(run.join("report.html")).unwrap();
    for banned in ["<script", "http://", "https://", "src=", "<link", "@import"] {
        assert!(!html.contains(banned), "report.html holds {banned}");
    }
    assert_eq!(html.matches("<figure class=\"fig\"").count(), 7);
    assert_eq!(html.matches("<svg").count(), 7);
    assert_eq!(
        html.matches("<tr class=\"claim\">").count(),
        7,
        "one row per claim"
    );
    assert!(html.contains("assumption_gn") && html.contains("[performance]"));
    // `ftafc report DIR` writes the same page, byte for byte (both read the folder's files).
    let before = html.clone();
    let r = bin().arg("report").arg(&run).output().unwrap();
    assert!(r.status.success());
    let after = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert!(before == after, "report.html differs from run --report's");
    chromium_check(&run.join("report.html"), 7, 7);
    // The report read its checks from check.json (every line of `ftafc check`, for this very
    // scenario text); without the file it checks the scenario itself, to the same page.
    let check: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("check.json")).unwrap()).unwrap();
    assert_eq!(check["complete"], true);
    let lines = check["lines"].as_array().unwrap();
    let printed = bin()
        .arg("check")
        .arg(root().join("examples/paper-example-2.toml"))
        .output()
        .unwrap();
    assert_eq!(
        lines.len(),
        String::from_utf8_lossy(&printed.stdout).lines().count()
    );
    std::fs::remove_file(run.join("check.json")).unwrap();
    assert!(bin().arg("report").arg(&run).status().unwrap().success());
    let rechecked = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert!(before == rechecked, "the report differs without check.json");
    // A check.json found on another text (a scenario.toml edited after the run) is not shown:
    // the report checks the folder's text.
    std::fs::write(
        run.join("check.json"),
        serde_json::to_string(&serde_json::json!({
            "scenario_sha256": "0".repeat(64),
            "complete": true,
            "lines": [{"status": "fail", "rule": "planted", "key": "", "line": null,
                       "column": null, "message": "planted"}],
        }))
        .unwrap(),
    )
    .unwrap();
    assert!(bin().arg("report").arg(&run).status().unwrap().success());
    let html = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert!(
        !html.contains("planted") && html == before,
        "a stale check.json was shown"
    );
}

/// The Chromium on this machine, or `None` (then the caller skips its check with a message,
/// unless `FTAFC_REQUIRE_CHROMIUM` is set, as `.ci/run` sets it).
fn chromium() -> Option<&'static str> {
    let exe = ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|c| {
            Command::new(c)
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success())
        });
    if exe.is_none() {
        assert!(
            std::env::var_os("FTAFC_REQUIRE_CHROMIUM").is_none(),
            "FTAFC_REQUIRE_CHROMIUM is set but no chromium is installed"
        );
        eprintln!("SKIPPED: a check in headless Chromium (no chromium; apt-get install chromium)");
    }
    exe
}

const CHROMIUM_FLAGS: [&str; 12] = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
    "--enable-logging=stderr",
    "--v=0",
    "--window-size=1280,4000",
];

/// Opens `page` (HTML) in headless Chromium with `script` run once the page and its fonts
/// have loaded; the script writes its result as JSON into `<pre id="ftafc-probe">`. Returns
/// that JSON, after asserting that the page logged no console message.
fn chromium_probe(exe: &str, dir: &Path, page: &str, script: &str) -> Value {
    let probe = dir.join("probe.html");
    let wrapped = format!(
        "<script>window.addEventListener('load',function(){{document.fonts.ready.then(function(){{var out=(function(){{{script}}})();\
         var p=document.createElement('pre');p.id='ftafc-probe';p.textContent=JSON.stringify(out);document.body.appendChild(p);}});}});</script>"
    );
    let html = if page.contains("</body>") {
        page.replace("</body>", &format!("{wrapped}</body>"))
    } else {
        format!(
            "<!DOCTYPE html><html><head><meta charset=\"utf-8\"></head><body>{page}{wrapped}</body></html>"
        )
    };
    std::fs::write(&probe, html).unwrap();
    let url = format!(
        "file://{}",
        std::fs::canonicalize(&probe).unwrap().display()
    );
    let profile = dir.join("chromium-profile");
    let o = Command::new(exe)
        .args(CHROMIUM_FLAGS)
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg("--virtual-time-budget=10000")
        .arg("--dump-dom")
        .arg(&url)
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    let console: Vec<&str> = err.lines().filter(|l| l.contains(":CONSOLE")).collect();
    assert!(console.is_empty(), "console messages: {console:?}");
    let start = dom.find("<pre id=\"ftafc-probe\">").expect("the probe ran") + 22;
    serde_json::from_str(
        &dom[start..start + dom[start..].find('<').unwrap()]
            .replace("&quot;", "\"")
            .replace("&lt;", "<")
            .replace("&gt;", ">")
            .replace("&amp;", "&"),
    )
    .unwrap()
}

/// Opens a report in headless Chromium: a screenshot, no console message, every figure with a
/// non-zero size, `claims` rows in the claims table.
fn chromium_check(report: &Path, figures: usize, claims: usize) {
    let Some(exe) = chromium() else {
        return;
    };
    let dir = report.parent().unwrap();
    let html = std::fs::read_to_string(report).unwrap();
    let json = chromium_probe(
        exe,
        dir,
        &html,
        "var s=[];document.querySelectorAll('figure.fig svg').forEach(function(f){var r=f.getBoundingClientRect();s.push([r.width,r.height]);});\
         return {figures:s,claims:document.querySelectorAll('#claims tbody tr').length};",
    );
    let figs = json["figures"].as_array().unwrap();
    assert_eq!(figs.len(), figures);
    for f in figs {
        assert!(
            f[0].as_f64().unwrap() > 100.0 && f[1].as_f64().unwrap() > 100.0,
            "{f}"
        );
    }
    assert_eq!(json["claims"].as_u64().unwrap() as usize, claims);
    // A screenshot of the page itself.
    let shot = dir.join("report.png");
    let profile = dir.join("chromium-profile");
    let s = Command::new(exe)
        .args(CHROMIUM_FLAGS)
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!(
            "file://{}",
            std::fs::canonicalize(report).unwrap().display()
        ))
        .output()
        .unwrap();
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    assert_eq!(png_size(&shot), (1280, 4000));
    assert!(
        std::fs::metadata(&shot).unwrap().len() > 50_000,
        "a blank screenshot"
    );
}

/// Every SVG figure in the `figures/` folders under `dir`.
fn figure_svgs(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "svg") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// The figures journals get (`--style paper`, one and two columns) and the report's
/// (`screen`), of `reproduce`, of the third-order example and of a sampled run with saturated
/// input, opened in headless Chromium in the embedded font: no two text elements overlap
/// (each one's box as Chromium lays it out, subscripts and the hat of θ̂ included), and each
/// lies inside its figure. On the SVG: the symbols are typeset (z₁, μ, θ̂ with a hat, α₁,
/// subscripts as tspans), log axes have powers of ten (10⁻³), no tick label has an ASCII
/// exponent or a hyphen for a minus, and a paper figure has the journal's width and no title.
#[test]
fn figures_have_no_text_on_text_and_typeset_symbols() {
    let dir = tmp("typeset");
    let sampled = std::fs::read_to_string(root().join("examples/board-1khz.toml"))
        .unwrap()
        .replace("t_end = 20.0", "t_end = 2.0");
    std::fs::write(dir.join("relay.toml"), sampled).unwrap();
    let third = std::fs::read_to_string(root().join("examples/third-order.toml")).unwrap();
    std::fs::write(dir.join("third.toml"), third).unwrap();
    for (style, cols) in [("screen", "1"), ("paper", "1"), ("paper", "2")] {
        let base = dir.join(format!("{style}{cols}"));
        let flags = ["--style", style, "--columns", cols];
        let r = bin()
            .arg("reproduce")
            .arg("--out")
            .arg(base.join("reproduce"))
            .args(flags)
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        for name in ["relay", "third"] {
            let o = bin()
                .arg("run")
                .arg(dir.join(format!("{name}.toml")))
                .arg("--out")
                .arg(base.join(name))
                .args(flags)
                .output()
                .unwrap();
            assert!(
                o.status.code() == Some(0),
                "{name}: {}",
                String::from_utf8_lossy(&o.stdout)
            );
        }
        let svgs = figure_svgs(&base);
        assert!(svgs.len() >= 18, "{} figures", svgs.len());
        let mut page = String::new();
        for p in &svgs {
            let svg = std::fs::read_to_string(p).unwrap();
            let name = p.display().to_string();
            let texts = svg_texts(&svg);
            let all: Vec<&str> = texts.iter().map(|t| t.3.as_str()).collect();
            for t in &all {
                let ascii_exponent = t.char_indices().any(|(i, c)| {
                    (c == 'e' || c == 'E')
                        && i > 0
                        && t[..i].ends_with(|d: char| d.is_ascii_digit())
                        && t[i + 1..].starts_with(|d: char| d.is_ascii_digit() || d == '-')
                });
                if is_number(t) {
                    assert!(!ascii_exponent, "{name}: tick label {t}");
                    assert!(!t.starts_with('-'), "{name}: tick label {t} with a hyphen");
                }
            }
            let (w, _) = svg_size(&svg);
            if style == "paper" {
                assert!(
                    svg.contains("width=\"") && svg[..200].contains("pt\" height="),
                    "{name}"
                );
                assert_eq!(
                    w,
                    if cols == "1" { 252 } else { 516 },
                    "{name}: width {w} pt"
                );
                assert!(
                    !all.iter()
                        .any(|t| t.contains(": ") && t.contains(" at t = ")),
                    "{name}: a note in the figure"
                );
            } else {
                assert_eq!(w, 1100, "{name}");
            }
            if name.ends_with("tracking_error.svg") {
                assert!(
                    all.contains(&"z₁") && all.iter().any(|t| t.starts_with("±μ(t)")),
                    "{name}: {all:?}"
                );
                assert!(
                    all.iter().filter(|t| is_power_label(t)).count() >= 3,
                    "{name}: the log axis has no typeset powers of ten: {all:?}"
                );
                assert!(
                    svg.contains("y<tspan baseline-shift=\"sub\""),
                    "{name}: y_d"
                );
            }
            if name.ends_with("adaptive_parameters.svg") {
                assert!(all.contains(&"θ\u{302}₁"), "{name}: {all:?}");
            }
            if name.ends_with("virtual_control_and_input.svg") {
                assert!(all.iter().any(|t| t.starts_with("α₁")), "{name}: {all:?}");
            }
            page.push_str(&format!(
                "<div class=\"f\" data-name=\"{}\">{}</div>",
                name,
                &svg[svg.find("<svg").unwrap()..]
            ));
        }
        let Some(exe) = chromium() else {
            continue;
        };
        let json = chromium_probe(
            exe,
            &base,
            &page,
            "var out=[];document.querySelectorAll('div.f').forEach(function(d){var s=d.querySelector('svg');var r=s.getBoundingClientRect();\
             var t=[];s.querySelectorAll('text').forEach(function(e){var b=e.getBoundingClientRect();if(e.textContent.trim().length>0)t.push([b.left,b.top,b.right,b.bottom,e.textContent]);});\
             out.push({name:d.dataset.name,box:[r.left,r.top,r.right,r.bottom],texts:t,font:document.fonts.check('12px \"Libertinus Serif\"')});});return out;",
        );
        for f in json.as_array().unwrap() {
            let name = f["name"].as_str().unwrap();
            assert!(
                f["font"].as_bool().unwrap(),
                "{name}: the embedded font did not load"
            );
            let b: Vec<f64> = f["box"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            let texts: Vec<([f64; 4], String)> = f["texts"]
                .as_array()
                .unwrap()
                .iter()
                .map(|t| {
                    let v: Vec<f64> = (0..4).map(|i| t[i].as_f64().unwrap()).collect();
                    ([v[0], v[1], v[2], v[3]], t[4].as_str().unwrap().to_string())
                })
                .collect();
            assert!(texts.len() >= 5, "{name}: {} texts", texts.len());
            // Chromium's boxes are line boxes (ascent to descent): half a pixel of slack.
            let e = 0.5;
            for (i, (r, t)) in texts.iter().enumerate() {
                assert!(
                    r[0] >= b[0] - e && r[2] <= b[2] + e && r[1] >= b[1] - e && r[3] <= b[3] + e,
                    "{name}: {t:?} {r:?} outside the figure {b:?}"
                );
                for (q, u) in &texts[..i] {
                    let overlap =
                        r[0] + e < q[2] && q[0] + e < r[2] && r[1] + e < q[3] && q[1] + e < r[3];
                    assert!(!overlap, "{name}: {t:?} {r:?} over {u:?} {q:?}");
                }
            }
        }
    }
}

/// `--format svg,pdf,png`: a PDF of one page of the figure's size in points (checked by
/// poppler's `pdfinfo`) that renders (`pdftoppm`) to an image with ink, and every format
/// byte-identical when the figures are drawn again; a format not asked for is removed, not
/// left from an earlier drawing. The `[figures]` table chooses the same, and its bad values are
/// located errors.
#[test]
fn pdf_figures_and_the_figures_table() {
    let dir = tmp("pdf");
    let text = std::fs::read_to_string(root().join("examples/paper-example-1.toml"))
        .unwrap()
        .replace("t_end = 20.0", "t_end = 4.0")
        + "\n[figures]\nstyle = \"paper\"\ncolumns = 2\nformat = [\"svg\", \"pdf\"]\n";
    std::fs::write(dir.join("ex1.toml"), &text).unwrap();
    let o = run_cli(dir.join("ex1.toml"), dir.join("run"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let figs = dir.join("run/figures");
    let mut names: Vec<String> = std::fs::read_dir(&figs)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert!(
        names.contains(&"tracking_error.pdf".to_string()),
        "{names:?}"
    );
    assert!(!names.iter().any(|n| n.ends_with(".png")), "{names:?}");
    let svg = std::fs::read_to_string(figs.join("tracking_error.svg")).unwrap();
    assert_eq!(svg_size(&svg).0, 516, "two columns: 7.16 in");
    // `plot` redraws as the run drew (its [figures]), and the bytes again.
    let before: Vec<(String, Vec<u8>)> = names
        .iter()
        .map(|n| (n.clone(), std::fs::read(figs.join(n)).unwrap()))
        .collect();
    let p = bin().arg("plot").arg(dir.join("run")).output().unwrap();
    assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    for (n, b) in &before {
        assert!(
            std::fs::read(figs.join(n)).unwrap() == *b,
            "{n} differs when redrawn"
        );
    }
    // All three formats, twice: byte for byte the same.
    let plot = |out: &Path| {
        let p = bin()
            .arg("plot")
            .arg(dir.join("run"))
            .arg("--out")
            .arg(out)
            .args([
                "--style",
                "paper",
                "--columns",
                "1",
                "--format",
                "svg,pdf,png",
            ])
            .output()
            .unwrap();
        assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    };
    plot(&dir.join("a"));
    plot(&dir.join("b"));
    let mut count = 0;
    for e in std::fs::read_dir(dir.join("a")).unwrap() {
        let n = e.unwrap().file_name();
        if n.to_string_lossy().starts_with('.') {
            continue;
        }
        assert!(
            std::fs::read(dir.join("a").join(&n)).unwrap()
                == std::fs::read(dir.join("b").join(&n)).unwrap(),
            "{} differs between two drawings",
            n.to_string_lossy()
        );
        count += 1;
    }
    assert_eq!(
        count,
        3 * 6 + 1,
        "six figures in three formats, and captions.md"
    );
    let caps = std::fs::read_to_string(dir.join("a/captions.md")).unwrap();
    assert!(
        caps.contains("## tracking_error") && caps.contains("θ̂"),
        "{caps}"
    );
    assert!(caps.contains("Off scale: θ̂₁ up to"), "{caps}");
    // The PDF: one page of the SVG's size in points, with ink.
    let poppler = Command::new("pdfinfo").arg("-v").output().is_ok();
    if !poppler {
        assert!(
            std::env::var_os("FTAFC_REQUIRE_POPPLER").is_none(),
            "FTAFC_REQUIRE_POPPLER is set but pdfinfo is not installed"
        );
        eprintln!("SKIPPED: the PDF checks (no pdfinfo; apt-get install poppler-utils)");
    } else {
        for stem in ["tracking_error", "states", "virtual_control_and_input"] {
            let pdf = dir.join("a").join(format!("{stem}.pdf"));
            let svg = std::fs::read_to_string(pdf.with_extension("svg")).unwrap();
            let head = &svg[..svg.find('>').unwrap()];
            let pt = |name: &str| -> f64 {
                let k = format!(" {name}=\"");
                let p = head.find(&k).unwrap() + k.len();
                head[p..p + head[p..].find("pt\"").unwrap()]
                    .parse()
                    .unwrap()
            };
            let info = Command::new("pdfinfo").arg(&pdf).output().unwrap();
            let info = String::from_utf8_lossy(&info.stdout);
            assert!(info.contains("Pages:           1"), "{info}");
            let size = info.lines().find(|l| l.starts_with("Page size:")).unwrap();
            let v: Vec<f64> = size
                .split_whitespace()
                .filter_map(|w| w.parse().ok())
                .collect();
            assert!(
                (v[0] - pt("width")).abs() < 0.5 && (v[1] - pt("height")).abs() < 0.5,
                "{stem}: {size} for {} x {} pt",
                pt("width"),
                pt("height")
            );
            let ppm = dir.join(format!("{stem}-page"));
            let r = Command::new("pdftoppm")
                .args(["-r", "72", "-gray", "-singlefile"])
                .arg(&pdf)
                .arg(&ppm)
                .output()
                .unwrap();
            assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
            let img = std::fs::read(ppm.with_extension("pgm")).unwrap();
            // Past the PGM header (`P5 w h 255`, a few bytes).
            let dark = img[20..].iter().filter(|&&b| b < 128).count();
            assert!(
                dark > 500,
                "{stem}: the PDF renders blank ({dark} dark pixels)"
            );
        }
    }
    // Drawn again in fewer formats, the folder holds only those: the others' files of the
    // earlier drawing are removed.
    let p = bin()
        .arg("plot")
        .arg(dir.join("run"))
        .arg("--out")
        .arg(dir.join("a"))
        .args(["--format", "svg"])
        .output()
        .unwrap();
    assert!(p.status.success());
    assert!(!dir.join("a/states.pdf").exists() && !dir.join("a/states.png").exists());
    // Bad [figures] values and flags: located, exit 2, nothing written.
    for (good, bad, key) in [
        ("columns = 2", "columns = 3", "columns = 3: expected 1"),
        (
            "format = [\"svg\", \"pdf\"]",
            "format = [\"gif\"]",
            "unknown variant `gif`",
        ),
        (
            "style = \"paper\"",
            "style = \"poster\"",
            "unknown variant `poster`",
        ),
        ("columns = 2", "colour = \"red\"", "unknown field `colour`"),
    ] {
        let t = text.replace(good, bad);
        std::fs::write(dir.join("bad.toml"), &t).unwrap();
        let o = run_cli(dir.join("bad.toml"), dir.join("bad"));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{bad}: {err}");
        let line = t
            .lines()
            .position(|l| l.starts_with(bad.split(' ').next().unwrap()))
            .unwrap()
            + 1;
        assert!(
            err.contains(key) && err.contains(&format!("bad.toml:{line}:")),
            "{bad}: {err}"
        );
        assert!(!dir.join("bad/summary.json").exists(), "{bad}: wrote a run");
    }
    let o = bin()
        .arg("plot")
        .arg(dir.join("run"))
        .args(["--format", "svg,gif"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown figure format \"gif\""));
}

/// A tune file in `dir` (its base is the repository's `examples/<base>`).
/// `ftafc run FILE --force --out OUT`: past a failed check.
fn run_forced(file: &Path, out: &Path) -> std::process::Output {
    bin()
        .arg("run")
        .arg(file)
        .args(["--force", "--out"])
        .arg(out)
        .output()
        .unwrap()
}

fn tune_file(dir: &Path, base: &str, body: &str) -> PathBuf {
    let f = dir.join("tune.toml");
    let base = root().join("examples").join(base);
    std::fs::write(
        &f,
        format!("base = {:?}\n{body}", base.display().to_string()),
    )
    .unwrap();
    f
}

fn tune_cli(file: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    bin()
        .arg("tune")
        .arg(file)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

const BOARD_TUNE: &str = r#"seed = 2
max_runs = 12
[vary]
"performance.mu_t0" = { min = 1.0, max = 3.0, scale = "log" }
"controller.k[1]" = { min = 0.5, max = 4.0, scale = "log" }
[require]
completed = true
saturated_fraction = { max = 0.05 }
[minimize]
metric = "performance.mu_t0"
"#;

#[test]
fn tune_is_the_same_on_any_number_of_threads_and_its_design_runs_as_tuned() {
    let dir = tmp("tune");
    let f = tune_file(&dir, "board-1khz.toml", BOARD_TUNE);
    let one = tune_cli(&f, &dir.join("j1"), &["--jobs", "1", "--holdout", "2"]);
    let stdout = String::from_utf8_lossy(&one.stdout);
    assert_eq!(
        one.status.code(),
        Some(0),
        "{stdout}\n{}",
        String::from_utf8_lossy(&one.stderr)
    );
    assert!(stdout.contains("holdout: 2 of 2 held"), "{stdout}");
    let two = tune_cli(&f, &dir.join("j2"), &["--jobs", "2", "--holdout", "2"]);
    assert_eq!(two.status.code(), Some(0));
    let read = |d: &str, f: &str| std::fs::read(dir.join(d).join(f)).unwrap();
    assert_eq!(read("j1", "tuned.toml"), read("j2", "tuned.toml"));
    assert_eq!(read("j1", "tune.csv"), read("j2", "tune.csv"));
    let doc: Value = serde_json::from_slice(&read("j1", "tune.json")).unwrap();
    assert_eq!(doc["runs"], 12);
    assert_eq!(doc["verification"]["all_held"], true);
    // The actuation verdicts of the verification runs: counted from the runs' own metrics,
    // and said on the console (a warning unless every run's verdict is `ok`).
    let v = &doc["verification"];
    let runs: Vec<&Value> = doc["best"]["cases"]
        .as_array()
        .unwrap()
        .iter()
        .chain(v["holdout_cases"].as_array().unwrap())
        .collect();
    let total = v["cases"].as_u64().unwrap() + v["holdout"].as_u64().unwrap();
    assert_eq!(runs.len() as u64, total);
    for verdict in ["ok", "saturated", "relay", "chattering"] {
        let n = runs
            .iter()
            .filter(|r| r["metrics"]["actuation"] == verdict)
            .count();
        assert_eq!(v["actuation"][verdict], n, "{verdict}: {v}");
    }
    let line = if v["actuation"]["ok"] == total {
        format!("actuation of the best design: ok on all {total} verification runs")
    } else {
        format!("WARNING: actuation of the best design over its {total} verification runs")
    };
    assert!(stdout.contains(&line), "{stdout}");
    let tuned = String::from_utf8(read("j1", "tuned.toml")).unwrap();
    assert!(tuned.starts_with("# Tuned by `ftafc tune"), "{tuned}");
    // The base's comments are kept.
    assert!(
        tuned.contains("# The paper's Example 1 (its plant"),
        "{tuned}"
    );
    // The tuned design passes `check`, and `run` gives the metrics the tune recorded.
    let tf = dir.join("j1").join("tuned.toml");
    let c = bin().arg("check").arg(&tf).output().unwrap();
    assert_eq!(
        c.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&c.stdout)
    );
    let o = run_cli(&tf, dir.join("run"));
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let s = summary(&dir.join("run"));
    let m = &doc["best"]["cases"][0]["metrics"];
    for k in [
        "saturated_fraction",
        "max_abs_u",
        "max_abs_u_cmd",
        "u_total_variation",
        "iae_after_T0",
        "max_abs_z1_after_T0",
        "controller_samples",
    ] {
        assert_eq!(s[k], m[k], "{k}");
    }
    assert_eq!(s["actuation"], m["actuation"]);
    // A finished journal resumed gives the same search without running it again; without
    // --resume the journal is refused.
    let again = tune_cli(
        &f,
        &dir.join("j1"),
        &["--jobs", "2", "--holdout", "2", "--resume"],
    );
    assert_eq!(again.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&again.stdout).contains("(12 from the journal)"));
    assert_eq!(read("j1", "tuned.toml"), read("j2", "tuned.toml"));
    let refused = tune_cli(&f, &dir.join("j1"), &[]);
    assert_eq!(refused.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--resume"));
    // A journal planted as a symlink is refused, its target untouched.
    let victim = dir.join("victim.txt");
    std::fs::write(&victim, "keep").unwrap();
    let planted = dir.join("planted");
    std::fs::create_dir_all(&planted).unwrap();
    std::os::unix::fs::symlink(&victim, planted.join("journal.jsonl")).unwrap();
    let p = tune_cli(&f, &planted, &[]);
    assert_eq!(
        p.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&p.stderr)
    );
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
    // An edited journal (a candidate's values emptied: the verification indexed past their
    // end and panicked) is refused at its line before anything runs or is written.
    let edited = dir.join("edited");
    std::fs::create_dir_all(&edited).unwrap();
    let journal = String::from_utf8(read("j1", "journal.jsonl")).unwrap();
    let mut lines: Vec<String> = journal.lines().map(String::from).collect();
    let mut c: Value = serde_json::from_str(&lines[3]).unwrap();
    c["values"] = serde_json::json!([]);
    lines[3] = c.to_string();
    std::fs::write(edited.join("journal.jsonl"), lines.join("\n") + "\n").unwrap();
    let e = tune_cli(&f, &edited, &["--holdout", "2", "--resume"]);
    let err = String::from_utf8_lossy(&e.stderr);
    assert_eq!(e.status.code(), Some(2), "{err}");
    assert!(
        err.contains("journal.jsonl:4: not a candidate of this tune (2 point coordinates and 0 values, for 2 varied keys)"),
        "{err}"
    );
    assert!(!edited.join("tuned.toml").exists());
}

#[test]
fn a_tuned_design_that_fails_a_holdout_case_exits_3() {
    let dir = tmp("tune-holdout");
    // The drawn initial state x1(0) in [2, 3.15]: beyond 3.05 the tracking error starts
    // outside the funnel (mu(0) = 1.05), so some fresh cases are refused.
    let f = tune_file(
        &dir,
        "paper-example-1.toml",
        r#"seed = 5
max_runs = 8
[vary]
"controller.k[1]" = { min = 5.0, max = 7.0 }
[[case]]
"simulation.t_end" = 0.3
[random]
cases = 1
"plant.initial_state[1]" = { uniform = [2.0, 3.15] }
[require]
completed = true
[minimize]
metric = "max_abs_u"
"#,
    );
    let o = tune_cli(&f, &dir.join("out"), &["--holdout", "40"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("does NOT hold on every fresh case"),
        "{stdout}"
    );
    let doc: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out/tune.json")).unwrap()).unwrap();
    let v = &doc["verification"];
    assert_eq!(v["all_held"], false);
    assert!(v["holdout_held"].as_u64().unwrap() < 40);
    assert_eq!(v["cases_held"], 2);
    // The console names the first fresh case that failed, and why.
    let cases = v["holdout_cases"].as_array().unwrap();
    let k = cases.iter().position(|c| c["feasible"] == false).unwrap();
    let why = match cases[k]["refused"].as_str() {
        Some(w) => format!("holdout case {} was refused: {w}", k + 1),
        None => format!(
            "holdout case {} missed {}",
            k + 1,
            cases[k]["unmet"][0].as_str().unwrap()
        ),
    };
    assert!(stdout.contains(&why), "{why}\n{stdout}");
}

#[test]
fn bad_tune_files_are_located_errors_and_write_nothing() {
    let dir = tmp("tune-bad");
    for (body, words) in [
        (BOARD_TUNE.replace("controller.k[1]", "controller.kk[1]"), "vary.controller.kk[1]"),
        (BOARD_TUNE.replace("min = 0.5, max = 4.0", "min = 4.0, max = 4.0"), "below max"),
        (BOARD_TUNE.replace("min = 1.0, max = 3.0, scale = \"log\"", "min = -1.0, max = 3.0, scale = \"log\""), "min > 0"),
        (BOARD_TUNE.replace("saturated_fraction", "saturation"), "unknown metric"),
        (
            BOARD_TUNE.replace(
                "\"performance.mu_t0\" = { min = 1.0, max = 3.0, scale = \"log\" }\n\"controller.k[1]\" = { min = 0.5, max = 4.0, scale = \"log\" }\n",
                "",
            ),
            "empty [vary]",
        ),
    ] {
        let f = tune_file(&dir, "board-1khz.toml", &body);
        let out = dir.join("out");
        let o = tune_cli(&f, &out, &[]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{body}\n{stderr}");
        assert!(stderr.contains(words) && stderr.contains("tune.toml:"), "{stderr}");
        assert!(!out.exists(), "{stderr}");
    }
}

#[test]
fn run_calls_a_saturated_relay_a_relay() {
    let dir = tmp("relay");
    // Its first 2 s, which it completes (the whole example stops at about 2.5 s, where the
    // noisy measurement puts alpha1 outside k_c2; when exactly depends on the last bits of a
    // command of up to 1e10 clipped to 20).
    let text = std::fs::read_to_string(root().join("examples/board-1khz.toml"))
        .unwrap()
        .replace("t_end = 20.0", "t_end = 2.0");
    let file = dir.join("relay.toml");
    std::fs::write(&file, text).unwrap();
    let o = run_cli(&file, dir.join("out"));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{stdout}");
    assert!(stdout.contains("WARNING: actuation is a relay"), "{stdout}");
    let s = summary(&dir.join("out"));
    assert_eq!(s["actuation"], "relay");
    assert!(s["saturated_fraction"].as_f64().unwrap() > 0.5);
    assert!(s["max_abs_u_cmd"].as_f64().unwrap() > 1e3);
    assert_eq!(s["max_abs_u"], 20.0);
    // The input panel is scaled to the applied input and its limits (+-20), not to a command
    // of thousands: the command is clipped at the axis and reported off scale.
    let svg =
        std::fs::read_to_string(dir.join("out/figures/virtual_control_and_input.svg")).unwrap();
    let texts = svg_texts(&svg);
    let widest = texts
        .iter()
        .filter(|t| t.0 < LEGEND_X && is_number(&t.3))
        .map(|t| tick_number(&t.3).unwrap().abs())
        .fold(0.0, f64::max);
    assert!(widest <= 4.0 * 20.0 * 1.2, "a tick at {widest}");
    let notes: String = texts
        .iter()
        .map(|t| t.3.as_str())
        .collect::<Vec<_>>()
        .join(" ");
    assert!(
        notes.contains("off scale") && notes.contains("u_{cmd}"),
        "{notes}"
    );
}

#[test]
fn an_output_folder_that_is_an_input_is_refused() {
    let dir = tmp("out-input");
    let f = variant_edits(&dir, "short.toml", &[("t_end = 20.0", "t_end = 0.5")]);
    let a = dir.join("a");
    assert_eq!(run_cli(&f, &a).status.code(), Some(0));
    let before = std::fs::read(a.join("summary.json")).unwrap();
    let o = bin()
        .arg("compare")
        .arg(&a)
        .arg("--out")
        .arg(&a)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("is the input"));
    let m = bin()
        .args(["sweep", "merge"])
        .arg(&a)
        .arg("--out")
        .arg(&a)
        .output()
        .unwrap();
    assert_eq!(m.status.code(), Some(2));
    assert_eq!(std::fs::read(a.join("summary.json")).unwrap(), before);
    // A scenario that is a FIFO or a device is refused before a byte is read.
    let d = bin().arg("check").arg("/dev/zero").output().unwrap();
    assert_eq!(d.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&d.stderr).contains("not a regular file"));
}

#[cfg(unix)]
#[test]
fn output_files_follow_the_umask() {
    use std::os::unix::fs::PermissionsExt as _;
    let dir = tmp("umask");
    let f = variant_edits(&dir, "short.toml", &[("t_end = 20.0", "t_end = 0.2")]);
    let out = dir.join("out");
    let o = Command::new("sh")
        .arg("-c")
        .arg("umask 027; exec \"$0\" run \"$1\" --out \"$2\"")
        .arg(env!("CARGO_BIN_EXE_ftafc"))
        .arg(&f)
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    for name in [
        "summary.json",
        "trajectory.csv",
        "figures/tracking_error.svg",
    ] {
        let mode = std::fs::metadata(out.join(name))
            .unwrap()
            .permissions()
            .mode()
            & 0o777;
        assert_eq!(mode, 0o640, "{name}: {mode:o}");
    }
}

/// `ftafc export FILE --out DIR ARGS...`.
fn export_cli(file: &Path, out: &Path, args: &[&str]) -> std::process::Output {
    bin()
        .arg("export")
        .arg(file)
        .arg("--out")
        .arg(out)
        .args(args)
        .output()
        .unwrap()
}

fn json_file(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The files of a folder, sorted (the lock file left out).
fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|r| {
            r.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n != ".ftafc.lock")
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

fn has(tool: &str) -> bool {
    Command::new(tool)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn export_c_writes_strict_c99_and_measures_it_on_its_own_trajectory() {
    let dir = tmp("export-c");
    let file = root().join("examples/sampled-1khz.toml");
    let out = dir.join("c");
    let o = export_cli(&file, &out, &[]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(
        listing(&out),
        ["README.md", "export.json", "ftafc.c", "ftafc.h"],
        "nothing else is left in DIR"
    );
    // It compiles, as the export said, with warnings as errors.
    let c = Command::new("cc")
        .current_dir(&out)
        .args(ftafc::export::STRICT_FLAGS)
        .args(["-c", "ftafc.c", "-o"])
        .arg(dir.join("x.o"))
        .output()
        .unwrap();
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    // Only <math.h> and <stdint.h>, no allocation.
    let src = std::fs::read_to_string(out.join("ftafc.c")).unwrap()
        + &std::fs::read_to_string(out.join("ftafc.h")).unwrap();
    let includes: Vec<&str> = src.lines().filter(|l| l.starts_with("#include")).collect();
    assert_eq!(
        includes,
        [
            "#include <math.h>",
            "#include <stdint.h>",
            "#include \"ftafc.h\"",
            "#include <stdint.h>"
        ]
    );
    assert!(!src.contains("malloc") && !src.contains("static FT_REAL ft_state"));
    let j = json_file(&out.join("export.json"));
    let m = &j["measured"];
    assert_eq!(m["library_max_rel_u"], 0.0, "{m}");
    assert_eq!(m["library_status_mismatches"], 0);
    assert!(m["code_bytes"]["text"].as_u64().unwrap() > 1000, "{m}");
    assert!(m["stack_bytes_step"].as_u64().unwrap() > 0, "{m}");
    assert!(m["ns_per_step_median"].as_f64().unwrap() > 0.0, "{m}");
    if has("valgrind") {
        let i = m["instructions_per_step"].as_f64().unwrap();
        assert!((500.0..1e6).contains(&i), "{m}");
    }
    assert!(stdout.contains("instructions") && stdout.contains("stack of step"));
    let readme = std::fs::read_to_string(out.join("README.md")).unwrap();
    assert!(readme.contains("ftafc_step(&board, t, x, &u)"), "{readme}");
    // The same input gives the same code.
    let again = dir.join("c2");
    assert_eq!(export_cli(&file, &again, &[]).status.code(), Some(0));
    for f in ["ftafc.c", "ftafc.h", "README.md"] {
        assert_eq!(
            std::fs::read(out.join(f)).unwrap(),
            std::fs::read(again.join(f)).unwrap(),
            "{f}"
        );
    }
    // float: the verdict line, the same shape of code.
    let f32 = dir.join("f32");
    let o = export_cli(
        &file,
        &f32,
        &[
            "--precision",
            "f32",
            "--reference",
            "input",
            "--prefix",
            "arm",
        ],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{stdout}");
    let line = stdout
        .lines()
        .find(|l| l.contains("f32: u off by"))
        .unwrap();
    let j = json_file(&f32.join("export.json"));
    let v = &j["measured"]["f32"];
    assert!(
        line.trim_start().starts_with(v["status"].as_str().unwrap()),
        "{line} {v}"
    );
    let rel = v["max_abs_u_error"].as_f64().unwrap() / v["u_range"].as_f64().unwrap();
    assert!(
        rel > 0.0 && rel < 1e-2,
        "a mild design is usable in float: {v}"
    );
    let h = std::fs::read_to_string(f32.join("arm.h")).unwrap();
    assert!(h.contains("typedef float arm_real;"));
    assert!(h.contains("int arm_step(arm_state *s, arm_real t, const arm_real x[ARM_N],\n    const arm_real yd[ARM_N + 1], arm_real *u);"), "{h}");
}

#[test]
fn export_fmu_is_a_unit_with_its_binary_and_sources() {
    let dir = tmp("export-fmu");
    let base = std::fs::read_to_string(root().join("examples/sampled-1khz.toml")).unwrap();
    let file = dir.join("s.toml");
    std::fs::write(
        &file,
        base.replace("noise_std = [1e-3, 1e-3]", "noise_std = [0.0, 0.0]"),
    )
    .unwrap();
    for (args, name) in [
        (vec![], "ftafc.fmu"),
        (vec!["--closed-loop"], "ftafc_loop.fmu"),
    ] {
        let out = dir.join(name);
        let mut a = vec!["--target", "fmu"];
        a.extend(args);
        let o = export_cli(&file, &out, &a);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let fmu = out.join(name);
        let z = Command::new("python3")
            .args(["-c", "import sys, zipfile; print('\\n'.join(sorted(zipfile.ZipFile(sys.argv[1]).namelist())))"])
            .arg(&fmu)
            .output()
            .unwrap();
        let names = String::from_utf8_lossy(&z.stdout);
        let stem = name.trim_end_matches(".fmu");
        for want in [
            "modelDescription.xml",
            "sources/ftafc.c",
            "sources/ftafc.h",
            "sources/fmu.c",
            "sources/fmi2Functions.h",
        ] {
            assert!(names.lines().any(|l| l == want), "{want} in {names}");
        }
        assert!(
            names
                .lines()
                .any(|l| l == format!("binaries/linux64/{stem}.so")),
            "{names}"
        );
        // Deterministic: the same unit again.
        let again = dir.join(format!("{name}-again"));
        assert_eq!(export_cli(&file, &again, &a).status.code(), Some(0));
        assert_eq!(
            std::fs::read(&fmu).unwrap(),
            std::fs::read(again.join(name)).unwrap()
        );
    }
    // The closed loop cannot reproduce the simulator's noise: refused, with the key.
    let noisy = root().join("examples/sampled-1khz.toml");
    let o = export_cli(
        &noisy,
        &dir.join("noisy"),
        &["--target", "fmu", "--closed-loop"],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("implementation.noise_std[1]"));
    assert!(!dir.join("noisy").exists());
}

#[test]
fn export_refuses_bad_input_before_writing_anything() {
    let dir = tmp("export-bad");
    let good = root().join("examples/sampled-1khz.toml");
    let err = |o: &std::process::Output| String::from_utf8_lossy(&o.stderr).into_owned();
    // An unknown target.
    let o = export_cli(&good, &dir.join("t"), &["--target", "simulink"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(err(&o).contains("simulink"), "{}", err(&o));
    // No [implementation]: the key.
    let o = export_cli(
        &root().join("examples/paper-example-1.toml"),
        &dir.join("i"),
        &[],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        err(&o).contains("implementation.sample_time"),
        "{}",
        err(&o)
    );
    // A design `check` fails: refused unless --force.
    let wrong = variant_edits(
        &dir,
        "wrong.toml",
        &[
            ("direction = \"positive\"", "direction = \"negative\""),
            ("t_end = 20.0", "t_end = 0.05"),
            (
                "[simulation]",
                "[implementation]\nsample_time = 1e-3\n\n[simulation]",
            ),
        ],
    );
    let o = export_cli(&wrong, &dir.join("w"), &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        err(&o).contains("fail  assumption_gn") && err(&o).contains("--force"),
        "{}",
        err(&o)
    );
    let o = export_cli(&wrong, &dir.join("w"), &["--force"]);
    assert_eq!(o.status.code(), Some(0), "{}", err(&o));
    // An output folder that is a file, or a symbolic link: nothing written.
    let file_out = dir.join("afile");
    std::fs::write(&file_out, "keep").unwrap();
    let o = export_cli(&good, &file_out, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(err(&o).contains("is a file"), "{}", err(&o));
    assert_eq!(std::fs::read_to_string(&file_out).unwrap(), "keep");
    #[cfg(unix)]
    {
        let target = dir.join("target");
        std::fs::create_dir_all(&target).unwrap();
        let link = dir.join("link");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let o = export_cli(&good, &link, &[]);
        assert_eq!(o.status.code(), Some(2));
        assert!(err(&o).contains("symbolic link"), "{}", err(&o));
        assert!(listing(&target).is_empty());
    }
    // A prefix that is no C identifier; --closed-loop without fmu.
    for args in [vec!["--prefix", "2x"], vec!["--closed-loop"]] {
        let out = dir.join("p");
        let o = export_cli(&good, &out, &args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert!(!out.exists(), "{args:?}");
    }
}

/// docs/export.md's example: `examples/c/board_loop.c` around the export of the tuned design
/// compiles and holds the funnel for 20 s.
#[test]
fn the_documented_c_example_runs_the_tuned_design() {
    let dir = tmp("export-example");
    let out = dir.join("board-c");
    let o = export_cli(&root().join("examples/board-1khz-tuned.toml"), &out, &[]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let exe = dir.join("board_loop");
    let c = Command::new("cc")
        .args(ftafc::export::STRICT_FLAGS)
        .arg("-I")
        .arg(&out)
        .arg(root().join("examples/c/board_loop.c"))
        .arg(out.join("ftafc.c"))
        .args(["-lm", "-o"])
        .arg(&exe)
        .output()
        .unwrap();
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    let r = Command::new(&exe).output().unwrap();
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{stdout}");
    assert!(stdout.starts_with("completed t = 20.0 s"), "{stdout}");
    let docs = std::fs::read_to_string(root().join("docs/export.md")).unwrap();
    assert!(
        docs.contains(stdout.trim()),
        "docs/export.md shows this output: {stdout}"
    );
}

/// `sweep merge` joins the shards of one sweep only, all of them, and writes the merged
/// `sweep.json` (attack B2 of the hardening round).
#[test]
fn sweep_merge_refuses_shards_of_different_or_incomplete_sweeps() {
    let dir = tmp("sweep-merge");
    let small = "[grid]\n\"controller.k[1]\" = [4.0, 6.4, 8.0]\n";
    let file = sweep_files(&dir, small);
    let other_dir = dir.join("other");
    std::fs::create_dir_all(&other_dir).unwrap();
    let other = sweep_files(
        &other_dir,
        "[grid]\n\"controller.k[1]\" = [4.0, 5.0, 8.0]\n",
    );
    let shard = |f: &Path, name: &str, s: &str| {
        let out = dir.join(name);
        assert_eq!(sweep_cli(f, &out, &["--shard", s]).status.code(), Some(0));
        out
    };
    let (a, b) = (shard(&file, "a", "1/2"), shard(&file, "b", "2/2"));
    let c3 = shard(&file, "c", "2/3");
    let o2 = shard(&other, "o", "2/2");
    let merge = |dirs: &[&Path], out: &str| {
        let mut c = bin();
        c.args(["sweep", "merge"]);
        for d in dirs {
            c.arg(d);
        }
        c.arg("--out").arg(dir.join(out)).output().unwrap()
    };
    for (dirs, why, out) in [
        (vec![a.as_path()], "missing", "m1"),
        (
            vec![a.as_path(), o2.as_path()],
            "sweep_sha256 differs",
            "m2",
        ),
        (vec![a.as_path(), c3.as_path()], "not of one split", "m3"),
        (vec![a.as_path(), a.as_path()], "given twice", "m4"),
        (vec![dir.as_path(), b.as_path()], "no sweep.json", "m5"),
    ] {
        let o = merge(&dirs, out);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{why}: {err}");
        assert!(err.contains(why), "{why}: {err}");
        assert!(!dir.join(out).exists(), "{why}: nothing written");
    }
    let o = merge(&[&a, &b], "merged");
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let doc: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("merged/sweep.json")).unwrap())
            .unwrap();
    assert_eq!(doc["runs"], 3);
    assert_eq!(doc["runs_in_shard"], 3);
    assert_eq!(doc["shard"], serde_json::json!([1, 1]));
    assert_eq!(doc["counts"]["completed"], 3);
    assert_eq!(doc["merged_from"].as_array().unwrap().len(), 2);
}

/// A grid value the scenario's rules refuse is a refused row, whatever rule refuses it (attack
/// B13): `t_end = 0` and `sample_time = 0` do not end the sweep.
#[test]
fn refused_grid_values_are_rows_not_a_failed_sweep() {
    let dir = tmp("sweep-refused");
    let file = sweep_files(&dir, "[grid]\n\"simulation.t_end\" = [0.5, 0.0, -1.0]\n");
    let out = dir.join("o");
    let o = sweep_cli(&file, &out, &[]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let csv = std::fs::read_to_string(out.join("runs.csv")).unwrap();
    let status: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap())
        .collect();
    assert_eq!(status, ["completed", "refused", "refused"], "{csv}");
    // A value of the wrong type is still an error at its key, before any run.
    let bad = sweep_files(&dir, "[grid]\n\"simulation.t_end\" = [\"long\"]\n");
    let o = sweep_cli(&bad, &dir.join("bad"), &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(!dir.join("bad/runs.csv").exists());
}

#[test]
fn help_of_help_and_of_each_command() {
    for args in [
        vec!["help", "--help"],
        vec!["help"],
        vec!["help", "export"],
        vec!["help", "sweep"],
    ] {
        let o = bin().args(&args).output().unwrap();
        assert_eq!(
            o.status.code(),
            Some(0),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(
            String::from_utf8_lossy(&o.stdout).contains("Usage"),
            "{args:?}"
        );
    }
    let o = bin().args(["help", "nonsense"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no command 'nonsense'"));
}

/// Messages of the hardening round (B15): a gain that cannot be evaluated anywhere says so
/// instead of `[inf, -inf] over 0 points`; a sweep map of a dotted metric keeps its whole name.
#[test]
fn messages_say_what_happened() {
    let dir = tmp("messages");
    let nowhere = variant_edits(&dir, "nan.toml", &[("(1 + x1^2)*u", "sqrt(-1 - x1^2)*u")]);
    let c = bin().arg("check").arg(&nowhere).output().unwrap();
    let out = String::from_utf8_lossy(&c.stdout);
    let line = out.lines().find(|l| l.contains("assumption_gn")).unwrap();
    assert!(
        line.contains("could not be evaluated at any of the points"),
        "{line}"
    );
    assert!(!line.contains("inf, -inf"), "{line}");
    let file = sweep_files(
        &dir,
        "metric = \"x\"\n[grid]\n\"performance.mu_t0\" = [0.1, 0.2]\n\"controller.k[1]\" = [4.0, 6.4]\n",
    );
    let text = std::fs::read_to_string(&file)
        .unwrap()
        .replace("metric = \"x\"\n", "");
    std::fs::write(&file, text).unwrap();
    let o = sweep_cli(&file, &dir.join("o"), &["--metric", "controller.k[1]"]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(dir.join("o/figures/map_controller_k_1_.svg").exists());
}

/// A sampled run of more than 1e8 samples says so before it starts (attack B18); this one
/// stops at its first sample, so the test is quick.
#[test]
fn a_long_sampled_run_says_so_up_front() {
    let dir = tmp("long-run");
    let text = std::fs::read_to_string(root().join("examples/sampled-1khz.toml"))
        .unwrap()
        .replacen(
            "noise_std = [1e-3, 1e-3]",
            "quantization = [100.0, 100.0]",
            1,
        )
        .replacen("sample_time = 1e-3", "sample_time = 1e-7", 1);
    let file = dir.join("long.toml");
    std::fs::write(&file, text).unwrap();
    let o = run_cli(&file, dir.join("o"));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(
        err.contains("2.00e8 samples") && err.contains("a long run"),
        "{err}"
    );
    // The stop at t = 0 still wrote its initial row.
    let csv = std::fs::read_to_string(dir.join("o/trajectory.csv")).unwrap();
    assert_eq!(csv.lines().count(), 2, "{csv}");
}

/// Seconds of CPU time process `pid` has used (user + system), from `/proc/PID/stat`; `None`
/// once it has exited.
fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The fields after the command name (which may hold spaces) in parentheses.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split(' ').collect();
    if f[0] == "Z" {
        return None;
    }
    let ticks: f64 = f[11].parse::<f64>().ok()? + f[12].parse::<f64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / hz)
}

/// SIGTERM during a long simulation: the run stops where it is, writes the trajectory computed
/// so far, the summary with the stop and the figures, and exits 3. Event-based: the signal is
/// sent once the process has used 0.5 s of CPU, beyond its checks (0.1 s) and well inside a
/// 5000 s simulation (several seconds), so the phase does not depend on the machine's speed.
#[test]
fn sigterm_during_a_simulation_keeps_what_was_computed() {
    let dir = tmp("sigterm");
    let file = variant(&dir, "long.toml", "t_end = 20.0", "t_end = 5000.0");
    let out = dir.join("o");
    let child = bin()
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    loop {
        match cpu_seconds(child.id()) {
            Some(s) if s >= 0.5 => break,
            Some(_) => std::thread::yield_now(),
            None => panic!("the run ended before it could be interrupted"),
        }
    }
    // SAFETY: kill has no memory preconditions; the pid is our child, not yet reaped.
    assert_eq!(
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) },
        0
    );
    let o = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(3), "{stdout}");
    assert!(
        stdout.contains("STOPPED") && stdout.contains("interrupted"),
        "{stdout}"
    );
    let s = summary(&out);
    assert_eq!(s["stop_reason"]["kind"], "interrupted");
    let t_stop = s["t_stop"].as_f64().unwrap();
    assert!(t_stop > 0.0 && t_stop < 5000.0, "{t_stop}");
    // The trajectory ends at the stop, one row per line after the header.
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let last = csv.lines().last().unwrap();
    let t_last: f64 = last.split(',').next().unwrap().parse().unwrap();
    assert_eq!(t_last, t_stop);
    assert_eq!(
        csv.lines().count() - 1,
        s["samples"].as_u64().unwrap() as usize
    );
    assert!(out.join("figures/tracking_error.svg").exists());
}

/// `feasibility --mode simulate`: the gains it finds are verified by closed-loop runs with the
/// stated margins, and the applied copy runs inside them.
#[test]
fn feasibility_by_simulation_finds_gains_that_run() {
    let dir = tmp("feas-sim");
    let applied = dir.join("applied.toml");
    let o = bin()
        .arg("feasibility")
        .arg(root().join("examples/paper-example-1.toml"))
        .args(["--mode", "simulate", "--out"])
        .arg(dir.join("f"))
        .arg("--apply")
        .arg(&applied)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("f/feasibility.json")).unwrap())
            .unwrap();
    assert_eq!(v["mode"], "simulate");
    assert_eq!(v["feasible"], true);
    assert_eq!(v["all_completed"], true);
    let runs_per = v["settings"]["runs"].as_u64().unwrap();
    assert!(v["runs"].as_u64().unwrap() >= runs_per);
    let k1 = v["gains"][0].as_f64().unwrap();
    assert!(k1 > 0.01 && k1 < 100.0 && k1 != 6.4, "{k1}");
    let margin = v["settings"]["margin"].as_f64().unwrap();
    let state: Vec<f64> = v["state_margins"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_f64().unwrap())
        .collect();
    // Margins of k_c: at least the stated fraction of each bound (k_c = 3.2, 8).
    for (m, kc) in state.iter().zip([3.2, 8.0]) {
        assert!(*m >= margin * kc, "margin {m} of k_c = {kc}");
    }
    // The applied file runs with the nominal initial state, at least as far inside.
    let r = run_cli(&applied, dir.join("run"));
    assert_eq!(
        r.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    let s = summary(&dir.join("run"));
    for (i, m) in state.iter().enumerate() {
        let got = s["constraint_margin"][i].as_f64().unwrap();
        assert!(got >= m - 1e-9, "x{}: {got} < {m}", i + 1);
    }
    assert!(
        std::fs::read_to_string(&applied)
            .unwrap()
            .contains(&format!("{k1}"))
    );
}

/// `compare A B` puts A's numbers in A's column and B's in B's, and swapping the runs swaps
/// the columns (a run compared with itself cannot tell).
#[test]
fn compare_puts_each_runs_numbers_in_its_column() {
    let dir = tmp("compare-two");
    let mut runs = Vec::new();
    for ex in ["paper-example-1", "paper-example-2"] {
        let text = std::fs::read_to_string(root().join(format!("examples/{ex}.toml")))
            .unwrap()
            .replacen("t_end = 20.0", "t_end = 4.0", 1);
        let f = dir.join(format!("{ex}.toml"));
        std::fs::write(&f, text).unwrap();
        let out = dir.join(ex);
        assert!(run_cli(&f, &out).status.success());
        runs.push(out);
    }
    let table = |a: &Path, b: &Path, out: &str| -> Vec<Vec<String>> {
        let o = bin()
            .arg("compare")
            .arg(a)
            .arg(b)
            .arg("--out")
            .arg(dir.join(out))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read_to_string(dir.join(out).join("compare.csv"))
            .unwrap()
            .lines()
            .map(|l| l.split(',').map(String::from).collect())
            .collect()
    };
    let ab = table(&runs[0], &runs[1], "ab");
    let ba = table(&runs[1], &runs[0], "ba");
    assert_eq!(ab[0], ["metric", "paper-example-1", "paper-example-2"]);
    assert_eq!(ba[0], ["metric", "paper-example-2", "paper-example-1"]);
    let (s1, s2) = (summary(&runs[0]), summary(&runs[1]));
    let row = |t: &[Vec<String>], name: &str| t.iter().find(|r| r[0] == name).unwrap().clone();
    for (key, json) in [
        ("max_abs_u", "max_abs_u"),
        ("mu_t0", "mu_t0"),
        ("max_abs_z1_after_T0", "max_abs_z1_after_T0"),
    ] {
        let r = row(&ab, key);
        assert_eq!(
            r[1].parse::<f64>().unwrap(),
            s1[json].as_f64().unwrap(),
            "{key}"
        );
        assert_eq!(
            r[2].parse::<f64>().unwrap(),
            s2[json].as_f64().unwrap(),
            "{key}"
        );
        assert_ne!(r[1], r[2], "{key}: the runs differ");
        let swapped = row(&ba, key);
        assert_eq!((&swapped[1], &swapped[2]), (&r[2], &r[1]), "{key}");
    }
    let m = row(&ab, "constraint_margin_x1");
    assert_eq!(
        m[1].parse::<f64>().unwrap(),
        s1["constraint_margin"][0].as_f64().unwrap()
    );
}

/// A run folder whose summary.json names its scenario at 70 000 characters (the scenario file
/// refuses such a name; the folder was edited): `compare` printed its table with the label as
/// a column width and panicked ("Formatting argument out of range"). It now shows the label
/// cut on the console, keeps it whole in compare.csv, and `plot` says the name cut.
#[test]
fn compare_and_plot_show_a_huge_run_name_cut() {
    let dir = tmp("compare-huge-name");
    let f = dir.join("ex1.toml");
    let text = std::fs::read_to_string(root().join("examples/paper-example-1.toml"))
        .unwrap()
        .replacen("t_end = 20.0", "t_end = 1.0", 1);
    std::fs::write(&f, text).unwrap();
    let run = dir.join("run");
    assert!(run_cli(&f, &run).status.success());
    let name = "n".repeat(70_000);
    let sj = run.join("summary.json");
    let s = std::fs::read_to_string(&sj).unwrap();
    std::fs::write(
        &sj,
        s.replacen(
            "\"scenario\": \"paper-example-1\"",
            &format!("\"scenario\": \"{name}\""),
            1,
        ),
    )
    .unwrap();
    let o = bin()
        .arg("compare")
        .arg(&run)
        .arg(&run)
        .arg("--out")
        .arg(dir.join("cmp"))
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.len() < 20_000, "{} bytes", out.len());
    assert!(
        out.contains("... (699") && out.contains(" more characters)"),
        "{}",
        &out[..400]
    );
    let csv = std::fs::read_to_string(dir.join("cmp/compare.csv")).unwrap();
    assert!(csv.lines().next().unwrap().contains(&name));
    let o = bin().arg("plot").arg(&run).output().unwrap();
    assert!(o.status.success());
    assert!(o.stdout.len() < 1000, "{} bytes", o.stdout.len());
}

/// Folders planted as symlinks inside `--out` (`figures -> elsewhere`, `runs -> elsewhere`,
/// `runs/0 -> elsewhere`) are refused before anything is computed; the folder they point to is
/// untouched.
#[cfg(unix)]
#[test]
fn planted_folder_symlinks_are_refused_before_running() {
    let dir = tmp("symlink-dirs");
    let elsewhere = dir.join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let file = variant(&dir, "short.toml", "t_end = 20.0", "t_end = 0.2");
    let sweep = sweep_files(&dir, "[grid]\n\"controller.k[1]\" = [6.0, 6.4]\n");
    let cases: [(&str, &str, bool); 3] = [
        ("run-figures", "figures", false),
        ("sweep-runs", "runs", true),
        ("plot-figures", "figures", false),
    ];
    for (case, planted, is_sweep) in cases {
        let out = dir.join(case);
        std::fs::create_dir_all(&out).unwrap();
        if case == "plot-figures" {
            // A finished run whose figures folder is then replaced by a link.
            assert!(run_cli(&file, &out).status.success());
            std::fs::remove_dir_all(out.join("figures")).unwrap();
        }
        std::os::unix::fs::symlink(&elsewhere, out.join(planted)).unwrap();
        let o = if is_sweep {
            sweep_cli(&sweep, &out, &[])
        } else if case == "plot-figures" {
            bin().arg("plot").arg(&out).output().unwrap()
        } else {
            run_cli(&file, &out)
        };
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{case}: {err}");
        assert!(
            err.contains("is a symlink: refusing to write through it"),
            "{case}: {err}"
        );
        assert_eq!(
            std::fs::read_dir(&elsewhere).unwrap().count(),
            0,
            "{case} wrote through the link"
        );
        if case != "plot-figures" {
            assert!(!out.join("summary.json").exists() && !out.join("runs.csv").exists());
        }
    }
    // One level down: runs/0 planted inside a real runs/ folder.
    let out = dir.join("sweep-run0");
    std::fs::create_dir_all(out.join("runs")).unwrap();
    std::os::unix::fs::symlink(&elsewhere, out.join("runs/0")).unwrap();
    let o = sweep_cli(&sweep, &out, &["--keep-trajectories"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_ne!(o.status.code(), Some(0), "{err}");
    assert!(
        err.contains("is a symlink: refusing to write through it"),
        "{err}"
    );
    assert_eq!(std::fs::read_dir(&elsewhere).unwrap().count(), 0);
}

/// A design whose initial point fails a rule (`|alpha1(0)| = 5.13 >= k_c2 = 5.1`): `check` says
/// what dominates it, and `eval` and `feasibility`, the tools for exactly such a design, still
/// work on it (with a note) instead of refusing the file.
#[test]
fn a_failed_initial_point_can_still_be_diagnosed() {
    let dir = tmp("diagnose");
    let file = variant(&dir, "narrow.toml", "k = [3.2, 8.0]", "k = [3.2, 5.1]");
    let c = bin().arg("check").arg(&file).output().unwrap();
    let text = String::from_utf8_lossy(&c.stdout);
    assert_eq!(c.status.code(), Some(2), "{text}");
    assert!(
        text.contains("|alpha1(0)| = 5.12")
            && text.contains("starting on the reference (x1(0) = y_d(0) = 2)")
            && text.contains("inside k_c2 = 5.1"),
        "{text}"
    );
    // eval at a point of the user's choice: the value, and a note about the start.
    let e = bin()
        .arg("eval")
        .arg(&file)
        .args(["--t", "0", "--x", "2.1,0.1"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&e.stderr);
    assert_eq!(e.status.code(), Some(0), "{err}");
    assert!(
        err.contains("note:") && err.contains("virtual_controls"),
        "{err}"
    );
    let v: Value = serde_json::from_slice(&e.stdout).unwrap();
    assert!(v["alpha"][0].as_f64().unwrap().abs() < 5.1, "{v}");
    // At the failing start itself eval names the fault.
    let e = bin()
        .arg("eval")
        .arg(&file)
        .args(["--t", "0", "--x", "2.5,0.1"])
        .output()
        .unwrap();
    assert_ne!(e.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&e.stderr).contains("alpha1"));
    // feasibility: the set mode works on Omega, not on the start.
    let f = bin()
        .arg("feasibility")
        .arg(&file)
        .arg("--out")
        .arg(dir.join("f"))
        .output()
        .unwrap();
    assert_eq!(
        f.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&f.stderr)
    );
    assert!(dir.join("f/feasibility.json").exists());
    // run still refuses it.
    assert_eq!(run_cli(&file, dir.join("r")).status.code(), Some(2));
}

/// `plot` of a run whose `t` column has a NaN, goes back or repeats: a clear error naming the
/// file and line, nothing drawn (such times would draw lines back across the figure).
#[test]
fn plot_refuses_times_that_are_not_increasing() {
    let dir = tmp("bad-times");
    let file = variant(&dir, "short.toml", "t_end = 20.0", "t_end = 0.1");
    let out = dir.join("run");
    assert!(run_cli(&file, &out).status.success());
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    for (case, line) in [("nan", "NaN"), ("back", "0.001"), ("repeat", "0.01")] {
        let mut rows: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
        // Row 5 (data row 4, t = 0.015): its time replaced.
        let rest = rows[4].split_once(',').unwrap().1.to_string();
        rows[4] = format!("{line},{rest}");
        let bad = dir.join(case);
        std::fs::create_dir_all(&bad).unwrap();
        for f in ["summary.json", "conditioning.csv"] {
            std::fs::copy(out.join(f), bad.join(f)).unwrap();
        }
        std::fs::write(bad.join("trajectory.csv"), rows.join("\n") + "\n").unwrap();
        let o = bin().arg("plot").arg(&bad).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{case}: {err}");
        assert!(
            err.contains("trajectory.csv:5") && err.contains("finite and increasing"),
            "{case}: {err}"
        );
        assert!(!bad.join("figures").exists(), "{case}: drew");
    }
}

/// Every path under `dir` (files and folders, relative, sorted), the lock file included.
#[cfg(unix)]
fn tree(dir: &Path) -> (Vec<PathBuf>, Vec<PathBuf>) {
    fn walk(root: &Path, d: &Path, files: &mut Vec<PathBuf>, dirs: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(root).unwrap().to_path_buf();
            if std::fs::symlink_metadata(&p).unwrap().is_dir() {
                dirs.push(rel);
                walk(root, &p, files, dirs);
            } else {
                files.push(rel);
            }
        }
    }
    let (mut files, mut dirs) = (Vec::new(), Vec::new());
    if dir.exists() {
        walk(dir, dir, &mut files, &mut dirs);
    }
    files.sort();
    dirs.sort();
    (files, dirs)
}

/// One writing command of the suite below: what it needs in its output folder beforehand
/// (`prepare`), and the command itself.
#[cfg(unix)]
struct Writer {
    name: &'static str,
    prepare: Box<dyn Fn(&Path)>,
    command: Box<dyn Fn(&Path) -> Command>,
}

/// Every file and every folder that any command writes, planted as a symlink before the
/// command runs (a file link to a victim file, a folder link to an empty folder elsewhere):
/// the command either writes its outputs as files of its own (the link replaced) or refuses
/// with exit 2, and never writes through the link. The paths are those the same command wrote
/// into a clean folder, so a new output is covered as soon as it exists.
#[cfg(unix)]
#[test]
fn no_command_writes_through_a_planted_symlink() {
    let dir = tmp("planted-everywhere");
    let file = variant(&dir, "short.toml", "t_end = 20.0", "t_end = 0.3");
    let other = variant(&dir, "other.toml", "t_end = 20.0", "t_end = 0.2");
    let board = std::fs::read_to_string(root().join("examples/board-1khz.toml"))
        .unwrap()
        .replacen("t_end = 20.0", "t_end = 0.5", 1);
    let board_file = dir.join("board.toml");
    std::fs::write(&board_file, &board).unwrap();
    let sweep = sweep_files(&dir, "[grid]\n\"controller.k[1]\" = [6.0, 6.4]\n");
    let tune = dir.join("tune.toml");
    std::fs::write(
        &tune,
        format!(
            "base = \"board.toml\"\n{}",
            BOARD_TUNE.replace("max_runs = 12", "max_runs = 6")
        ),
    )
    .unwrap();
    let (a, b) = (dir.join("run-a"), dir.join("run-b"));
    assert!(run_cli(&file, &a).status.success());
    assert!(run_cli(&other, &b).status.success());
    let (s1, s2) = (dir.join("shard-1"), dir.join("shard-2"));
    for (s, k) in [(&s1, "1/2"), (&s2, "2/2")] {
        let o = sweep_cli(&sweep, s, &["--shard", k]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let cmd = |args: Vec<std::ffi::OsString>| {
        move |o: &Path| {
            let mut c = bin();
            for a in &args {
                if a == "OUT" {
                    c.arg(o);
                } else if a == "OUT/applied.toml" {
                    c.arg(o.join("applied.toml"));
                } else {
                    c.arg(a);
                }
            }
            c
        }
    };
    let os = |v: &[&dyn AsRef<std::ffi::OsStr>]| -> Vec<std::ffi::OsString> {
        v.iter().map(|s| s.as_ref().to_os_string()).collect()
    };
    let nothing = || Box::new(|_: &Path| {}) as Box<dyn Fn(&Path)>;
    let run_first = {
        let file = file.clone();
        Box::new(move |o: &Path| assert!(run_cli(&file, o).status.success())) as Box<dyn Fn(&Path)>
    };
    let mut writers = vec![
        Writer {
            name: "run",
            prepare: nothing(),
            command: Box::new(cmd(os(&[&"run", &file, &"--report", &"--out", &"OUT"]))),
        },
        Writer {
            name: "plot",
            prepare: nothing(),
            command: Box::new(cmd(os(&[&"plot", &a, &"--out", &"OUT"]))),
        },
        Writer {
            name: "compare",
            prepare: nothing(),
            command: Box::new(cmd(os(&[&"compare", &a, &b, &"--out", &"OUT"]))),
        },
        Writer {
            name: "report",
            prepare: run_first,
            command: Box::new(cmd(os(&[&"report", &"OUT"]))),
        },
        Writer {
            name: "reproduce",
            prepare: nothing(),
            command: Box::new(cmd(os(&[&"reproduce", &"--out", &"OUT"]))),
        },
        Writer {
            name: "feasibility",
            prepare: nothing(),
            command: Box::new(cmd(os(&[
                &"feasibility",
                &file,
                &"--out",
                &"OUT",
                &"--apply",
                &"OUT/applied.toml",
            ]))),
        },
        Writer {
            name: "sweep",
            prepare: nothing(),
            command: Box::new(cmd(os(&[
                &"sweep",
                &sweep,
                &"--keep-trajectories",
                &"--out",
                &"OUT",
            ]))),
        },
        Writer {
            name: "sweep-merge",
            prepare: nothing(),
            command: Box::new(cmd(os(&[&"sweep", &"merge", &s1, &s2, &"--out", &"OUT"]))),
        },
        Writer {
            name: "implementable",
            prepare: nothing(),
            command: Box::new(cmd(os(&[
                &"implementable",
                &board_file,
                &"--min",
                &"5e-4",
                &"--max",
                &"2e-3",
                &"--out",
                &"OUT",
            ]))),
        },
        Writer {
            name: "tune",
            prepare: nothing(),
            command: Box::new(cmd(os(&[
                &"tune",
                &tune,
                &"--holdout",
                &"1",
                &"--out",
                &"OUT",
            ]))),
        },
    ];
    for target in ["c", "fmu"] {
        writers.push(Writer {
            name: if target == "c" {
                "export-c"
            } else {
                "export-fmu"
            },
            prepare: nothing(),
            command: Box::new(cmd(os(&[
                &"export",
                &board_file,
                &"--target",
                &target,
                &"--out",
                &"OUT",
            ]))),
        });
    }
    let code = |mut c: Command| {
        let o = c.output().unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let mut planted = 0;
    for w in &writers {
        let case = dir.join(w.name);
        // What the command writes into a clean folder.
        let clean = case.join("clean");
        std::fs::create_dir_all(&clean).unwrap();
        (w.prepare)(&clean);
        let before = tree(&clean);
        let (expected, err) = code((w.command)(&clean));
        assert!(
            matches!(expected, Some(0 | 3)),
            "{}: {expected:?} {err}",
            w.name
        );
        let after = tree(&clean);
        let files: Vec<&PathBuf> = after.0.iter().filter(|f| !before.0.contains(f)).collect();
        let dirs: Vec<&PathBuf> = after.1.iter().filter(|d| !before.1.contains(d)).collect();
        assert!(!files.is_empty(), "{}: wrote nothing", w.name);

        // Every file it writes planted as a link to a victim.
        let victim = case.join("victim.txt");
        std::fs::write(&victim, "keep me").unwrap();
        let out = case.join("files");
        std::fs::create_dir_all(&out).unwrap();
        (w.prepare)(&out);
        for f in &files {
            let p = out.join(f);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            let _ = std::fs::remove_file(&p);
            std::os::unix::fs::symlink(&victim, &p).unwrap();
            planted += 1;
        }
        let (got, err) = code((w.command)(&out));
        assert_eq!(
            std::fs::read_to_string(&victim).unwrap(),
            "keep me",
            "{}: wrote through a planted file link ({got:?}) {err}",
            w.name
        );
        assert!(
            got == expected || got == Some(2),
            "{}: {got:?} {err}",
            w.name
        );
        if got == expected {
            for f in &files {
                let m = std::fs::symlink_metadata(out.join(f)).unwrap();
                assert!(
                    m.file_type().is_file() || f.ends_with(".ftafc.lock"),
                    "{}: {} left a link",
                    w.name,
                    f.display()
                );
            }
        } else {
            assert!(err.contains("symlink"), "{}: {err}", w.name);
        }

        // Every folder it writes planted as a link to an empty folder elsewhere, one at a time.
        for (i, d) in dirs.iter().enumerate() {
            let elsewhere = case.join(format!("elsewhere-{i}"));
            std::fs::create_dir_all(&elsewhere).unwrap();
            let out = case.join(format!("dir-{i}"));
            std::fs::create_dir_all(&out).unwrap();
            (w.prepare)(&out);
            let p = out.join(d);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            if p.exists() {
                std::fs::remove_dir_all(&p).unwrap();
            }
            std::os::unix::fs::symlink(&elsewhere, &p).unwrap();
            planted += 1;
            let (got, err) = code((w.command)(&out));
            assert_eq!(
                tree(&elsewhere).0,
                Vec::<PathBuf>::new(),
                "{}: wrote through {} -> elsewhere ({got:?}) {err}",
                w.name,
                d.display()
            );
            assert!(
                got == Some(2) && err.contains("symlink"),
                "{}: {} planted as a link: {got:?} {err}",
                w.name,
                d.display()
            );
        }
    }
    assert!(planted > 40, "{planted} links planted");
}

/// A grid value with a comma inside its quotes (a reference `2*cos(t) + min(t, 0)`) moves no
/// column: the counts of `sweep.json`, the console and `sweep merge` read the status where it
/// is.
#[test]
fn a_comma_in_a_swept_value_moves_no_column() {
    let dir = tmp("comma");
    let sweep = sweep_files(
        &dir,
        "[grid]\n\"reference.y\" = [\"2*cos(t)\", \"2*cos(t) + min(t, 0)\"]\n",
    );
    let o = sweep_cli(&sweep, &dir.join("o"), &[]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{out}");
    assert!(out.contains("): 2 completed; wrote"), "{out}");
    let doc = json_file(&dir.join("o/sweep.json"));
    assert_eq!(doc["counts"], serde_json::json!({"completed": 2}), "{doc}");
    let doc = shard_and_merge(&sweep, &dir);
    assert_eq!(doc["counts"], serde_json::json!({"completed": 2}), "{doc}");
}

/// `sweep` in two shards (`DIR/s1`, `DIR/s2`), then `sweep merge` into `DIR/m`: the merged
/// `sweep.json`.
fn shard_and_merge(sweep: &Path, dir: &Path) -> Value {
    for (s, k) in [("s1", "1/2"), ("s2", "2/2")] {
        let o = sweep_cli(sweep, &dir.join(s), &["--shard", k]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let m = bin()
        .args(["sweep", "merge"])
        .arg(dir.join("s1"))
        .arg(dir.join("s2"))
        .arg("--out")
        .arg(dir.join("m"))
        .output()
        .unwrap();
    assert!(m.status.success(), "{}", String::from_utf8_lossy(&m.stderr));
    json_file(&dir.join("m/sweep.json"))
}

/// The legend swatch drawn beside the legend text that starts with `label`: the polylines in
/// the legend column left of the text and level with it, as (segments, length of the first).
fn swatch(svg: &str, label: &str) -> Vec<(usize, i64)> {
    let lines = svg_polylines(svg);
    svg_texts(svg)
        .iter()
        .filter(|t| t.0 > LEGEND_X && t.3.starts_with(label))
        .map(|(tx, ty, _, _)| {
            let segs: Vec<&Vec<(f64, f64)>> = lines
                .iter()
                .filter(|l| {
                    l.iter()
                        .all(|&(x, y)| x >= LEGEND_X && x < *tx && y >= ty - 4.0 && y <= ty + 16.0)
                })
                .collect();
            let first = segs.first().map_or(0.0, |l| {
                let (a, b) = (l[0], l[l.len() - 1]);
                ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt()
            });
            (segs.len(), first.round() as i64)
        })
        .collect()
}

/// `T0` and the bounds (`±mu(t)`, `±k_c2`, the actuator's limits) have swatches that differ:
/// a reader tells the vertical line at `T0` from a bound by the legend alone.
#[test]
fn the_t0_swatch_is_not_a_bound_s() {
    let dir = tmp("swatch");
    let file = variant(&dir, "short.toml", "t_end = 20.0", "t_end = 4.0");
    assert!(run_cli(&file, dir.join("o")).status.success());
    let mut compared = 0;
    for fig in ["tracking_error", "states", "virtual_control_and_input"] {
        let svg = std::fs::read_to_string(dir.join(format!("o/figures/{fig}.svg"))).unwrap();
        let t0 = swatch(&svg, "T₀");
        assert!(
            !t0.is_empty() && t0.iter().all(|s| s.0 > 0),
            "{fig}: {t0:?}"
        );
        for b in swatch(&svg, "±") {
            assert!(b.0 > 0, "{fig}: a bound without a swatch");
            assert!(
                t0.iter().all(|s| *s != b),
                "{fig}: T0 {t0:?} and a bound {b:?}"
            );
            compared += 1;
        }
    }
    assert!(compared >= 3, "{compared} bounds compared");
}

/// No annotation on a plot covers another, and none runs into the legend column: the two
/// off-scale values of Example 1's adaptive parameters were written at the same place, and an
/// extreme near the right edge ran under the legend.
#[test]
fn off_scale_annotations_do_not_overlap() {
    let dir = tmp("annotations");
    let relay = std::fs::read_to_string(root().join("examples/board-1khz.toml"))
        .unwrap()
        .replace("t_end = 20.0", "t_end = 2.0");
    std::fs::write(dir.join("relay.toml"), relay).unwrap();
    let mut seen = 0;
    for (name, file) in [
        ("ex1", root().join("examples/paper-example-1.toml")),
        ("ex2", root().join("examples/paper-example-2.toml")),
        ("relay", dir.join("relay.toml")),
    ] {
        let out = dir.join(name);
        assert!(run_cli(&file, &out).status.success(), "{name}");
        for e in std::fs::read_dir(out.join("figures")).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_none_or(|x| x != "svg") {
                continue;
            }
            let svg = std::fs::read_to_string(&p).unwrap();
            // Annotations on the plot: "<value> at t = <t> s", 11.3 px text (under 0.55 em a
            // character in Libertinus Serif).
            let boxes: Vec<[f64; 4]> = svg_texts(&svg)
                .into_iter()
                .filter(|t| t.0 < LEGEND_X && t.3.contains(" at t = "))
                .map(|t| {
                    let w = t.3.chars().count() as f64 * 0.55 * 11.29;
                    [t.0, t.1, t.0 + w, t.1 + 12.0]
                })
                .collect();
            for (i, a) in boxes.iter().enumerate() {
                seen += 1;
                assert!(
                    a[2] <= LEGEND_X + 2.0,
                    "{}: {a:?} runs into the legend",
                    p.display()
                );
                for b in &boxes[..i] {
                    let overlap = a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3];
                    assert!(!overlap, "{}: {a:?} over {b:?}", p.display());
                }
            }
        }
    }
    assert!(seen >= 4, "{seen} annotations");
}

/// A kept run of a sweep (`--keep-trajectories`) has the files `ftafc run` writes for the same
/// scenario: its summary.json with the conditioning along the run and the actuation verdict,
/// not a shorter one.
#[test]
fn a_kept_sweep_run_is_the_single_run() {
    let dir = tmp("kept");
    let base = std::fs::read_to_string(root().join("examples/board-1khz.toml"))
        .unwrap()
        .replace("t_end = 20.0", "t_end = 0.5");
    std::fs::write(dir.join("base.toml"), &base).unwrap();
    let sweep = dir.join("sweep.toml");
    std::fs::write(
        &sweep,
        "base = \"base.toml\"\n[grid]\n\"implementation.noise_seed\" = [3]\n",
    )
    .unwrap();
    let o = sweep_cli(&sweep, &dir.join("s"), &["--keep-trajectories"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let one = ftafc::sweep::apply(
        &base,
        &[(
            "implementation.noise_seed".into(),
            ftafc::sweep::Value::Int(3),
        )],
    )
    .unwrap();
    std::fs::write(dir.join("base.toml"), one).unwrap();
    assert!(
        run_cli(dir.join("base.toml"), dir.join("r"))
            .status
            .success()
    );
    let strip = |mut v: Value| {
        v.as_object_mut().unwrap().remove("wall_time_s");
        v
    };
    let kept = strip(summary(&dir.join("s/runs/0")));
    let single = strip(summary(&dir.join("r")));
    assert!(kept.get("max_stiffness").is_some() && kept.get("actuation").is_some());
    assert_eq!(kept, single);
    assert_eq!(
        std::fs::read(dir.join("s/runs/0/trajectory.csv")).unwrap(),
        std::fs::read(dir.join("r/trajectory.csv")).unwrap()
    );
}

/// A sampled run that stops before its first sample (a measured state far outside the
/// constraints) commanded nothing: it has no actuation verdict, not `ok`.
#[test]
fn a_run_without_samples_has_no_actuation_verdict() {
    let dir = tmp("no-samples");
    let text = std::fs::read_to_string(root().join("examples/paper-example-1.toml"))
        .unwrap()
        .replace("t_end = 20.0", "t_end = 0.5")
        + "\n[implementation]\nsample_time = 1e-3\nnoise_std = [10.0, 10.0]\n";
    std::fs::write(dir.join("noisy.toml"), text).unwrap();
    let o = run_cli(dir.join("noisy.toml"), dir.join("o"));
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(3), "{out}");
    let s = summary(&dir.join("o"));
    assert_eq!(s["controller_samples"], 0, "{s}");
    assert!(s["actuation"].is_null(), "{s}");
    assert!(!out.contains("actuation:"), "{out}");
}

/// Example 1 at 1 kHz without actuator limits leaves the constraints inside its first sample
/// (the held u(0) = -3158 drives x2 to -8 in 0.35 ms): the console's actuation line says that
/// its verdict covers that one sample, not the design.
#[test]
fn a_stopped_runs_actuation_covers_only_its_samples() {
    let dir = tmp("first-sample");
    let text = std::fs::read_to_string(root().join("examples/paper-example-1.toml")).unwrap()
        + "\n[implementation]\nsample_time = 1e-3\n";
    std::fs::write(dir.join("ex1-1k.toml"), text).unwrap();
    let o = run_cli(dir.join("ex1-1k.toml"), dir.join("o"));
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(3), "{out}");
    assert!(out.contains("state constraint breached: |x2|"), "{out}");
    assert!(
        out.contains("actuation (over the 1 sample before the stop only): ok:"),
        "{out}"
    );
    let s = summary(&dir.join("o"));
    assert_eq!(s["controller_samples"], 1, "{s}");
}

/// A sweep of a board says how its sampled runs actuated beside how many completed (on the
/// console and in `sweep.json`), counted from `runs.csv`'s `actuation` column; `sweep merge`
/// counts the merged rows again.
#[test]
fn a_board_sweep_counts_the_actuation_verdicts() {
    let dir = tmp("act-sweep");
    let base = std::fs::read_to_string(root().join("examples/board-1khz.toml"))
        .unwrap()
        .replacen("t_end = 20.0", "t_end = 2.0", 1);
    assert!(base.contains("t_end = 2.0"));
    std::fs::write(dir.join("base.toml"), base).unwrap();
    let sweep = dir.join("sweep.toml");
    std::fs::write(
        &sweep,
        "base = \"base.toml\"\n[grid]\n\"implementation.sample_time\" = [1e-3, 1e-4]\n\"implementation.u_max\" = [20.0, 1e4]\n\"implementation.u_min\" = [-20.0, -1e4]\n",
    )
    .unwrap();
    let o = sweep_cli(&sweep, &dir.join("o"), &[]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{out}");
    let csv = std::fs::read_to_string(dir.join("o/runs.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|c| *c == "actuation").unwrap();
    let mut counted: std::collections::BTreeMap<String, u64> = Default::default();
    for l in lines {
        let v = l.split(',').nth(col).unwrap();
        assert!(!v.is_empty(), "{l}");
        *counted.entry(v.to_string()).or_default() += 1;
    }
    assert_eq!(counted.values().sum::<u64>(), 8);
    let doc = json_file(&dir.join("o/sweep.json"));
    assert_eq!(doc["actuation_counts"], serde_json::json!(counted), "{doc}");
    let said = counted
        .iter()
        .map(|(k, v)| format!("{v} {k}"))
        .collect::<Vec<_>>()
        .join(", ");
    assert!(
        out.contains(&format!("; actuation: {said}; wrote")),
        "{out}"
    );
    let merged = shard_and_merge(&sweep, &dir);
    let shard = json_file(&dir.join("s1/sweep.json"));
    assert_ne!(shard["actuation_counts"], doc["actuation_counts"]);
    assert_eq!(merged["actuation_counts"], doc["actuation_counts"]);
    // A continuous-time base has no verdict to count.
    let plain = sweep_files(&dir, "[grid]\n\"controller.k[1]\" = [6.4]\n");
    let o = sweep_cli(&plain, &dir.join("p"), &[]);
    assert!(o.status.success());
    assert!(!String::from_utf8_lossy(&o.stdout).contains("actuation"));
    assert_eq!(
        json_file(&dir.join("p/sweep.json"))["actuation_counts"],
        serde_json::json!({})
    );
}

/// A tune whose `[require]` no candidate can meet says where the closest candidate fell short:
/// the requirement, the value its run had and the bound, on the console and in `tune.json`.
#[test]
fn an_infeasible_tune_says_what_its_closest_candidate_missed() {
    let dir = tmp("tune-unmet");
    let body = BOARD_TUNE.replacen(
        "saturated_fraction = { max = 0.05 }",
        "\"constraint_margin_x1\" = { min = 100.0 }",
        1,
    );
    assert_ne!(body, BOARD_TUNE);
    let f = tune_file(&dir, "board-1khz.toml", &body);
    let o = tune_cli(&f, &dir.join("o"), &["--holdout", "1"]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(3), "{stdout}");
    assert!(!dir.join("o/tuned.toml").exists());
    let doc: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("o/tune.json")).unwrap()).unwrap();
    let case = &doc["best"]["cases"][0];
    let margin = case["metrics"]["constraint_margin_x1"].as_f64().unwrap();
    assert!(margin < 100.0);
    let unmet: Vec<&str> = case["unmet"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let said = format!("constraint_margin_x1 = {margin:?} (wanted >= 100)");
    assert!(unmet.contains(&said.as_str()), "{unmet:?}");
    assert!(
        stdout.contains("NO candidate met [require] on every case; the closest is candidate")
            && stdout.contains(&format!("on case 1 it missed {}", unmet.join(", "))),
        "{stdout}"
    );
}
