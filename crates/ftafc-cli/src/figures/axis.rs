//! Axes of the figures: the y-range that stays readable when a few samples spike, tick labels
//! with just the digits they need, and the honest account of what lies off the axis.

/// Largest magnitude on a figure axis (an axis spanning more than f64 has no ticks).
pub const AXIS_LIMIT: f64 = 1e300;

/// A tick label: `0` for zero (never `-0`), the fewest decimals that show the tick exactly,
/// and a typeset power of ten (`1.5×10⁵`, `2×10⁻⁴`, `10⁻³`) on an axis whose magnitude `mag` is
/// beyond `1e5` or below `1e-3` (and always on a log axis). A negative tick has a minus sign
/// (U+2212), as typeset mathematics has.
pub fn tick(v: f64, span: f64, mag: f64, log: bool) -> String {
    let span = span.abs().max(f64::MIN_POSITIVE);
    if !v.is_finite() {
        return String::new();
    }
    if v == 0.0 || (!log && v.abs() <= 1e-9 * span) {
        return "0".into();
    }
    if log || !(1e-3..1e5).contains(&mag) {
        let mut e = v.abs().log10().floor() as i32;
        // A value a rounding below a power of ten (0.99999999) is that power, not 10×10⁻¹.
        if (v.abs() / 10f64.powi(e + 1) - 1.0).abs() < 1e-9 {
            e += 1;
        }
        let m = v / 10f64.powi(e);
        // The fewest mantissa digits that keep the tick within 1e-6 of the axis span.
        let tol = if log { 1e-6 * v.abs() } else { 1e-6 * span };
        for d in 0..=6usize {
            let s = format!("{m:.d$}");
            let back: f64 = s.parse::<f64>().unwrap_or(m) * 10f64.powi(e);
            if (back - v).abs() <= tol {
                return power_of_ten(&s, e);
            }
        }
        return power_of_ten(&format!("{m:.6}"), e);
    }
    for d in 0..=9usize {
        let s = format!("{v:.d$}");
        let back: f64 = s.parse().unwrap_or(v);
        if (back - v).abs() <= 1e-9 * span {
            return minus_sign(strip_negative_zero(s));
        }
    }
    minus_sign(strip_negative_zero(format!("{v:.9}")))
}

/// [`value`] as a figure draws it: the minus sign U+2212 and `−2.421×10¹⁰` for `-2.421e10`,
/// the typesetting of the ticks.
pub fn typeset(v: f64) -> String {
    let s = value(v);
    match s.split_once('e') {
        Some((m, e)) if v.is_finite() => match e.parse::<i32>() {
            Ok(e) => power_of_ten(m, e),
            Err(_) => minus_sign(s),
        },
        _ => minus_sign(s),
    }
}

/// `m×10^e` typeset: `10⁻³` for a mantissa of one, `−2.5×10⁴` otherwise.
fn power_of_ten(m: &str, e: i32) -> String {
    let power = format!("10{}", superscript(e));
    match m.strip_prefix('-') {
        Some("1") => format!("\u{2212}{power}"),
        Some(rest) => format!("\u{2212}{rest}\u{d7}{power}"),
        None if m == "1" => power,
        None => format!("{m}\u{d7}{power}"),
    }
}

/// An integer in superscript digits (`⁻¹²`).
pub fn superscript(e: i32) -> String {
    e.to_string()
        .chars()
        .map(|c| match c {
            '-' => '\u{207b}',
            '1' => '\u{b9}',
            '2' => '\u{b2}',
            '3' => '\u{b3}',
            d => char::from_u32(0x2070 + d.to_digit(10).unwrap_or(0)).unwrap_or(d),
        })
        .collect()
}

/// A number's leading hyphen as the minus sign U+2212.
fn minus_sign(s: String) -> String {
    match s.strip_prefix('-') {
        Some(rest) => format!("\u{2212}{rest}"),
        None => s,
    }
}

