//! The columns of `trajectory.csv` (and of the Python result's table) as a type: which signals
//! a run has, where each lies in a row, and what each column is called. The CSV writer, the
//! figures and Python name and find columns through it, so no front end spells `alpha{i}`
//! itself.

use crate::sim::closed_loop::{Sample, Trajectory};
use std::ops::Range;

/// A signal of the closed loop, as written in a run's table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Signal {
    /// Time `t`.
    T,
    /// The plant state `x_1..x_n`.
    X,
    /// The reference `y_d(t)`.
    Yd,
    /// The tracking error `z_1 = x_1 - y_d`.
    Z1,
    /// The performance function `mu(t)`.
    Mu,
    /// The transformed error `e = z_1 / mu`.
    E,
    /// The virtual controls `alpha_1..alpha_{n-1}`.
    Alpha,
    /// The errors `z_2..z_n` (`z_i = x_i - alpha_{i-1}`).
    Z,
    /// The input `u` (of a sampled run: as applied).
    U,
    /// The controller's command before the actuator (where the actuator can change it).
    UCmd,
    /// The measured state (where it can differ from the true one).
    Xm,
    /// The adaptive parameters `thetahat_1..thetahat_n`.
    Theta,
    /// The Nussbaum argument `zeta`.
    Zeta,
    /// The Nussbaum gain `N(zeta)`.
    Nussbaum,
}

impl Signal {
    /// Every signal, in the order of the columns.
    pub const ALL: [Signal; 14] = [
        Signal::T,
        Signal::X,
        Signal::Yd,
        Signal::Z1,
        Signal::Mu,
        Signal::E,
        Signal::Alpha,
        Signal::Z,
        Signal::U,
        Signal::UCmd,
        Signal::Xm,
        Signal::Theta,
        Signal::Zeta,
        Signal::Nussbaum,
    ];

    /// The column's name stem (`x` of `x1`, `alpha` of `alpha2`, `u` of `u`).
    pub fn stem(self) -> &'static str {
        match self {
            Signal::T => "t",
            Signal::X => "x",
            Signal::Yd => "yd",
            Signal::Z1 => "z1",
            Signal::Mu => "mu",
            Signal::E => "e",
            Signal::Alpha => "alpha",
            Signal::Z => "z",
            Signal::U => "u",
            Signal::UCmd => "u_cmd",
            Signal::Xm => "xm",
            Signal::Theta => "theta",
            Signal::Zeta => "zeta",
            Signal::Nussbaum => "N",
        }
    }

    /// Whether the signal has one column per index (`x1..xn`) rather than one.
    pub fn indexed(self) -> bool {
        matches!(
            self,
            Signal::X | Signal::Alpha | Signal::Z | Signal::Xm | Signal::Theta
        )
    }

    /// The indices (paper's numbering, from 1) of an order-`n` plant's columns of the signal.
    pub fn indices(self, n: usize) -> Range<usize> {
        match self {
            Signal::X | Signal::Xm | Signal::Theta => 1..n + 1,
            Signal::Alpha => 1..n,
            Signal::Z => 2..n + 1,
            _ => 0..1,
        }
    }

    /// The name of the column of index `i` (`Signal::X.column(2)` is `x2`; an unindexed
    /// signal ignores `i`).
    pub fn column(self, i: usize) -> String {
        if self.indexed() {
            format!("{}{i}", self.stem())
        } else {
            self.stem().to_string()
        }
    }
}

/// The layout of a run's table: the order `n`, and which optional signals it has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// Order of the plant.
    pub n: usize,
    /// `u_cmd`, where the actuator can clip or delay the command.
    pub u_cmd: bool,
    /// `xm1..xmn`, where the measured state can differ from the true one (sampled runs).
    pub measured: bool,
    /// `zeta` and `N`, for the Nussbaum controller.
    pub nussbaum: bool,
}

impl Layout {
    /// The layout of `traj`'s table.
    pub fn of(traj: &Trajectory) -> Layout {
        let imp = traj.options.implementation.as_ref();
        Layout {
            n: traj.n,
            u_cmd: imp.is_some_and(|i| {
                i.limits_input() || i.delay != crate::sim::implementation::Delay::None
            }),
            measured: imp.is_some_and(|i| i.measures_inexactly()),
            nussbaum: traj.nussbaum,
        }
    }

    /// Whether the table has the signal.
    pub fn has(&self, s: Signal) -> bool {
        match s {
            Signal::UCmd => self.u_cmd,
            Signal::Xm => self.measured,
            Signal::Zeta | Signal::Nussbaum => self.nussbaum,
            _ => true,
        }
    }

