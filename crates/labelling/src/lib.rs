//! Outputs of a proood run for labelling teams, who review OOD maps in their own tools and
//! want objects to check rather than a heat grid:
//!
//! - [`components`]: 26- (or 6-) connected components of a voxel mask, iterative, allocation
//!   free per voxel;
//! - [`candidates`]: per frame, the OOD candidate objects (components of voxels whose score is
//!   above a threshold, at least `min_voxels` large) with their boxes in metres and voxels,
//!   centre, distance, majority predicted class and 2D image box; written as
//!   `OUT/sequences/<seq>/candidates/<frame>.json`;
//! - [`project`]: the 2D image box of a 3D box through `P2 @ [Tr; 0 0 0 1]`;
//! - [`evaluate`]: object-level recall and false positives per frame against GT anomalies;
//! - [`calibrate`]: the threshold reaching a target voxel-level precision or recall;
//! - [`report`]: the candidates' section of a run report;
//! - [`preview`], [`sheet`]: preview pictures per frame and a contact sheet per sequence
//!   (drawing helpers in [`draw`], colour maps in [`colors`]).

#![deny(missing_docs)]

pub mod calibrate;
pub mod candidates;
pub mod colors;
pub mod components;
pub mod draw;
pub mod error;
pub mod evaluate;
pub mod preview;
pub mod project;
pub mod report;
pub mod sheet;

pub use candidates::{
    Candidate, CandidateInput, CandidateParams, CandidatesFile, DEFAULT_MIN_VOXELS,
    DEFAULT_THRESHOLD, Detection, ImageBox, MetricBox, VoxelBox, detect_and_write, find_candidates,
    read_candidates, write_candidates,
};
pub use components::{Components, Connectivity, components};
pub use error::{LabellingError, Result};
pub use evaluate::{ObjectCounts, evaluate_frame};
pub use report::CandidateReport;
