//! Figures of a tune: the best objective against the runs spent, the best values inside their
//! bounds, and (with `--frontier`) the bracketing of the frontier's key.

use crate::figures::{COLORS, Drawable, FONT, write as write_figure};
use anyhow::{Result, anyhow};
use ftafc::tune::search::Outcome;
use ftafc::tune::{Scale, Tune};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// The best feasible objective so far against the runs spent.
struct Convergence {
    /// `(runs, best objective)` after each generation that had a feasible candidate.
    points: Vec<(f64, f64)>,
    /// Runs before the first feasible candidate (`None`: there was one from the start).
    first_feasible: Option<f64>,
    total_runs: f64,
    objective: String,
}

impl Drawable for Convergence {
    fn size(&self) -> (u32, u32) {
        (900, 420)
    }
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let e = |x: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {x}");
        root.fill(&WHITE).map_err(e)?;
        let ys: Vec<f64> = self.points.iter().map(|p| p.1).collect();
        let (lo, hi) = ys
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
                (a.min(*y), b.max(*y))
            });
        let (lo, hi) = if ys.is_empty() {
            (0.0, 1.0)
        } else if hi > lo {
            let pad = 0.05 * (hi - lo);
            (lo - pad, hi + pad)
        } else {
            (
                lo - 0.5 * lo.abs().max(1e-12),
                hi + 0.5 * hi.abs().max(1e-12),
            )
        };
        let xmax = self.total_runs.max(1.0);
        let mut chart = ChartBuilder::on(&root)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(90)
            .build_cartesian_2d(0.0..xmax, lo..hi)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("scenario runs")
            .y_desc(format!("best feasible {}", self.objective))
            .y_label_formatter(&|y| {
                crate::figures::axis::tick(*y, hi - lo, lo.abs().max(hi.abs()), false)
            })
            .label_style((FONT, 13))
            .draw()
            .map_err(e)?;
        let mut steps: Vec<(f64, f64)> = Vec::new();
        for w in self.points.windows(2) {
            steps.push(w[0]);
            steps.push((w[1].0, w[0].1));
        }
        if let Some(&last) = self.points.last() {
            steps.push(last);
            steps.push((xmax, last.1));
        }
        chart
            .draw_series(LineSeries::new(steps, COLORS[0].stroke_width(2)))
            .map_err(e)?
            .label(match self.first_feasible {
                Some(r) => format!("best so far (first feasible candidate after {r} runs)"),
                None => "best so far".into(),
            })
            .legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], COLORS[0].stroke_width(2))
            });
        chart
            .draw_series(
                self.points
                    .iter()
                    .map(|&p| Circle::new(p, 3, COLORS[0].filled())),
            )
            .map_err(e)?;
        chart
            .configure_series_labels()
            .label_font((FONT, 13))
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
        root.present().map_err(e)?;
        Ok(())
    }
}

/// The best values, each inside its bounds.
struct BestValues {
    /// `(key, value, unit position, bounds text)`.
    rows: Vec<(String, f64, f64, String)>,
}

impl Drawable for BestValues {
    fn size(&self) -> (u32, u32) {
        (900, 80 + 60 * self.rows.len().max(1) as u32)
    }
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let e = |x: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {x}");
        root.fill(&WHITE).map_err(e)?;
        let n = self.rows.len().max(1) as f64;
        let mut chart = ChartBuilder::on(&root)
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(20)
            .build_cartesian_2d(0.0..1.0, -0.5..n - 0.5)
            .map_err(e)?;
        chart
            .configure_mesh()
            .disable_y_mesh()
            .disable_y_axis()
            .x_desc("position between the bounds (0: min, 1: max; log scale where declared)")
            .label_style((FONT, 13))
            .draw()
            .map_err(e)?;
        for (i, (key, v, u, bounds)) in self.rows.iter().enumerate() {
            let y = n - 1.0 - i as f64;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(0.0, y), (1.0, y)],
                    BLACK.mix(0.3).stroke_width(6),
                )))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Circle::new((*u, y), 7, COLORS[1].filled())))
                .map_err(e)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("{key} = {v:.6e}   {bounds}"),
                    (0.01, y + 0.32),
                    (FONT, 14).into_font(),
                )))
                .map_err(e)?;
        }
        root.present().map_err(e)?;
        Ok(())
    }
}

