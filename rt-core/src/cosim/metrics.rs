//! Error metrics of the co-simulation study.

/// The paper's relative global error (eq. 9): the RMS difference between a run and its
/// reference, normalised by the reference's range. Compared over the common length.
/// Returns NaN when the reference is constant (no range to normalise by).
pub fn nrmse(run: &[f64], reference: &[f64]) -> f64 {
    let n = run.len().min(reference.len());
    if n == 0 {
        return f64::NAN;
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut sum_sq = 0.0;
    for (x, r) in run[..n].iter().zip(&reference[..n]) {
        lo = lo.min(*r);
        hi = hi.max(*r);
        sum_sq += (x - r) * (x - r);
    }
    let range = hi - lo;
    if range > 0.0 {
        (sum_sq / n as f64).sqrt() / range
    } else {
        f64::NAN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nrmse_of_a_constant_offset_is_offset_over_range() {
        let reference: Vec<f64> = (0..1000).map(|i| (i as f64 * 0.01).sin()).collect();
        let range = reference.iter().cloned().fold(f64::MIN, f64::max)
            - reference.iter().cloned().fold(f64::MAX, f64::min);
        let run: Vec<f64> = reference.iter().map(|r| r + 0.02).collect();
        assert!((nrmse(&run, &reference) - 0.02 / range).abs() < 1e-12);
        assert_eq!(nrmse(&reference, &reference), 0.0);
        assert!(nrmse(&[1.0, 1.0], &[2.0, 2.0]).is_nan());
    }
}
