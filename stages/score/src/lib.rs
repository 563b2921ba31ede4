//! Stage `score`: the frame's OOD score(s) (paper Sec. 3.5: EchoOOD, Eqs. 15-19, or a
//! baseline), its predicted classes, and its softmax probabilities (for ECE), exactly as
//! `proood infer` computes them; writes the frame's prediction (`.label`, raw ids) and OOD
//! map (`.npy`) under the output root, atomically, and before them the frame's OOD candidate
//! objects (`candidates/<frame>.json`, `[outputs] candidates_threshold` /
//! `candidates_min_voxels`) and, with `[outputs] previews = true`, its preview picture
//! (`previews/<seq>/<frame>.png`; the camera image is read again from the dataset), exactly
//! as `proood infer` writes them. Loads only the checkpoint's prototypes.
//!
//! The logits and features are read in place. The probabilities are computed by libtorch
//! straight into the loaned message (`softmax(out=...)`, no copy; on a GPU computed there and
//! copied once); the prediction and the
//! score are copied once into the loan and the output files are written from the loan.
//! `gt` is passed through.
//!
//! With `[score] depth_conflict = N` > 0 every score first treats as occupied the
//! predicted-empty voxels holding N or more depth points just above the predicted ground
//! (`label_hits`, sent by lift; `proood_model::score::DepthConflict`), as in `proood infer
//! --depth-conflict N`; the predictions stay the network's. With `[score] unseen = "floor"`
//! every score's voxels outside the frame's seen space (sent by lift) take the grid minimum,
//! as in `proood infer --unseen floor`.
//!
//! In: `logits` f32 [K, X, Y, Z], `features` f32 [C, X, Y, Z] (EchoOOD), `label_hits` u8
//! [X, Y, Z] (`depth_conflict` > 0), `seen` bool [X, Y, Z] (`unseen = "floor"`), `gt`?
//! Out: `pred` u8 [X*Y*Z], `scores` f32 [X*Y*Z], `scored_pred` u8 [X*Y*Z] (the classes the
//! scores saw, `depth_conflict` > 0 in a run that records an MCAP), `probs` f32 [K, X, Y, Z]
//! (frames with `gt`), `gt`?

use proood_formats::calib::Mat34;
use proood_formats::dataset::Dataset;
use proood_formats::sequence::SequenceReader;
use proood_model::score::{floor_unseen, occupy_depth_conflicts, predicted_classes, score};
use proood_model::{CueNorm, LogitCue, ScoreMethod, ScoreOptions, Unseen};
use proood_pipeline::schema::{FEATURES, GT, LABEL_HITS, LOGITS, PRED, PROBS, SCORED_PRED, SCORES, SEEN};
use proood_pipeline::support::{checkpoint, device, fatal, frame, sequence_name};
use proood_pipeline::tensors::{Outgoing, wrap};
use proood_pipeline::{ResolvedPipeline, StageName};
use proood_runtime::message::{DType, FrameMeta, MessageView, MessageWriter};
use proood_runtime::{OutputPlan, Plan, Stage, StageError};
use tch::{Device, Kind, Tensor};

/// The score stage.
pub struct ScoreStage {
    cfg: ResolvedPipeline,
    dataset: Dataset,
    methods: Vec<ScoreMethod>,
    options: ScoreOptions,
    prototypes: Tensor,
    device: Device,
    pending: Option<Pending>,
    /// Per sequence of the run: its reader (for previews' images) and `P2 @ [Tr; 0 0 0 1]`.
    sequences: Vec<(SequenceReader, Mat34)>,
}

/// One planned frame.
struct Pending {
    out: Outgoing,
    logits: Tensor,
    probs: bool,
}