/// The values of the frontier's key tried, feasible or not.
struct Frontier {
    key: String,
    log: bool,
    points: Vec<(f64, bool)>,
}

impl Drawable for Frontier {
    fn size(&self) -> (u32, u32) {
        (900, 300)
    }
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let e = |x: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {x}");
        root.fill(&WHITE).map_err(e)?;
        let tr = |v: f64| if self.log { v.log10() } else { v };
        let xs: Vec<f64> = self.points.iter().map(|p| tr(p.0)).collect();
        let (lo, hi) = xs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(*x), b.max(*x))
            });
        let (lo, hi) = if hi > lo {
            let pad = 0.05 * (hi - lo);
            (lo - pad, hi + pad)
        } else {
            (lo - 0.5, hi + 0.5)
        };
        let mut chart = ChartBuilder::on(&root)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(90)
            .build_cartesian_2d(lo..hi, -0.5..1.5)
            .map_err(e)?;
        let log = self.log;
        chart
            .configure_mesh()
            .x_desc(if log {
                format!("log10 {}", self.key)
            } else {
                self.key.clone()
            })
            .y_labels(2)
            .y_label_formatter(&|y: &f64| {
                if (*y - 1.0).abs() < 0.25 {
                    "feasible".into()
                } else if y.abs() < 0.25 {
                    "infeasible".into()
                } else {
                    String::new()
                }
            })
            .label_style((FONT, 13))
            .draw()
            .map_err(e)?;
        chart
            .draw_series(self.points.iter().map(|&(v, ok)| {
                let c = if ok { COLORS[2] } else { COLORS[1] };
                Circle::new((tr(v), if ok { 1.0 } else { 0.0 }), 6, c.filled())
            }))
            .map_err(e)?;
        root.present().map_err(e)?;
        Ok(())
    }
}

/// Writes `DIR/figures/tune_convergence`, `tune_best_values` and, with a frontier,
/// `tune_frontier` (SVG and PNG).
pub fn write(
    dir: &Path,
    tune: &Tune,
    o: &Outcome,
    frontier: Option<&[(f64, bool)]>,
    key: Option<usize>,
) -> Result<()> {
    let figdir = crate::files::subdir(dir, "figures")?;
    let per = tune.case_count() as f64;
    let mut points = Vec::new();
    let mut best: Option<f64> = None;
    let mut first_feasible = None;
    let mut runs = 0.0;
    for c in &o.candidates {
        runs += per;
        if let Some(v) = c.objective {
            if best.is_none() && runs > per {
                first_feasible = Some(runs);
            }
            if best.is_none_or(|b| v < b) {
                best = Some(v);
                points.push((runs, v));
            }
        }
    }
    let objective = ftafc::tune::report::objective_name(tune);
    write_figure(
        &Convergence {
            points,
            first_feasible,
            total_runs: runs,
            objective,
        },
        &figdir.join("tune_convergence"),
        Default::default(),
    )?;
    if let Some(b) = o.best.map(|b| &o.candidates[b]) {
        let rows = tune
            .vary
            .iter()
            .zip(&b.values)
            .map(|(p, &v)| {
                let scale = match p.scale {
                    Scale::Log => "log",
                    Scale::Linear => "linear",
                };
                (
                    p.key.clone(),
                    v,
                    p.unit(v),
                    format!("[{}, {}], {scale}", p.min, p.max),
                )
            })
            .collect();
        write_figure(
            &BestValues { rows },
            &figdir.join("tune_best_values"),
            Default::default(),
        )?;
    }
    if let (Some(points), Some(i)) = (frontier, key) {
        let p = &tune.vary[i];
        write_figure(
            &Frontier {
                key: p.key.clone(),
                log: p.scale == Scale::Log,
                points: points.to_vec(),
            },
            &figdir.join("tune_frontier"),
            Default::default(),
        )?;
    }
    Ok(())
}
