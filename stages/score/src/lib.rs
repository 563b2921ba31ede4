//! Stage `score`: the SSC head on the backbone's feature grid (the project's `backbone.
//! ssc_head.*`; the released x2 upsampling and `pts_bbox_head.ssc_header.*`), then the
//! frame's OOD score(s) (paper Sec. 3.5: EchoOOD, Eqs. 15-19, its cues, or a
//! baseline), its predicted classes and its ECE bins (from the softmax and the ground truth),
//! all through
//! [`proood_model::score::score_frame`] with the run's [`proood_model::ScoreOptions`] (the
//! depth-conflict rule and the unseen-space floor included); then the frame's files through
//! [`proood_outputs::write_frame`]: the OOD candidate objects, the preview picture with
//! `[outputs] previews = true` (the camera image is read again from the dataset), the extra
//! methods' maps, the prediction (`.label`, raw ids) and the OOD map (`.npy`), atomically.
//! Loads only the checkpoint's SSC head and prototypes (the released network: its header and
//! its output prototype module, every row).
//!
//! The logits and features are read in place. For a frame with ground truth the softmax
//! (EchoOOD's, where it computed one from the network's logits) is binned here ([`proood_metrics::EceAccumulator::frame_bins`]) and only the bins (about 3 KB)
//! go on, where the probabilities were 168 MB at 256 x 256 x 32 with 20 classes; the metrics
//! stage adds them exactly. `gt` is carried on by the runtime.
//!
//! In: `features` f32 [C, x, y, z] (the released network: `head_features` f32 [64, x, y, z]),
//! upsampled to the label grid here as the head does, `label_hits` u8 [X, Y, Z] (a head that
//! takes them, or `depth_conflict` > 0), `seen` bool [X, Y, Z] (`unseen = "floor"`), `gt`?
//! Out: `pred` u8 [X*Y*Z], `scores` f32 [X*Y*Z], `scored_pred` u8 [X*Y*Z] (the classes the
//! scores saw: `depth_conflict` > 0 in a run recording an MCAP), `ece_bins` u8 (frames with
//! `gt`), `gt`?

use proood_config::edges::{
    ECE_BINS, FEATURES, GT, HEAD_FEATURES, LABEL_HITS, PRED, SCORED_PRED, SCORES, SEEN,
};
use proood_config::{ResolvedPipeline, StageName};
use proood_formats::calib::Mat34;
use proood_formats::dataset::Dataset;
use proood_formats::sequence::SequenceReader;
use proood_model::released::checkpoint::prefixes;
use proood_model::released::{
    LoadedReleased, ReleasedHeader, ReleasedPrototypeModule, scoring_prototypes, upsample_features,
};
use proood_model::score::{ScoreInputs, score_frame};
use proood_model::{AnyCheckpoint, LoadedPart, ScoreOptions, ScoringOutputs, SscHead};
use proood_outputs::{FrameResults, OutputLayout, PreviewInputs, write_frame};
use proood_runtime::message::{DType, MessageView};
use proood_runtime::{Outgoing, Process, ProcessStage, StageError, wrap};
use tch::{Device, Kind, Tensor};

/// The SSC head of either network.
enum Head {
    Proood(LoadedPart<SscHead>),
    Released(LoadedReleased<ReleasedHeader>),
}

/// The score stage.
pub struct ScoreStage {
    head: Head,
    dataset: Dataset,
    options: ScoreOptions,
    voxel_size: f64,
    label_grid: [i64; 3],
    prototypes: Tensor,
    device: Device,
    send_scored_pred: bool,
    out: OutputLayout,
    params: proood_labelling::CandidateParams,
    previews: bool,
    /// Bins each frame's ECE (nothing is added to it).
    ece: proood_metrics::EceAccumulator,
    /// Per sequence of the run: its name, reader (for previews' images), `P2 @ [Tr; 0 0 0 1]`
    /// and image size.
    sequences: Vec<(String, SequenceReader, Mat34, (u32, u32))>,
}

fn fatal(e: impl std::fmt::Display) -> StageError {
    StageError::Fatal(e.to_string())
}

fn failed(e: impl std::fmt::Display) -> StageError {
    StageError::Frame(e.to_string())
}

