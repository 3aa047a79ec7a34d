//! `ftafc export FILE --out DIR --target c|fmu`: the board's controller as C99 (and FMI 2.0
//! units around it), compiled and measured: code size, stack of `step`, instructions and time
//! per `step` along the design's own trajectory, and for `float` its error against `double`.
//!
//! Everything is generated and compiled in a temporary folder inside DIR first; the results
//! are then written atomically, so a failure leaves DIR as it was.

use crate::files;
use anyhow::{Context, Result, bail};
use ftafc::export::{self as ex, CFiles, FmuKind, Options, Precision, ReferenceMode};
use ftafc::scenario::Scenario;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

/// What to export.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Target {
    /// One `.c` and one `.h`.
    C,
    /// An FMI 2.0 co-simulation unit (`.fmu`).
    Fmu,
}

/// `--precision`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PrecisionArg {
    F64,
    F32,
}

/// `--reference`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ReferenceArg {
    /// Computed in the C from the scenario's reference.
    Compiled,
    /// Passed to `step` by the caller.
    Input,
}

/// The arguments of `ftafc export`.
#[derive(clap::Args)]
pub struct Args {
    /// Scenario file (TOML) with an [implementation] table (its sample_time is the board's
    /// period).
    pub file: PathBuf,
    /// Output folder (default: out/<file stem>/export).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// `c`: C99 source; `fmu`: an FMI 2.0 co-simulation unit built with the system's C
    /// compiler.
    #[arg(long, value_enum, default_value = "c")]
    pub target: Target,
    /// The real type of the generated code.
    #[arg(long, value_enum, default_value = "f64")]
    pub precision: PrecisionArg,
    /// `compiled`: y_d and its derivatives computed in the C from the scenario's reference;
    /// `input`: passed to `step`.
    #[arg(long, value_enum, default_value = "compiled")]
    pub reference: ReferenceArg,
    /// With --target fmu: plant and controller in one unit (no inputs).
    #[arg(long)]
    pub closed_loop: bool,
    /// Export even when a check of `ftafc check` fails.
    #[arg(long)]
    pub force: bool,
    /// Prefix of the C names and files.
    #[arg(long, default_value = "ftafc")]
    pub prefix: String,
}

/// The files `ftafc export` may write into DIR.
fn outputs(prefix: &str) -> Vec<String> {
    vec![
        format!("{prefix}.c"),
        format!("{prefix}.h"),
        format!("{prefix}.fmu"),
        format!("{prefix}_loop.fmu"),
        "README.md".into(),
        "export.json".into(),
    ]
}

/// The C compiler: `$CC`, else `cc`, else `gcc`.
fn compiler() -> Option<String> {
    let candidates: Vec<String> = std::env::var("CC")
        .ok()
        .filter(|c| !c.trim().is_empty())
        .into_iter()
        .chain(["cc".to_string(), "gcc".to_string()])
        .collect();
    candidates.into_iter().find(|c| {
        Command::new(c)
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success())
    })
}

