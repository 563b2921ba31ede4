//! Colour maps of the pictures: the OOD score map (a perceptually ordered dark-blue -> purple
//! -> orange -> yellow ramp, like matplotlib's "inferno", as piecewise-linear stops) and the
//! colours of the pictures' furniture. Class colours come from the dataset descriptor
//! (`Dataset::class_rgb`, the SemanticKITTI visualiser's colours), never from here.

/// Stops of the score ramp, low to high.
const STOPS: [[f32; 3]; 6] = [
    [0.0, 0.0, 4.0],
    [40.0, 11.0, 84.0],
    [101.0, 21.0, 110.0],
    [188.0, 55.0, 84.0],
    [249.0, 142.0, 9.0],
    [252.0, 255.0, 164.0],
];

/// Background of an empty bird's-eye-view column.
pub const BACKGROUND: [u8; 3] = [24, 24, 24];
/// Candidate boxes.
pub const BOX: [u8; 3] = [0, 255, 255];
/// The ground truth's OOD footprint, outlined in the score pane (outside the score ramp).
pub const GT_OOD_OUTLINE: [u8; 3] = [0, 255, 0];
/// Text and frames.
pub const TEXT: [u8; 3] = [255, 255, 255];

/// The colour of `t` in [0, 1] (clamped) on the score ramp.
pub fn score_rgb(t: f32) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (STOPS.len() - 1) as f32;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f32;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    [0, 1, 2].map(|c| (a[c] + f * (b[c] - a[c])).round().clamp(0.0, 255.0) as u8)
}

/// `(s - lo) / (hi - lo)`, 1 when the range is empty and s >= hi.
pub fn normalise(s: f32, lo: f32, hi: f32) -> f32 {
    if hi > lo {
        (s - lo) / (hi - lo)
    } else if s >= hi {
        1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_ends_and_monotone_brightness() {
        assert_eq!(score_rgb(0.0), [0, 0, 4]);
        assert_eq!(score_rgb(1.0), [252, 255, 164]);
        assert_eq!(score_rgb(2.0), score_rgb(1.0));
        let lum = |c: [u8; 3]| u32::from(c[0]) * 3 + u32::from(c[1]) * 6 + u32::from(c[2]);
        let mut last = 0;
        for i in 0..=20 {
            let l = lum(score_rgb(i as f32 / 20.0));
            assert!(l >= last, "step {i}");
            last = l;
        }
        assert_eq!(normalise(3.0, 1.0, 5.0), 0.5);
        assert_eq!(normalise(3.0, 3.0, 3.0), 1.0);
    }
}
