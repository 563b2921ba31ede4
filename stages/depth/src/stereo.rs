//! Depth from the stereo pair in the depth stage (and in `proood depth`, which calls the
//! same [`StereoDepth::depth`] so its files hold the maps a run computes, byte for byte):
//! the left image as the stage received it (or as decoded from its PNG: the same pixels),
//! the right image `image_3` read and decoded here, both to grey, semi-global matching on
//! this stage's own rayon pool (`stages.depth.threads`), depth `f B / d` with f and B from
//! P2 / P3 of the sequence's `calib.txt`. Unmatched pixels, and depths beyond
//! [`MAX_DEPTH`], are 0: the lift stage keeps only positive finite depths, as for a
//! precomputed map's holes.
//!
//! The disparity range is `f B / min_depth` (`stages.depth.min_depth`, default 2.5 m: 160
//! levels at 1226 x 370); the matcher and its volumes are kept from one frame to the next of
//! the same size and range.

use proood_formats::sequence::SequenceReader;
use proood_stereo::{GrayImage, Matcher, Params, StereoRig};

/// Depths beyond this are not reported (0), metres: a pixel of disparity there spans more
/// than 13 m at KITTI's focal length and baseline.
pub const MAX_DEPTH: f32 = 80.0;

/// The frame's left image, as the caller holds it.
#[derive(Debug, Clone, Copy)]
pub enum LeftImage<'a> {
    /// Planar RGB, 3 x H x W (the pipeline's `image` tensor).
    Planar(&'a [u8], u32, u32),
    /// Interleaved RGB, H x W x 3 (a decoded PNG).
    Interleaved(&'a [u8], u32, u32),
}

/// The stereo matcher of a run: its thread pool, the nearest depth it searches and the
/// matcher (with its volumes) of the last image size and range.
pub struct StereoDepth {
    pool: rayon::ThreadPool,
    min_depth: f64,
    matcher: Option<Matcher>,
}

impl StereoDepth {
    /// A matcher on `threads` threads for depths down to `min_depth` metres.
    pub fn new(threads: usize, min_depth: f64) -> Result<StereoDepth, String> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .thread_name(|i| format!("stereo-{i}"))
            .build()
            .map_err(|e| format!("stereo matcher: cannot start {threads} threads: {e}"))?;
        Ok(StereoDepth {
            pool,
            min_depth,
            matcher: None,
        })
    }

    /// The depth map (metres, row-major [h, w], 0 = none) of frame `frame` of `reader`,
    /// whose left image is `left`. Errors name the file (the right image, `calib.txt`).
    pub fn depth(
        &mut self,
        reader: &SequenceReader,
        frame: u32,
        left: LeftImage<'_>,
    ) -> Result<Vec<f32>, String> {
        let (w, h) = match left {
            LeftImage::Planar(_, w, h) | LeftImage::Interleaved(_, w, h) => {
                (w as usize, h as usize)
            }
        };
        let calib = reader.calib();
        let rig = StereoRig::from_projections(&calib.p[2], &calib.p[3])
            .map_err(|e| format!("{}: {e}", reader.calib_origin().display()))?;
        let levels = rig.disparities_for(self.min_depth);
        let params = Params::for_image(levels, w, h);
        if self.matcher.as_ref().is_none_or(|m| *m.params() != params) {
            self.matcher = None; // free the old volumes first
            self.matcher = Some(
                Matcher::new(params)
                    .map_err(|e| format!("{}: {e}", reader.calib_origin().display()))?,
            );
        }
        let right = reader.image_right(frame).map_err(|e| e.to_string())?;
        if (right.width as usize, right.height as usize) != (w, h) {
            return Err(format!(
                "{}: the right image is {}x{} but the left one is {w}x{h}",
                reader.image_right_origin(frame).display(),
                right.width,
                right.height
            ));
        }
        let grey_left = match left {
            LeftImage::Planar(rgb, ..) => GrayImage::from_rgb_planar(rgb, w, h),
            LeftImage::Interleaved(rgb, ..) => GrayImage::from_rgb_interleaved(rgb, w, h),
        }
        .map_err(|e| e.to_string())?;
        let grey_right = GrayImage::from_rgb_interleaved(&right.data, w, h)
            .map_err(|e| format!("{}: {e}", reader.image_right_origin(frame).display()))?;
        let matcher = self.matcher.as_mut().ok_or("stereo matcher missing")?;
        self.pool
            .install(|| matcher.depth(&grey_left, &grey_right, &rig, MAX_DEPTH))
            .map_err(|e| e.to_string())
    }
}