fn run_cc(cc: &str, dir: &Path, args: &[&str]) -> Result<()> {
    let out = Command::new(cc)
        .current_dir(dir)
        .args(args)
        .output()
        .with_context(|| format!("cannot run the C compiler {cc}"))?;
    if !out.status.success() {
        bail!(
            "the C compiler {cc} failed on the generated code ({}):\n{}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(())
}

fn write_files(dir: &Path, files: &CFiles) -> Result<()> {
    std::fs::write(dir.join(&files.header_name), &files.header)?;
    std::fs::write(dir.join(&files.source_name), &files.source)?;
    Ok(())
}

/// Checks DIR before anything is computed: not a symbolic link, not a file.
fn check_out(out: &Path) -> Result<()> {
    if let Ok(m) = std::fs::symlink_metadata(out) {
        if m.file_type().is_symlink() {
            bail!(
                "--out {}: is a symbolic link; give the folder itself",
                out.display()
            );
        }
        if !m.is_dir() {
            bail!("--out {}: is a file, not a folder", out.display());
        }
    }
    Ok(())
}

/// `ftafc export`.
pub fn export(a: Args) -> Result<u8> {
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| crate::default_out(&a.file, None).join("export"));
    ex::check_prefix(&a.prefix)?;
    let scn = crate::commands::run::checked(&a.file, a.force)?;
    let options = Options {
        prefix: a.prefix.clone(),
        precision: match a.precision {
            PrecisionArg::F64 => Precision::F64,
            PrecisionArg::F32 => Precision::F32,
        },
        reference: match a.reference {
            ReferenceArg::Compiled => ReferenceMode::Compiled,
            ReferenceArg::Input => ReferenceMode::Input,
        },
    };
    let file = a.file.display().to_string();
    let located = |e: ex::ExportError| anyhow::anyhow!("{file}: {e}");
    if a.closed_loop && a.target != Target::Fmu {
        bail!("--closed-loop: only with --target fmu");
    }
    // Everything generated before DIR is touched.
    let controller = ex::controller(&scn, &options).map_err(located)?;
    let closed = if a.closed_loop {
        Some(ex::closed_loop(&scn, &options).map_err(located)?)
    } else {
        None
    };
    check_out(&out)?;
    let cc = compiler();
    if a.target == Target::Fmu && cc.is_none() {
        bail!(
            "--target fmu: no C compiler found ($CC, cc, gcc) to build the unit's binary; \
             install one (e.g. apt-get install gcc)"
        );
    }
    let names = outputs(&a.prefix);
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let _lock = files::prepare_out(&out, Some(&a.file), &names)?;
    let work = tempfile::Builder::new()
        .prefix(".ftafc-export-")
        .tempdir_in(&out)
        .with_context(|| format!("cannot create a work folder in {}", out.display()))?;
    let w = work.path();
    let mut written: Vec<(String, Vec<u8>)> = Vec::new();
    let mut fmu_name = None;
    match a.target {
        Target::C => {
            written.push((
                controller.header_name.clone(),
                controller.header.clone().into(),
            ));
            written.push((
                controller.source_name.clone(),
                controller.source.clone().into(),
            ));
        }
        Target::Fmu => {
            let cc = cc.as_deref().unwrap_or("cc");
            let (kind, id, mut sources) = match &closed {
                Some(l) => (
                    FmuKind::ClosedLoop,
                    format!("{}_loop", a.prefix),
                    vec![controller.clone(), l.clone()],
                ),
                None => (
                    FmuKind::Controller,
                    a.prefix.clone(),
                    vec![controller.clone()],
                ),
            };
            let all: String = sources.iter().map(|f| f.source.as_str()).collect();
            let mut o = options.clone();
            o.prefix = a.prefix.clone();
            let glue = ex::fmu_glue(&scn, kind, &o, &all).map_err(located)?;
            let md = ex::model_description(&scn, kind, &o, &all).map_err(located)?;
            let md = md.replacen(
                &format!("modelIdentifier=\"{}\"", a.prefix),
                &format!("modelIdentifier=\"{id}\""),
                1,
            );
            sources.push(CFiles {
                header_name: String::new(),
                header: String::new(),
                source_name: "fmu.c".into(),
                source: glue,
            });
            let bytes = build_fmu(cc, w, &id, &md, &sources)?;
            fmu_name = Some(format!("{id}.fmu"));
            written.push((format!("{id}.fmu"), bytes));
        }
    }
    // Measurements on the compiled controller along the design's own trajectory.
    let m = match &cc {
        Some(cc) => Some(measure(cc, w, &scn, &options, &controller)?),
        None => None,
    };
    let readme = readme(&scn, &options, a.target, fmu_name.as_deref(), a.closed_loop);
    written.push(("README.md".into(), readme.into_bytes()));
    let json = export_json(&scn, &options, &a, &written, m.as_ref(), cc.as_deref());
    written.push(("export.json".into(), json.into_bytes()));
    for (name, bytes) in &written {
        files::write_atomic(&out.join(name), bytes)?;
    }
    drop(work);
    print_summary(&scn, &options, &out, &written, m.as_ref());
    Ok(0)
}

/// Builds the FMU in `w`: sources, binary, zip; returns the `.fmu` bytes.
fn build_fmu(cc: &str, w: &Path, id: &str, md: &str, sources: &[CFiles]) -> Result<Vec<u8>> {
    let src = w.join("fmu").join("sources");
    std::fs::create_dir_all(&src)?;
    for f in sources {
        if !f.header_name.is_empty() {
            std::fs::write(src.join(&f.header_name), &f.header)?;
        }
        std::fs::write(src.join(&f.source_name), &f.source)?;
    }
    for (name, text) in ex::FMI2_HEADERS {
        std::fs::write(src.join(name), text)?;
    }
    let so = format!("{id}.so");
    let mut args: Vec<&str> = vec!["-std=c99", "-O2", "-fPIC", "-shared", "-o", &so];
    let names: Vec<String> = sources.iter().map(|f| f.source_name.clone()).collect();
    args.extend(names.iter().map(String::as_str));
    args.push("-lm");
    run_cc(cc, &src, &args)?;
    let mut buf = std::io::Cursor::new(Vec::new());
    {
        use std::io::Write as _;
        let mut z = zip::ZipWriter::new(&mut buf);
        let opt = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated)
            .last_modified_time(zip::DateTime::default())
            .unix_permissions(0o644);
        let mut add = |name: &str, bytes: &[u8]| -> Result<()> {
            z.start_file(name, opt)?;
            z.write_all(bytes)?;
            Ok(())
        };
        add("modelDescription.xml", md.as_bytes())?;
        let mut entries: Vec<(String, String)> = Vec::new();
        for f in sources {
            if !f.header_name.is_empty() {
                entries.push((f.header_name.clone(), f.header.clone()));
            }
            entries.push((f.source_name.clone(), f.source.clone()));
        }
        for (name, text) in ex::FMI2_HEADERS {
            entries.push((name.to_string(), text.to_string()));
        }
        for (name, text) in &entries {
            add(&format!("sources/{name}"), text.as_bytes())?;
        }
        let binary = std::fs::read(src.join(&so))?;
        add(&format!("binaries/linux64/{so}"), &binary)?;
        z.finish()?;
    }
    Ok(buf.into_inner())
}

