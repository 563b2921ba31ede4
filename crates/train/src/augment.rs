//! Training-time image augmentation of `proood train --augment`, drawn per step from the
//! seed; depth and labels are never touched.
//!
//! - `erase`: random erasing, a few rectangles of the camera image painted with a random
//!   solid colour or random per-pixel noise. Under an erased patch the only evidence of what
//!   stands there is the depth-guided proposal V (paper Sec. 3.2).
//! - `photometric`: the photometric distortion of the camera-based occupancy code bases
//!   (random brightness, contrast, saturation and hue, each with probability 1/2), so that
//!   colour alone does not decide what a voxel is.
//!
//! Why: without them the `tiny` network learns occupancy from appearance and leaves objects
//! it does not recognise empty although the depth map hits them (models/README.md measures
//! this on the planted anomalies).

use proood_formats::image::RgbImage;
use proood_synth::rng::Rng;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;

/// The augmentations of the training images (none, either or both); written in the training
/// record as its `--augment` value.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Augment {
    /// Random erasing.
    pub erase: bool,
    /// Photometric distortion.
    pub photometric: bool,
}

impl From<Augment> for String {
    fn from(a: Augment) -> String {
        a.name()
    }
}

impl TryFrom<String> for Augment {
    type Error = String;
    fn try_from(s: String) -> Result<Augment, String> {
        Augment::parse(&s)
            .ok_or_else(|| format!("augment {s:?}: expected none or a list of erase, photometric"))
    }
}

impl Augment {
    /// No augmentation.
    pub const NONE: Augment = Augment {
        erase: false,
        photometric: false,
    };

    /// Parses a `--augment` value: `none`, or a comma-separated list of `erase`, `photometric`.
    pub fn parse(s: &str) -> Option<Augment> {
        let mut a = Augment::NONE;
        for part in s.split(',').map(str::trim) {
            match part {
                "none" if s.trim() == "none" => {}
                "erase" => a.erase = true,
                "photometric" => a.photometric = true,
                _ => return None,
            }
        }
        Some(a)
    }

    /// The `--augment` value of this set.
    pub fn name(self) -> String {
        let names: Vec<&str> = [(self.erase, "erase"), (self.photometric, "photometric")]
            .into_iter()
            .filter(|p| p.0)
            .map(|p| p.1)
            .collect();
        if names.is_empty() {
            "none".to_owned()
        } else {
            names.join(",")
        }
    }

    /// The image of training step `step` (0-based) under these augmentations (borrowed as it
    /// is when there are none: no copy on the training loop's path).
    pub fn apply(self, image: &RgbImage, seed: u64, step: usize) -> Cow<'_, RgbImage> {
        if self == Augment::NONE {
            return Cow::Borrowed(image);
        }
        let mut out = image.clone();
        if self.photometric {
            photometric(&mut out, seed, step);
        }
        if self.erase {
            erase(&mut out, seed, step);
        }
        Cow::Owned(out)
    }
}

/// Probability that a step's image gets any patch.
const ERASE_PROBABILITY: f32 = 0.7;
/// Most patches on one image.
const MAX_PATCHES: usize = 4;
/// Patch width as a share of the image width.
const PATCH_WIDTH: (f32, f32) = (0.03, 0.15);
/// Patch height as a share of the image height.
const PATCH_HEIGHT: (f32, f32) = (0.06, 0.35);

/// A patch and how it is filled.
#[derive(Debug, Clone, Copy)]
struct Patch {
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
    /// `Some(rgb)`: one colour; `None`: per-pixel noise.
    solid: Option<[u8; 3]>,
}

