//! `proood preview`: the preview pictures of an existing output folder,
//! `previews/<seq>/<frame>.png` (camera with the OOD score overlaid, bird's-eye views of the
//! predicted classes, the OOD score and the ground truth, candidates boxed) and a contact
//! sheet per sequence. Candidates come from `candidates/<frame>.json` when present (its
//! threshold is used for the overlay), else they are computed with --threshold/--min-voxels.

use anyhow::{Context, Result};
use proood_formats::sequence::SequenceReader;
use proood_labelling::{CandidateInput, Detection, find_candidates, read_candidates};
use proood_outputs::{
    FrameResults, OutputLayout, PreviewInputs, write_contact_sheets, write_preview,
};

/// Arguments of `proood preview`: those of `proood candidates` (the threshold and size are
/// used for frames without a candidates file).
pub use super::candidates::CandidatesArgs as PreviewArgs;

/// Draws every frame's preview and the contact sheets.
pub fn run(args: PreviewArgs) -> Result<()> {
    let dataset = super::eval::resolve_dataset(args.dataset.as_deref(), &args.data)?;
    let default = super::candidates::params(args.threshold, args.min_voxels)?;
    let out = OutputLayout::new(&args.pred);
    let sequences = super::candidates::output_sequences(&args.pred, args.sequences.as_deref())?;
    let mut total = 0;
    for seq in &sequences {
        let reader = SequenceReader::open(&args.data, &dataset, seq)
            .with_context(|| format!("--data {}: sequence {seq}", args.data.display()))?;
        let cam = reader.calib().cam2_from_velo();
        for f in super::candidates::output_frames(&out, seq)? {
            let (pred, scores) = super::candidates::read_outputs(&out, &dataset, seq, f)?;
            let path = out.candidates_path(seq, f);
            let (detection, params) = if path.is_file() {
                let file = read_candidates(&path)?;
                let p = proood_labelling::CandidateParams {
                    threshold: file.threshold,
                    min_voxels: file.min_voxels,
                };
                (
                    Detection {
                        candidates: file.candidates,
                        members: Vec::new(),
                    },
                    p,
                )
            } else {
                let id = proood_outputs::frame_id(seq, f);
                let input = CandidateInput {
                    frame_id: &id,
                    dataset: &dataset,
                    scores: &scores,
                    pred: &pred,
                    camera: None,
                };
                (find_candidates(&input, &default)?, default)
            };
            let image = reader.image(f)?;
            let gt = reader.gt(f)?;
            let size = (image.width, image.height);
            let r = FrameResults {
                seq,
                frame: f,
                pred: &pred,
                scores: &scores,
                extra: &[],
                camera: (&cam, size),
            };
            write_preview(
                &out,
                &dataset,
                &r,
                &PreviewInputs {
                    image: &image,
                    gt: gt.as_deref(),
                },
                &detection,
                &params,
            )?;
            total += 1;
        }
    }
    for sheet in write_contact_sheets(&out, &sequences)? {
        println!("wrote {}/{sheet}", args.pred.display());
    }
    println!(
        "wrote {total} previews under {}/previews/",
        args.pred.display()
    );
    Ok(())
}