/// What the export measured.
pub struct Measured {
    pub text: u64,
    pub data: u64,
    pub bss: u64,
    pub stack_step: Option<u64>,
    pub instructions: Option<f64>,
    pub ns_median: Option<f64>,
    pub points: usize,
    /// Largest |u_C - u_library| / max(1, |u|) over the points (f64 code).
    pub library_rel: f64,
    /// Points where the C and the library disagree on the status.
    pub status_mismatch: usize,
    /// For f32: worst |u_f32 - u_f64|, the range of u, the points where f32 faults alone.
    pub f32: Option<(f64, f64, usize)>,
}

/// Points of the design's own trajectory: `(t, x, theta, zeta, yd^(0..n))` at its output
/// rows (the measured state where the run is sampled).
/// A point of the trajectory: `t`, `x`, `thetahat`, `zeta`, `y_d^(0..n)`.
type Point = (f64, Vec<f64>, Vec<f64>, f64, Vec<f64>);

fn trajectory_points(scn: &Scenario) -> Result<Vec<Point>> {
    let n = scn.design.order();
    let mut pts = Vec::new();
    let mut options = scn.options.clone();
    // The board's own run; where it stops early, the continuous-time run of the same design
    // too (the cost of a step does not depend on the sampling).
    for _ in 0..2 {
        let sampled = options.implementation.is_some();
        let traj = crate::watched(|| scn.simulate_with(options.clone()))
            .map_err(|e| anyhow::anyhow!("the design's own run, for the measurements: {e}"))?;
        for s in &traj.samples {
            let mut yd = vec![0.0; n + 1];
            ftafc::Reference::derivatives(&scn.reference, s.t, &mut yd);
            let x = if sampled { &s.xm[..n] } else { &s.x[..n] };
            pts.push((s.t, x.to_vec(), s.theta[..n].to_vec(), s.zeta, yd));
        }
        if pts.len() >= 200 || !sampled {
            break;
        }
        options.implementation = None;
    }
    if pts.is_empty() {
        bail!("the design's own run has no output row to measure the code on");
    }
    Ok(pts)
}