/// The patches of one step (empty for the steps left alone).
fn patches(width: u32, height: u32, seed: u64, step: usize) -> Vec<Patch> {
    let mut rng = Rng::derive(&[seed, step as u64, 0xE7A5E]);
    if width == 0 || height == 0 || !rng.chance(ERASE_PROBABILITY) {
        return Vec::new();
    }
    let n = 1 + rng.below(MAX_PATCHES);
    (0..n)
        .map(|_| {
            let w =
                ((rng.range(PATCH_WIDTH.0, PATCH_WIDTH.1) * width as f32) as u32).clamp(1, width);
            let h = ((rng.range(PATCH_HEIGHT.0, PATCH_HEIGHT.1) * height as f32) as u32)
                .clamp(1, height);
            let x0 = rng.below((width - w + 1) as usize) as u32;
            // The lower two thirds: where the road and what stands on it are.
            let top = height / 3;
            let y0 = top.min(height - h)
                + rng.below((height - h).saturating_sub(top) as usize + 1) as u32;
            let solid = rng
                .chance(0.5)
                .then(|| [0, 1, 2].map(|_| rng.below(256) as u8));
            Patch {
                x0,
                y0,
                x1: x0 + w,
                y1: (y0 + h).min(height),
                solid,
            }
        })
        .collect()
}

/// Random erasing of `out` for `step`, in place.
fn erase(out: &mut RgbImage, seed: u64, step: usize) {
    let w = out.width as usize;
    for (i, p) in patches(out.width, out.height, seed, step)
        .into_iter()
        .enumerate()
    {
        let mut noise = Rng::derive(&[seed, step as u64, i as u64, 0x9015E]);
        for y in p.y0 as usize..p.y1 as usize {
            let row = &mut out.data[(y * w + p.x0 as usize) * 3..(y * w + p.x1 as usize) * 3];
            for px in row.chunks_exact_mut(3) {
                match p.solid {
                    Some(c) => px.copy_from_slice(&c),
                    None => px.iter_mut().for_each(|v| *v = noise.below(256) as u8),
                }
            }
        }
    }
}

/// The photometric distortion of one step: each factor applies with probability 1/2.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Photometric {
    /// Added to every channel, in [-32, 32].
    brightness: f32,
    /// Multiplies every channel, in [0.5, 1.5].
    contrast: f32,
    /// Multiplies the HSV saturation, in [0.5, 1.5].
    saturation: f32,
    /// Added to the HSV hue, degrees in [-18, 18].
    hue: f32,
}

fn photometric_draw(seed: u64, step: usize) -> Photometric {
    let mut rng = Rng::derive(&[seed, step as u64, 0xF070]);
    let mut pick = |lo: f32, hi: f32, neutral: f32| {
        if rng.chance(0.5) {
            rng.range(lo, hi)
        } else {
            neutral
        }
    };
    Photometric {
        brightness: pick(-32.0, 32.0, 0.0),
        contrast: pick(0.5, 1.5, 1.0),
        saturation: pick(0.5, 1.5, 1.0),
        hue: pick(-18.0, 18.0, 0.0),
    }
}

/// RGB (0-255) -> HSV (hue in degrees [0, 360), saturation and value in [0, 1]).
fn to_hsv([r, g, b]: [f32; 3]) -> [f32; 3] {
    let (r, g, b) = (r / 255.0, g / 255.0, b / 255.0);
    let max = r.max(g).max(b);
    let d = max - r.min(g).min(b);
    let h = if d <= 0.0 {
        0.0
    } else if max == r {
        60.0 * ((g - b) / d).rem_euclid(6.0)
    } else if max == g {
        60.0 * ((b - r) / d + 2.0)
    } else {
        60.0 * ((r - g) / d + 4.0)
    };
    [h, if max > 0.0 { d / max } else { 0.0 }, max]
}

/// HSV -> RGB (0-255).
fn to_rgb([h, s, v]: [f32; 3]) -> [f32; 3] {
    let c = v * s;
    let hp = h.rem_euclid(360.0) / 60.0;
    let x = c * (1.0 - (hp.rem_euclid(2.0) - 1.0).abs());
    let (r, g, b) = match hp as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [(r + m) * 255.0, (g + m) * 255.0, (b + m) * 255.0]
}

/// Photometric distortion of `out` for `step`, in place.
fn photometric(out: &mut RgbImage, seed: u64, step: usize) {
    distort(out, photometric_draw(seed, step));
}

