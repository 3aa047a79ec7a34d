//! The plant class (docs/method.md §1): a pure-feedback system
//! `x_i' = f_i(x_1..x_{i+1}) + d_i(t)`, `x_n' = f_n(x, u) + d_n(t)`, `y = x_1`,
//! and the paper's two examples (docs/method.md §9).

use crate::scalar::Scalar;

/// A pure-feedback plant, written once over the scalar so the stiff solver gets exact
/// Jacobians (and the assumption check exact `g_i = df_i/dx_{i+1}`).
pub trait Plant {
    /// Order `n`.
    fn order(&self) -> usize;
    /// Writes `f(t, x, u)` (without the disturbance) into `dx` (`n` entries).
    fn f<D: Scalar>(&self, t: f64, x: &[D], u: D, dx: &mut [D]);
    /// Writes the disturbance `d(t)` into `d` (`n` entries).
    fn disturbance(&self, t: f64, d: &mut [f64]);
    /// Writes `x' = f(t, x, u) + d(t)` into `dx` (`n` entries).
    fn dynamics<D: Scalar>(&self, t: f64, x: &[D], u: D, dx: &mut [D]) {
        let mut d = [0.0; crate::scalar::MAX_ORDER];
        self.disturbance(t, &mut d[..self.order()]);
        self.dynamics_with(t, x, u, &d, dx);
    }
    /// [`Plant::dynamics`] with the disturbance `d = d(t)` already known (`n` entries used): a
    /// loop evaluating the plant many times at one instant forms `d(t)` once.
    fn dynamics_with<D: Scalar>(&self, t: f64, x: &[D], u: D, d: &[f64], dx: &mut [D]) {
        self.f(t, x, u, dx);
        for i in 0..self.order() {
            dx[i] += d[i];
        }
    }
    /// A short name for reports.
    fn name(&self) -> &str;
}

/// Example 1 of the paper (docs/method.md §9):
/// `x1' = 0.1 x1 + x2 + 0.5 cos t`, `x2' = 0.1 x1 x2 - 0.2 x1 + (1 + x1^2) u + 0.5 cos 10t`.
#[derive(Clone, Copy, Debug, Default)]
pub struct PaperExample1;

impl Plant for PaperExample1 {
    fn order(&self) -> usize {
        2
    }
    fn f<D: Scalar>(&self, _t: f64, x: &[D], u: D, dx: &mut [D]) {
        let (x1, x2) = (x[0], x[1]);
        dx[0] = x1 * 0.1 + x2;
        dx[1] = x1 * x2 * 0.1 - x1 * 0.2 + (x1 * x1 + 1.0) * u;
    }
    fn disturbance(&self, t: f64, d: &mut [f64]) {
        d[0] = 0.5 * t.cos();
        d[1] = 0.5 * (10.0 * t).cos();
    }
    fn name(&self) -> &str {
        "paper-example-1"
    }
}

/// Example 2 of the paper, the inverted pendulum (docs/method.md §9), with `g = 9.8`, `m = 0.1`,
/// `m_c = 1`, `l = 0.5`. Its control gain `cos x1 / ((m + m_c) D)` is positive on the
/// constraint box, but the paper controls it with the Nussbaum gain as if its sign were unknown.
#[derive(Clone, Copy, Debug)]
pub struct InvertedPendulum {
    /// Gravity `g`.
    pub g: f64,
    /// Pole mass `m`.
    pub m: f64,
    /// Cart mass `m_c`.
    pub m_c: f64,
    /// Half pole length `l`.
    pub l: f64,
}

impl Default for InvertedPendulum {
    fn default() -> Self {
        InvertedPendulum {
            g: 9.8,
            m: 0.1,
            m_c: 1.0,
            l: 0.5,
        }
    }
}

