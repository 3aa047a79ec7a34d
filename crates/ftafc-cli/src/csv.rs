//! The one CSV reader of the command line, for the files ftafc writes (`trajectory.csv`,
//! `conditioning.csv`, `runs.csv`, `compare.csv`): comma-separated fields, a field in `"..."`
//! when it holds a comma or a quote, `""` for a quote inside it (RFC 4180, one record a line:
//! ftafc never writes a line break inside a field).

use std::borrow::Cow;

/// The fields of one line, unquoted. A line without a quote (every numeric table) is split at
/// its commas without copying.
pub fn fields(line: &str) -> Vec<Cow<'_, str>> {
    if !line.contains('"') {
        return line.split(',').map(Cow::Borrowed).collect();
    }
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => out.push(Cow::Owned(std::mem::take(&mut cur))),
            (c, _) => cur.push(c),
        }
    }
    out.push(Cow::Owned(cur));
    out
}

/// [`fields`] as owned strings.
pub fn owned_fields(line: &str) -> Vec<String> {
    fields(line).into_iter().map(Cow::into_owned).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoted_fields_keep_their_commas_and_quotes() {
        assert_eq!(owned_fields("1,\"a, \"\"b\"\"\",c"), ["1", "a, \"b\"", "c"]);
        assert_eq!(owned_fields("0.5,1e-3,-2"), ["0.5", "1e-3", "-2"]);
        assert_eq!(owned_fields(""), [""]);
        assert_eq!(owned_fields("a,,\"\""), ["a", "", ""]);
    }

    #[test]
    fn what_ftafc_writes_reads_back() {
        for v in ["max(t, 0)", "say \"hi\"", "plain", ""] {
            let line = format!("3,{},x", ftafc::sweep::csv_field(v));
            assert_eq!(owned_fields(&line), ["3", v, "x"], "{line}");
        }
    }
}