impl ScoreStage {
    /// Loads the prototypes (for EchoOOD's global score) and the score settings.
    pub fn new(cfg: &ResolvedPipeline) -> Result<ScoreStage, StageError> {
        let device = device(cfg, StageName::Score)?;
        let prototypes = checkpoint(cfg)?.load_prototypes(device).map_err(fatal)?.for_scoring();
        let methods = cfg.methods.iter().map(|m| m.parse::<ScoreMethod>().map_err(fatal)).collect::<Result<_, _>>()?;
        let dataset = cfg.dataset().map_err(fatal)?;
        let mut sequences = Vec::new();
        for plan in &cfg.sequences {
            let reader = SequenceReader::open(&cfg.dataset_root, &dataset, &plan.name).map_err(fatal)?;
            let camera = reader.calib().cam2_from_velo();
            sequences.push((reader, camera));
        }
        // The resolved configuration holds a valid name (checked by `proood run`).
        let logit_cue = LogitCue::parse(&cfg.logit_cue).unwrap_or_default();
        let cue_norm = CueNorm::parse(&cfg.cue_norm).unwrap_or_default();
        let unseen = Unseen::parse(&cfg.unseen).unwrap_or_default();
        Ok(ScoreStage {
            cfg: cfg.clone(),
            dataset,
            methods,
            options: ScoreOptions {
                logit_cue,
                cue_norm,
                unseen,
                unseen_margin: cfg.unseen_margin,
                depth_conflict: cfg.depth_conflict,
                depth_conflict_height: cfg.depth_conflict_height,
                ..ScoreOptions::default()
            },
            prototypes,
            device,
            pending: None,
            sequences,
        })
    }

    /// One score as float32 [X*Y*Z] on the CPU, with unseen voxels floored when `seen` is given.
    fn score(&self, method: ScoreMethod, logits: &Tensor, features: Option<&Tensor>, seen: Option<&Tensor>) -> Result<Tensor, StageError> {
        let mut s = score(method, logits, features, Some(&self.prototypes), &self.options).map_err(frame)?;
        if let Some(seen) = seen {
            s = floor_unseen(&s, seen).map_err(frame)?;
        }
        Ok(s.to_device(Device::Cpu).to_kind(Kind::Float).contiguous().view([-1]))
    }
}

impl Stage for ScoreStage {
    fn name(&self) -> &str {
        "score"
    }

    fn plan(&mut self, input: Option<&MessageView<'_>>) -> Result<Plan, StageError> {
        let input = input.ok_or_else(|| fatal("score needs an input edge"))?;
        let seq = sequence_name(&self.cfg, input.sequence())?.to_owned();
        let frame_no = u32::try_from(input.frame()).map_err(frame)?;
        let logits = wrap(input, LOGITS)?.to_device(self.device);
        let features = match input.tensor(FEATURES) {
            Some(_) => Some(wrap(input, FEATURES)?.to_device(self.device)),
            None => None,
        };
        let seen = match self.options.unseen {
            Unseen::Keep => None,
            Unseen::Floor => Some(wrap(input, SEEN)?.to_device(self.device)),
        };
        let rule = self.options.depth_conflict_rule(f64::from(self.dataset.grid.voxel_size));
        let classes = tch::no_grad(|| predicted_classes(&logits));
        let (scores, extra, scored_pred) = tch::no_grad(|| -> Result<_, StageError> {
            // The logits the scores see: the network's, or with the depth conflicts occupied.
            let scored = if rule.is_on() {
                occupy_depth_conflicts(&logits, &classes, &wrap(input, LABEL_HITS)?.to_device(self.device), &rule).map_err(frame)?.0
            } else {
                logits.shallow_clone()
            };
            let primary = self.methods.first().copied().unwrap_or(ScoreMethod::Echo);
            let scores = self.score(primary, &scored, features.as_ref(), seen.as_ref())?;
            let mut extra = Vec::new();
            for &m in self.methods.iter().skip(1) {
                extra.push((m, self.score(m, &scored, features.as_ref(), seen.as_ref())?));
            }
            // With the rule, the classes the scores saw, for the MCAP's OOD points: only a run
            // that records one needs them.
            let scored_pred = (rule.is_on() && self.cfg.mcap.is_some()).then(|| predicted_classes(&scored).to_kind(Kind::Uint8).to_device(Device::Cpu).contiguous().view([-1]));
            Ok((scores, extra, scored_pred))
        })?;
        // Extra methods' maps: written now, from libtorch's memory.
        for (m, s) in &extra {
            let data = Vec::<f32>::try_from(s).map_err(frame)?;
            let path = self.cfg.extra_ood_path(&seq, frame_no, m.name());
            proood_formats::npy::write_npy(&path, &self.cfg.grid, &data).map_err(frame)?;
        }
        let pred = classes.to_kind(Kind::Uint8).to_device(Device::Cpu).contiguous().view([-1]);
        let probs = input.tensor(GT).is_some();
        let mut out = Outgoing::new().tensor(PRED, pred)?.tensor(SCORES, scores)?;
        if let Some(scored_pred) = scored_pred {
            out = out.tensor(SCORED_PRED, scored_pred)?;
        }
        if probs {
            let shape: Vec<u64> = logits.size().iter().map(|&d| d as u64).collect();
            out = out.own(PROBS, DType::F32, &shape);
        }
        let out = out.pass(input, GT);
        let layout = out.layout()?;
        self.pending = Some(Pending { out, logits, probs });
        Ok(Plan::Send(OutputPlan { meta: FrameMeta::frame(input.sequence(), input.frame()), layout }))
    }