impl Plant for InvertedPendulum {
    fn order(&self) -> usize {
        2
    }
    fn f<D: Scalar>(&self, _t: f64, x: &[D], u: D, dx: &mut [D]) {
        let (x1, x2) = (x[0], x[1]);
        let mt = self.m + self.m_c;
        let (s, c) = x1.sin_cos();
        let den = (-(c * c) * (self.m / mt) + 4.0 / 3.0) * self.l;
        dx[0] = x2;
        dx[1] = (s * self.g - x2 * x2 * c * s * (self.m * self.l / mt)) / den + c / mt / den * u;
    }
    fn disturbance(&self, t: f64, d: &mut [f64]) {
        d[0] = 0.05 * t.cos();
        d[1] = 0.05 * (10.0 * t).cos();
    }
    fn name(&self) -> &str {
        "paper-example-2"
    }
}

use crate::model::expr::{Expr, ExprError, Symbols};

/// Where an expression plant is wrong: which list (`"f"` or `"disturbance"`), which row
/// (0-based) and the expression error with its column.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("plant.{list}[{}]: {error}", row + 1)]
pub struct ExprPlantError {
    /// `"f"` or `"disturbance"`.
    pub list: &'static str,
    /// Row, 0-based.
    pub row: usize,
    /// The error, with its column.
    pub error: ExprError,
}

/// A plant written as expressions: `f[i]` may use `t`, `x1..x(i+1)` (pure-feedback form) and,
/// in the last row only, `u`; `disturbance[i]` may use `t`. Named constants are substituted.
#[derive(Clone, Debug, PartialEq)]
pub struct ExprPlant {
    n: usize,
    f: Vec<Expr>,
    d: Vec<Option<Expr>>,
}

impl ExprPlant {
    /// Variable slots of `f`: `t, x1..xn, u`.
    pub fn variable_names(n: usize) -> Vec<String> {
        let mut v = vec!["t".to_string()];
        v.extend((1..=n).map(|i| format!("x{i}")));
        v.push("u".into());
        v
    }

    /// Parses the rows; checks the pure-feedback structure.
    pub fn new(
        f: &[String],
        disturbance: &[String],
        constants: &[(String, f64)],
    ) -> Result<ExprPlant, ExprPlantError> {
        let n = f.len();
        let names = Self::variable_names(n);
        let sym = Symbols {
            variables: &names,
            constants,
        };
        let mut rows = Vec::with_capacity(n);
        for (i, src) in f.iter().enumerate() {
            let e = Expr::parse(src, &sym).map_err(|mut error| {
                // The variables this row may use, not every slot of the plant.
                if let Some(rest) = error.message.strip_prefix("unknown variable ")
                    && let Some((name, _)) = rest.split_once(" (known here:")
                {
                    let mut known = vec!["t".to_string()];
                    known.extend((1..=(i + 2).min(n)).map(|j| format!("x{j}")));
                    if i + 1 == n {
                        known.push("u".into());
                    }
                    error.message =
                        format!("unknown variable {name} (known here: {})", known.join(", "));
                }
                ExprPlantError {
                    list: "f",
                    row: i,
                    error,
                }
            })?;
            // Row i (0-based) is f_{i+1}: it may use x1..x(i+2); u only in the last row.
            for j in (i + 3)..=n {
                if e.uses(j) {
                    let name = format!("x{j}");
                    return Err(ExprPlantError {
                        list: "f",
                        row: i,
                        error: ExprError {
                            column: e.column_of(&name).unwrap_or(1),
                            message: format!(
                                "'{name}' is beyond x{}: f{} may use only t and x1..x{} (pure-feedback form)",
                                i + 2,
                                i + 1,
                                i + 2
                            ),
                        },
                    });
                }
            }
            if i + 1 < n && e.uses(n + 1) {
                return Err(ExprPlantError {
                    list: "f",
                    row: i,
                    error: ExprError {
                        column: e.column_of("u").unwrap_or(1),
                        message: format!(
                            "'u' may appear only in the last row f{n}, not in f{}",
                            i + 1
                        ),
                    },
                });
            }
            rows.push(e);
        }
        let tnames = vec!["t".to_string()];
        let tsym = Symbols {
            variables: &tnames,
            constants,
        };
        let mut d = vec![None; n];
        for (i, src) in disturbance.iter().enumerate().take(n) {
            d[i] = Some(Expr::parse(src, &tsym).map_err(|error| ExprPlantError {
                list: "disturbance",
                row: i,
                error,
            })?);
        }
        Ok(ExprPlant { n, f: rows, d })
    }
}

