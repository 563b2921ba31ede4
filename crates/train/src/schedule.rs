//! The learning-rate schedule of training: linear warm-up from 0 to the base rate over the
//! first `warmup` steps, then cosine decay to `min_ratio * base` at the last step (the SSC
//! code bases' schedule; REFERENCE.md section 3).

/// Learning rate at `step` (0-based) of `total` steps.
pub fn learning_rate(base: f64, step: usize, total: usize, warmup: usize, min_ratio: f64) -> f64 {
    if warmup > 0 && step < warmup {
        return base * (step + 1) as f64 / warmup as f64;
    }
    let span = total.saturating_sub(warmup).max(1) as f64;
    let t = ((step - warmup.min(step)) as f64 / span).min(1.0);
    let min = base * min_ratio;
    min + 0.5 * (base - min) * (1.0 + (std::f64::consts::PI * t).cos())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warmup_then_cosine() {
        let lr = |s| learning_rate(1.0, s, 110, 10, 0.0);
        assert!((lr(0) - 0.1).abs() < 1e-12);
        assert!((lr(9) - 1.0).abs() < 1e-12);
        assert!(
            (lr(10) - 1.0).abs() < 1e-12,
            "cosine starts at the base rate"
        );
        assert!((lr(60) - 0.5).abs() < 1e-12, "half way: half the rate");
        assert!(lr(110).abs() < 1e-12);
        assert!(
            (learning_rate(2.0, 50, 50, 0, 0.1) - 0.2).abs() < 1e-12,
            "decays to min_ratio"
        );
        let mut prev = f64::INFINITY;
        for s in 10..110 {
            assert!(lr(s) <= prev);
            prev = lr(s);
        }
    }
}
