//! Planted anomalies stand out in the camera image: the pixels that see an anomaly differ
//! from the same view of the same world without the anomalies (elsewhere only their
//! shadows darken the street), and their colours are more saturated than the rest.

mod common;

use common::small;
use proood_synth::material::Material;
use proood_synth::sequence::SequenceSim;
use proood_synth::simulate;

fn saturation(p: &[u8]) -> f32 {
    let (mx, mn) = (
        p.iter().max().copied().unwrap_or(0),
        p.iter().min().copied().unwrap_or(0),
    );
    f32::from(mx - mn) / 255.0
}

#[test]
fn anomaly_pixels_differ_from_the_scene() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small(dir.path(), [64, 64, 8], (320, 96), 6, 2);
    let with = simulate(&cfg, "07").unwrap();
    let without = SequenceSim::new(
        cfg.seed,
        "07",
        cfg.frames,
        false,
        with.cam.clone(),
        with.label,
    );
    assert!(
        with.world.anomalies().count() >= 3,
        "anomalies planted along the OOD sequence"
    );
    assert_eq!(without.world.anomalies().count(), 0);
    assert_eq!(
        with.world.objects.len() - with.world.anomalies().count(),
        without.world.objects.len(),
        "the rest of the world is the same"
    );
    let (wa, wb) = (with.window(0, 5), without.window(0, 5));
    let (mut n, mut diff, mut sat_anomaly, mut sat_rest, mut rest) =
        (0usize, 0f64, 0f64, 0f64, 0usize);
    for t in [0, 2, 4] {
        let a = with.frame(&wa, t, false).render;
        let b = without.frame(&wb, t, false).render;
        for i in 0..a.hit.len() {
            let (pa, pb) = (&a.rgb[3 * i..3 * i + 3], &b.rgb[3 * i..3 * i + 3]);
            if a.hit[i] == Material::Anomaly as u8 {
                assert_ne!(b.hit[i], Material::Anomaly as u8);
                n += 1;
                diff += pa
                    .iter()
                    .zip(pb)
                    .map(|(x, y)| f64::from(x.abs_diff(*y)))
                    .sum::<f64>()
                    / 3.0;
                sat_anomaly += f64::from(saturation(pa));
            } else {
                // Elsewhere only the anomalies' shadows change the picture.
                assert!(
                    pa.iter().zip(pb).all(|(x, y)| x <= y),
                    "frame {t} pixel {i}: {pa:?} vs {pb:?} is not a shadow"
                );
                rest += 1;
                sat_rest += f64::from(saturation(pa));
            }
        }
    }
    assert!(n >= 50, "{n} anomaly pixels in three frames");
    let (diff, sa, sr) = (
        diff / n as f64,
        sat_anomaly / n as f64,
        sat_rest / rest as f64,
    );
    assert!(
        diff > 60.0,
        "mean colour change where anomalies are: {diff:.1} of 255"
    );
    assert!(
        sa > sr + 0.3,
        "anomalies are saturated: {sa:.2} vs the street's {sr:.2}"
    );
}
