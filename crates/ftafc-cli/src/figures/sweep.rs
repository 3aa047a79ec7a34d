//! Figures of a sweep, from its `runs.csv`: for a full two-key grid a map of one metric with
//! every failed run marked by its stop reason; otherwise histograms of the metrics over the
//! completed runs, with the success rate and its 95 % (Wilson) interval.

use crate::figures::{COLORS, Drawable, FONT, write};
use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// `runs.csv` as text fields (quoted fields unquoted).
pub struct Table {
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

impl Table {
    pub fn parse(text: &str) -> Table {
        let mut lines = text.lines();
        let header = lines
            .next()
            .map(crate::csv::owned_fields)
            .unwrap_or_default();
        Table {
            header,
            rows: lines.map(crate::csv::owned_fields).collect(),
        }
    }
    fn col(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }
    /// The varied keys: the columns between `index` and `status`.
    fn keys(&self) -> Vec<usize> {
        let end = self.col("status").unwrap_or(1);
        (1..end).collect()
    }
}

/// Wilson's 95 % interval of a share `s / n`.
pub fn wilson(s: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (n, p, z) = (n as f64, s as f64 / n as f64, 1.96f64);
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
    ((c - h).max(0.0), (c + h).min(1.0))
}

/// A map of `metric` over a two-key grid.
struct GridMap {
    title: String,
    x_key: String,
    y_key: String,
    xs: Vec<String>,
    ys: Vec<String>,
    /// Per cell (x, y): the metric, or the stop reason of a run that did not complete.
    cells: Vec<(usize, usize, Result<f64, String>)>,
}

/// A colour on a blue-to-yellow scale, `f` in [0, 1].
fn scale(f: f64) -> RGBColor {
    let stops = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let f = if f.is_finite() {
        f.clamp(0.0, 1.0)
    } else {
        0.0
    } * 4.0;
    let i = (f.floor() as usize).min(3);
    let w = f - i as f64;
    let (a, b) = (stops[i], stops[i + 1]);
    let m = |p: f64, q: f64| (p + (q - p) * w).round() as u8;
    RGBColor(m(a.0, b.0), m(a.1, b.1), m(a.2, b.2))
}

/// The label of the cell centred at `v` (an integer), empty between cells.
fn cell_label(labels: &[String], v: f64) -> String {
    let i = v.round();
    if (v - i).abs() < 1e-6 && i >= 0.0 {
        labels.get(i as usize).cloned().unwrap_or_default()
    } else {
        String::new()
    }
}

impl Drawable for GridMap {
    fn size(&self) -> (u32, u32) {
        (1000, 700)
    }
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let e = |x: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {x}");
        root.fill(&WHITE).map_err(e)?;
        let (nx, ny) = (self.xs.len(), self.ys.len());
        let vals: Vec<f64> = self
            .cells
            .iter()
            .filter_map(|c| c.2.as_ref().ok().copied())
            .filter(|v| v.is_finite())
            .collect();
        let log = !vals.is_empty() && vals.iter().all(|v| *v > 0.0);
        let tr = |v: f64| if log { v.log10() } else { v };
        let lo = vals.iter().map(|v| tr(*v)).fold(f64::INFINITY, f64::min);
        let hi = vals
            .iter()
            .map(|v| tr(*v))
            .fold(f64::NEG_INFINITY, f64::max);
        let (xs, ys) = (&self.xs, &self.ys);
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, (FONT, 20))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(90)
            .build_cartesian_2d(-0.5..nx as f64 - 0.5, -0.5..ny as f64 - 0.5)
            .map_err(e)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(nx.min(30))
            .y_labels(ny.min(30))
            // Cells are centred on integers; a tick away from one has no label.
            .x_label_formatter(&|v| cell_label(xs, *v))
            .y_label_formatter(&|v| cell_label(ys, *v))
            .x_desc(self.x_key.as_str())
            .y_desc(self.y_key.as_str())
            .label_style((FONT, 14))
            .draw()
            .map_err(e)?;
        for (i, j, v) in &self.cells {
            let (x0, y0) = (*i as f64 - 0.5, *j as f64 - 0.5);
            let (fill, label) = match v {
                Ok(m) if m.is_finite() => {
                    let f = if hi > lo {
                        (tr(*m) - lo) / (hi - lo)
                    } else {
                        0.5
                    };
                    (scale(f), format!("{m:.3e}"))
                }
                Ok(_) => (RGBColor(200, 200, 200), "n/a".to_string()),
                Err(why) => (RGBColor(230, 230, 230), format!("x {why}")),
            };
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                    fill.filled(),
                )))
                .map_err(e)?;
            let dark =
                matches!(v, Ok(m) if m.is_finite() && hi > lo && (tr(*m) - lo) / (hi - lo) < 0.6);
            let color = if dark { WHITE } else { BLACK };
            chart
                .draw_series(std::iter::once(Text::new(
                    label,
                    (x0 + 0.08, y0 + 0.55),
                    (FONT, 13).into_font().color(&color),
                )))
                .map_err(e)?;
        }
        root.present().map_err(e)?;
        Ok(())
    }
}

