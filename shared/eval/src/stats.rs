//! Summary statistics of an error series, as evo reports them.

/// Statistics of a series of non-negative errors. `std` is the population standard
/// deviation (numpy's default, which evo uses); `median` averages the two middle values
/// of an even count.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ErrorStats {
    /// Number of errors in the series.
    pub count: usize,
    /// Root mean square error.
    pub rmse: f64,
    /// Arithmetic mean.
    pub mean: f64,
    /// Median; the mean of the two middle values for an even count.
    pub median: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Smallest error.
    pub min: f64,
    /// Largest error.
    pub max: f64,
    /// Sum of squared errors.
    pub sse: f64,
}

impl ErrorStats {
    /// Statistics of `errors`; `None` for an empty series.
    pub fn from_errors(errors: &[f64]) -> Option<Self> {
        if errors.is_empty() {
            return None;
        }
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let sse = errors.iter().map(|e| e * e).sum::<f64>();
        let var = errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / n;
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let mid = sorted.len() / 2;
        let median = if sorted.len() % 2 == 1 {
            sorted[mid]
        } else {
            0.5 * (sorted[mid - 1] + sorted[mid])
        };
        Some(Self {
            count: errors.len(),
            rmse: (sse / n).sqrt(),
            mean,
            median,
            std: var.sqrt(),
            min: sorted[0],
            max: sorted[sorted.len() - 1],
            sse,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_numpy() {
        // numpy: rmse 2.7386127875258306, std 1.118033988749895 for [1, 2, 3, 4].
        let s = ErrorStats::from_errors(&[4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!(
            (s.count, s.mean, s.median, s.min, s.max, s.sse),
            (4, 2.5, 2.5, 1.0, 4.0, 30.0)
        );
        assert!((s.rmse - 2.7386127875258306).abs() < 1e-15);
        assert!((s.std - 1.118033988749895).abs() < 1e-15);
        assert_eq!(ErrorStats::from_errors(&[7.0]).unwrap().median, 7.0);
        assert!(ErrorStats::from_errors(&[]).is_none());
    }
}
