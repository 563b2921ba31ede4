//! The accumulator state file: one self-describing file per accumulator (a shard of a run).
//!
//! Layout:
//! ```text
//! 8 bytes   magic "PROOODMS" (proood metrics state)
//! u32 LE    format version (2; version 1 files, without the released ECE protocol's
//!           bins, are still read: that protocol's figures are then unknown)
//! u64 LE    header length H
//! H bytes   JSON header (UTF-8): format name, kind ("ood" or "run"), a layout note,
//!           the OOD protocol + totals, and for "run" the SSC matrix, ECE bins and frame ids
//! rest      one zstd frame: the accumulator's whole-run sorted score run (see ood::run)
//! ```
//! Files are written atomically: to a temporary name in the same directory, synced, then
//! renamed over the target.

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::ece::EceState;
use crate::error::{MetricsError, Result};
use crate::ood::OodState;
use crate::ssc::SscState;

/// First bytes of a state file.
pub const MAGIC: &[u8; 8] = b"PROOODMS";
/// Format version written (2: the ECE state holds the released protocol's bins too).
pub const VERSION: u32 = 2;
/// Oldest format version read (1: no released ECE bins).
pub const OLDEST_VERSION: u32 = 1;
/// Format name in the JSON header.
pub(crate) const FORMAT_NAME: &str = "proood-metrics accumulator state";
/// Largest JSON header accepted.
const MAX_HEADER_BYTES: u64 = 1 << 30;

const LAYOUT_NOTE: &str = "magic PROOODMS, u32 LE version, u64 LE header length, this JSON header, then one zstd \
     frame of blocks (varint entries, varint bytes, entries) ending with a 0,0 block; an entry is varint key delta, \
     count mask bytes, varint non-zero counts; keys ascend = OOD scores descend; counts are (positives, negatives) \
     for AuROC then for each dilation radius";

/// The JSON header of a state file.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct StateHeader {
    pub format: String,
    pub kind: String,
    pub layout: String,
    pub ood: OodState,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run: Option<RunState>,
}

/// The non-OOD part of a [`crate::RunAccumulator`] state.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RunState {
    pub ssc: SscState,
    pub ece: Option<EceState>,
    pub frames: Vec<String>,
}

impl StateHeader {
    pub fn new(kind: &str, ood: OodState, run: Option<RunState>) -> Self {
        StateHeader {
            format: FORMAT_NAME.to_string(),
            kind: kind.to_string(),
            layout: LAYOUT_NOTE.to_string(),
            ood,
            run,
        }
    }
}

/// Writes header + body to `path` atomically. `body` writes the zstd run.
pub(crate) fn write_state(
    path: &Path,
    header: &StateHeader,
    body: impl FnOnce(&mut BufWriter<&File>) -> Result<()>,
) -> Result<()> {
    let json = serde_json::to_vec(header).map_err(|e| MetricsError::Format {
        path: path.to_path_buf(),
        detail: format!("cannot encode the header: {e}"),
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    // `.proood-metrics-XXXXXX.tmp-<pid>`: the writer's pid in the name lets `proood run`
    // remove the file when its writer was killed mid-write (as `.<name>.tmp-<pid>` files).
    let tmp = tempfile::Builder::new()
        .prefix(".proood-metrics-")
        .suffix(&format!(".tmp-{}", std::process::id()))
        .tempfile_in(dir)
        .map_err(|e| MetricsError::io(dir, "creating a temporary state file", e))?;
    {
        let mut w = BufWriter::with_capacity(1 << 20, tmp.as_file());
        let io = |e| MetricsError::io(tmp.path(), "writing the state file", e);
        w.write_all(MAGIC).map_err(io)?;
        w.write_all(&VERSION.to_le_bytes()).map_err(io)?;
        w.write_all(&(json.len() as u64).to_le_bytes())
            .map_err(io)?;
        w.write_all(&json).map_err(io)?;
        body(&mut w)?;
        w.flush().map_err(io)?;
    }
    tmp.as_file()
        .sync_all()
        .map_err(|e| MetricsError::io(tmp.path(), "syncing the state file", e))?;
    tmp.persist(path).map_err(|e| {
        MetricsError::io(path, "renaming the finished state file into place", e.error)
    })?;
    Ok(())
}

/// An opened state file: its header, and the file positioned data for the run.
pub(crate) struct OpenedState {
    pub file: File,
    pub header: StateHeader,
    pub body_offset: u64,
    /// The file's format version, [`OLDEST_VERSION`]..=[`VERSION`].
    pub version: u32,
}

/// Opens and checks a state file (magic, version, header); the run is read later.
pub(crate) fn open_state(path: &Path) -> Result<OpenedState> {
    let bad = |detail: String| MetricsError::Format {
        path: path.to_path_buf(),
        detail,
    };
    let mut file =
        File::open(path).map_err(|e| MetricsError::io(path, "opening the state file", e))?;
    let mut fixed = [0u8; 20];
    file.read_exact(&mut fixed)
        .map_err(|e| bad(format!("cannot read the 20-byte preamble: {e}")))?;
    if &fixed[..8] != MAGIC {
        return Err(bad(format!(
            "magic bytes {:?}, expected {:?}",
            &fixed[..8],
            MAGIC
        )));
    }
    let mut v = [0u8; 4];
    v.copy_from_slice(&fixed[8..12]);
    let version = u32::from_le_bytes(v);
    if !(OLDEST_VERSION..=VERSION).contains(&version) {
        return Err(bad(format!(
            "format version {version}, this build reads versions {OLDEST_VERSION}..={VERSION}; write it again with this proood"
        )));
    }
    let mut l = [0u8; 8];
    l.copy_from_slice(&fixed[12..20]);
    let len = u64::from_le_bytes(l);
    if len > MAX_HEADER_BYTES {
        return Err(bad(format!(
            "header length {len} bytes exceeds {MAX_HEADER_BYTES}"
        )));
    }
    let mut json = vec![0u8; len as usize];
    file.read_exact(&mut json)
        .map_err(|e| bad(format!("cannot read the {len}-byte header: {e}")))?;
    let header: StateHeader = serde_json::from_slice(&json)
        .map_err(|e| bad(format!("header JSON does not parse: {e}")))?;
    if header.format != FORMAT_NAME {
        return Err(bad(format!(
            "format {:?}, expected {FORMAT_NAME:?}",
            header.format
        )));
    }
    Ok(OpenedState {
        file,
        header,
        body_offset: 20 + len,
        version,
    })
}
