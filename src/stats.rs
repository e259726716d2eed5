//! Order statistics of measurements (medians and percentiles of errors, steps and
//! timings), on one scale: a percentile `q` is a fraction in [0, 1].
//!
//! Percentiles interpolate linearly between order statistics (numpy's default); the
//! median is the 0.5 percentile.

/// Percentile `q` in [0, 1] of sorted values, by linear interpolation; `None` when empty.
pub fn percentile_sorted(sorted: &[f64], q: f64) -> Option<f64> {
    match sorted.len() {
        0 => None,
        1 => Some(sorted[0]),
        n => {
            let pos = q.clamp(0.0, 1.0) * (n - 1) as f64;
            let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
            Some(sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64))
        }
    }
}

/// Percentile `q` in [0, 1] of a slice in any order, NaNs left out (NaN when nothing is left).
pub fn percentile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    v.sort_by(f64::total_cmp);
    percentile_sorted(&v, q).unwrap_or(f64::NAN)
}

/// Median of a slice in any order, NaNs left out (NaN when nothing is left).
pub fn median(values: &[f64]) -> f64 {
    percentile(values, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate_between_order_statistics() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(percentile(&[0.0, 10.0], 0.9), 9.0);
        assert_eq!(percentile(&[5.0, f64::NAN], 0.9), 5.0);
        assert!(median(&[]).is_nan());
        assert_eq!(percentile_sorted(&[1.0, 2.0, 3.0], 1.0), Some(3.0));
        assert_eq!(percentile_sorted(&[], 0.5), None);
    }
}
