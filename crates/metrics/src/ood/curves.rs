//! Whole-run ROC and precision-recall areas from the merged, score-descending stream of tie
//! groups (REFERENCE.md section 5, "Exact curve definitions").
//!
//! Each tie group (one distinct score, all frames pooled) is one point, taken after the whole
//! group; a group with no evaluated voxel in a label set is no point of that set's curve.
//! With tp_n, fp_n the cumulative counts and P_n = tp_n / (tp_n + fp_n):
//! - AuROC: points (FPR_n, TPR_n) with (0, 0) prepended, trapezoid rule. The area is summed
//!   exactly in integers: sum_n neg_n (tp_n + tp_{n-1}) / (2 P N).
//! - AuPRC_r `standard`: R_n = tp_n / (#positives after dilation), AP = sum (R_n - R_{n-1}) P_n
//!   with R_0 = 0 (average precision as in `sklearn.metrics.average_precision_score`).
//! - AuPRC_r `released`: R_n = tp_n / (2 x #seeds) (the released code's denominator, recall
//!   may exceed 1), trapezoid between consecutive points, no extra point at recall 0.
//!
//! The f64 sums use Neumaier compensation. The stream is the same whatever the frame order,
//! sharding or spilling, so the results are bit-identical across them.

/// Compensated (Neumaier) f64 sum.
#[derive(Clone, Copy, Debug, Default)]
struct Sum {
    s: f64,
    c: f64,
}

impl Sum {
    #[inline]
    fn add(&mut self, x: f64) {
        let t = self.s + x;
        if self.s.abs() >= x.abs() {
            self.c += (self.s - t) + x;
        } else {
            self.c += (x - t) + self.s;
        }
        self.s = t;
    }

    fn value(&self) -> f64 {
        self.s + self.c
    }
}

#[derive(Clone, Debug, Default)]
struct PrState {
    tp: u64,
    fp: u64,
    prev_precision: Option<f64>,
    released: Sum,
    standard: Sum,
}

/// Areas of one run.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Areas {
    pub auroc: Option<f64>,
    pub released: Vec<Option<f64>>,
    pub standard: Vec<Option<f64>>,
    /// Sum of every count over the stream (checked against the accumulator's totals).
    pub stream_totals: Vec<u64>,
}

/// Integrates the curves of all label sets over one pass of the stream.
pub(crate) struct Curves {
    totals: Vec<u64>,
    seeds: u64,
    roc_tp: u64,
    roc_area: u128,
    pr: Vec<PrState>,
    stream_totals: Vec<u64>,
}

impl Curves {
    /// `totals`: per label set (positives, negatives), AuROC first; `seeds`: GT == OOD id.
    pub fn new(totals: &[u64], seeds: u64) -> Self {
        let n_radii = totals.len() / 2 - 1;
        Curves {
            totals: totals.to_vec(),
            seeds,
            roc_tp: 0,
            roc_area: 0,
            pr: vec![PrState::default(); n_radii],
            stream_totals: vec![0; totals.len()],
        }
    }

    /// One tie group, in descending score order.
    #[inline]
    pub fn push(&mut self, counts: &[u64]) {
        for (t, &c) in self.stream_totals.iter_mut().zip(counts) {
            *t = t.wrapping_add(c);
        }
        let (pos, neg) = (counts[0], counts[1]);
        if pos | neg != 0 {
            let prev_tp = self.roc_tp;
            self.roc_tp += pos;
            self.roc_area += neg as u128 * (self.roc_tp as u128 + prev_tp as u128);
        }
        let released_denominator = 2.0 * self.seeds as f64;
        for (i, st) in self.pr.iter_mut().enumerate() {
            let (pos, neg) = (counts[2 + 2 * i], counts[3 + 2 * i]);
            if pos | neg == 0 {
                continue;
            }
            st.tp += pos;
            st.fp += neg;
            let precision = st.tp as f64 / (st.tp + st.fp) as f64;
            if pos != 0 {
                st.standard.add(pos as f64 * precision);
                if let Some(prev) = st.prev_precision {
                    st.released
                        .add(pos as f64 / released_denominator * (precision + prev) / 2.0);
                }
            }
            st.prev_precision = Some(precision);
        }
    }

    pub fn finish(self) -> Areas {
        let (p, n) = (self.totals[0], self.totals[1]);
        let auroc = (p > 0 && n > 0).then(|| self.roc_area as f64 / (2.0 * p as f64 * n as f64));
        let seeds = self.seeds;
        let released = self
            .pr
            .iter()
            .map(|st| (seeds > 0).then(|| st.released.value()))
            .collect();
        let standard = self
            .pr
            .iter()
            .enumerate()
            .map(|(i, st)| {
                let positives = self.totals[2 + 2 * i];
                (positives > 0).then(|| st.standard.value() / positives as f64)
            })
            .collect();
        Areas {
            auroc,
            released,
            standard,
            stream_totals: self.stream_totals,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// AuROC by hand: scores 0.9 (pos), 0.8 (pos), 0.8 (neg), 0.1 (neg).
    /// Groups: 0.9 -> (TPR .5, FPR 0); 0.8 -> (1, .5); 0.1 -> (1, 1).
    /// Trapezoids from (0, 0): 0 + .5 * (.5 + 1) / 2 + .5 * (1 + 1) / 2 = 0.875
    /// (= pairwise wins 3.5 of 4).
    #[test]
    fn auroc_with_a_tie() {
        let mut c = Curves::new(&[2, 2], 0);
        c.push(&[1, 0]);
        c.push(&[1, 1]);
        c.push(&[0, 1]);
        let a = c.finish();
        assert_eq!(a.auroc, Some(0.875));
        assert_eq!(a.stream_totals, [2, 2]);
    }

    /// All scores equal: one point (1, 1), AuROC 0.5; standard AP = base rate; released area
    /// 0 (a single point has no trapezoid).
    #[test]
    fn all_equal_scores() {
        let mut c = Curves::new(&[3, 5, 3, 5], 3);
        c.push(&[3, 5, 3, 5]);
        let a = c.finish();
        assert_eq!(a.auroc, Some(0.5));
        assert_eq!(a.standard, [Some(3.0 / 8.0)]);
        assert_eq!(a.released, [Some(0.0)]);
    }

    #[test]
    fn undefined_areas_are_none() {
        let mut c = Curves::new(&[0, 4, 0, 4], 0);
        c.push(&[0, 4, 0, 4]);
        let a = c.finish();
        assert_eq!((a.auroc, a.standard[0], a.released[0]), (None, None, None));
    }
}
