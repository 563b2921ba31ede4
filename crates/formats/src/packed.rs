//! KITTI-layout sequences packed into one MCAP file (`proood mcap pack`), read back
//! memory-mapped through the file's index, so a dataset can be given as `DIR` or as
//! `FILE.mcap` and every reader sees the same bytes.
//!
//! Every message is the unchanged bytes of one dataset file (the PNG, the `.npy`, the
//! `calib.txt` text, ...), so the parsers of this crate run on identical input whichever
//! layout the data came in. One channel per sequence and kind of file, with channel metadata
//! `sequence` and `kind`, message encoding [`MESSAGE_ENCODING`] and a schema named after the
//! file format (no schema data: the bytes are the documented file format itself):
//!
//! | kind | schema | file it holds |
//! |---|---|---|
//! | `image` | `proood.Png` | `sequences/<seq>/<image_dir>/<frame>.png` |
//! | `image_3` | `proood.Png` | `sequences/<seq>/<right_image_dir>/<frame>.png` (the stereo pair's right camera; files packed before it existed have none) |
//! | `calib` | `proood.CalibTxt` | `sequences/<seq>/calib.txt` (one message) |
//! | `poses` | `proood.PosesTxt` | `sequences/<seq>/poses.txt` (one message, when present) |
//! | `times` | `proood.TimesTxt` | `sequences/<seq>/times.txt` (one message, when present) |
//! | `depth` | `proood.Depth` | `depth/sequences/<seq>/<frame>.npy` (float32 metres) |
//! | `labels_1_1` | `proood.LabelsNpy` | `labels/<seq>/<frame>_1_1.npy` |
//! | `voxels_label` | `proood.VoxelLabel` | `sequences/<seq>/voxels/<frame>.label` (uint16) |
//! | `voxels_invalid` | `proood.VoxelBits` | `sequences/<seq>/voxels/<frame>.invalid` (bit-packed) |
//!
//! A frame's messages carry the frame number as MCAP `sequence` and its timestamp as log
//! time (`times.txt`, else frame x 0.1 s). The metadata record `proood.pack.<seq>` lists the
//! sequence's frames and their log times (`frames`, `log_times_ns`, space-separated): the
//! reader maps the chunk indexes' (channel, log time) entries back to frames with it, so one
//! frame is read by decompressing only its chunk. The descriptor `dataset.toml`, when the
//! dataset had one, is the attachment [`DESCRIPTOR_ATTACHMENT`].
//!
//! The footer, summary, metadata, attachment and message index records are read by
//! [`crate::mcap_summary`], a message out of its chunk by `crate::mcap_chunk`: both check
//! every length against the bytes really there, so a damaged file is an error naming it,
//! never an abort or a reservation of what a damaged length declares.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use memmap2::Mmap;

use crate::mcap_summary::{self, ChunkIndex, MessageIndexEntry, Summary};
use crate::{FormatError, Result};

/// Message encoding of every packed channel: the message is the bytes of one dataset file.
pub const MESSAGE_ENCODING: &str = "proood.file";
/// MCAP profile of packed datasets (header record).
pub const PROFILE: &str = "proood.kitti";
/// Name of the attached dataset descriptor.
pub const DESCRIPTOR_ATTACHMENT: &str = "dataset.toml";
/// Prefix of the per-sequence metadata records.
pub const SEQUENCE_METADATA: &str = "proood.pack.";

/// The kinds of file a packed sequence holds, with their schema names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kind {
    /// Camera image (PNG bytes).
    Image,
    /// The right camera's image of the stereo pair (PNG bytes).
    ImageRight,
    /// `calib.txt`.
    Calib,
    /// `poses.txt`.
    Poses,
    /// `times.txt`.
    Times,
    /// Depth map `.npy`.
    Depth,
    /// `_1_1.npy` label grid (training ids).
    LabelsNpy,
    /// `.label` raw ids.
    VoxelLabel,
    /// `.invalid` bits.
    VoxelInvalid,
}

impl Kind {
    /// Every kind.
    pub const ALL: [Kind; 9] = [
        Kind::Image,
        Kind::ImageRight,
        Kind::Calib,
        Kind::Poses,
        Kind::Times,
        Kind::Depth,
        Kind::LabelsNpy,
        Kind::VoxelLabel,
        Kind::VoxelInvalid,
    ];