    /// The signals of the table, in column order.
    pub fn signals(&self) -> impl Iterator<Item = Signal> + '_ {
        Signal::ALL.into_iter().filter(|&s| self.has(s))
    }

    /// The columns of the signal in a row (empty where the table does not have it).
    pub fn range(&self, s: Signal) -> Range<usize> {
        let mut at = 0;
        for t in self.signals() {
            let w = t.indices(self.n).len();
            if t == s {
                return at..at + w;
            }
            at += w;
        }
        at..at
    }

    /// The column of the signal's index `i` (from 1; ignored for an unindexed signal), if the
    /// table has it.
    pub fn column(&self, s: Signal, i: usize) -> Option<usize> {
        let r = self.range(s);
        let ix = s.indices(self.n);
        let k = if s.indexed() {
            ix.contains(&i).then(|| i - ix.start)?
        } else {
            0
        };
        (k < r.len()).then_some(r.start + k)
    }

    /// Number of columns.
    pub fn width(&self) -> usize {
        self.signals().map(|s| s.indices(self.n).len()).sum()
    }

    /// The column names: `t, x1..xn, yd, z1, mu, e, alpha1..alpha{n-1}, z2..zn, u`, then
    /// `u_cmd` and `xm1..xmn` where the table has them, `theta1..thetan`, then `zeta, N` for
    /// the Nussbaum controller.
    pub fn header(&self) -> Vec<String> {
        self.signals()
            .flat_map(|s| s.indices(self.n).map(move |i| s.column(i)))
            .collect()
    }

    /// The values of one output row, appended to `out` in column order.
    pub fn row(&self, s: &Sample, out: &mut Vec<f64>) {
        let n = self.n;
        for sig in self.signals() {
            match sig {
                Signal::T => out.push(s.t),
                Signal::X => out.extend_from_slice(&s.x[..n]),
                Signal::Yd => out.push(s.yd),
                Signal::Z1 => out.push(s.z[0]),
                Signal::Mu => out.push(s.mu),
                Signal::E => out.push(s.e),
                Signal::Alpha => out.extend_from_slice(&s.alpha[..n - 1]),
                Signal::Z => out.extend_from_slice(&s.z[1..n]),
                Signal::U => out.push(s.u),
                Signal::UCmd => out.push(s.u_cmd),
                Signal::Xm => out.extend_from_slice(&s.xm[..n]),
                Signal::Theta => out.extend_from_slice(&s.theta[..n]),
                Signal::Zeta => out.push(s.zeta),
                Signal::Nussbaum => out.push(s.nussbaum),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The header, the ranges and the row agree for every combination of optional signals and
    /// every order: each named column holds the value the name says.
    #[test]
    fn names_ranges_and_rows_agree() {
        for n in 2..=crate::scalar::MAX_ORDER {
            for bits in 0..8u8 {
                let l = Layout {
                    n,
                    u_cmd: bits & 1 != 0,
                    measured: bits & 2 != 0,
                    nussbaum: bits & 4 != 0,
                };
                let h = l.header();
                assert_eq!(h.len(), l.width());
                let mut s = Sample {
                    t: 0.5,
                    x: [0.0; crate::scalar::MAX_ORDER],
                    yd: 7.0,
                    mu: 8.0,
                    e: 9.0,
                    alpha: [0.0; crate::scalar::MAX_ORDER],
                    z: [0.0; crate::scalar::MAX_ORDER],
                    u: 10.0,
                    u_cmd: 11.0,
                    xm: [0.0; crate::scalar::MAX_ORDER],
                    theta: [0.0; crate::scalar::MAX_ORDER],
                    zeta: 12.0,
                    nussbaum: 13.0,
                };
                for i in 0..n {
                    s.x[i] = 100.0 + i as f64;
                    s.alpha[i] = 200.0 + i as f64;
                    s.z[i] = 300.0 + i as f64;
                    s.xm[i] = 400.0 + i as f64;
                    s.theta[i] = 500.0 + i as f64;
                }
                let mut row = Vec::new();
                l.row(&s, &mut row);
                assert_eq!(row.len(), h.len());
                let expect = |name: &str| -> f64 {
                    let idx = |p: &str| name[p.len()..].parse::<usize>().unwrap() - 1;
                    match name {
                        "t" => 0.5,
                        "yd" => 7.0,
                        "z1" => 300.0,
                        "mu" => 8.0,
                        "e" => 9.0,
                        "u" => 10.0,
                        "u_cmd" => 11.0,
                        "zeta" => 12.0,
                        "N" => 13.0,
                        _ if name.starts_with("xm") => s.xm[idx("xm")],
                        _ if name.starts_with("x") => s.x[idx("x")],
                        _ if name.starts_with("alpha") => s.alpha[idx("alpha")],
                        _ if name.starts_with("z") => s.z[idx("z")],
                        _ if name.starts_with("theta") => s.theta[idx("theta")],
                        _ => panic!("unexpected column {name}"),
                    }
                };
                for (c, name) in h.iter().enumerate() {
                    assert_eq!(row[c], expect(name), "{name} in {h:?}");
                }
                for sig in Signal::ALL {
                    let r = l.range(sig);
                    assert_eq!(r.is_empty(), !l.has(sig));
                    for i in sig.indices(n) {
                        match l.column(sig, i) {
                            Some(c) => assert_eq!(h[c], sig.column(i)),
                            None => assert!(!l.has(sig)),
                        }
                    }
                    assert_eq!(l.column(sig, n + 1).is_some(), !sig.indexed() && l.has(sig));
                }
            }
        }
    }
}
