//! A scored frame's files, written in one place and in one order: the OOD candidate objects
//! (`candidates/<frame>.json`), the preview picture when asked (`previews/<seq>/<frame>.png`),
//! the maps of the extra score methods (`ood-<method>/<frame>.npy`), then the prediction and the
//! primary OOD map, so that a frame with an OOD map has everything else.

use proood_formats::calib::Mat34;
use proood_formats::dataset::Dataset;
use proood_formats::image::RgbImage;
use proood_labelling::{CandidateInput, CandidateParams, Detection};

use crate::Result;
use crate::layout::OutputLayout;

/// One frame's results, as written.
#[derive(Debug, Clone, Copy)]
pub struct FrameResults<'a> {
    /// Sequence name.
    pub seq: &'a str,
    /// Frame number.
    pub frame: u32,
    /// Predicted training ids [X*Y*Z].
    pub pred: &'a [u8],
    /// The primary OOD score [X*Y*Z].
    pub scores: &'a [f32],
    /// The extra score methods' maps, by method name.
    pub extra: &'a [(&'a str, &'a [f32])],
    /// `P2 @ [Tr; 0 0 0 1]` and the image size (width, height), for the candidates' 2D boxes.
    pub camera: (&'a Mat34, (u32, u32)),
}

/// What a preview picture is drawn from besides the results.
#[derive(Debug, Clone, Copy)]
pub struct PreviewInputs<'a> {
    /// Camera-2 image.
    pub image: &'a RgbImage,
    /// Ground truth (training ids), when present.
    pub gt: Option<&'a [u8]>,
}

/// `proood_labelling`'s id of a frame: "seq/NNNNNN".
pub fn frame_id(seq: &str, frame: u32) -> String {
    format!("{seq}/{}", proood_formats::layout::frame_name(frame))
}

/// Writes every file of a scored frame (see the module docs); returns its candidates.
pub fn write_frame(
    out: &OutputLayout,
    dataset: &Dataset,
    r: &FrameResults<'_>,
    params: &CandidateParams,
    preview: Option<PreviewInputs<'_>>,
) -> Result<Detection> {
    let id = frame_id(r.seq, r.frame);
    let input = CandidateInput {
        frame_id: &id,
        dataset,
        scores: r.scores,
        pred: r.pred,
        camera: Some(r.camera),
    };
    let detection = proood_labelling::detect_and_write(
        &out.candidates_path(r.seq, r.frame),
        r.seq,
        r.frame,
        &input,
        params,
    )?;
    if let Some(p) = preview {
        write_preview(out, dataset, r, &p, &detection, params)?;
    }
    for (method, map) in r.extra {
        proood_formats::npy::write_npy(
            &out.extra_ood_path(r.seq, r.frame, method),
            &dataset.grid.dims,
            map,
        )?;
    }
    out.write_prediction_and_map(dataset, r.seq, r.frame, r.pred, r.scores)?;
    Ok(detection)
}

/// Draws and writes `previews/<seq>/<frame>.png`: the camera image with the voxels above the
/// candidates' threshold and the frame's brightest 1 % of predicted-occupied voxels overlaid,
/// the bird's-eye views, the candidates boxed.
pub fn write_preview(
    out: &OutputLayout,
    dataset: &Dataset,
    r: &FrameResults<'_>,
    p: &PreviewInputs<'_>,
    detection: &Detection,
    params: &CandidateParams,
) -> Result<()> {
    let id = frame_id(r.seq, r.frame);
    let input = proood_labelling::preview::PreviewInput {
        frame_id: &id,
        dataset,
        image: p.image,
        image_from_velo: r.camera.0,
        pred: r.pred,
        scores: r.scores,
        gt: p.gt,
        candidates: &detection.candidates,
        overlay_threshold: params.threshold,
    };
    let img = proood_labelling::preview::render(&input)?;
    proood_labelling::preview::write_preview(&out.preview_path(r.seq, r.frame), &img)?;
    Ok(())
}

/// Writes the contact sheet of every sequence that has previews; returns their paths relative
/// to the output root (`previews/<seq>/contact-sheet.png`).
pub fn write_contact_sheets(out: &OutputLayout, sequences: &[String]) -> Result<Vec<String>> {
    let mut made = Vec::new();
    for seq in sequences {
        let dir = out.preview_dir(seq);
        if dir.is_dir() {
            proood_labelling::sheet::write_contact_sheet(&dir)?;
            made.push(format!(
                "previews/{seq}/{}",
                proood_labelling::sheet::SHEET_NAME
            ));
        }
    }
    Ok(made)
}
