//! Per-stage statistics: counts, where the time went (busy / waiting for input / waiting for
//! output space), bytes moved, and latency percentiles from a fixed-size log-linear
//! histogram (memory independent of the stream length, relative error <= 1/16).

use std::time::Duration;

/// Sub-buckets per power of two: values are resolved to 1/16 of their magnitude.
const SUB_BITS: u32 = 4;
const SUB: u64 = 1 << SUB_BITS;
const BUCKETS: usize = (SUB + (64 - SUB_BITS as u64) * SUB) as usize;

/// Log-linear histogram of durations in nanoseconds: exact below 16 ns, then 16 buckets per
/// power of two.
#[derive(Clone, Debug)]
pub struct LatencyHistogram {
    counts: Vec<u64>,
    count: u64,
    sum_ns: u128,
    min_ns: u64,
    max_ns: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            counts: vec![0; BUCKETS],
            count: 0,
            sum_ns: 0,
            min_ns: u64::MAX,
            max_ns: 0,
        }
    }
}

fn bucket_of(v: u64) -> usize {
    if v < SUB {
        return v as usize;
    }
    let e = 63 - v.leading_zeros(); // floor(log2 v) >= SUB_BITS
    let m = (v >> (e - SUB_BITS)) & (SUB - 1);
    (SUB + (e - SUB_BITS) as u64 * SUB + m) as usize
}

/// Lower bound and width of bucket `i`.
fn bucket_range(i: usize) -> (u64, u64) {
    let i = i as u64;
    if i < SUB {
        return (i, 1);
    }
    let e = (i - SUB) / SUB + SUB_BITS as u64;
    let m = (i - SUB) % SUB;
    let width = 1u64 << (e - SUB_BITS as u64);
    ((SUB + m) * width, width)
}

impl LatencyHistogram {
    /// Records one duration.
    pub fn record(&mut self, d: Duration) {
        let ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        self.counts[bucket_of(ns)] += 1;
        self.count += 1;
        self.sum_ns += ns as u128;
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
    }

    /// Number of recorded values.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// The `p`-th percentile (0 < p <= 100) by nearest rank, in nanoseconds: the middle of
    /// the bucket holding the value of rank `ceil(p/100 * count)`, clamped to the observed
    /// min/max. `None` when empty.
    pub fn percentile_ns(&self, p: f64) -> Option<u64> {
        if self.count == 0 {
            return None;
        }
        let rank = ((p / 100.0) * self.count as f64)
            .ceil()
            .clamp(1.0, self.count as f64) as u64;
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let (lo, width) = bucket_range(i);
                let mid = lo.saturating_add(width / 2);
                return Some(mid.clamp(self.min_ns, self.max_ns));
            }
        }
        Some(self.max_ns)
    }

    /// Summary in milliseconds.
    pub fn summary(&self) -> LatencySummary {
        let ms = |ns: u64| ns as f64 / 1e6;
        let p = |q| self.percentile_ns(q).map(ms).unwrap_or(0.0);
        LatencySummary {
            count: self.count,
            mean_ms: if self.count == 0 {
                0.0
            } else {
                self.sum_ns as f64 / self.count as f64 / 1e6
            },
            min_ms: if self.count == 0 {
                0.0
            } else {
                ms(self.min_ns)
            },
            p50_ms: p(50.0),
            p95_ms: p(95.0),
            p99_ms: p(99.0),
            max_ms: ms(self.max_ns),
        }
    }
}

/// Latency percentiles of a stage, in milliseconds.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LatencySummary {
    /// Frames measured.
    pub count: u64,
    /// Mean.
    pub mean_ms: f64,
    /// Minimum.
    pub min_ms: f64,
    /// Median.
    pub p50_ms: f64,
    /// 95th percentile.
    pub p95_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Maximum.
    pub max_ms: f64,
}

/// What one stage did during a run.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageProfile {
    /// Stage name.
    pub stage: String,
    /// Frames the stage processed (output sent, or consumed by a sink).
    pub frames: u64,
    /// Frames that failed in this stage (sent on as FRAME_FAILED).
    pub frames_failed: u64,
    /// FRAME_FAILED messages received and forwarded.
    pub frames_failed_upstream: u64,
    /// Messages received / sent (frames, failures and end-of-stream).
    pub messages_in: u64,
    /// Messages sent.
    pub messages_out: u64,
    /// Bytes received (whole messages).
    pub bytes_in: u64,
    /// Bytes sent (whole messages).
    pub bytes_out: u64,
    /// Wall time of the whole loop, seconds.
    pub wall_s: f64,
    /// Time in the stage's own code (plan + write), seconds.
    pub busy_s: f64,
    /// CPU time (user + system) of the stage's whole process during the loop, seconds:
    /// the stage's own CPU use when it has a process of its own (shared-memory transport).
    #[serde(default)]
    pub process_cpu_s: Option<f64>,
    /// Time blocked waiting for the next input message, seconds.
    pub wait_input_s: f64,
    /// Time blocked waiting for room on the output edge (backpressure), seconds.
    pub wait_output_s: f64,
    /// Per-frame latency: input received -> output sent.
    pub latency: LatencySummary,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_cover_values_contiguously() {
        let mut expected_lo = 0u64;
        for i in 0..BUCKETS {
            let (lo, w) = bucket_range(i);
            assert_eq!(lo, expected_lo, "bucket {i}");
            assert_eq!(bucket_of(lo), i);
            assert_eq!(bucket_of(lo + (w - 1)), i);
            expected_lo = match lo.checked_add(w) {
                Some(v) => v,
                None => break,
            };
        }
        assert_eq!(bucket_of(u64::MAX), BUCKETS - 1);
    }

    #[test]
    fn percentiles_match_nearest_rank_within_bucket_resolution() {
        // Hand-worked: 90 values of 1 ms, 9 of 10 ms, 1 of 100 ms (100 values).
        // Nearest rank: p50 -> rank 50 -> 1 ms; p95 -> rank 95 -> 10 ms; p99 -> rank 99 ->
        // 10 ms; max 100 ms; mean (90 + 90 + 100) / 100 = 2.8 ms.
        let mut h = LatencyHistogram::default();
        for _ in 0..90 {
            h.record(Duration::from_millis(1));
        }
        for _ in 0..9 {
            h.record(Duration::from_millis(10));
        }
        h.record(Duration::from_millis(100));
        let s = h.summary();
        let close = |a: f64, b: f64| (a - b).abs() <= b / 16.0;
        assert!(close(s.p50_ms, 1.0), "{s:?}");
        assert!(close(s.p95_ms, 10.0), "{s:?}");
        assert!(close(s.p99_ms, 10.0), "{s:?}");
        assert_eq!(s.max_ms, 100.0);
        assert_eq!(s.min_ms, 1.0);
        assert!((s.mean_ms - 2.8).abs() < 1e-9);
        assert_eq!(s.count, 100);
        // Values below 16 ns are exact.
        let mut h = LatencyHistogram::default();
        for ns in 1..=10 {
            h.record(Duration::from_nanos(ns));
        }
        assert_eq!(h.percentile_ns(50.0), Some(5));
        assert_eq!(h.percentile_ns(100.0), Some(10));
        assert_eq!(LatencyHistogram::default().percentile_ns(50.0), None);
    }
}
