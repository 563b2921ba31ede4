//! `proood mcap pack`: KITTI-layout sequences packed into one MCAP file, in the layout
//! `proood_formats::packed` documents and reads (every message is one dataset file's bytes,
//! unchanged). Frames are written in numeric order, a frame's files together, zstd level-1
//! chunks with chunk and message indexes, so a reader decompresses only the chunks of the
//! frames it reads. The folder's `dataset.toml`, when present, is attached.
//!
//! Packed per frame: the camera image, the stereo pair's right image (`image_3`), the depth
//! map, and ground truth (`_1_1.npy`, or `.label` with `.invalid`) where present; per
//! sequence: `calib.txt`, `poses.txt` and `times.txt` where present. Not packed: the
//! grey-scale cameras 0 and 1, `.bin` / `.occluded` voxel files and `_1_2.npy` (nothing in
//! inference reads them).
//!
//! Log times: `times.txt` (seconds) when it has a strictly increasing entry for every
//! frame, else frame x 0.1 s.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use proood_formats::atomic::{read_bytes, temp_path};
use proood_formats::dataset::Dataset;
use proood_formats::packed::{
    DESCRIPTOR_ATTACHMENT, Kind, MESSAGE_ENCODING, PROFILE, SEQUENCE_METADATA,
};
use proood_formats::sequence::SequenceReader;

use crate::{McapError, Result};

/// What to pack.
#[derive(Debug, Clone)]
pub struct PackOptions {
    /// The dataset root (KITTI layout).
    pub data: PathBuf,
    /// Its descriptor (layout: image folder names).
    pub dataset: Dataset,
    /// Sequences to pack.
    pub sequences: Vec<String>,
    /// Frames `[start, end)` of each sequence; `None` sides are open.
    pub frames: (Option<u32>, Option<u32>),
    /// The `.mcap` to write.
    pub out: PathBuf,
}

/// What was packed.
#[derive(Debug, Clone, PartialEq)]
pub struct PackSummary {
    /// The file written.
    pub path: PathBuf,
    /// Frames per sequence.
    pub frames: BTreeMap<String, usize>,
    /// Messages written.
    pub messages: u64,
    /// Size of the file in bytes.
    pub bytes: u64,
}

/// The log time of every frame: `times.txt` when it covers them all and strictly increases,
/// else frame x 0.1 s.
pub fn log_times(frames: &[u32], times_txt: Option<&str>) -> Vec<u64> {
    let fallback = || frames.iter().map(|&f| u64::from(f) * 100_000_000).collect();
    let Some(text) = times_txt else {
        return fallback();
    };
    let times: Vec<f64> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .filter_map(|l| l.trim().parse::<f64>().ok())
        .collect();
    let picked: Option<Vec<u64>> = frames
        .iter()
        .map(|&f| {
            times
                .get(f as usize)
                .copied()
                .filter(|t| t.is_finite() && *t >= 0.0)
                .map(|t| (t * 1e9).round() as u64)
        })
        .collect();
    match picked {
        Some(v) if v.windows(2).all(|w| w[0] < w[1]) => v,
        _ => fallback(),
    }
}

