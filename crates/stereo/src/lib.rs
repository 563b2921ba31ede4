//! `proood-stereo`: dense depth from a rectified stereo pair (KITTI's colour cameras 2 and
//! 3) by semi-global matching, in plain Rust (no libtorch).
//!
//! The steps, each in its own module:
//! 1. [`image`]: both images to 8-bit grey (the same integer weights for both), then their
//!    3 x 3 mean, which lowers the sensor noise on surfaces of little contrast.
//! 2. [`census`]: a 9 x 7 census transform (62 bits a pixel, borders replicated).
//! 3. [`cost`]: the Hamming distance of the left pixel's census to that of the right pixel
//!    `d` columns to its left, for every disparity `d` in `0..D` (a u8 cost volume).
//! 4. [`aggregate`]: semi-global aggregation along 8 paths (left-right and right-left in
//!    every row, then the three downward and the three upward paths row by row), with the
//!    small penalty `P1` for a one-pixel disparity change and the large one `P2`, lowered
//!    where the image has an edge along the path, into one i16 sum per pixel and disparity.
//! 5. [`select`]: winner-take-all with a uniqueness ratio, left-right consistency against
//!    the right image's disparities read off the same volume, a sub-pixel fit (the grey
//!    SAD of a 7 x 5 window at d - 1, d, d + 1), and a speckle filter; pixels failing any
//!    check are invalid.
//! 6. [`rig`]: focal length and baseline from P2 / P3 of `calib.txt`, depth = f B / d;
//!    invalid pixels get depth 0 (the lift stage's "no depth").
//!
//! Determinism: every value is integer arithmetic up to the final sub-pixel and depth
//! division, each output element is computed by the same sequence of operations whatever
//! the rayon pool's size or the SIMD level the CPU offers (work is split into fixed chunks),
//! so the output is byte-identical for any thread count. The caller chooses the threads by
//! installing a rayon pool ([`rayon::ThreadPool::install`]).
//!
//! Speed: the volumes are allocated once per image size and reused ([`Matcher`]); the inner
//! loops run over the disparities of one pixel on contiguous memory and are compiled twice,
//! for the baseline x86-64 and for AVX2, chosen at run time.

#![deny(missing_docs)]

pub mod aggregate;
pub mod census;
pub mod cost;
pub mod image;
pub mod rig;
pub mod select;
mod simd;

pub use image::GrayImage;
pub use rig::StereoRig;

/// An error of the matcher: bad parameters, images that do not pair up, or a calibration
/// that is no rectified stereo rig.
#[derive(Debug, thiserror::Error)]
pub enum StereoError {
    /// A parameter is out of range.
    #[error("stereo parameter {name} = {value}: {problem}")]
    Params {
        /// The parameter.
        name: &'static str,
        /// Its value.
        value: String,
        /// What is wrong and the fix.
        problem: String,
    },
    /// The two images differ in size, or a buffer does not fit its size.
    #[error("stereo images: {0}")]
    Images(String),
    /// P2 / P3 do not describe a rectified pair with the right camera to the right.
    #[error("{0}")]
    Rig(String),
}

/// Disparity of a pixel the matcher could not match (occluded, ambiguous, out of range).
pub const INVALID: f32 = -1.0;

/// The most disparity levels a matcher searches.
pub const MAX_DISPARITIES: usize = 1024;

/// The matcher's settings. [`Params::new`] gives the defaults for a disparity range.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// Disparities searched: `0..disparities` pixels. The nearest depth found is
    /// `f B / (disparities - 1)`.
    pub disparities: usize,
    /// Penalty of a one-pixel disparity change between neighbours along a path.
    pub p1: u8,
    /// Penalty of a larger change, before the edge adaptation (at most 255, above `p1`).
    pub p2: u8,
    /// Grey-level step that halves `p2` along a path (`p2 * g / (g + |step|)`, at least
    /// `p1 + 1`); 0 keeps `p2` constant.
    pub p2_edge: u8,
    /// A pixel is invalid when another disparity (not a neighbour of the best) costs less
    /// than `100 / (100 - uniqueness)` times the best. 0 disables the check.
    pub uniqueness: u8,
    /// Largest difference between the left pixel's integer disparity and the right image's
    /// at the matched pixel, pixels (0: they must agree).
    pub lr_max_diff: u16,
    /// Regions of similar disparity (4-connected, steps up to `speckle_max_diff`) smaller
    /// than this many pixels are invalidated. 0 disables the filter.
    pub speckle_size: usize,
    /// Largest disparity step inside a speckle region, pixels.
    pub speckle_max_diff: f32,
    /// Match the images' 3 x 3 means ([`GrayImage::mean3`]) rather than the images.
    pub prefilter: bool,
    /// Radius of the median of valid disparities applied before the speckle filter
    /// ([`select::median`]); 0 = none.
    pub median_radius: usize,
}

impl Params {
    /// The defaults for `disparities` levels: the 3 x 3 prefilter, P1 24, P2 250 halved at
    /// a grey step of 24, uniqueness 15 %, left and right disparities equal, a 5 x 5
    /// median, speckles under 100 px of steps up to 2 px. Chosen on the synthetic test
    /// sequence for the shipped model's SSC (docs/results.md): its figures suffer from
    /// wrong depths far more than from missing ones, so the checks are strict (about 37 %
    /// of the pixels with ground truth keep a depth, against 75 % with a 1 px left-right
    /// tolerance and 5 % uniqueness, which cost 15 IoU points). See [`Params::for_image`]
    /// to scale the speckle size with the image.
    pub fn new(disparities: usize) -> Params {
        Params {
            disparities,
            p1: 24,
            p2: 250,
            p2_edge: 24,
            uniqueness: 15,
            lr_max_diff: 0,
            speckle_size: 100,
            speckle_max_diff: 2.0,
            prefilter: true,
            median_radius: 2,
        }
    }

