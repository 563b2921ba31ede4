//! The released network as a whole: the tensors its inference forward reads, under their
//! released keys, with dtype and shape (what `proood model import` requires of a file).

use tch::{Device, nn};

use super::backbone::ReleasedBackbone;
use super::config::ReleasedConfig;
use super::import::ExpectedTensor;
use super::lift::ReleasedLift;
use super::refine::ReleasedRefine;
use crate::error::Result;

/// Every variable of the three parts (lift, refine with the prototype modules, backbone) of
/// the network `cfg` describes, sorted by key. The score stage's output prototypes are among
/// the refine part's.
pub fn inference_tensors(cfg: &ReleasedConfig) -> Result<Vec<ExpectedTensor>> {
    let vs = nn::VarStore::new(Device::Cpu);
    let root = vs.root();
    tch::no_grad(|| -> Result<()> {
        ReleasedLift::new(&root, cfg)?;
        ReleasedRefine::new(&root, cfg)?;
        ReleasedBackbone::new(&root, cfg)?;
        Ok(())
    })?;
    let mut tensors: Vec<ExpectedTensor> = vs
        .variables()
        .into_iter()
        .map(|(name, t)| ExpectedTensor {
            name,
            kind: t.kind(),
            shape: t.size(),
        })
        .collect();
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(tensors)
}