/// Packs the sequences of `opts.data` into `opts.out` (atomically: a temporary sibling,
/// then renamed).
pub fn pack(opts: &PackOptions) -> Result<PackSummary> {
    let out = &opts.out;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| McapError::io(dir, e))?;
    }
    let tmp = temp_path(out);
    let result = write_pack(opts, &tmp);
    match result {
        Ok((frames, messages)) => {
            std::fs::rename(&tmp, out).map_err(|e| McapError::io(out, e))?;
            let bytes = std::fs::metadata(out)
                .map_err(|e| McapError::io(out, e))?
                .len();
            Ok(PackSummary {
                path: out.clone(),
                frames,
                messages,
                bytes,
            })
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

fn optional(path: &Path) -> Result<Option<Vec<u8>>> {
    if path.is_file() {
        Ok(Some(read_bytes(path)?))
    } else {
        Ok(None)
    }
}

fn write_pack(opts: &PackOptions, tmp: &Path) -> Result<(BTreeMap<String, usize>, u64)> {
    let out = &opts.out;
    let m = |what: &str| McapError::mcap(out, what.to_owned());
    let file = File::create(tmp).map_err(|e| McapError::io(tmp, e))?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .compression_threads(0)
        .profile(PROFILE)
        .library(format!("proood {}", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::with_capacity(1 << 20, file))
        .map_err(m("creating the writer"))?;
    let mut counts = BTreeMap::new();
    let mut messages = 0u64;
    for seq in &opts.sequences {
        let reader = SequenceReader::open(&opts.data, &opts.dataset, seq)?;
        let layout = reader
            .layout()
            .ok_or_else(|| {
                McapError::Invalid(format!(
                    "{}: already a packed dataset; give the KITTI-layout folder",
                    opts.data.display()
                ))
            })?
            .clone();
        let (a, b) = opts.frames;
        let frames: Vec<u32> = reader
            .frames()
            .iter()
            .copied()
            .filter(|f| a.is_none_or(|a| *f >= a) && b.is_none_or(|b| *f < b))
            .collect();
        if frames.is_empty() {
            return Err(McapError::Invalid(format!(
                "sequence {seq}: the frame range selects no frame of {}",
                opts.data.display()
            )));
        }
        let times_path = layout.sequence_dir(seq).join("times.txt");
        let times_txt = optional(&times_path)?;
        let times_text = times_txt.as_deref().map(String::from_utf8_lossy);
        let times = log_times(&frames, times_text.as_deref());
        let mut channel = BTreeMap::new();
        for kind in Kind::ALL {
            let schema = w
                .add_schema(kind.schema(), "", &[])
                .map_err(m("adding a schema"))?;
            let meta = BTreeMap::from([
                ("sequence".to_owned(), seq.clone()),
                ("kind".to_owned(), kind.as_str().to_owned()),
            ]);
            channel.insert(
                kind,
                w.add_channel(schema, &kind.topic(seq), MESSAGE_ENCODING, &meta)
                    .map_err(m("adding a channel"))?,
            );
        }
        let mut put = |w: &mut mcap::Writer<BufWriter<File>>,
                       kind: Kind,
                       frame: u32,
                       ns: u64,
                       data: &[u8]|
         -> Result<()> {
            let header = mcap::records::MessageHeader {
                channel_id: channel[&kind],
                sequence: frame,
                log_time: ns,
                publish_time: ns,
            };
            messages += 1;
            w.write_to_known_channel(&header, data)
                .map_err(McapError::mcap(
                    out,
                    format!("writing {} {frame:06}", kind.topic(seq)),
                ))
        };
        let first = times.first().copied().unwrap_or(0);
        put(
            &mut w,
            Kind::Calib,
            0,
            first,
            &read_bytes(&layout.calib_path(seq))?,
        )?;
        if let Some(p) = optional(&layout.poses_path(seq))? {
            put(&mut w, Kind::Poses, 0, first, &p)?;
        }
        if let Some(t) = &times_txt {
            put(&mut w, Kind::Times, 0, first, t)?;
        }
        for (&f, &ns) in frames.iter().zip(&times) {
            put(
                &mut w,
                Kind::Image,
                f,
                ns,
                &read_bytes(&layout.image_path(seq, f))?,
            )?;
            let files = [
                (Kind::ImageRight, layout.right_image_path(seq, f)),
                (Kind::Depth, layout.depth_path(seq, f)),
                (Kind::LabelsNpy, layout.label_npy_path(seq, f, "1_1")),
                (Kind::VoxelLabel, layout.voxels_path(seq, f, "label")),
                (Kind::VoxelInvalid, layout.voxels_path(seq, f, "invalid")),
            ];
            for (kind, path) in files {
                if let Some(bytes) = optional(&path)? {
                    put(&mut w, kind, f, ns, &bytes)?;
                }
            }
        }
        let join = |v: Vec<String>| v.join(" ");
        let meta = BTreeMap::from([
            (
                "frames".to_owned(),
                join(frames.iter().map(u32::to_string).collect()),
            ),
            (
                "log_times_ns".to_owned(),
                join(times.iter().map(u64::to_string).collect()),
            ),
            (
                "image_dir".to_owned(),
                layout
                    .image_dir(seq)
                    .strip_prefix(&opts.data)
                    .unwrap_or(Path::new(""))
                    .display()
                    .to_string(),
            ),
        ]);
        w.write_metadata(&mcap::records::Metadata {
            name: format!("{SEQUENCE_METADATA}{seq}"),
            metadata: meta,
        })
        .map_err(m("writing metadata"))?;
        counts.insert(seq.clone(), frames.len());
    }
    if let Some(text) = optional(&opts.data.join("dataset.toml"))? {
        w.attach(&mcap::Attachment {
            log_time: 0,
            create_time: 0,
            name: DESCRIPTOR_ATTACHMENT.into(),
            media_type: "application/toml".into(),
            data: text.into(),
        })
        .map_err(m("attaching dataset.toml"))?;
    }
    w.finish().map_err(m("writing the summary"))?;
    let file = w
        .into_inner()
        .into_inner()
        .map_err(|e| McapError::io(tmp, e.into_error()))?;
    file.sync_all().map_err(|e| McapError::io(tmp, e))?;
    Ok((counts, messages))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_times_from_times_txt_or_frame_index() {
        assert_eq!(log_times(&[0, 2], None), vec![0, 200_000_000]);
        assert_eq!(
            log_times(&[0, 2], Some("0.0\n0.103\n0.2071\n")),
            vec![0, 207_100_000]
        );
        // Not covering every frame, or not increasing: frame x 0.1 s.
        assert_eq!(log_times(&[0, 5], Some("0.0\n0.1\n")), vec![0, 500_000_000]);
        assert_eq!(log_times(&[0, 1], Some("1.0\n1.0\n")), vec![0, 100_000_000]);
    }
}
