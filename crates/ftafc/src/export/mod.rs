//! The board's controller as C99 source, and FMI 2.0 co-simulation units around it
//! (`ftafc export`): the text only; the command line writes the files and runs the compiler.
//!
//! The C does what [`crate::board::Board::step`] does. Its evaluation is the engine's tape
//! ([`crate::controller::engine`]) written out as straight-line code, one statement per live
//! instruction, with the same admissibility checks in the same order; its performance
//! function, reference and actuator are those of the library, operation for operation, so that
//! in `double` its results are the library's to rounding (bit for bit where the library takes
//! the same path). Nothing in it allocates, keeps global mutable state or needs more than
//! `<math.h>` and `<stdint.h>`.

mod c;
mod closed_loop;
mod fmu;

pub use c::controller;
pub use closed_loop::{STEP_SIZE_UNDERFLOW, closed_loop};
pub use fmu::{FMI2_HEADERS, FmuKind, fmu_glue, model_description};

use crate::controller::Fault;
use thiserror::Error;

/// The flags the generated controller compiles with, warnings as errors (the export's own
/// compile and the tests use them).
pub const STRICT_FLAGS: [&str; 6] = [
    "-std=c99",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-pedantic",
    "-O2",
];

/// The real type of the generated code.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// `double`.
    #[default]
    F64,
    /// `float`.
    F32,
}

impl Precision {
    /// `"f64"` or `"f32"`.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }
    /// The C type.
    pub fn c_type(self) -> &'static str {
        match self {
            Precision::F64 => "double",
            Precision::F32 => "float",
        }
    }
    fn single(self) -> bool {
        self == Precision::F32
    }
}

/// Where the generated controller takes `y_d^(0..n)(t)` from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ReferenceMode {
    /// Computed in the C from the scenario's reference (its expression differentiated by
    /// truncated Taylor series).
    #[default]
    Compiled,
    /// Passed to `step` by the caller.
    Input,
}

/// How to generate the code.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Options {
    /// Prefix of every public C name and of the file names (a C identifier).
    pub prefix: String,
    /// The real type.
    pub precision: Precision,
    /// The reference's source.
    pub reference: ReferenceMode,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            prefix: "ftafc".into(),
            precision: Precision::F64,
            reference: ReferenceMode::Compiled,
        }
    }
}

/// A scenario the exporter cannot turn into code, with the scenario key concerned.
#[derive(Clone, Debug, Error, PartialEq)]
#[error("{key}: {message}")]
pub struct ExportError {
    /// Scenario key (`implementation.sample_time`), or the option (`--prefix`).
    pub key: String,
    /// What is wrong.
    pub message: String,
}

/// One generated C file pair.
#[derive(Clone, Debug, PartialEq)]
pub struct CFiles {
    /// Header name (`ftafc.h`).
    pub header_name: String,
    /// Header text.
    pub header: String,
    /// Source name (`ftafc.c`).
    pub source_name: String,
    /// Source text.
    pub source: String,
}

/// Status codes of the generated `step` and `evaluate` (and of the closed loop's `advance`).
pub mod status {
    /// The sample was computed.
    pub const OK: i32 = 0;
    /// `|z1| >= mu(t)`.
    pub const FUNNEL_EXIT: i32 = 1;
    /// `|x_i| >= k_ci` (`fault_index = i`).
    pub const STATE_CONSTRAINT: i32 = 2;
    /// `|alpha_i| >= k_c(i+1)` (`fault_index = i`).
    pub const VIRTUAL_CONTROL: i32 = 3;
    /// `|zeta|` beyond the largest for which `exp(zeta^2)` is finite.
    pub const NUSSBAUM_OVERFLOW: i32 = 4;
    /// A value stopped being finite (`fault_index` names which, see [`super::NON_FINITE`]).
    pub const NON_FINITE: i32 = 5;
}

/// What a [`status::NON_FINITE`] refers to: `fault_index = k` is entry `k - 1`.
pub const NON_FINITE: [&str; 10] = [
    "t",
    "reference",
    "x",
    "adaptive state",
    "z1",
    "alpha",
    "u",
    "adaptive law",
    "plant state",
    "plant dynamics",
];

/// The status code and `fault_index` the generated code reports for `fault`.
pub fn fault_code(fault: &Fault) -> (i32, i32) {
    match *fault {
        Fault::FunnelExit { .. } => (status::FUNNEL_EXIT, 0),
        Fault::StateConstraint { index, .. } => (status::STATE_CONSTRAINT, index as i32),
        Fault::VirtualControl { index, .. } => (status::VIRTUAL_CONTROL, index as i32),
        Fault::NussbaumOverflow { .. } => (status::NUSSBAUM_OVERFLOW, 0),
        Fault::NonFinite { what } => (
            status::NON_FINITE,
            NON_FINITE
                .iter()
                .position(|w| *w == what)
                .map_or(0, |p| p as i32 + 1),
        ),
        Fault::Length { .. } => (status::NON_FINITE, 0),
    }
}