    fn write(&mut self, input: Option<&MessageView<'_>>, out: &mut MessageWriter<'_>) -> Result<(), StageError> {
        let p = self.pending.take().ok_or_else(|| fatal("write without a planned frame"))?;
        p.out.write(input, out)?;
        if p.probs {
            // softmax over the classes, computed by libtorch directly into the loan.
            let size = p.logits.size();
            let dst = out.tensor_by_name_mut(PROBS)?;
            // SAFETY: `dst` is the probs slot: numel(logits) f32 values, 64-byte aligned,
            // exclusively borrowed here; the wrapper is C-contiguous over exactly that slot
            // and is dropped before the borrow ends.
            let mut target = unsafe { Tensor::f_from_blob(dst.as_mut_ptr(), &size, &[], Kind::Float, Device::Cpu) }.map_err(frame)?;
            tch::no_grad(|| -> Result<(), StageError> {
                if p.logits.device() == Device::Cpu {
                    let _in_place = p.logits.f_softmax_int_out(&target, 0, Kind::Float).map_err(frame)?;
                } else {
                    // On a GPU: the softmax where `proood infer` computes it, then one copy.
                    target.f_copy_(&p.logits.f_softmax(0, Kind::Float).map_err(frame)?).map_err(frame)?;
                }
                Ok(())
            })?;
        }
        let input = input.ok_or_else(|| fatal("score needs an input edge"))?;
        let seq = sequence_name(&self.cfg, input.sequence())?.to_owned();
        let frame_no = u32::try_from(input.frame()).map_err(frame)?;
        let (ip, is) = (out.layout().index_of(PRED), out.layout().index_of(SCORES));
        let (Some(ip), Some(is)) = (ip, is) else { return Err(fatal("no pred/scores slot")) };
        let slots = out.tensors_mut();
        // SAFETY: the scores slot is 64-byte aligned and a whole number of f32 (checked by
        // align_to's empty prefix and suffix below); every bit pattern is a valid f32.
        let (head, scores, tail) = unsafe { slots[is].align_to::<f32>() };
        if !head.is_empty() || !tail.is_empty() {
            return Err(fatal("scores slot is not f32-aligned"));
        }
        let (pred, out) = (&*slots[ip], self.cfg.output_layout());
        let (reader, camera) = self.sequences.get(input.sequence() as usize).ok_or_else(|| frame("sequence index out of range"))?;
        let plan = &self.cfg.sequences[input.sequence() as usize];
        let params = self.cfg.outputs.candidate_params();
        let detection = proood_engine::infer::write_candidates(&out, &self.dataset, &seq, frame_no, pred, scores, (camera, plan.image_size), &params)
            .map_err(frame)?;
        if self.cfg.outputs.previews {
            let image = reader.image(frame_no).map_err(frame)?;
            let gt = match input.tensor(GT) {
                Some(t) => Some(t.as_slice::<u8>().ok_or_else(|| frame("gt is not u8"))?),
                None => None,
            };
            let p = proood_engine::infer::PreviewFrame { image: &image, image_from_velo: camera, pred, scores, gt };
            proood_engine::infer::write_preview(&out, &self.dataset, &seq, frame_no, &p, &detection, &params).map_err(frame)?;
        }
        out.write_frame(&self.dataset, &seq, frame_no, pred, scores).map_err(frame)?;
        Ok(())
    }
}