/// The harness: `eval` prints the controller at every point, `count R` and `time R` step
/// through them `R` times.
fn harness(p: &str, input_ref: bool) -> String {
    let step = if input_ref {
        format!("{p}_step(&s, (R)t[k], x[k], yd[k], &u)")
    } else {
        format!("{p}_step(&s, (R)t[k], x[k], &u)")
    };
    let up = p.to_ascii_uppercase();
    format!(
        r#"#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "{p}.h"
typedef {p}_real R;
#define N {up}_N
#define MAXP 4096
static double t[MAXP];
static R x[MAXP][N], th[MAXP][N], zt[MAXP], yd[MAXP][N + 1];
int main(int argc, char **argv)
{{
    FILE *f = fopen(argv[1], "r");
    int m = 0, k, i, r, reps = argc > 3 ? atoi(argv[3]) : 1;
    volatile double sink = 0;
    {p}_state s;
    if (!f) return 2;
    for (;;) {{
        double v;
        if (m >= MAXP || fscanf(f, "%lf", &v) != 1) break;
        t[m] = v;
        for (i = 0; i < N; ++i) {{ if (fscanf(f, "%lf", &v) != 1) return 2; x[m][i] = (R)v; }}
        for (i = 0; i < N; ++i) {{ if (fscanf(f, "%lf", &v) != 1) return 2; th[m][i] = (R)v; }}
        if (fscanf(f, "%lf", &v) != 1) return 2;
        zt[m] = (R)v;
        for (i = 0; i <= N; ++i) {{ if (fscanf(f, "%lf", &v) != 1) return 2; yd[m][i] = (R)v; }}
        ++m;
    }}
    fclose(f);
    if (strcmp(argv[2], "eval") == 0) {{
        for (k = 0; k < m; ++k) {{
            {p}_output o;
            R ydk[N + 1];
            int st;
            for (i = 0; i <= N; ++i) ydk[i] = yd[k][i];
            {refcall}
            st = {p}_evaluate((R)t[k], x[k], ydk, th[k], zt[k], &o);
            printf("%d %d %.17g", st, (int)o.fault_index, (double)o.u);
            for (i = 0; i < N; ++i) printf(" %.17g", (double)o.theta_dot[i]);
            printf(" %.17g %.17g\n", (double)o.zeta_dot, (double)o.e);
        }}
        return 0;
    }}
    {{
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (r = 0; r < reps; ++r) {{
            for (k = 0; k < m; ++k) {{
                R u;
                {p}_init(&s);
                for (i = 0; i < N; ++i) s.theta[i] = th[k][i];
                s.zeta = zt[k];
                {step};
                sink += (double)u;
            }}
        }}
        clock_gettime(CLOCK_MONOTONIC, &b);
        if (strcmp(argv[2], "time") == 0) {{
            printf("%.6g\n", ((double)(b.tv_sec - a.tv_sec) * 1e9 + (double)(b.tv_nsec - a.tv_nsec)) / ((double)reps * m));
        }}
    }}
    return sink == 12345.678 ? 1 : 0;
}}
"#,
        refcall = if input_ref {
            String::new()
        } else {
            format!("{p}_reference((R)t[k], ydk);")
        }
    )
}

/// Compiles the controller of `files` with the harness into `dir/name`.
fn build_harness(cc: &str, dir: &Path, files: &CFiles, p: &str, input_ref: bool) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    write_files(dir, files)?;
    std::fs::write(dir.join("harness.c"), harness(p, input_ref))?;
    run_cc(
        cc,
        dir,
        &[
            "-std=gnu99",
            "-O2",
            "-o",
            "harness",
            "harness.c",
            &files.source_name,
            "-lm",
        ],
    )
}