/// A typeset tick label read back as a number (`−2.5×10⁴` is -25000), for the tests.
#[cfg(test)]
pub fn tick_value(s: &str) -> Option<f64> {
    let s = s.replace('\u{2212}', "-");
    let from_sup = |p: &str| -> Option<i32> {
        p.chars()
            .map(|c| match c {
                '\u{207b}' => Some('-'),
                '\u{b9}' => Some('1'),
                '\u{b2}' => Some('2'),
                '\u{b3}' => Some('3'),
                c if ('\u{2070}'..='\u{2079}').contains(&c) => {
                    char::from_digit(c as u32 - 0x2070, 10)
                }
                _ => None,
            })
            .collect::<Option<String>>()?
            .parse()
            .ok()
    };
    if let Some((m, p)) = s.split_once("\u{d7}10") {
        return Some(m.parse::<f64>().ok()? * 10f64.powi(from_sup(p)?));
    }
    if let Some(p) = s.strip_prefix("-10").filter(|p| !p.is_empty()) {
        return Some(-(10f64.powi(from_sup(p)?)));
    }
    if let Some(p) = s
        .strip_prefix("10")
        .filter(|p| !p.is_empty() && !p.starts_with(|c: char| c.is_ascii_digit() || c == '.'))
    {
        return Some(10f64.powi(from_sup(p)?));
    }
    s.parse().ok()
}

/// Round tick values in `[lo, hi]`: multiples of 1, 2 or 5 times a power of ten, about
/// `count` of them (on a log axis, the powers of ten), to size the tick-label area.
pub fn nice_ticks(lo: f64, hi: f64, count: usize, log: bool) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo, hi];
    }
    if log {
        let (a, b) = (
            lo.max(1e-300).log10().ceil() as i32,
            hi.log10().floor() as i32,
        );
        return (a..=b.max(a)).map(|e| 10f64.powi(e)).collect();
    }
    let raw = (hi - lo) / count.max(1) as f64;
    let p = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * p);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last.min(first + 100))
        .map(|k| k as f64 * step)
        .collect()
}

fn strip_negative_zero(s: String) -> String {
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// A value in a note: four significant digits, exponent form only where needed.
pub fn value(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if (1e-3..1e5).contains(&a) {
        let d = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
        let s = format!("{v:.d$}");
        let s = if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        };
        strip_negative_zero(s)
    } else {
        let s = format!("{v:.3e}");
        // `1.230e4` -> `1.23e4`: the exponent form without trailing zeros.
        match s.split_once('e') {
            Some((m, e)) if m.contains('.') => {
                format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
            }
            _ => s,
        }
    }
}

/// Where the values of a panel lie: the axis range, and how far the data go beyond it.
#[derive(Clone, Debug, PartialEq)]
pub struct Range {
    pub lo: f64,
    pub hi: f64,
    /// The time from which the range was fitted, when early spikes were left off the axis.
    pub fitted_from: Option<f64>,
}

/// y-limits that stay readable when a few samples spike (with `robust`): the range of the values after the
/// first 2 % of the horizon, unless the full range is not much wider or the early values are
/// not much larger (four times) than the later ones; padded by 8 %. Axis
/// ranges stay within [`AXIS_LIMIT`] (ticks of an infinite span never end).
pub fn limits_of(points: &[(f64, f64)], t_end: f64, robust: bool) -> Range {
    let fin: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|p| p.1.is_finite() && p.1.abs() <= AXIS_LIMIT)
        .collect();
    if fin.is_empty() {
        return Range {
            lo: -1.0,
            hi: 1.0,
            fitted_from: None,
        };
    }
    let (lo, hi) = bounds(fin.iter().map(|p| p.1));
    let pad = |a: f64, b: f64| {
        let span = (b - a).abs().max(1e-12 * a.abs().max(b.abs())).max(1e-300);
        (
            (a - 0.08 * span).max(-AXIS_LIMIT),
            (b + 0.08 * span).min(AXIS_LIMIT),
        )
    };
    let from = 0.02 * t_end;
    let late: Vec<f64> = fin.iter().filter(|p| p.0 >= from).map(|p| p.1).collect();
    if robust && late.len() >= 10 {
        let (qlo, qhi) = bounds(late.iter().copied());
        let span = (qhi - qlo).max(1e-300);
        // Early spikes only: values far beyond the later ones in size (u(0) = -3.2e3 against
        // tens later), not a transient of the same size as the rest (zeta from 0.8 to 1.15,
        // a rise to a level), which the axis shows.
        let late_size = qlo.abs().max(qhi.abs());
        let size = lo.abs().max(hi.abs());
        if hi - lo > 4.0 * span && size > 4.0 * late_size {
            let (lo, hi) = pad(qlo, qhi);
            return Range {
                lo,
                hi,
                fitted_from: Some(from),
            };
        }
    }
    let (lo, hi) = pad(lo, hi);
    Range {
        lo,
        hi,
        fitted_from: None,
    }
}