/// A tensor on the CPU as a flat vector.
fn cpu_vec<T>(t: &Tensor, kind: Kind) -> Result<Vec<T>, StageError>
where
    for<'t> Vec<T>: TryFrom<&'t Tensor, Error = tch::TchError>,
{
    Vec::<T>::try_from(
        &t.to_device(Device::Cpu)
            .to_kind(kind)
            .contiguous()
            .view([-1]),
    )
    .map_err(failed)
}

impl ScoreStage {
    /// Loads the SSC head and the prototypes (for EchoOOD's global score) and the score
    /// settings.
    pub fn new(cfg: &ResolvedPipeline) -> Result<ScoreStage, StageError> {
        let device = cfg.device(StageName::Score).map_err(fatal)?;
        let (head, prototypes) = match AnyCheckpoint::read(&cfg.checkpoint).map_err(fatal)? {
            AnyCheckpoint::Proood(c) => (
                Head::Proood(c.load_ssc_head(device).map_err(fatal)?),
                c.load_prototypes(device).map_err(fatal)?.for_scoring(),
            ),
            AnyCheckpoint::Released(c) => {
                let output = c
                    .build(device, prefixes::SCORING, |p, r| {
                        Ok(ReleasedPrototypeModule::output(p, r))
                    })
                    .map_err(fatal)?;
                let header = c
                    .build(device, prefixes::HEADER, ReleasedHeader::new)
                    .map_err(fatal)?;
                (Head::Released(header), scoring_prototypes(&output))
            }
        };
        let dataset = cfg.dataset().map_err(fatal)?;
        let mut sequences = Vec::new();
        for plan in &cfg.sequences {
            let reader =
                SequenceReader::open(&cfg.dataset_root, &dataset, &plan.name).map_err(fatal)?;
            let camera = reader.calib().cam2_from_velo();
            sequences.push((plan.name.clone(), reader, camera, plan.image_size));
        }
        // The metrics stage's ECE configuration, so that its bins add as its own would.
        let run =
            proood_metrics::RunConfig::for_dataset(&dataset, &cfg.radii_m, true).map_err(fatal)?;
        let ece =
            proood_metrics::EceAccumulator::new(proood_metrics::EceConfig::from_ssc(&run.ssc))
                .map_err(fatal)?;
        Ok(ScoreStage {
            head,
            dataset,
            options: cfg.score.clone(),
            voxel_size: cfg.model.voxel_size,
            label_grid: cfg.model.label_grid,
            prototypes,
            device,
            send_scored_pred: cfg
                .edge_out(StageName::Score)
                .map_err(fatal)?
                .has(SCORED_PRED),
            out: cfg.output_layout(),
            params: cfg.outputs.candidate_params(),
            previews: cfg.outputs.previews,
            ece,
            sequences,
        })
    }

    /// The stage under its output edge's contract.
    pub fn stage(cfg: &ResolvedPipeline) -> Result<ProcessStage<ScoreStage>, StageError> {
        Ok(ProcessStage::new(
            ScoreStage::new(cfg)?,
            cfg.edge_out(StageName::Score).map_err(fatal)?.contract(),
        ))
    }
}

impl Process for ScoreStage {
    fn name(&self) -> &str {
        "score"
    }