fn run_harness(dir: &Path, mode: &str, reps: usize) -> Result<String> {
    let out = Command::new(dir.join("harness"))
        .args([
            dir.join("points.txt").as_os_str(),
            mode.as_ref(),
            reps.to_string().as_ref(),
        ])
        .output()
        .context("cannot run the measurement harness")?;
    if !out.status.success() {
        bail!(
            "the measurement harness failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// `(status, u)` per line of an `eval` run.
fn parse_eval(text: &str) -> Vec<(i32, f64)> {
    text.lines()
        .filter_map(|l| {
            let mut it = l.split_whitespace();
            let st = it.next()?.parse().ok()?;
            let _index = it.next()?;
            let u = it.next()?.parse().ok()?;
            Some((st, u))
        })
        .collect()
}

fn measure(cc: &str, w: &Path, scn: &Scenario, o: &Options, files: &CFiles) -> Result<Measured> {
    let p = &o.prefix;
    let input_ref = o.reference == ReferenceMode::Input;
    // Size and stack of the code as it is exported, with the strict flags.
    let obj = w.join("object");
    std::fs::create_dir_all(&obj)?;
    write_files(&obj, files)?;
    let mut args: Vec<&str> = ex::STRICT_FLAGS.to_vec();
    args.extend([
        "-fstack-usage",
        "-c",
        &files.source_name,
        "-o",
        "controller.o",
    ]);
    run_cc(cc, &obj, &args)?;
    let (text, data, bss) = object_size(&obj.join("controller.o"));
    let stack_step = stack_of_step(&obj.join("controller.su"), p);
    // The points.
    let pts = trajectory_points(scn)?;
    let stride = pts.len().div_ceil(2000).max(1);
    let pts: Vec<_> = pts.into_iter().step_by(stride).collect();
    let mut lines = String::new();
    for (t, x, th, z, yd) in &pts {
        let _ = write!(lines, "{t:e}");
        for v in x.iter().chain(th).chain([z]).chain(yd) {
            let _ = write!(lines, " {v:e}");
        }
        lines.push('\n');
    }
    // The f64 code (the exported one, or its f64 twin for an f32 export).
    let f64_files = if o.precision == Precision::F64 {
        files.clone()
    } else {
        let mut o64 = o.clone();
        o64.precision = Precision::F64;
        ex::controller(scn, &o64).map_err(|e| anyhow::anyhow!("{e}"))?
    };
    let h64 = w.join("h64");
    build_harness(cc, &h64, &f64_files, p, input_ref)?;
    std::fs::write(h64.join("points.txt"), &lines)?;
    let e64 = parse_eval(&run_harness(&h64, "eval", 1)?);
    // Against the library.
    let engine = scn.design.with_evaluator(ftafc::design::Evaluator::Engine);
    let (mut library_rel, mut status_mismatch) = (0.0f64, 0);
    for ((t, x, th, z, yd), (st, u)) in pts.iter().zip(&e64) {
        let lib = engine.evaluate(*t, x, yd, &ftafc::ControllerState::from_raw(th, *z));
        match lib {
            Ok(ev) if *st == 0 => {
                library_rel = library_rel.max((ev.u - u).abs() / ev.u.abs().max(1.0));
            }
            Err(f) if ex::fault_code(&f).0 == *st => {}
            _ => status_mismatch += 1,
        }
    }
    // The step: instructions by cachegrind (the difference of two repetition counts, so the
    // harness's reading cancels) on at most 200 points, time by the clock.
    let few: String = lines.lines().take(200).map(|l| format!("{l}\n")).collect();
    let hm = w.join("hm");
    build_harness(cc, &hm, files, p, input_ref)?;
    std::fs::write(hm.join("points.txt"), &few)?;
    let nfew = few.lines().count();
    let instructions = match (cachegrind(&hm, 1), cachegrind(&hm, 3)) {
        (Some(a), Some(b)) if b > a => Some((b - a) as f64 / (2.0 * nfew as f64)),
        _ => None,
    };
    std::fs::write(hm.join("points.txt"), &lines)?;
    let mut times = Vec::new();
    let mut reps = 1;
    for _ in 0..5 {
        let t: f64 = run_harness(&hm, "time", reps)?
            .trim()
            .parse()
            .unwrap_or(f64::NAN);
        // At least about 20 ms per measurement.
        if t.is_finite() && t * ((reps * pts.len()) as f64) < 2e7 {
            reps = ((2e7 / (t * pts.len() as f64)).ceil() as usize).clamp(1, 1000);
        }
        times.push(t);
    }
    times.sort_by(f64::total_cmp);
    let ns_median = times.get(2).copied().filter(|v| v.is_finite());
    // f32 against f64.
    let f32 = if o.precision == Precision::F32 {
        let h32 = w.join("h32");
        build_harness(cc, &h32, files, p, input_ref)?;
        std::fs::write(h32.join("points.txt"), &lines)?;
        let e32 = parse_eval(&run_harness(&h32, "eval", 1)?);
        let (mut worst, mut lo, mut hi, mut alone) = (0.0f64, f64::MAX, f64::MIN, 0);
        for ((s64, u64), (s32, u32)) in e64.iter().zip(&e32) {
            if *s64 != 0 {
                continue;
            }
            lo = lo.min(*u64);
            hi = hi.max(*u64);
            if *s32 != 0 || !u32.is_finite() {
                alone += 1;
            } else {
                worst = worst.max((u32 - u64).abs());
            }
        }
        Some((worst, (hi - lo).max(0.0), alone))
    } else {
        None
    };
    Ok(Measured {
        text,
        data,
        bss,
        stack_step,
        instructions,
        ns_median,
        points: pts.len(),
        library_rel,
        status_mismatch,
        f32,
    })
}

/// `text`, `data`, `bss` of an object file (by `size`; zeros where it is missing).
fn object_size(obj: &Path) -> (u64, u64, u64) {
    let Ok(out) = Command::new("size").arg(obj).output() else {
        return (0, 0, 0);
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Vec<u64> = text
        .lines()
        .nth(1)
        .map(|l| {
            l.split_whitespace()
                .take(3)
                .filter_map(|s| s.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    match v[..] {
        [a, b, c] => (a, b, c),
        _ => (0, 0, 0),
    }
}

/// The stack `step` needs: its frame, plus the larger of its callees' (the reference, or
/// `evaluate` with the deepest helper), from `-fstack-usage`.
fn stack_of_step(su: &Path, p: &str) -> Option<u64> {
    let text = std::fs::read_to_string(su).ok()?;
    let mut frames = std::collections::BTreeMap::new();
    for l in text.lines() {
        let mut it = l.split('\t');
        let (Some(loc), Some(bytes)) = (it.next(), it.next()) else {
            continue;
        };
        let name = loc.rsplit(':').next()?.to_string();
        frames.insert(name, bytes.trim().parse::<u64>().ok()?);
    }
    let get = |n: &str| frames.get(n).copied().unwrap_or(0);
    let helpers = frames
        .iter()
        .filter(|(n, _)| n.starts_with("ft_"))
        .map(|(_, b)| *b)
        .max()
        .unwrap_or(0);
    let step = *frames.get(&format!("{p}_step"))?;
    let eval = get(&format!("{p}_evaluate")) + helpers;
    Some(step + eval.max(get(&format!("{p}_reference")) + helpers))
}

/// Instructions of `harness count reps` under cachegrind (`None` without valgrind).
fn cachegrind(dir: &Path, reps: usize) -> Option<u64> {
    let out = Command::new("valgrind")
        .args([
            "--tool=cachegrind",
            "--cache-sim=no",
            "--cachegrind-out-file=/dev/null",
        ])
        .arg(dir.join("harness"))
        .arg(dir.join("points.txt"))
        .args(["count", &reps.to_string()])
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let err = String::from_utf8_lossy(&out.stderr);
    let line = err
        .lines()
        .find(|l| l.contains("I") && l.contains("refs:"))?;
    line.rsplit(':')
        .next()?
        .trim()
        .replace(',', "")
        .parse()
        .ok()
}

/// The f32 verdict line, in the style of `ftafc check`.
pub fn f32_verdict(worst: f64, range: f64, alone: usize) -> (String, String) {
    if alone > 0 {
        return (
            "fail".into(),
            format!(
                "f32: stops at {alone} point(s) of the trajectory where f64 computes u: not usable on this design"
            ),
        );
    }
    let rel = if range > 0.0 { worst / range } else { worst };
    let (status, word) = if rel > 1e-2 {
        ("fail", "not usable on this design")
    } else if rel > 1e-4 {
        ("warn", "usable with care")
    } else {
        ("pass", "usable")
    };
    (
        status.into(),
        format!("f32: u off by {rel:.1e} of its range ({worst:.3e} of {range:.3e}): {word}"),
    )
}

fn export_json(
    scn: &Scenario,
    o: &Options,
    a: &Args,
    written: &[(String, Vec<u8>)],
    m: Option<&Measured>,
    cc: Option<&str>,
) -> String {
    let imp = scn.options.implementation.as_ref();
    let mut j = serde_json::json!({
        "scenario": scn.name,
        "target": match a.target { Target::C => "c", Target::Fmu => "fmu" },
        "closed_loop": a.closed_loop,
        "prefix": o.prefix,
        "precision": o.precision.name(),
        "reference": match o.reference { ReferenceMode::Compiled => "compiled", ReferenceMode::Input => "input" },
        "order": scn.design.order(),
        "sample_time": imp.map(|i| i.sample_time),
        "files": written.iter().map(|(n, b)| serde_json::json!({"name": n, "bytes": b.len()})).collect::<Vec<_>>(),
        "compiler": cc,
        "status_codes": {"ok": 0, "funnel_exit": 1, "state_constraint": 2, "virtual_control": 3, "nussbaum_overflow": 4, "non_finite": 5, "step_size_underflow": 6},
        "non_finite_index": ex::NON_FINITE,
    });
    if let Some(m) = m {
        j["measured"] = serde_json::json!({
            "code_bytes": {"text": m.text, "data": m.data, "bss": m.bss},
            "stack_bytes_step": m.stack_step,
            "instructions_per_step": m.instructions.map(|v| v.round()),
            "ns_per_step_median": m.ns_median,
            "points": m.points,
            "library_max_rel_u": m.library_rel,
            "library_status_mismatches": m.status_mismatch,
        });
        if let Some((worst, range, alone)) = m.f32 {
            let (status, line) = f32_verdict(worst, range, alone);
            j["measured"]["f32"] = serde_json::json!({
                "max_abs_u_error": worst, "u_range": range, "points_f32_fails_alone": alone,
                "status": status, "verdict": line,
            });
        }
    } else {
        j["measured"] = serde_json::json!(null);
        j["not_measured"] = serde_json::json!("no C compiler found ($CC, cc, gcc)");
    }
    let mut s = serde_json::to_string_pretty(&j).unwrap_or_default();
    s.push('\n');
    s
}

fn print_summary(
    scn: &Scenario,
    o: &Options,
    out: &Path,
    written: &[(String, Vec<u8>)],
    m: Option<&Measured>,
) {
    say!(
        "{}: exported the controller (n = {}, {}, reference {}) to {}",
        scn.name,
        scn.design.order(),
        o.precision.name(),
        match o.reference {
            ReferenceMode::Compiled => "compiled",
            ReferenceMode::Input => "input",
        },
        out.display()
    );
    for (name, bytes) in written {
        say!("  {name} ({bytes} bytes)", bytes = bytes.len());
    }
    let Some(m) = m else {
        say!("  not measured: no C compiler found ($CC, cc, gcc)");
        return;
    };
    say!(
        "  code: {} bytes text, {} data, {} bss; stack of step: {}",
        m.text,
        m.data,
        m.bss,
        m.stack_step
            .map_or("not reported".into(), |s| format!("{s} bytes"))
    );
    say!(
        "  step on the design's own trajectory ({} points): {}, {}",
        m.points,
        m.instructions.map_or(
            "instructions not counted (no valgrind)".into(),
            |i| format!("{i:.0} instructions")
        ),
        m.ns_median.map_or("time not measured".into(), |t| format!(
            "{t:.0} ns (median of 5)"
        ))
    );
    say!(
        "  f64 code against the library: max |u_C - u| / max(1, |u|) = {:.1e}{}",
        m.library_rel,
        if m.status_mismatch > 0 {
            format!(
                "; WARNING: the status differs at {} point(s)",
                m.status_mismatch
            )
        } else {
            String::new()
        }
    );
    if let Some((worst, range, alone)) = m.f32 {
        let (status, line) = f32_verdict(worst, range, alone);
        say!("  {status}  {line}");
    }
}

/// `DIR/README.md`: how to call the code, with an example loop.
fn readme(scn: &Scenario, o: &Options, target: Target, fmu: Option<&str>, closed: bool) -> String {
    let p = &o.prefix;
    let up = p.to_ascii_uppercase();
    let n = scn.design.order();
    let ts = scn
        .options
        .implementation
        .as_ref()
        .map_or(0.0, |i| i.sample_time);
    let input_ref = o.reference == ReferenceMode::Input;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# The ftafc controller of `{}`\n\nGenerated by `ftafc export` (ftafc {}): order n = {n}, sample period \
         {ts} s, `{}` arithmetic, reference {}.\n",
        scn.name,
        env!("CARGO_PKG_VERSION"),
        o.precision.c_type(),
        if input_ref {
            "given to `step`"
        } else {
            "compiled in"
        }
    );
    if target == Target::Fmu {
        let _ = writeln!(
            s,
            "`{}` is an FMI 2.0 co-simulation unit{}. {}\n",
            fmu.unwrap_or(""),
            if closed {
                " of plant and controller"
            } else {
                " of the controller"
            },
            if closed {
                "It has no inputs; `doStep(t, h)` runs the board's samples and the plant from t to t + h. Outputs: x1..xn, u, u_cmd, z1, thetahat_i, zeta, status."
            } else {
                "Inputs: the measured states x1..xn (and yd0..ydn with --reference input). `doStep(t_k, Ts)` samples the inputs at t_k and holds u over [t_k, t_k + Ts); the communication step must be the sample period. Outputs: u, u_cmd, z1, thetahat_i, zeta, status."
            }
        );
        let _ = writeln!(
            s,
            "```python\nimport fmpy\nresult = fmpy.simulate_fmu(\"{}\")\n```\n\nThe C it is built from is in its `sources/`.\n",
            fmu.unwrap_or("")
        );
        return s;
    }
    let call = if input_ref {
        format!("{p}_step(&board, t, x, yd, &u)")
    } else {
        format!("{p}_step(&board, t, x, &u)")
    };
    let _ = writeln!(
        s,
        "Compile `{p}.c` with any C99 compiler (`cc -std=c99 -O2 -c {p}.c`) and link with `-lm`. It needs only \
         `<math.h>` and `<stdint.h>`, allocates nothing and keeps no global state: everything the board \
         remembers is in a `{p}_state`.\n\n\
         - `{p}_init(&s)` / `{p}_reset(&s)`: the board at rest with the scenario's thetahat(0), zeta(0).\n\
         - `{call}`: one sample at time `t` from the measured state `x[{up}_N]`{}. \
         It returns `{up}_OK` (0) and writes the value to apply until the next sample into `u`, or a status \
         code and leaves the registers as they were.\n\
         - `{p}_evaluate(t, x, yd, theta, zeta, &out)`: the controller at one point, no state.\n\n\
         Call `step` every {ts} s: the adaptive laws are advanced by forward Euler with that period.\n\n\
         | status | meaning | `s.out.fault_index` |\n|---|---|---|\n\
         | 0 `{up}_OK` | computed | |\n| 1 `{up}_FUNNEL_EXIT` | abs(z1) >= mu(t) | |\n\
         | 2 `{up}_STATE_CONSTRAINT` | abs(x_i) >= k_ci | i |\n| 3 `{up}_VIRTUAL_CONTROL` | abs(alpha_i) >= k_c(i+1) | i |\n\
         | 4 `{up}_NUSSBAUM_OVERFLOW` | exp(zeta^2) beyond the real type | |\n\
         | 5 `{up}_NON_FINITE` | a value is not finite | 1 t, 2 reference, 3 x, 4 adaptive state, 5 z1, 6 alpha, 7 u, 8 adaptive law |\n",
        if input_ref {
            format!(" and `yd[{up}_N + 1]` = y_d, y_d', ..., y_d^(n) at t")
        } else {
            String::new()
        }
    );
    let yd_decl = if input_ref {
        format!("    {p}_real yd[{up}_N + 1];\n")
    } else {
        String::new()
    };
    let yd_read = if input_ref {
        "        read_reference(t, yd);    /* your reference and its derivatives */\n"
    } else {
        ""
    };
    let ref_decl = if input_ref {
        format!("void read_reference({p}_real t, {p}_real yd[{up}_N + 1]);\n")
    } else {
        String::new()
    };
    let _ = writeln!(
        s,
        "An example loop (the sensor, actuator and timer functions are yours):\n\n```c\n#include <stdint.h>\n#include \"{p}.h\"\n\n\
         void read_sensors({p}_real x[{up}_N]);\n{ref_decl}void write_actuator({p}_real u);\n\
         void wait_for_next_tick(void);             /* every {ts} s */\nvoid safe_stop(int status, int where);\n\n\
         void control_task(void)\n{{\n    {p}_state board;\n    {p}_real x[{up}_N], u;\n{yd_decl}    uint64_t k;\n    \
         {p}_init(&board);\n    for (k = 0;; ++k) {{\n        const {p}_real t = ({p}_real)k * {up}_SAMPLE_TIME;\n        \
         read_sensors(x);\n{yd_read}        \
         if ({call} != {up}_OK) {{\n            safe_stop(board.status, board.out.fault_index);\n            return;\n        }}\n        \
         write_actuator(u);\n        wait_for_next_tick();\n    }}\n}}\n```"
    );
    let _ = n;
    s
}
