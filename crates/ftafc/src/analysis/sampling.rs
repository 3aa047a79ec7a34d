//! Low-discrepancy sampling shared by the assumption check and the feasibility search.

/// The first primes, the bases of the Halton sequence per dimension.
pub(crate) const PRIMES: [usize; 16] = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53];

/// The `k`-th point of the van der Corput sequence in base `b` (one Halton coordinate).
pub(crate) fn halton(mut k: usize, b: usize) -> f64 {
    let mut f = 1.0;
    let mut r = 0.0;
    while k > 0 {
        f /= b as f64;
        r += f * (k % b) as f64;
        k /= b;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halton_is_in_unit_interval_and_spreads() {
        let v: Vec<f64> = (1..=8).map(|k| halton(k, 2)).collect();
        assert_eq!(v, vec![0.5, 0.25, 0.75, 0.125, 0.625, 0.375, 0.875, 0.0625]);
        assert!((1..100).all(|k| (0.0..1.0).contains(&halton(k, 3))));
    }
}