/// [`limits`] of the data, widened to take in each bound value that lies within one and a half
/// data spans of it (a constraint or funnel near the data is worth seeing; one far away would
/// flatten every curve).
pub fn limits_with_bounds(data: &[(f64, f64)], bounds: &[f64], t_end: f64, robust: bool) -> Range {
    if data.iter().all(|p| !p.1.is_finite()) {
        let pts: Vec<(f64, f64)> = bounds.iter().map(|b| (0.0, *b)).collect();
        return limits_of(&pts, t_end, false);
    }
    let r = limits_of(data, t_end, robust);
    // Undo the padding to get the data span, then re-pad the widened range.
    let span = (r.hi - r.lo) / 1.16;
    let (dlo, dhi) = (r.lo + 0.08 * span, r.hi - 0.08 * span);
    let (mut lo, mut hi) = (dlo, dhi);
    for &b in bounds.iter().filter(|b| b.is_finite()) {
        if b >= dlo - 1.5 * span && b <= dhi + 1.5 * span {
            lo = lo.min(b);
            hi = hi.max(b);
        }
    }
    if lo == dlo && hi == dhi {
        return r;
    }
    let s = (hi - lo).max(1e-300);
    Range {
        lo: (lo - 0.08 * s).max(-AXIS_LIMIT),
        hi: (hi + 0.08 * s).min(AXIS_LIMIT),
        fitted_from: r.fitted_from,
    }
}

fn bounds(v: impl Iterator<Item = f64>) -> (f64, f64) {
    v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    })
}

/// One excursion of a curve beyond the axis: where it leaves the axis (on the edge) and the
/// extreme it reaches before it comes back (or the data end).
#[derive(Clone, Debug, PartialEq)]
pub struct Excursion {
    /// Above the axis (`true`) or below it.
    pub above: bool,
    /// Where the curve leaves the axis: time, and the edge value.
    pub exit: (f64, f64),
    /// The extreme value beyond the edge and when it is reached (`None` for a non-finite
    /// value, which is reported as such).
    pub extreme: (f64, f64),
}

/// The parts of a curve inside `[lo, hi]`, split where it leaves the axis (the crossing
/// points interpolated onto the edge, so a curve that goes off scale is drawn to the edge and
/// stops, never as a flat line along it), and its excursions beyond.
pub fn clip(points: &[(f64, f64)], lo: f64, hi: f64) -> (Vec<Vec<(f64, f64)>>, Vec<Excursion>) {
    let mut segs: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let mut exc: Vec<Excursion> = Vec::new();
    let side = |v: f64| -> i8 {
        if v.is_nan() {
            2
        } else if v > hi {
            1
        } else if v < lo {
            -1
        } else {
            0
        }
    };
    let mut prev: Option<(f64, f64)> = None;
    for &(t, v) in points {
        let s = side(v);
        if let Some((pt, pv)) = prev {
            let ps = side(pv);
            if ps == 0 && (s == 1 || s == -1) {
                // Leaves the axis: draw to the edge, start an excursion.
                let edge = if s == 1 { hi } else { lo };
                let x = cross(pt, pv, t, v, edge);
                cur.push((x, edge));
                exc.push(Excursion {
                    above: s == 1,
                    exit: (x, edge),
                    extreme: (t, v),
                });
            } else if (ps == 1 || ps == -1) && s == 0 {
                // Comes back: start from the edge.
                let edge = if ps == 1 { hi } else { lo };
                flush(&mut segs, &mut cur);
                cur.push((cross(pt, pv, t, v, edge), edge));
            } else if ps != s && (s == 1 || s == -1) && (ps == 1 || ps == -1) {
                // Jumps from above to below (or back) between two rows.
                exc.push(Excursion {
                    above: s == 1,
                    exit: (t, if s == 1 { hi } else { lo }),
                    extreme: (t, v),
                });
            }
        } else if s == 1 || s == -1 {
            exc.push(Excursion {
                above: s == 1,
                exit: (t, if s == 1 { hi } else { lo }),
                extreme: (t, v),
            });
        }
        match s {
            0 => cur.push((t, v)),
            2 => flush(&mut segs, &mut cur),
            _ => {
                flush(&mut segs, &mut cur);
                // The extreme of an excursion above is its largest value, below its smallest.
                if let Some(e) = exc.last_mut()
                    && e.above == (s == 1)
                    && (if e.above {
                        v > e.extreme.1
                    } else {
                        v < e.extreme.1
                    })
                {
                    e.extreme = (t, v);
                }
            }
        }
        prev = Some((t, v));
    }
    flush(&mut segs, &mut cur);
    (segs, exc)
}

