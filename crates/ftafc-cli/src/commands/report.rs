//! `ftafc report DIR`: the report page of a run folder.

use crate::figures::RunData;
use crate::html;
use anyhow::Result;
use std::path::Path;

/// `ftafc report DIR`: writes `DIR/report.html`.
pub fn write_report(dir: &Path) -> Result<u8> {
    let data = RunData::load(dir)?;
    let run = html::Run::read(dir, data)?;
    let page = html::report(&[run], None)?;
    let path = dir.join("report.html");
    crate::files::write_atomic(&path, page.as_bytes())?;
    say!("wrote {} ({} bytes)", path.display(), page.len());
    Ok(0)
}
