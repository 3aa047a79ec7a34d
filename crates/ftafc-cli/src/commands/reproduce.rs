//! `ftafc reproduce`: both of the paper's examples, their figures, the claims table and one
//! report.

use crate::commands::run::{print_run, run_to};
use crate::figures::{self};
use crate::{EXIT_STOPPED, files, html};
use anyhow::Result;
use ftafc::scenario::{self};
use std::path::Path;

use ftafc::scenario::paper::{EXAMPLE_1, EXAMPLE_2};

/// `ftafc reproduce [--out DIR]`: both examples, the claims table and `DIR/report.html`.
pub fn reproduce(out: &Path, fig_args: &figures::FigureArgs) -> Result<u8> {
    use figures::Kind::*;
    let cases = [
        (
            EXAMPLE_1,
            "paper-example-1",
            [
                (TrackingError, "fig01_tracking_error"),
                (TransformedError, "fig02_transformed_error"),
                (States, "fig03_states"),
                (AdaptiveParameters, "fig04_adaptive_parameters"),
                (VirtualControlAndInput, "fig05_virtual_control_and_input"),
                (Stiffness, "stiffness"),
            ]
            .to_vec(),
        ),
        (
            EXAMPLE_2,
            "paper-example-2",
            [
                (TrackingError, "fig06_tracking_error"),
                (TransformedError, "fig07_transformed_error"),
                (States, "fig08_states"),
                (AdaptiveParameters, "fig09_adaptive_parameters"),
                (NussbaumArgument, "fig10_nussbaum_argument"),
                (VirtualControlAndInput, "fig11_virtual_control_and_input"),
                (Stiffness, "stiffness"),
            ]
            .to_vec(),
        ),
    ];
    let _lock = files::prepare_out(out, None, &["report.html"])?;
    // Each example's folder is refused up front when planted as a symlink, so nothing is
    // computed (or written through it) first.
    let dirs = cases
        .iter()
        .map(|(_, name, _)| files::subdir(out, name))
        .collect::<Result<Vec<_>>>()?;
    let mut rows: Vec<(String, Vec<String>)> = Vec::new();
    let mut runs = Vec::new();
    let mut code = 0;
    for (col, ((text, name, figs), dir)) in cases.iter().zip(&dirs).enumerate() {
        let checked = scenario::Checked::load(text, &format!("<built-in {name}.toml>"))?;
        let scn = checked.scenario();
        let _lock = files::prepare_out(dir, None, &[])?;
        let stem = |k: figures::Kind| {
            figs.iter()
                .find(|(kind, _)| *kind == k)
                .map(|(_, f)| f.to_string())
        };
        let look = fig_args.resolve(&scn.figures);
        let (traj, summary, data, verdict) = run_to(&checked, true, dir, &stem, look)?;
        print_run(scn, &traj, verdict.as_ref(), dir);
        if !traj.completed() {
            code = EXIT_STOPPED;
        }
        for (k, c) in html::claims(&summary).into_iter().enumerate() {
            if col == 0 {
                rows.push((c.claim, vec![c.measured]));
            } else if let Some(r) = rows.get_mut(k) {
                r.1.push(c.measured);
            } else {
                rows.push((c.claim, vec!["".into(), c.measured]));
            }
        }
        runs.push(html::Run::read(dir, data)?);
    }
    say!();
    say!(
        "{:<42} {:<34} Example 2 (measured)",
        "paper's claim",
        "Example 1 (measured)"
    );
    say!("{}", "-".repeat(110));
    for (claim, vals) in rows {
        say!(
            "{:<42} {:<34} {}",
            claim,
            vals.first().cloned().unwrap_or_default(),
            vals.get(1).cloned().unwrap_or_default()
        );
    }
    let page = html::report(&runs, Some("The paper's two examples"))?;
    files::write_atomic(&out.join("report.html"), page.as_bytes())?;
    say!("wrote {}", out.join("report.html").display());
    Ok(code)
}
