//! Order-preserving integer keys of OOD scores.
//!
//! Runs are sorted by a u32 key whose ascending order is the *descending* score order, so a
//! k-way merge of runs streams tie groups from the most to the least anomalous score. -0.0 and
//! 0.0 get the same key (they are the same score); NaN never reaches this (it is rejected
//! where frames enter).

/// Key of a (non-NaN) score: ascending key = descending score.
#[inline]
pub(crate) fn desc_key(score: f32) -> u32 {
    // -0.0 == 0.0 is true, so both become +0.0.
    let s = if score == 0.0 { 0.0f32 } else { score };
    let bits = s.to_bits();
    // Standard total-order trick: flip all bits of negatives, set the sign bit of positives;
    // that key ascends with the score. Its complement descends.
    let ascending = if bits & 0x8000_0000 != 0 {
        !bits
    } else {
        bits | 0x8000_0000
    };
    !ascending
}

/// The score a key came from (for tests and diagnostics).
#[cfg(test)]
pub(crate) fn score_of(key: u32) -> f32 {
    let ascending = !key;
    let bits = if ascending & 0x8000_0000 != 0 {
        ascending & 0x7FFF_FFFF
    } else {
        !ascending
    };
    f32::from_bits(bits)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_descend_with_scores() {
        let scores = [
            f32::INFINITY,
            f32::MAX,
            1.0,
            0.5,
            f32::MIN_POSITIVE,
            1e-45,
            0.0,
            -1e-45,
            -0.5,
            -1.0,
            f32::MIN,
            f32::NEG_INFINITY,
        ];
        for w in scores.windows(2) {
            assert!(desc_key(w[0]) < desc_key(w[1]), "{} vs {}", w[0], w[1]);
        }
        for &s in &scores {
            assert_eq!(score_of(desc_key(s)), s);
        }
    }

    #[test]
    fn negative_zero_is_zero() {
        assert_eq!(desc_key(-0.0), desc_key(0.0));
    }
}