impl ExprPlant {
    /// The rows `f_1..f_n` (slots `t, x1..xn, u`).
    pub(crate) fn rows(&self) -> &[Expr] {
        &self.f
    }
    /// The disturbances `d_1..d_n` (slot `t`; none: zero).
    pub(crate) fn disturbances(&self) -> &[Option<Expr>] {
        &self.d
    }
}

impl Plant for ExprPlant {
    fn order(&self) -> usize {
        self.n
    }
    fn f<D: Scalar>(&self, t: f64, x: &[D], u: D, dx: &mut [D]) {
        let mut vars = [D::from(0.0); crate::scalar::MAX_ORDER + 2];
        vars[0] = D::from(t);
        vars[1..=self.n].copy_from_slice(&x[..self.n]);
        vars[self.n + 1] = u;
        for i in 0..self.n {
            dx[i] = self.f[i].eval(&vars[..self.n + 2]);
        }
    }
    fn disturbance(&self, t: f64, d: &mut [f64]) {
        for i in 0..self.n {
            d[i] = self.d[i].as_ref().map_or(0.0, |e| e.eval(&[t]));
        }
    }
    fn name(&self) -> &str {
        "expression"
    }
}

/// The rates of a plant computed outside the library (a Python function, say), in `f64` only:
/// `x' = F(t, x, u)` with the disturbance included, and its first derivatives.
pub trait PlantRates: Send + Sync {
    /// Writes `F(t, x, u)` into `dx`; `false` when it cannot be computed (the loop then stops
    /// on a non-finite rate).
    fn rates(&self, t: f64, x: &[f64], u: f64, dx: &mut [f64]) -> bool;
    /// Writes `dF/dx` (row-major, `n x n`) into `jx` and `dF/du` into `ju`; `false` when they
    /// cannot be computed. The default takes central differences of [`PlantRates::rates`] with
    /// the step `h_j = eps^(1/3) max(1, |x_j|)` (`eps^(1/3) max(1, |u|)` for `u`): for a smooth
    /// plant their error is about `1e-10` of the derivative's scale (truncation `h^2 |F'''| / 6`
    /// against rounding `eps |F| / h`), at `2 (n + 1)` evaluations.
    fn jacobian(&self, t: f64, x: &[f64], u: f64, jx: &mut [f64], ju: &mut [f64]) -> bool {
        central_differences(self, t, x, u, jx, ju)
    }
}

/// The default Jacobian of [`PlantRates::jacobian`].
pub fn central_differences<R: PlantRates + ?Sized>(
    r: &R,
    t: f64,
    x: &[f64],
    u: f64,
    jx: &mut [f64],
    ju: &mut [f64],
) -> bool {
    const MAXN: usize = crate::scalar::MAX_ORDER;
    let n = x.len();
    let cbrt_eps = f64::EPSILON.cbrt();
    let (mut hi, mut lo) = ([0.0; MAXN], [0.0; MAXN]);
    let mut xs = [0.0; MAXN];
    for j in 0..=n {
        let v = if j < n { x[j] } else { u };
        let h = cbrt_eps * v.abs().max(1.0);
        // The step as the floating-point numbers represent it.
        let (vp, vm) = (v + h, v - h);
        xs[..n].copy_from_slice(x);
        let ok = if j < n {
            xs[j] = vp;
            let a = r.rates(t, &xs[..n], u, &mut hi[..n]);
            xs[j] = vm;
            a && r.rates(t, &xs[..n], u, &mut lo[..n])
        } else {
            r.rates(t, x, vp, &mut hi[..n]) && r.rates(t, x, vm, &mut lo[..n])
        };
        if !ok {
            return false;
        }
        for i in 0..n {
            let d = (hi[i] - lo[i]) / (vp - vm);
            if j < n {
                jx[i * n + j] = d;
            } else {
                ju[i] = d;
            }
        }
    }
    true
}

