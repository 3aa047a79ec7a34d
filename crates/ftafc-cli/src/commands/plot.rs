//! `ftafc plot DIR`: the figures of a past run, redrawn from its files.

use crate::figures::{self, RunData};
use crate::files;
use anyhow::Result;
use std::path::Path;

/// The file stem of each figure kind in a run's `figures/` folder: the name `run` gives it
/// (`tracking_error`), or the name `reproduce` gave it (`fig01_tracking_error`) where the
/// folder holds one, so `plot` redraws a folder under the names it already has.
fn stems(figdir: &Path) -> impl Fn(figures::Kind) -> Option<String> {
    let mut found: Vec<String> = std::fs::read_dir(figdir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter_map(|e| {
                    let p = e.path();
                    if !["svg", "png", "pdf"]
                        .iter()
                        .any(|x| p.extension() == Some(x.as_ref()))
                    {
                        return None;
                    }
                    Some(p.file_stem()?.to_string_lossy().into_owned())
                })
                .collect()
        })
        .unwrap_or_default();
    found.sort();
    found.dedup();
    move |k: figures::Kind| {
        let stem = k.stem();
        let named = found
            .iter()
            .find(|f| f.as_str() == stem || f.ends_with(&format!("_{stem}")))
            .cloned();
        Some(named.unwrap_or_else(|| stem.to_string()))
    }
}

/// `ftafc plot DIR [--out DIR/figures]`.
pub fn plot(dir: &Path, out: Option<&Path>, figs: &figures::FigureArgs) -> Result<u8> {
    let data = RunData::load(dir)?;
    // As the run drew them: the [figures] table of its scenario, under the flags.
    let cfg = crate::read(&dir.join("scenario.toml"))
        .ok()
        .and_then(|t| ftafc::scenario::figures_config(&t))
        .unwrap_or_default();
    let (look, formats) = figs.resolve(&cfg);
    let out = match out {
        Some(o) => o.to_path_buf(),
        None => files::subdir(dir, "figures")?,
    };
    let _lock = files::prepare_out(&out, None, &[])?;
    let figs = figures::figures(&data, look);
    figures::write_all(&figs, &out, formats, stems(&dir.join("figures")))?;
    say!(
        "{}: {} figures redrawn into {}",
        ftafc::value::Cut(&data.name, 200),
        figs.len(),
        out.display()
    );
    Ok(0)
}