fn flush(segs: &mut Vec<Vec<(f64, f64)>>, cur: &mut Vec<(f64, f64)>) {
    if !cur.is_empty() {
        segs.push(std::mem::take(cur));
    }
}

/// The time at which the segment from `(t0, v0)` to `(t1, v1)` crosses `edge`.
fn cross(t0: f64, v0: f64, t1: f64, v1: f64, edge: f64) -> f64 {
    if !v1.is_finite() || v1 == v0 {
        return t1;
    }
    let f = ((edge - v0) / (v1 - v0)).clamp(0.0, 1.0);
    t0 + f * (t1 - t0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_have_the_digits_they_need_and_no_negative_zero() {
        assert_eq!(tick(20.0, 20.0, 20.0, false), "20");
        assert_eq!(tick(2.5, 20.0, 20.0, false), "2.5");
        assert_eq!(tick(0.25, 1.0, 1.0, false), "0.25");
        assert_eq!(tick(-1e-17, 1.0, 1.0, false), "0");
        assert_eq!(tick(-0.0, 1.0, 1.0, false), "0");
        assert_eq!(tick(100000.0, 4e5, 4e5, false), "10\u{2075}");
        assert_eq!(
            tick(-150000.0, 4e5, 4e5, false),
            "\u{2212}1.5\u{d7}10\u{2075}"
        );
        assert_eq!(tick(2e-4, 1e-3, 5e-4, false), "2\u{d7}10\u{207b}\u{2074}");
        assert_eq!(tick(0.001, 1.0, 1.0, true), "10\u{207b}\u{b3}");
        assert_eq!(tick(5e-7, 1.0, 1.0, true), "5\u{d7}10\u{207b}\u{2077}");
        assert_eq!(tick(1e12, 1.0, 1.0, true), "10\u{b9}\u{b2}");
        assert_eq!(tick(0.999_999_999_99, 1.0, 1.0, true), "10\u{2070}");
        assert_eq!(tick(-3.0, 6.0, 3.0, false), "\u{2212}3");
        for v in [-0.3, -0.2, -0.1, 0.0, 0.1, 0.2] {
            let s = tick(v, 0.5, 0.3, false);
            assert!(!s.starts_with("\u{2212}0") || s != "\u{2212}0.0", "{s}");
            assert!(tick_value(&s).is_some_and(|x| (x - v).abs() < 1e-12), "{s}");
        }
        for v in [1e-3, 2e-4, -1.5e5, 1e5, 7.25e-12, 1e300, -1e-300] {
            let s = tick(v, v.abs(), v.abs(), true);
            assert!(
                tick_value(&s).is_some_and(|x| (x - v).abs() <= 1e-12 * v.abs()),
                "{v}: {s}"
            );
        }
    }

    #[test]
    fn values_in_notes() {
        assert_eq!(value(12345.6), "12346");
        assert_eq!(value(0.1), "0.1");
        assert_eq!(value(10.0 / 3.0), "3.333");
        assert_eq!(value(-10.04), "-10.04");
        assert_eq!(value(1.5e6), "1.5e6");
        assert_eq!(value(2.81e-5), "2.81e-5");
    }

    #[test]
    fn values_drawn_in_a_figure_are_typeset_as_the_ticks() {
        assert_eq!(typeset(-393.3), "\u{2212}393.3");
        assert_eq!(typeset(8.367), "8.367");
        assert_eq!(typeset(-2.421e10), "\u{2212}2.421\u{d7}10\u{b9}\u{2070}");
        assert_eq!(typeset(1e-7), "10\u{207b}\u{2077}");
        assert_eq!(typeset(0.0), "0");
        for v in [-393.3, 8.367, -2.421e10, 1e-7, 2.81e-5, 1.5e6, -1e300] {
            let s = typeset(v);
            let back = tick_value(&s).unwrap_or(f64::NAN);
            assert!((back - v).abs() <= 1e-3 * v.abs(), "{v}: {s} reads {back}");
        }
    }

    #[test]
    fn an_early_spike_is_left_off_the_axis() {
        let mut p: Vec<(f64, f64)> = (0..1000)
            .map(|k| (k as f64 * 0.02, (k as f64 * 0.02).sin()))
            .collect();
        p[1].1 = 500.0;
        let r = limits_of(&p, 20.0, true);
        assert!(r.hi < 2.0 && r.lo > -2.0 && r.fitted_from == Some(0.4));
        let (segs, exc) = clip(&p, r.lo, r.hi);
        assert_eq!(exc.len(), 1);
        assert!(exc[0].above && exc[0].extreme == (0.02, 500.0));
        // The curve stops at the edge and resumes from it: no point outside the axis.
        assert!(segs.iter().flatten().all(|q| q.1 >= r.lo && q.1 <= r.hi));
        assert_eq!(segs.len(), 2);
    }

    #[test]
    fn the_extreme_reported_is_the_one_off_the_axis() {
        // A large peak on one side inside the range (late), the clipping on the other (early).
        let mut p: Vec<(f64, f64)> = (0..1000).map(|k| (k as f64 * 0.02, 5.0)).collect();
        for q in p.iter_mut().skip(500) {
            q.1 = 9.0;
        }
        p[2].1 = -40.0;
        p[3].1 = -55.0;
        p[4].1 = -41.0;
        let r = limits_of(&p, 20.0, true);
        let (_, exc) = clip(&p, r.lo, r.hi);
        assert_eq!(exc.len(), 1);
        assert!(!exc[0].above && exc[0].extreme == (0.06, -55.0));
        assert!(exc[0].exit.1 == r.lo && exc[0].exit.0 > 0.02 && exc[0].exit.0 < 0.04);
    }

    #[test]
    fn the_extreme_below_is_the_smallest_value_not_the_largest_magnitude() {
        // zeta of Example 2: starts at 0.8, rises at once to 1.15, the axis fitted to 1.156..
        let p = vec![
            (0.0, 0.8),
            (0.01, 0.96),
            (0.02, 1.137),
            (0.1, 1.151),
            (0.4, 1.16),
            (1.0, 1.2),
        ];
        let (_, exc) = clip(&p, 1.156, 1.21);
        assert_eq!(exc.len(), 1);
        assert!(!exc[0].above && exc[0].extreme == (0.0, 0.8), "{exc:?}");
    }

    #[test]
    fn non_finite_values_break_the_curve() {
        let p = vec![
            (0.0, 1.0),
            (1.0, f64::NAN),
            (2.0, 1.5),
            (3.0, f64::INFINITY),
        ];
        let (segs, exc) = clip(&p, 0.0, 2.0);
        assert_eq!(segs, vec![vec![(0.0, 1.0)], vec![(2.0, 1.5), (3.0, 2.0)]]);
        assert_eq!(exc.len(), 1);
        assert!(exc[0].extreme.1.is_infinite());
    }
}