/// Histograms of metrics over the completed runs.
struct Histograms {
    title: String,
    panels: Vec<(String, Vec<f64>)>,
}

impl Drawable for Histograms {
    fn size(&self) -> (u32, u32) {
        (1000, 260 * self.panels.len().max(1) as u32 + 50)
    }
    fn draw_on<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let e = |x: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {x}");
        root.fill(&WHITE).map_err(e)?;
        let root = root.titled(&self.title, (FONT, 18)).map_err(e)?;
        let areas = root.split_evenly((self.panels.len().max(1), 1));
        for ((name, vals), area) in self.panels.iter().zip(areas) {
            let v: Vec<f64> = vals.iter().copied().filter(|x| x.is_finite()).collect();
            let (lo, hi) = v
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                    (a.min(*x), b.max(*x))
                });
            let (lo, hi) = if v.is_empty() {
                (0.0, 1.0)
            } else if hi > lo {
                (lo, hi)
            } else {
                (
                    lo - 0.5 * lo.abs().max(1e-12),
                    hi + 0.5 * hi.abs().max(1e-12),
                )
            };
            let bins = 20usize;
            let w = (hi - lo) / bins as f64;
            let mut counts = vec![0usize; bins];
            for x in &v {
                let b = (((x - lo) / w).floor() as usize).min(bins - 1);
                counts[b] += 1;
            }
            let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 1.1;
            // Typeset ticks (`2×10⁻²`, minus signs), with the digits that tell them apart.
            let (span, mag) = (hi - lo, lo.abs().max(hi.abs()));
            let mut chart = ChartBuilder::on(&area)
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(60)
                .build_cartesian_2d(lo..hi, 0.0..top)
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc(format!("{name} ({} completed runs)", v.len()))
                .y_desc("runs")
                .x_label_formatter(&|x| crate::figures::axis::tick(*x, span, mag, false))
                .y_label_formatter(&|y| crate::figures::axis::tick(*y, top, top, false))
                .label_style((FONT, 13))
                .draw()
                .map_err(e)?;
            chart
                .draw_series(counts.iter().enumerate().map(|(b, &c)| {
                    let x0 = lo + b as f64 * w;
                    Rectangle::new([(x0, 0.0), (x0 + w, c as f64)], COLORS[0].mix(0.7).filled())
                }))
                .map_err(e)?;
        }
        root.present().map_err(e)?;
        Ok(())
    }
}