    /// The `kind` channel metadata value.
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Image => "image",
            Kind::ImageRight => "image_3",
            Kind::Calib => "calib",
            Kind::Poses => "poses",
            Kind::Times => "times",
            Kind::Depth => "depth",
            Kind::LabelsNpy => "labels_1_1",
            Kind::VoxelLabel => "voxels_label",
            Kind::VoxelInvalid => "voxels_invalid",
        }
    }

    /// The schema name of the channel.
    pub fn schema(self) -> &'static str {
        match self {
            Kind::Image | Kind::ImageRight => "proood.Png",
            Kind::Calib => "proood.CalibTxt",
            Kind::Poses => "proood.PosesTxt",
            Kind::Times => "proood.TimesTxt",
            Kind::Depth => "proood.Depth",
            Kind::LabelsNpy => "proood.LabelsNpy",
            Kind::VoxelLabel => "proood.VoxelLabel",
            Kind::VoxelInvalid => "proood.VoxelBits",
        }
    }

    /// True for the kinds with one message per sequence rather than per frame.
    pub fn per_sequence(self) -> bool {
        matches!(self, Kind::Calib | Kind::Poses | Kind::Times)
    }

    /// The kind named `s`.
    pub fn parse(s: &str) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| k.as_str() == s)
    }

    /// The channel topic of this kind in sequence `seq`.
    pub fn topic(self, seq: &str) -> String {
        format!("/kitti/{seq}/{}", self.as_str())
    }
}

/// True when `path` is a file (not a folder) whose name ends in `.mcap`: a packed dataset.
pub fn is_packed(path: &Path) -> bool {
    path.is_file()
        && path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// Where one message lives: its chunk and its entry in the chunk's message index.
#[derive(Debug, Clone)]
struct Location {
    chunk: usize,
    entry: MessageIndexEntry,
}

/// The messages of one sequence.
#[derive(Debug, Default)]
struct SequenceIndex {
    frames: Vec<u32>,
    by_kind: HashMap<Kind, BTreeMap<u64, Location>>,
    time_of: HashMap<u32, u64>,
}

/// Largest uncompressed chunk a packed dataset may declare (256 MiB; `proood mcap pack`
/// writes chunks of a few MB, one frame's largest entry at most).
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// A packed dataset opened for reading: the file memory-mapped, its summary and the message
/// locations of every sequence.
pub struct PackedDataset {
    path: PathBuf,
    map: Mmap,
    summary: Summary,
    sequences: BTreeMap<String, SequenceIndex>,
}

impl std::fmt::Debug for PackedDataset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedDataset")
            .field("path", &self.path)
            .field("sequences", &self.sequences.keys().collect::<Vec<_>>())
            .finish()
    }
}

