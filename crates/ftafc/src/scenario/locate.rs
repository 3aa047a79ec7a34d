//! Places in a scenario file: the line and column of an offset, the key at an offset, the
//! place of a key, and the error of a value found out of range after parsing.

use super::*;

/// 1-based line and column (in characters) of byte `offset` of `text`.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

/// The key path at byte `offset`: the enclosing `[table]` header and the key of that line.
pub(super) fn key_at(text: &str, offset: usize) -> String {
    let offset = offset.min(text.len());
    let line_start = text[..offset].rfind('\n').map_or(0, |p| p + 1);
    let line_end = text[offset..].find('\n').map_or(text.len(), |p| offset + p);
    let line = &text[line_start..line_end];
    let mut header = String::new();
    for l in text[..line_start].lines().rev() {
        let l = l.trim();
        if l.starts_with('[') {
            header = l.trim_matches(|c| c == '[' || c == ']').trim().to_string();
            break;
        }
    }
    let trimmed = line.trim();
    if trimmed.starts_with('[') {
        return trimmed
            .trim_matches(|c| c == '[' || c == ']')
            .trim()
            .to_string();
    }
    let key = trimmed
        .split_once('=')
        .map(|(k, _)| k.trim().trim_matches('"').to_string())
        .filter(|k| !k.is_empty() && !k.contains(' '));
    match (header.is_empty(), key) {
        (true, Some(k)) => k,
        (false, Some(k)) => format!("{header}.{k}"),
        (_, None) => header,
    }
}

/// Places a check line without a place of its own at its key (`plant.f` for the plant).
pub fn place(text: &str, l: &mut CheckLine) {
    if l.location.is_none() {
        let key = if l.key == "plant" {
            "plant.f"
        } else {
            l.key.as_str()
        };
        l.location = locate_key(text, key).or_else(|| locate_entry(text, key));
    }
}

/// The 1-based line and column of the entry `key` of a list (`"plant.f[2]"`) in `text`: where
/// its value starts.
pub fn locate_entry(text: &str, key: &str) -> Option<(usize, usize)> {
    let (path, Some(i)) = crate::scenario::sweep::split_key(key).ok()? else {
        return None;
    };
    let doc = toml_edit::Document::parse(text).ok()?;
    let mut item = doc.as_item();
    for p in &path {
        item = item.as_table_like()?.get(p)?;
    }
    let span = item.as_array()?.get(i - 1)?.span()?;
    Some(line_col(text, span.start))
}

/// The 1-based line and column of `key` (`"feasibility.k_bounds"`: a table and a key in it) in
/// `text`, for errors found after parsing.
pub fn locate_key(text: &str, key: &str) -> Option<(usize, usize)> {
    let (table, name) = key.rsplit_once('.')?;
    let mut in_table = false;
    for (i, line) in text.lines().enumerate() {
        let l = line.trim_start();
        if l.starts_with('[') {
            in_table = l.trim_matches(|c| c == '[' || c == ']' || c == ' ') == table;
            continue;
        }
        if in_table
            && let Some(rest) = l.strip_prefix(name)
            && rest.trim_start().starts_with('=')
        {
            return Some((i + 1, line.len() - l.len() + 1));
        }
    }
    None
}

/// A value out of range at a dotted key, found after parsing (the caller locates the key in the
/// file with [`locate_key`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct KeyError {
    /// The dotted key (`feasibility.e_max`).
    pub key: String,
    /// What is wrong.
    pub message: String,
}