/// A plant whose rates come from outside the library ([`PlantRates`]): `plant = callable` in
/// Python. The closed loop needs the rates and their first derivatives (the Jacobian of the
/// error-coordinate loop, Assumption 1's `df_n/du`); a dual number of the first order is
/// formed from [`PlantRates::jacobian`] by the chain rule, exactly to that Jacobian's accuracy.
/// Higher derivatives are not available: an evaluation that asks for them gets NaN, which
/// stops a run or fails a check rather than returning a wrong value.
#[derive(Clone)]
pub struct ExternalPlant {
    n: usize,
    rates: std::sync::Arc<dyn PlantRates>,
}

impl ExternalPlant {
    /// An order-`n` plant with the rates `rates`.
    pub fn new(n: usize, rates: std::sync::Arc<dyn PlantRates>) -> ExternalPlant {
        ExternalPlant { n, rates }
    }
}

impl std::fmt::Debug for ExternalPlant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ExternalPlant(n = {})", self.n)
    }
}

impl Plant for ExternalPlant {
    fn order(&self) -> usize {
        self.n
    }
    fn f<D: Scalar>(&self, t: f64, x: &[D], u: D, dx: &mut [D]) {
        const MAXN: usize = crate::scalar::MAX_ORDER;
        let n = self.n;
        let mut xr = [0.0; MAXN];
        for i in 0..n {
            xr[i] = x[i].re();
        }
        let ur = u.re();
        let mut f0 = [0.0; MAXN];
        let nan = |dx: &mut [D]| dx[..n].iter_mut().for_each(|v| *v = D::from(f64::NAN));
        if !self.rates.rates(t, &xr[..n], ur, &mut f0[..n]) {
            return nan(dx);
        }
        if D::NDERIV == 0 {
            for i in 0..n {
                dx[i] = D::from(f0[i]);
            }
            return;
        }
        let (mut jx, mut ju) = ([0.0; MAXN * MAXN], [0.0; MAXN]);
        if D::NDERIV > 1
            || !self
                .rates
                .jacobian(t, &xr[..n], ur, &mut jx[..n * n], &mut ju[..n])
        {
            return nan(dx);
        }
        // First order: F(x + dx) = F(x) + J dx, carried by the duals' derivative parts.
        let du = u - D::from(ur);
        for i in 0..n {
            let mut v = D::from(f0[i]) + du * ju[i];
            for j in 0..n {
                v += (x[j] - D::from(xr[j])) * jx[i * n + j];
            }
            dx[i] = v;
        }
    }
    fn disturbance(&self, _t: f64, d: &mut [f64]) {
        // Included in the rates.
        d[..self.n].iter_mut().for_each(|v| *v = 0.0);
    }
    fn name(&self) -> &str {
        "external"
    }
}

/// Any plant a scenario can name: a built-in one, an expression plant, or one given by the
/// caller.
#[derive(Clone, Debug)]
pub enum PlantModel {
    /// `builtin = "paper-example-1"`.
    PaperExample1(PaperExample1),
    /// `builtin = "paper-example-2"`.
    PaperExample2(InvertedPendulum),
    /// `f = [...]`.
    Expression(ExprPlant),
    /// Rates from outside the library ([`crate::scenario::parse_with_plant`]).
    External(ExternalPlant),
}

