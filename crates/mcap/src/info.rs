//! `proood mcap info FILE`: what an MCAP file holds, from its summary section alone
//! (nothing is decompressed): header, channels with schema names, encodings and message
//! counts, the time range, chunks, attachments and metadata.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use memmap2::Mmap;
use proood_formats::mcap_summary::{self, Header};

use crate::{McapError, Result};

/// One channel of the file.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ChannelInfo {
    /// Channel id.
    pub id: u16,
    /// Topic.
    pub topic: String,
    /// Schema name ("" without a schema).
    pub schema: String,
    /// Schema encoding ("protobuf", "jsonschema", "" = none).
    pub schema_encoding: String,
    /// Message encoding.
    pub message_encoding: String,
    /// Messages on the channel.
    pub messages: u64,
}

/// The summary of an MCAP file.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct McapInfo {
    /// The file.
    pub path: PathBuf,
    /// Its size in bytes.
    pub bytes: u64,
    /// Header profile.
    pub profile: String,
    /// Header library.
    pub library: String,
    /// Channels by id.
    pub channels: Vec<ChannelInfo>,
    /// All messages.
    pub messages: u64,
    /// First and last log time (ns).
    pub time_range_ns: (u64, u64),
    /// Chunks, and their compressions ("zstd", "" = none).
    pub chunks: u64,
    /// Distinct chunk compressions.
    pub compression: Vec<String>,
    /// Attachments: (name, media type, bytes).
    pub attachments: Vec<(String, String, u64)>,
    /// Metadata records: name -> key/values.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
}

/// Reads the summary of `path`; a truncated or damaged file is an error naming it and the
/// damaged record. The header, footer, summary section and metadata records are read by
/// [`proood_formats::mcap_summary`], which checks every length against the bytes really
/// there (the mcap crate's `Summary::read` reserved a damaged u32 length, ~4 GiB, first).
pub fn info(path: &Path) -> Result<McapInfo> {
    let file = std::fs::File::open(path).map_err(|e| McapError::io(path, e))?;
    // SAFETY: read-only map of a file this process does not write.
    let map = unsafe { Mmap::map(&file) }.map_err(|e| McapError::io(path, e))?;
    let summary = mcap_summary::read_summary(path, &map)?.ok_or_else(|| {
        McapError::Invalid(format!(
            "{}: the MCAP file has no summary section; `mcap recover` can rebuild one",
            path.display()
        ))
    })?;
    let Header { profile, library } = mcap_summary::header(path, &map)?;
    let stats = summary.statistics.clone().unwrap_or_default();
    let mut channels: Vec<ChannelInfo> = summary
        .channels
        .values()
        .map(|c| {
            let schema = summary.schemas.get(&c.schema_id);
            ChannelInfo {
                id: c.id,
                topic: c.topic.clone(),
                schema: schema.map(|s| s.name.clone()).unwrap_or_default(),
                schema_encoding: schema.map(|s| s.encoding.clone()).unwrap_or_default(),
                message_encoding: c.message_encoding.clone(),
                messages: stats
                    .channel_message_counts
                    .get(&c.id)
                    .copied()
                    .unwrap_or(0),
            }
        })
        .collect();
    channels.sort_by_key(|c| c.id);
    let mut compression: Vec<String> = summary
        .chunk_indexes
        .iter()
        .map(|c| c.compression.clone())
        .collect();
    compression.sort();
    compression.dedup();
    let attachments = summary
        .attachment_indexes
        .iter()
        .map(|a| (a.name.clone(), a.media_type.clone(), a.data_size))
        .collect();
    let mut metadata = BTreeMap::new();
    for index in &summary.metadata_indexes {
        let m = mcap_summary::metadata(path, &map, index)?;
        metadata.insert(m.name, m.metadata);
    }
    Ok(McapInfo {
        path: path.to_owned(),
        bytes: map.len() as u64,
        profile,
        library,
        channels,
        messages: stats.message_count,
        time_range_ns: (stats.message_start_time, stats.message_end_time),
        chunks: summary.chunk_indexes.len() as u64,
        compression,
        attachments,
        metadata,
    })
}

impl fmt::Display for McapInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (a, b) = self.time_range_ns;
        writeln!(
            f,
            "file:        {} ({} bytes)",
            self.path.display(),
            self.bytes
        )?;
        writeln!(
            f,
            "profile:     {:?}, library {:?}",
            self.profile, self.library
        )?;
        writeln!(f, "messages:    {}", self.messages)?;
        writeln!(
            f,
            "time range:  {:.3} s .. {:.3} s ({:.3} s)",
            a as f64 / 1e9,
            b as f64 / 1e9,
            b.saturating_sub(a) as f64 / 1e9
        )?;
        let comp = if self.compression.is_empty() {
            "-".to_owned()
        } else {
            self.compression
                .iter()
                .map(|c| if c.is_empty() { "none" } else { c })
                .collect::<Vec<_>>()
                .join(", ")
        };
        writeln!(f, "chunks:      {} ({comp})", self.chunks)?;
        writeln!(f, "channels:    {}", self.channels.len())?;
        for c in &self.channels {
            let schema = if c.schema.is_empty() {
                "(no schema)".to_owned()
            } else {
                format!(
                    "{} [{}]",
                    c.schema,
                    if c.schema_encoding.is_empty() {
                        "-"
                    } else {
                        &c.schema_encoding
                    }
                )
            };
            writeln!(
                f,
                "  {:>3} {:<28} {:>7} msgs  {schema}  encoding {}",
                c.id, c.topic, c.messages, c.message_encoding
            )?;
        }
        writeln!(f, "attachments: {}", self.attachments.len())?;
        for (name, media, size) in &self.attachments {
            writeln!(f, "  {name} ({media}, {size} bytes)")?;
        }
        writeln!(f, "metadata:    {}", self.metadata.len())?;
        for (name, kv) in &self.metadata {
            writeln!(f, "  {name}")?;
            for (k, v) in kv {
                let v = if v.len() > 72 {
                    format!(
                        "{}... ({} chars)",
                        &v[..v.char_indices().nth(72).map_or(v.len(), |(i, _)| i)],
                        v.len()
                    )
                } else {
                    v.clone()
                };
                writeln!(f, "    {k} = {v}")?;
            }
        }
        Ok(())
    }
}