/// Checks that `prefix` is a C identifier the exporter may use.
pub fn check_prefix(prefix: &str) -> Result<(), ExportError> {
    let ok = !prefix.is_empty()
        && prefix.len() <= 40
        && prefix
            .chars()
            .next()
            .is_some_and(|c| c.is_ascii_lowercase() || c == '_')
        && prefix
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        && !prefix.starts_with("ft_")
        && !prefix.starts_with("fmi");
    if ok {
        Ok(())
    } else {
        Err(ExportError {
            key: "--prefix".into(),
            message: format!(
                "'{prefix}' is not usable: a lower-case C identifier of at most 40 characters \
                 (letters, digits, '_'), not starting with 'ft_' or 'fmi'"
            ),
        })
    }
}

/// Keeps the helper functions of `library` (a C text of `static` functions, each starting at
/// a line `static ...`) that `code` uses, directly or through other kept helpers, in their
/// order: the generated file defines no function it does not call (`-Wunused-function`).
pub(crate) fn used_helpers(code: &str, library: &str) -> String {
    let mut chunks: Vec<(String, String)> = Vec::new();
    for line in library.lines() {
        if line.starts_with("static ") {
            let name = line
                .split('(')
                .next()
                .and_then(|head| head.split_whitespace().last())
                .unwrap_or("")
                .trim_start_matches('*')
                .to_string();
            chunks.push((name, String::new()));
        }
        if let Some((_, text)) = chunks.last_mut() {
            text.push_str(line);
            text.push('\n');
        }
    }
    let calls = |text: &str, name: &str| {
        text.match_indices(name).any(|(i, _)| {
            let before = text[..i].chars().next_back();
            let after = text[i + name.len()..].chars().next();
            !before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_') && after == Some('(')
        })
    };
    let mut keep = vec![false; chunks.len()];
    let mut changed = true;
    while changed {
        changed = false;
        for i in 0..chunks.len() {
            if keep[i] {
                continue;
            }
            let name = &chunks[i].0;
            // Another kept helper's text names it only by calling it (its own header
            // names itself).
            let used = calls(code, name)
                || (0..chunks.len()).any(|j| keep[j] && j != i && calls(&chunks[j].1, name));
            if used {
                keep[i] = true;
                changed = true;
            }
        }
    }
    chunks
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|((_, t), _)| t.as_str())
        .collect::<Vec<_>>()
        .join("")
}

/// A deterministic GUID for an FMU from its generated text (FNV-1a, 128 bits).
pub(crate) fn guid(text: &str) -> String {
    let mut h: u128 = 0x6c62272e07bb014262b821756295c58d;
    for b in text.bytes() {
        h ^= b as u128;
        h = h.wrapping_mul(0x0000000001000000000000000000013B);
    }
    let x = format!("{h:032x}");
    format!(
        "{{{}-{}-{}-{}-{}}}",
        &x[0..8],
        &x[8..12],
        &x[12..16],
        &x[16..20],
        &x[20..32]
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn helpers_are_kept_only_when_called() {
        let lib = "static int a(int x) { return x; }\nstatic int b(int x)\n{\n    return a(x);\n}\nstatic int ab(int x) { return x; }\n";
        assert_eq!(used_helpers("y = b(1);", lib).lines().count(), 5);
        assert!(used_helpers("y = b(1);", lib).contains("static int a("));
        assert!(!used_helpers("y = b(1);", lib).contains("ab("));
        assert_eq!(
            used_helpers("y = ab(1);", lib),
            "static int ab(int x) { return x; }\n"
        );
        assert_eq!(used_helpers("y = 1;", lib), "");
    }

    #[test]
    fn prefixes_and_fault_codes() {
        assert!(check_prefix("ftafc").is_ok());
        assert!(check_prefix("arm_2").is_ok());
        for bad in ["", "2arm", "Arm", "a-b", "ft_x", "fmi2x", &"a".repeat(41)] {
            assert!(check_prefix(bad).is_err(), "{bad}");
        }
        assert_eq!(
            fault_code(&Fault::NonFinite {
                what: "adaptive law"
            }),
            (status::NON_FINITE, 8)
        );
        assert_eq!(
            fault_code(&Fault::StateConstraint {
                index: 2,
                value: 9.0,
                bound: 8.0
            }),
            (status::STATE_CONSTRAINT, 2)
        );
        assert_eq!(guid("a"), guid("a"));
        assert_ne!(guid("a"), guid("b"));
    }
}
