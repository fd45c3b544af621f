//! Summaries of samples for the figures, computed once here for the trainer's plots and the page.

use serde::Serialize;

/// A box plot's box, as matplotlib draws it (the paper's figures were made with it): quartiles by
/// linear interpolation, whiskers at the furthest values within 1.5 IQR of the box, the values
/// beyond them as outliers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BoxStats {
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    pub whisker_low: f64,
    pub whisker_high: f64,
    pub outliers: Vec<f64>,
}

/// The `p` quantile of sorted values by linear interpolation between the closest ranks
/// (numpy's default, which matplotlib's boxplot uses).
fn quantile(sorted: &[f64], p: f64) -> f64 {
    let position = p * (sorted.len() - 1) as f64;
    let (low, high) = (position.floor() as usize, position.ceil() as usize);
    sorted[low] + (sorted[high] - sorted[low]) * (position - low as f64)
}

impl BoxStats {
    /// The box of the finite `values`; None when there are none.
    pub fn of(values: &[f64]) -> Option<Self> {
        let mut sorted: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
        if sorted.is_empty() {
            return None;
        }
        sorted.sort_by(f64::total_cmp);
        let (q1, median, q3) = (quantile(&sorted, 0.25), quantile(&sorted, 0.5), quantile(&sorted, 0.75));
        let reach = 1.5 * (q3 - q1);
        let inside = || sorted.iter().copied().filter(|&v| v >= q1 - reach && v <= q3 + reach);
        Some(Self {
            q1,
            median,
            q3,
            whisker_low: inside().fold(q1, f64::min),
            whisker_high: inside().fold(q3, f64::max),
            outliers: sorted.iter().copied().filter(|&v| v < q1 - reach || v > q3 + reach).collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_by_hand() {
        // 1..=9: quartiles at ranks 2 and 6 exactly; nothing beyond 1.5 IQR.
        let b = BoxStats::of(&[9.0, 1.0, 5.0, 3.0, 7.0, 2.0, 8.0, 4.0, 6.0]).unwrap();
        assert_eq!((b.q1, b.median, b.q3, b.whisker_low, b.whisker_high), (3.0, 5.0, 7.0, 1.0, 9.0));
        assert!(b.outliers.is_empty());
        // Four values: the quartiles fall between ranks, at positions 0.75, 1.5 and 2.25.
        let b = BoxStats::of(&[1.0, 2.0, 3.0, 100.0]).unwrap();
        assert_eq!((b.q1, b.median, b.q3), (1.75, 2.5, 27.25));
        // Five: IQR 2, so 100 is beyond q3 + 3 and drawn as a point; the whisker stops at 4.
        let b = BoxStats::of(&[1.0, 2.0, 3.0, 4.0, 100.0]).unwrap();
        assert_eq!((b.q1, b.median, b.q3), (2.0, 3.0, 4.0));
        assert_eq!((b.whisker_low, b.whisker_high, b.outliers.clone()), (1.0, 4.0, vec![100.0]));
        let one = BoxStats::of(&[-0.5]).unwrap();
        assert_eq!((one.q1, one.median, one.q3, one.whisker_low, one.whisker_high), (-0.5, -0.5, -0.5, -0.5, -0.5));
        assert_eq!(BoxStats::of(&[]), None);
        assert_eq!(BoxStats::of(&[f64::NAN, 2.0, f64::INFINITY]), BoxStats::of(&[2.0]), "only finite values count");
    }
}