impl PlantModel {
    /// Names accepted by `builtin`.
    pub const BUILTINS: [&'static str; 2] = ["paper-example-1", "paper-example-2"];

    /// The built-in plant of that name.
    pub fn builtin(name: &str) -> Option<PlantModel> {
        match name {
            "paper-example-1" => Some(PlantModel::PaperExample1(PaperExample1)),
            "paper-example-2" => Some(PlantModel::PaperExample2(InvertedPendulum::default())),
            _ => None,
        }
    }
}

impl Plant for PlantModel {
    fn order(&self) -> usize {
        match self {
            PlantModel::PaperExample1(p) => p.order(),
            PlantModel::PaperExample2(p) => p.order(),
            PlantModel::Expression(p) => p.order(),
            PlantModel::External(p) => p.order(),
        }
    }
    fn f<D: Scalar>(&self, t: f64, x: &[D], u: D, dx: &mut [D]) {
        match self {
            PlantModel::PaperExample1(p) => p.f(t, x, u, dx),
            PlantModel::PaperExample2(p) => p.f(t, x, u, dx),
            PlantModel::Expression(p) => p.f(t, x, u, dx),
            PlantModel::External(p) => p.f(t, x, u, dx),
        }
    }
    fn disturbance(&self, t: f64, d: &mut [f64]) {
        match self {
            PlantModel::PaperExample1(p) => p.disturbance(t, d),
            PlantModel::PaperExample2(p) => p.disturbance(t, d),
            PlantModel::Expression(p) => p.disturbance(t, d),
            PlantModel::External(p) => p.disturbance(t, d),
        }
    }
    fn name(&self) -> &str {
        match self {
            PlantModel::PaperExample1(p) => p.name(),
            PlantModel::PaperExample2(p) => p.name(),
            PlantModel::Expression(p) => p.name(),
            PlantModel::External(p) => p.name(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_dual::{Dual2_64, DualSVec64};

    /// Example 1's rates in `f64`, as a caller outside the library would give them.
    struct Rates;

    impl PlantRates for Rates {
        fn rates(&self, t: f64, x: &[f64], u: f64, dx: &mut [f64]) -> bool {
            PaperExample1.dynamics(t, x, u, dx);
            true
        }
    }

    #[test]
    fn an_external_plant_carries_first_derivatives_and_refuses_second_ones() {
        let ext = ExternalPlant::new(2, std::sync::Arc::new(Rates));
        let (t, x, u) = (0.3, [1.2, -0.7], 2.5);
        // Values: exactly the built-in plant's.
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        ext.dynamics(t, &x, u, &mut a);
        PaperExample1.dynamics(t, &x, u, &mut b);
        assert_eq!(a, b);
        // A gradient in (x1, x2, u): central differences against the built-in plant's duals,
        // entry by entry, to 1e-9 of the entry's scale.
        let seed = |i: usize, v: f64| {
            let mut e = nalgebra::SVector::<f64, 3>::zeros();
            e[i] = 1.0;
            DualSVec64::<3>::new(v, num_dual::Derivative::some(e))
        };
        let xd = [seed(0, x[0]), seed(1, x[1])];
        let ud = seed(2, u);
        let (mut da, mut db) = (
            [DualSVec64::<3>::from(0.0); 2],
            [DualSVec64::<3>::from(0.0); 2],
        );
        ext.dynamics(t, &xd, ud, &mut da);
        PaperExample1.dynamics(t, &xd, ud, &mut db);
        for i in 0..2 {
            assert_eq!(da[i].re, db[i].re);
            let (ga, gb) = (
                da[i]
                    .eps
                    .unwrap_generic(nalgebra::Const::<3>, nalgebra::Const::<1>),
                db[i]
                    .eps
                    .unwrap_generic(nalgebra::Const::<3>, nalgebra::Const::<1>),
            );
            for j in 0..3 {
                assert!(
                    (ga[j] - gb[j]).abs() <= 1e-9 * gb[j].abs().max(1.0),
                    "df{}/d{j}: {} against {}",
                    i + 1,
                    ga[j],
                    gb[j]
                );
            }
        }
        // Second derivatives are not there: NaN, not a silent zero.
        let x2 = [Dual2_64::from_re(x[0]).derivative(), Dual2_64::from(x[1])];
        let mut d2 = [Dual2_64::from(0.0); 2];
        ext.dynamics(t, &x2, Dual2_64::from(u), &mut d2);
        assert!(d2.iter().all(|v| v.re.is_nan()));
    }
}