    fn process(&mut self, input: &MessageView<'_>) -> Result<Outgoing<'static>, StageError> {
        let (seq, reader, camera, image_size) = self
            .sequences
            .get(input.sequence() as usize)
            .ok_or_else(|| failed("sequence index out of range"))?;
        let frame_no = u32::try_from(input.frame()).map_err(failed)?;
        let takes_hits = matches!(&self.head, Head::Proood(h) if h.takes_depth_hits());
        let hits = if self.options.needs_hits() || takes_hits {
            Some(wrap(input, LABEL_HITS)?.to_device(self.device))
        } else {
            None
        };
        // The head at the label grid, from the feature grid (as the backbone part's forward
        // runs it): the upsampled features are EchoOOD's.
        let ScoringOutputs {
            features,
            logits,
            classes,
        } = tch::no_grad(|| -> Result<ScoringOutputs, StageError> {
            Ok(match &self.head {
                Head::Proood(head) => {
                    let refined = wrap(input, FEATURES)?.to_device(self.device).unsqueeze(0);
                    head.scoring_outputs(&refined, hits.as_ref().filter(|_| takes_hits))
                }
                Head::Released(header) => {
                    let sdb = wrap(input, HEAD_FEATURES)?.to_device(self.device);
                    let features = upsample_features(&sdb, self.label_grid);
                    let logits = header.forward(&features);
                    ScoringOutputs {
                        features,
                        logits,
                        classes: None,
                    }
                }
            })
        })?;
        let features = self.options.needs_features().then_some(features);
        let hits = hits.filter(|_| self.options.needs_hits());
        let seen = if self.options.needs_seen() {
            Some(wrap(input, SEEN)?.to_device(self.device))
        } else {
            None
        };
        let inputs = ScoreInputs {
            logits: &logits,
            classes: classes.as_ref(),
            features: features.as_ref(),
            prototypes: Some(&self.prototypes),
            hits: hits.as_ref(),
            seen: seen.as_ref(),
            voxel_size: self.voxel_size,
        };
        let mut scored = score_frame(&inputs, &self.options).map_err(failed)?;
        let pred: Vec<u8> = cpu_vec(&scored.classes, Kind::Uint8)?;
        let mut maps = Vec::with_capacity(scored.scores.len());
        for (m, s) in &scored.scores {
            maps.push((m.name(), cpu_vec::<f32>(s, Kind::Float)?));
        }
        let scored_pred = match (self.send_scored_pred, scored.scored_classes()) {
            (true, Some(c)) => Some(cpu_vec::<u8>(&c, Kind::Uint8)?),
            _ => None,
        };
        // ECE's softmax of the network's logits: EchoOOD's where it kept it.
        let probs = input
            .tensor(GT)
            .is_some()
            .then(|| tch::no_grad(|| scored.take_probs(&logits)));
        drop(scored);

        let gt = match input.tensor(GT) {
            Some(t) => Some(t.as_slice::<u8>().ok_or_else(|| failed("gt is not u8"))?),
            None => None,
        };
        let image = if self.previews {
            Some(reader.image(frame_no).map_err(failed)?)
        } else {
            None
        };
        let extra: Vec<(&str, &[f32])> = maps
            .iter()
            .skip(1)
            .map(|(n, m)| (*n, m.as_slice()))
            .collect();
        let results = FrameResults {
            seq,
            frame: frame_no,
            pred: &pred,
            scores: &maps[0].1,
            extra: &extra,
            camera: (camera, *image_size),
        };
        let preview = image.as_ref().map(|image| PreviewInputs { image, gt });
        write_frame(&self.out, &self.dataset, &results, &self.params, preview).map_err(failed)?;

        let n = pred.len() as u64;
        let scores = maps.swap_remove(0).1;
        let mut out = Outgoing::new().values(PRED, DType::U8, &[n], pred).values(
            SCORES,
            DType::F32,
            &[n],
            scores,
        );
        if let Some(c) = scored_pred {
            out = out.values(SCORED_PRED, DType::U8, &[n], c);
        }
        if let (Some(gt), Some(probs)) = (gt, probs) {
            let bins = tch::no_grad(|| -> Result<Vec<u8>, StageError> {
                let probs = probs
                    .f_to_device(Device::Cpu)
                    .and_then(|p| p.f_contiguous())
                    .map_err(failed)?;
                // SAFETY: `probs` lives to the end of this closure and nothing writes to it.
                let values = unsafe { proood_model::cpu_values::cpu_values::<f32>(&probs) }
                    .ok_or_else(|| failed("the softmax is not a contiguous float32 CPU tensor"))?;
                let s = logits.size();
                let dims = [s[1] as usize, s[2] as usize, s[3] as usize];
                let id = proood_outputs::frame_id(seq, frame_no);
                let bins = self.ece.frame_bins(&id, dims, values, gt).map_err(failed)?;
                Ok(bins.to_bytes())
            })?;
            let len = bins.len() as u64;
            out = out.values(ECE_BINS, DType::U8, &[len], bins);
        }
        Ok(out)
    }
}