/// Writes the figures of a sweep into `dir/figures/`; returns the files' stems.
pub fn write_figures(dir: &Path, csv: &str, metric: &str) -> Result<Vec<PathBuf>> {
    let t = Table::parse(csv);
    let Some(status) = t.col("status") else {
        return Ok(Vec::new());
    };
    let stop = t.col("stop_reason");
    let mcol = t
        .col(metric)
        .ok_or_else(|| anyhow!("--metric {metric}: runs.csv has no such column"))?;
    let figdir = crate::files::subdir(dir, "figures")?;
    let mut written = Vec::new();
    let keys = t.keys();
    let done = |r: &Vec<String>| r.get(status).is_some_and(|s| s == "completed");
    let held = |r: &Vec<String>| {
        done(r)
            && t.col("funnel_held")
                .and_then(|c| r.get(c))
                .is_some_and(|v| v == "true")
    };
    let n = t.rows.len();
    let ok = t.rows.iter().filter(|r| held(r)).count();
    let (wl, wh) = wilson(ok, n);
    let rate = format!(
        "{ok} of {n} runs held the funnel to the end: {:.1} % (95 % interval {:.1}-{:.1} %)",
        100.0 * ok as f64 / n.max(1) as f64,
        100.0 * wl,
        100.0 * wh
    );
    let distinct = |c: usize| {
        let mut v: Vec<String> = Vec::new();
        for r in &t.rows {
            if let Some(x) = r.get(c)
                && !v.contains(x)
            {
                v.push(x.clone());
            }
        }
        v
    };
    if keys.len() == 2 {
        let (xs, ys) = (distinct(keys[0]), distinct(keys[1]));
        if xs.len() * ys.len() == n {
            let cells = t
                .rows
                .iter()
                .map(|r| {
                    let i = xs
                        .iter()
                        .position(|x| Some(x) == r.get(keys[0]))
                        .unwrap_or(0);
                    let j = ys
                        .iter()
                        .position(|y| Some(y) == r.get(keys[1]))
                        .unwrap_or(0);
                    let v = if done(r) {
                        Ok(r.get(mcol)
                            .and_then(|s| s.parse::<f64>().ok())
                            .unwrap_or(f64::NAN))
                    } else {
                        let why = stop
                            .and_then(|c| r.get(c))
                            .filter(|s| !s.is_empty())
                            .map_or_else(|| r[status].clone(), |s| s.chars().take(28).collect());
                        Err(why)
                    };
                    (i, j, v)
                })
                .collect();
            let map = GridMap {
                title: format!("{metric} (x: stop reason); {rate}"),
                x_key: t.header[keys[0]].clone(),
                y_key: t.header[keys[1]].clone(),
                xs,
                ys,
                cells,
            };
            // The metric in a file name: every character but letters, digits, '_' and '-'
            // as '_' (a dot would be cut as an extension, and two metrics would collide).
            let safe: String = metric
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                        c
                    } else {
                        '_'
                    }
                })
                .collect();
            let stem = figdir.join(format!("map_{safe}"));
            write(&map, &stem, Default::default())?;
            written.push(stem);
            return Ok(written);
        }
    }
    let mut names = vec![metric.to_string()];
    for h in &t.header {
        if (h == "max_abs_u" || h.starts_with("constraint_margin_")) && !names.contains(h) {
            names.push(h.clone());
        }
    }
    let panels = names
        .iter()
        .filter_map(|name| {
            let c = t.col(name)?;
            let v = t
                .rows
                .iter()
                .filter(|r| done(r))
                .filter_map(|r| r.get(c).and_then(|s| s.parse::<f64>().ok()))
                .collect();
            Some((name.clone(), v))
        })
        .collect();
    let h = Histograms {
        title: rate,
        panels,
    };
    let stem = figdir.join("histograms");
    write(&h, &stem, Default::default())?;
    written.push(stem);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval() {
        let (lo, hi) = wilson(50, 100);
        assert!(
            (lo - 0.404).abs() < 2e-3 && (hi - 0.596).abs() < 2e-3,
            "{lo} {hi}"
        );
        assert_eq!(wilson(0, 10).0, 0.0);
        assert!(wilson(10, 10).1 == 1.0 && wilson(10, 10).0 > 0.69);
    }
}