impl PackedDataset {
    /// Maps `path` and reads its summary, chunk and message indexes and the sequences'
    /// frame tables. Nothing is decompressed.
    pub fn open(path: &Path) -> Result<Arc<PackedDataset>> {
        let bad = |m: String| FormatError::parse(path, m);
        let file = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
        // SAFETY: read-only map; a file truncated by another process while mapped is outside
        // what this reader defends against (as with the .npy reader).
        let map = unsafe { Mmap::map(&file) }.map_err(|e| FormatError::io(path, e))?;
        // Read with every length checked (crate::mcap_summary): the mcap crate reserves what a
        // damaged string or map length declares before reading it.
        let summary = mcap_summary::read_summary(path, &map)?.ok_or_else(|| {
            bad(
                "MCAP file has no summary section (no index); re-create it with `proood mcap pack`"
                    .into(),
            )
        })?;
        let mut sequences: BTreeMap<String, SequenceIndex> = BTreeMap::new();
        // Frame tables from the metadata records.
        for index in &summary.metadata_indexes {
            let Some(seq) = index.name.strip_prefix(SEQUENCE_METADATA) else {
                continue;
            };
            let meta = mcap_summary::metadata(path, &map, index)?;
            let list = |key: &str| -> Result<Vec<u64>> {
                let text = meta
                    .metadata
                    .get(key)
                    .ok_or_else(|| bad(format!("metadata {} has no key {key:?}", index.name)))?;
                text.split_whitespace()
                    .map(|t| {
                        t.parse::<u64>().map_err(|_| {
                            bad(format!(
                                "metadata {} key {key}: {t:?} is not a number",
                                index.name
                            ))
                        })
                    })
                    .collect()
            };
            let frames = list("frames")?;
            let times = list("log_times_ns")?;
            if frames.len() != times.len() {
                return Err(bad(format!(
                    "metadata {}: {} frames but {} log times",
                    index.name,
                    frames.len(),
                    times.len()
                )));
            }
            let s = sequences.entry(seq.to_owned()).or_default();
            for (&f, &t) in frames.iter().zip(&times) {
                let f = u32::try_from(f).map_err(|_| {
                    bad(format!(
                        "metadata {}: frame {f} is out of range",
                        index.name
                    ))
                })?;
                s.frames.push(f);
                s.time_of.insert(f, t);
            }
            s.frames.sort_unstable();
        }
        if sequences.is_empty() {
            return Err(bad(format!(
                "no packed sequence in this MCAP file (no {SEQUENCE_METADATA}<seq> metadata); pack a KITTI-layout folder with `proood mcap pack`"
            )));
        }
        // Message locations from the chunk indexes (message indexes are read, chunks are not).
        for ci in 0..summary.chunk_indexes.len() {
            for (channel, entries) in summary.message_indexes(path, &map, ci)? {
                let (Some(seq), Some(kind)) = (
                    channel.metadata.get("sequence"),
                    channel.metadata.get("kind").and_then(|k| Kind::parse(k)),
                ) else {
                    continue;
                };
                let Some(s) = sequences.get_mut(seq) else {
                    continue;
                };
                let slot = s.by_kind.entry(kind).or_default();
                for entry in entries {
                    slot.insert(entry.log_time, Location { chunk: ci, entry });
                }
            }
        }
        Ok(Arc::new(PackedDataset {
            path: path.to_owned(),
            map,
            summary,
            sequences,
        }))
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The packed sequences, sorted.
    pub fn sequences(&self) -> Vec<String> {
        self.sequences.keys().cloned().collect()
    }

    /// The frames of `seq` (numeric order), or `None` when it is not in the file.
    pub fn frames(&self, seq: &str) -> Option<&[u32]> {
        self.sequences.get(seq).map(|s| s.frames.as_slice())
    }

    /// The log time of a frame (nanoseconds).
    pub fn log_time(&self, seq: &str, frame: u32) -> Option<u64> {
        self.sequences.get(seq)?.time_of.get(&frame).copied()
    }

    fn locate(&self, seq: &str, kind: Kind, frame: Option<u32>) -> Option<&Location> {
        let s = self.sequences.get(seq)?;
        let slot = s.by_kind.get(&kind)?;
        match frame {
            None => slot.values().next(),
            Some(f) => slot.get(s.time_of.get(&f)?),
        }
    }

    /// True when the file holds this entry (`frame` is ignored for per-sequence kinds).
    pub fn has(&self, seq: &str, kind: Kind, frame: u32) -> bool {
        self.locate(seq, kind, (!kind.per_sequence()).then_some(frame))
            .is_some()
    }

    /// A name for the entry in messages: `FILE.mcap#/kitti/<seq>/<kind>/<frame>`.
    pub fn origin(&self, seq: &str, kind: Kind, frame: u32) -> PathBuf {
        let mut s = self.path.as_os_str().to_owned();
        if kind.per_sequence() {
            s.push(format!("#{}", kind.topic(seq)));
        } else {
            s.push(format!("#{}/{frame:06}", kind.topic(seq)));
        }
        PathBuf::from(s)
    }

    /// The bytes of an entry (decompressing only its chunk), or `None` when absent.
    pub fn read(&self, seq: &str, kind: Kind, frame: u32) -> Result<Option<Vec<u8>>> {
        let Some(loc) = self.locate(seq, kind, (!kind.per_sequence()).then_some(frame)) else {
            return Ok(None);
        };
        let chunk: &ChunkIndex = &self.summary.chunk_indexes[loc.chunk];
        // Read with every length checked (crate::mcap_chunk): the mcap crate would trust a
        // damaged length inside the chunk and abort on the allocation.
        crate::mcap_chunk::message_data(&self.map, chunk.chunk_start_offset, loc.entry.offset, MAX_CHUNK_BYTES)
            .map(Some)
            .map_err(|e| FormatError::parse(self.origin(seq, kind, frame), format!("cannot read this MCAP message: {e}; the file is damaged, re-create it with `proood mcap pack`")))
    }

    /// The bytes of an entry that must exist; the error names the entry and the fix.
    pub fn require(&self, seq: &str, kind: Kind, frame: u32) -> Result<Vec<u8>> {
        self.read(seq, kind, frame)?.ok_or_else(|| {
            FormatError::parse(
                self.origin(seq, kind, frame),
                format!(
                    "not in this packed dataset (no {} message); re-pack the sequence with it",
                    kind.schema()
                ),
            )
        })
    }

    /// The bytes of the attachment `name`, if the file has one.
    pub fn attachment(&self, name: &str) -> Result<Option<Vec<u8>>> {
        let Some(index) = self
            .summary
            .attachment_indexes
            .iter()
            .find(|a| a.name == name)
        else {
            return Ok(None);
        };
        let a = mcap_summary::attachment(&self.path, &self.map, index)?;
        Ok(Some(a.data.to_vec()))
    }
}

/// The dataset descriptor attached to a packed dataset, as text, if it has one.
pub fn descriptor_text(path: &Path) -> Result<Option<String>> {
    let packed = PackedDataset::open(path)?;
    match packed.attachment(DESCRIPTOR_ATTACHMENT)? {
        None => Ok(None),
        Some(bytes) => String::from_utf8(bytes).map(Some).map_err(|_| {
            FormatError::parse(
                path,
                format!("attachment {DESCRIPTOR_ATTACHMENT} is not UTF-8 text"),
            )
        }),
    }
}

#[cfg(test)]
mod fuzz_regressions {
    use super::*;