/// Brightness and contrast on RGB, then saturation and hue on HSV (as the code bases do).
fn distort(out: &mut RgbImage, p: Photometric) {
    let colour = p.saturation != 1.0 || p.hue != 0.0;
    for px in out.data.chunks_exact_mut(3) {
        let mut c =
            [0, 1, 2].map(|i| ((f32::from(px[i]) + p.brightness) * p.contrast).clamp(0.0, 255.0));
        if colour {
            let [h, s, v] = to_hsv(c);
            c = to_rgb([h + p.hue, (s * p.saturation).min(1.0), v]);
        }
        for i in 0..3 {
            px[i] = c[i].round().clamp(0.0, 255.0) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ERASE: Augment = Augment {
        erase: true,
        photometric: false,
    };
    const PHOTOMETRIC: Augment = Augment {
        erase: false,
        photometric: true,
    };

    fn grey(width: u32, height: u32) -> RgbImage {
        RgbImage {
            width,
            height,
            data: vec![128; (width * height * 3) as usize],
        }
    }

    fn gradient(width: u32, height: u32) -> RgbImage {
        let data = (0..width * height * 3)
            .map(|i| ((i * 37) % 251) as u8)
            .collect();
        RgbImage {
            width,
            height,
            data,
        }
    }

    #[test]
    fn none_leaves_the_image_as_it_is() {
        let img = gradient(64, 32);
        assert_eq!(*Augment::NONE.apply(&img, 3, 7), img);
        assert!(
            matches!(Augment::NONE.apply(&img, 3, 7), Cow::Borrowed(_)),
            "no copy without augmentation"
        );
    }

    #[test]
    fn erasing_is_a_function_of_seed_and_step() {
        let img = grey(200, 100);
        let a = ERASE.apply(&img, 1, 5);
        assert_eq!(a, ERASE.apply(&img, 1, 5));
        let changed = (0..40).filter(|&s| *ERASE.apply(&img, 1, s) != img).count();
        // About 70 % of the steps get patches (a patch may repaint grey by chance, rarely).
        assert!((18..=38).contains(&changed), "{changed} of 40 steps erased");
        let other_seed = (0..40)
            .filter(|&s| ERASE.apply(&img, 2, s) != ERASE.apply(&img, 1, s))
            .count();
        assert!(
            other_seed > 10,
            "another seed draws other patches ({other_seed} of 40 differ)"
        );
    }

    #[test]
    fn only_pixels_inside_the_patches_change_and_they_stay_in_the_lower_two_thirds() {
        let (w, h) = (300u32, 90u32);
        let img = grey(w, h);
        for step in 0..60 {
            let ps = patches(w, h, 9, step);
            let out = ERASE.apply(&img, 9, step);
            assert_eq!(out.data.len(), img.data.len());
            assert!(ps.len() <= MAX_PATCHES);
            for p in &ps {
                assert!(
                    p.x0 < p.x1 && p.x1 <= w && p.y0 < p.y1 && p.y1 <= h,
                    "{p:?}"
                );
                assert!(p.y0 >= h / 3, "{p:?} starts above the lower two thirds");
            }
            for y in 0..h {
                for x in 0..w {
                    let inside = ps
                        .iter()
                        .any(|p| (p.x0..p.x1).contains(&x) && (p.y0..p.y1).contains(&y));
                    let i = ((y * w + x) * 3) as usize;
                    if !inside {
                        assert_eq!(
                            &out.data[i..i + 3],
                            &[128, 128, 128],
                            "step {step}: pixel ({x},{y}) outside every patch changed"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn patches_fit_images_smaller_than_a_patch() {
        for (w, h) in [(1, 1), (2, 3), (5, 1)] {
            for step in 0..20 {
                let img = grey(w, h);
                let out = ERASE.apply(&img, 0, step);
                assert_eq!(out.data.len(), (w * h * 3) as usize);
            }
        }
    }

    #[test]
    fn hsv_round_trips_every_primary_and_grey() {
        for rgb in [
            [255.0, 0.0, 0.0],
            [0.0, 255.0, 0.0],
            [0.0, 0.0, 255.0],
            [255.0, 255.0, 0.0],
            [0.0, 255.0, 255.0],
            [255.0, 0.0, 255.0],
            [90.0, 90.0, 90.0],
            [12.0, 200.0, 77.0],
        ] {
            let back = to_rgb(to_hsv(rgb));
            for i in 0..3 {
                assert!(
                    (back[i] - rgb[i]).abs() < 1e-3,
                    "{rgb:?} -> {:?} -> {back:?}",
                    to_hsv(rgb)
                );
            }
        }
        assert_eq!(to_hsv([255.0, 0.0, 0.0]), [0.0, 1.0, 1.0]);
        assert_eq!(to_hsv([0.0, 0.0, 255.0])[0], 240.0);
    }

    #[test]
    fn a_hue_shift_turns_red_towards_yellow_and_keeps_grey() {
        let p = Photometric {
            brightness: 0.0,
            contrast: 1.0,
            saturation: 1.0,
            hue: 18.0,
        };
        let mut img = RgbImage {
            width: 2,
            height: 1,
            data: vec![255, 0, 0, 100, 100, 100],
        };
        distort(&mut img, p);
        // Hue 18 degrees: green = 255 x 18 / 60 = 76.5.
        assert!(
            matches!(img.data[..3], [255, 76 | 77, 0]),
            "{:?}",
            &img.data[..3]
        );
        assert_eq!(&img.data[3..], &[100, 100, 100]);
        let mut img = RgbImage {
            width: 1,
            height: 1,
            data: vec![100, 150, 200],
        };
        distort(
            &mut img,
            Photometric {
                brightness: 20.0,
                contrast: 0.5,
                saturation: 1.0,
                hue: 0.0,
            },
        );
        assert_eq!(img.data, vec![60, 85, 110]);
    }

    #[test]
    fn photometric_distortion_is_seeded_and_changes_some_steps() {
        let img = gradient(50, 20);
        assert_eq!(PHOTOMETRIC.apply(&img, 5, 3), PHOTOMETRIC.apply(&img, 5, 3));
        let changed = (0..32)
            .filter(|&s| *PHOTOMETRIC.apply(&img, 5, s) != img)
            .count();
        // All four factors are neutral with probability 1/16.
        assert!(
            (22..=32).contains(&changed),
            "{changed} of 32 steps distorted"
        );
        let neutral = (0..200)
            .map(|s| photometric_draw(5, s))
            .filter(|p| {
                p.brightness == 0.0 && p.contrast == 1.0 && p.saturation == 1.0 && p.hue == 0.0
            })
            .count();
        assert!(
            (3..=30).contains(&neutral),
            "{neutral} of 200 draws neutral, about 12 expected"
        );
        for s in 0..200 {
            let p = photometric_draw(5, s);
            assert!(
                (-32.0..=32.0).contains(&p.brightness) && (0.5..=1.5).contains(&p.contrast),
                "{p:?}"
            );
            assert!(
                (0.5..=1.5).contains(&p.saturation) && (-18.0..=18.0).contains(&p.hue),
                "{p:?}"
            );
        }
    }

    #[test]
    fn both_compose_and_parse_and_name_agree() {
        let both = Augment {
            erase: true,
            photometric: true,
        };
        let img = gradient(120, 60);
        assert_ne!(both.apply(&img, 1, 2), ERASE.apply(&img, 1, 2));
        assert_eq!(Augment::parse("none"), Some(Augment::NONE));
        assert_eq!(Augment::parse("erase"), Some(ERASE));
        assert_eq!(Augment::parse("photometric, erase"), Some(both));
        assert_eq!(Augment::parse("cutout"), None);
        assert_eq!(Augment::parse("none,erase"), None);
        for a in [Augment::NONE, ERASE, PHOTOMETRIC, both] {
            assert_eq!(Augment::parse(&a.name()), Some(a));
            let json = serde_json::to_string(&a).unwrap();
            assert_eq!(serde_json::from_str::<Augment>(&json).unwrap(), a, "{json}");
        }
        assert_eq!(
            serde_json::to_string(&both).unwrap(),
            "\"erase,photometric\""
        );
    }
}
