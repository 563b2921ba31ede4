//! A few AdamW steps of `tiny` on one synthetic frame (small grid), printing every loss term:
//! a smoke test of `forward_train`. Run: `cargo run -p proood-model --example train_smoke`.

use proood_model::fixtures::{synthetic_frame, synthetic_labels};
use proood_model::{ModelConfig, ProoodModel, TrainBatch};
use tch::Device;
use tch::nn::{self, OptimizerConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut cfg = ModelConfig::tiny().with_grids([32, 32, 4], [16, 16, 2]);
    cfg.voxel_size = 0.8;
    cfg.grid_origin = [0.0, -12.8, -2.0];
    cfg.prototypes.ema_start_step = 0;
    cfg.prototypes.warmup_steps = 2;
    cfg.prototypes.min_initialised_ratio = 0.3;
    cfg.prototypes.min_voxels = 2;
    tch::manual_seed(0);
    let mut model = ProoodModel::new(&cfg, Device::Cpu)?;
    let mut opt = nn::AdamW::default().build(model.var_store(), 5e-3)?;
    let batch = TrainBatch {
        inputs: synthetic_frame(32, 64, 1, Device::Cpu),
        labels: synthetic_labels(cfg.label_grid, Device::Cpu),
    };
    for step in 0..15 {
        let (out, losses) = model.forward_train(&batch)?;
        opt.backward_step_clip_norm(&losses.total, 35.0);
        let v = losses.values();
        println!(
            "step {step:2}: total {:.4} ssc {:.4} aux {:.4} tail {:.4} proto {:.4} | protos used {} tail voxels {} |U| {}",
            v.total,
            v.ssc,
            v.aux,
            v.tail,
            v.proto,
            out.refine.prototypes_used,
            out.refine.tail_indices.size()[0],
            out.refine
                .unobserved
                .to_kind(tch::Kind::Int64)
                .sum(tch::Kind::Int64)
                .int64_value(&[])
        );
    }
    Ok(())
}