    /// Fuzz target `mcap` found a packed file (one byte changed inside a zstd-compressed
    /// chunk) on which the mcap 0.26 crate's chunk reading asked for 0x0700...0011 bytes and
    /// the process aborted. Fixed by reading chunks through `crate::mcap_chunk`.
    #[test]
    fn a_chunk_declaring_a_huge_uncompressed_size_is_an_error() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../fuzz/corpus/mcap/regression-huge-chunk-size.mcap");
        let d = PackedDataset::open(&p).unwrap();
        let mut errors = 0;
        for seq in d.sequences() {
            for &f in d.frames(&seq).unwrap_or_default() {
                for kind in Kind::ALL {
                    if let Err(e) = d.read(&seq, kind, f) {
                        errors += 1;
                        let e = e.to_string();
                        assert!(
                            e.contains("regression-huge-chunk-size.mcap#/kitti/")
                                && e.contains("the file is damaged"),
                            "{e}"
                        );
                    }
                }
            }
        }
        assert!(errors > 0, "the damaged chunk must be reported");
    }

    /// Fuzz target `mcap` found a packed file (a Channel record's metadata string length
    /// damaged to 0xffffff3c-ish) on which `mcap::Summary::read` (through binrw) reserved the
    /// declared ~4 GiB before reading: out of memory under libFuzzer's 2 GiB limit. Fixed by
    /// reading the summary through `crate::mcap_summary`, every length checked first.
    #[test]
    fn a_damaged_channel_metadata_length_is_an_error_not_a_reservation() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../fuzz/corpus/mcap/regression-oom-channel-metadata.mcap");
        let e = PackedDataset::open(&p).unwrap_err().to_string();
        assert!(e.contains("regression-oom-channel-metadata.mcap: not a readable MCAP file (Channel record at offset 9823: metadata"), "{e}");
        assert!(e.contains("re-create it with `proood mcap pack`"), "{e}");
    }

    /// The valid seed of the fuzz corpus (`proood synth` data, sequence 07, frames 0 and 1,
    /// 16x16x4 grid, `proood mcap pack`) opens and reads as packed: the values checked were
    /// read from the file's records by hand (a Python `struct` walk of the summary).
    #[test]
    fn the_valid_seed_reads_back() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../fuzz/corpus/mcap/two-frames-16x16x4.mcap");
        let d = PackedDataset::open(&p).unwrap();
        assert_eq!(d.sequences(), vec!["07".to_owned()]);
        assert_eq!(d.frames("07"), Some(&[0u32, 1][..]));
        assert_eq!(
            (d.log_time("07", 0), d.log_time("07", 1)),
            (Some(0), Some(100_000_000))
        );
        for f in [0, 1] {
            for kind in [Kind::Image, Kind::Depth, Kind::Calib] {
                let bytes = d.require("07", kind, f).unwrap();
                assert!(!bytes.is_empty(), "{kind:?} {f}");
            }
            assert!(
                d.require("07", Kind::Image, f)
                    .unwrap()
                    .starts_with(b"\x89PNG\r\n\x1a\n")
            );
            assert!(
                d.require("07", Kind::Depth, f)
                    .unwrap()
                    .starts_with(b"\x93NUMPY")
            );
        }
        assert!(!d.has("07", Kind::Image, 2));
        // Packed before the right camera was: readable, with no right images.
        assert!(!d.has("07", Kind::ImageRight, 0));
        let text = descriptor_text(&p).unwrap().unwrap();
        assert!(
            text.starts_with("# Written by `proood synth`") && text.contains("dims = [16, 16, 4]"),
            "{text}"
        );
    }
}