    /// [`Params::new`] with the speckle size scaled to the image: 100 pixels at KITTI's
    /// 1226 x 370, proportionally fewer (at least 4) on smaller images.
    pub fn for_image(disparities: usize, width: usize, height: usize) -> Params {
        let area = (width * height) as f64 / (1226.0 * 370.0);
        Params {
            speckle_size: ((100.0 * area).round() as usize).max(4),
            ..Params::new(disparities)
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), StereoError> {
        let bad = |name: &'static str, value: String, problem: &str| {
            Err(StereoError::Params {
                name,
                value,
                problem: problem.to_owned(),
            })
        };
        if !(2..=MAX_DISPARITIES).contains(&self.disparities) {
            return bad(
                "disparities",
                self.disparities.to_string(),
                "must be in 2..=1024 (raise the nearest depth searched)",
            );
        }
        if self.p1 == 0 {
            return bad("p1", "0".into(), "must be at least 1");
        }
        if self.p2 <= self.p1 {
            return bad("p2", self.p2.to_string(), "must be larger than p1");
        }
        if self.uniqueness > 50 {
            return bad(
                "uniqueness",
                self.uniqueness.to_string(),
                "must be a percentage in 0..=50",
            );
        }
        if self.median_radius > select::MAX_MEDIAN_RADIUS {
            return bad(
                "median_radius",
                self.median_radius.to_string(),
                "must be at most 3 (a 7 x 7 window)",
            );
        }
        if !(self.speckle_max_diff.is_finite() && self.speckle_max_diff >= 0.0) {
            return bad(
                "speckle_max_diff",
                self.speckle_max_diff.to_string(),
                "must be a finite number of pixels >= 0",
            );
        }
        Ok(())
    }
}

/// The matcher: its settings and the buffers it reuses from one pair to the next of the
/// same size (the cost volume, u8, and the aggregated volume, i16: 3 bytes per pixel and
/// disparity, 174 MB at 1226 x 370 x 128).
#[derive(Debug)]
pub struct Matcher {
    params: Params,
    census_left: Vec<u64>,
    census_right: Vec<u64>,
    cost: Vec<u8>,
    sum: Vec<i16>,
    disparity: Vec<f32>,
}

fn sized<T: Clone + Default>(v: &mut Vec<T>, n: usize) {
    if v.len() != n {
        *v = vec![T::default(); n];
    }
}

impl Matcher {
    /// A matcher with `params` (checked).
    pub fn new(params: Params) -> Result<Matcher, StereoError> {
        params.validate()?;
        Ok(Matcher {
            params,
            census_left: Vec::new(),
            census_right: Vec::new(),
            cost: Vec::new(),
            sum: Vec::new(),
            disparity: Vec::new(),
        })
    }

    /// The settings.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The left image's disparity map, row-major, [`INVALID`] where unmatched. Runs on the
    /// current rayon pool.
    pub fn disparity(
        &mut self,
        left: &GrayImage,
        right: &GrayImage,
    ) -> Result<&[f32], StereoError> {
        let (w, h) = (left.width, left.height);
        if (right.width, right.height) != (w, h) {
            return Err(StereoError::Images(format!(
                "left image is {w}x{h}, right image is {}x{}",
                right.width, right.height
            )));
        }
        left.check()?;
        right.check()?;
        let filtered;
        let (left, right) = if self.params.prefilter {
            filtered = (left.mean3(), right.mean3());
            (&filtered.0, &filtered.1)
        } else {
            (left, right)
        };
        let d_n = self.params.disparities;
        let n = w * h;
        sized(&mut self.census_left, n);
        sized(&mut self.census_right, n);
        sized(&mut self.cost, n * d_n);
        sized(&mut self.sum, n * d_n);
        sized(&mut self.disparity, n);
        if n == 0 {
            return Ok(&self.disparity);
        }
        census::census(left, &mut self.census_left);
        census::census(right, &mut self.census_right);
        cost::cost_volume(
            &self.census_left,
            &self.census_right,
            w,
            d_n,
            &mut self.cost,
        );
        let pen = aggregate::Penalties::of(&self.params);
        aggregate::aggregate(&self.cost, left, d_n, pen, &mut self.sum);
        select::select(&self.sum, left, right, &self.params, &mut self.disparity);
        select::median(&mut self.disparity, w, h, self.params.median_radius);
        select::remove_speckles(
            &mut self.disparity,
            w,
            h,
            self.params.speckle_size,
            self.params.speckle_max_diff,
        );
        Ok(&self.disparity)
    }

    /// The left image's depth map in metres, row-major, 0 where unmatched or beyond
    /// `max_depth` metres (see [`StereoRig::depth`]).
    pub fn depth(
        &mut self,
        left: &GrayImage,
        right: &GrayImage,
        rig: &StereoRig,
        max_depth: f32,
    ) -> Result<Vec<f32>, StereoError> {
        let disparity = self.disparity(left, right)?;
        Ok(disparity.iter().map(|&d| rig.depth(d, max_depth)).collect())
    }
}

#[cfg(test)]
mod tests;
