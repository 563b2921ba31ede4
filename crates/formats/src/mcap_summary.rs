//! Bounded reading of an MCAP file's header, footer, summary section, and the Metadata,
//! Attachment and Message Index records the summary points to: what a packed dataset
//! ([`crate::packed`]) needs to find its frames, and what `proood mcap info` prints.
//!
//! The mcap crate (through binrw) reserves whatever a u32 string or map length declares before
//! reading it, so one damaged length in a Channel record's metadata made it ask for 4 GiB (found
//! by the `mcap` fuzz target, `fuzz/corpus/mcap/regression-oom-channel-metadata.mcap`). Here,
//! as in [`crate::mcap_chunk`], every length is checked against the bytes that really remain
//! (of the record, of the section, of the file) before anything is sliced or copied, so the
//! memory used is bounded by the file's size. Errors name the record kind and its file offset.
//!
//! Layout (MCAP spec, <https://mcap.dev/spec>, major version 0; little endian; a String is a
//! u32 byte length and UTF-8 bytes; a Map or an Array is a u32 byte length and its entries):
//!
//! - file: magic `\x89MCAP0\r\n`, records, Footer, magic; a record is a u8 opcode, a u64
//!   content length and the content. Fields added by later minor versions follow the known
//!   ones, so bytes after the known fields of a record are ignored.
//! - Header (0x01), the first record after the leading magic: String profile, String library.
//! - Footer (0x02): u64 summary_start, u64 summary_offset_start, u32 summary_crc (CRC-32 of
//!   the bytes from summary_start through the footer's summary_offset_start field; 0 = none).
//!   summary_start 0 = no summary section.
//! - Schema (0x03): u16 id (not 0), String name, String encoding, u32-prefixed data.
//! - Channel (0x04): u16 id, u16 schema_id (0 = none), String topic, String
//!   message_encoding, Map<String, String> metadata.
//! - Message Index (0x07): u16 channel_id, Array<(u64 log_time, u64 offset)>.
//! - Chunk Index (0x08): u64 message_start_time, u64 message_end_time, u64
//!   chunk_start_offset, u64 chunk_length, Map<u16, u64> message_index_offsets, u64
//!   message_index_length, String compression, u64 compressed_size, u64 uncompressed_size.
//! - Attachment (0x09): u64 log_time, u64 create_time, String name, String media_type,
//!   u64-prefixed data, u32 crc (CRC-32 of the fields before it; 0 = none).
//! - Attachment Index (0x0A): u64 offset, u64 length, u64 log_time, u64 create_time, u64
//!   data_size, String name, String media_type.
//! - Statistics (0x0B): u64 message_count, u16 schema_count, u32 channel_count, u32
//!   attachment_count, u32 metadata_count, u32 chunk_count, u64 message_start_time, u64
//!   message_end_time, Map<u16, u64> channel_message_counts.
//! - Metadata (0x0C): String name, Map<String, String> metadata.
//! - Metadata Index (0x0D): u64 offset, u64 length, String name.
//! - Summary Offset (0x0E): u8 group_opcode, u64 group_start, u64 group_length.
//!
//! Other opcodes in the summary and summary offset sections are skipped by their length.

use std::collections::BTreeMap;
use std::path::Path;

use crate::mcap_chunk::Cursor;
use crate::{FormatError, Result};

/// The magic bytes at both ends of an MCAP file (major version 0).
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Record opcodes (MCAP spec).
pub mod op {
    /// Header.
    pub const HEADER: u8 = 0x01;
    /// Footer.
    pub const FOOTER: u8 = 0x02;
    /// Schema.
    pub const SCHEMA: u8 = 0x03;
    /// Channel.
    pub const CHANNEL: u8 = 0x04;
    /// Message.
    pub const MESSAGE: u8 = 0x05;
    /// Chunk.
    pub const CHUNK: u8 = 0x06;
    /// Message Index.
    pub const MESSAGE_INDEX: u8 = 0x07;
    /// Chunk Index.
    pub const CHUNK_INDEX: u8 = 0x08;
    /// Attachment.
    pub const ATTACHMENT: u8 = 0x09;
    /// Attachment Index.
    pub const ATTACHMENT_INDEX: u8 = 0x0A;
    /// Statistics.
    pub const STATISTICS: u8 = 0x0B;
    /// Metadata.
    pub const METADATA: u8 = 0x0C;
    /// Metadata Index.
    pub const METADATA_INDEX: u8 = 0x0D;
    /// Summary Offset.
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    /// Data End.
    pub const DATA_END: u8 = 0x0F;
}

/// The record kind of `opcode`, for messages.
fn kind(opcode: u8) -> String {
    let name = match opcode {
        op::HEADER => "Header",
        op::FOOTER => "Footer",
        op::SCHEMA => "Schema",
        op::CHANNEL => "Channel",
        op::MESSAGE => "Message",
        op::CHUNK => "Chunk",
        op::MESSAGE_INDEX => "Message Index",
        op::CHUNK_INDEX => "Chunk Index",
        op::ATTACHMENT => "Attachment",
        op::ATTACHMENT_INDEX => "Attachment Index",
        op::STATISTICS => "Statistics",
        op::METADATA => "Metadata",
        op::METADATA_INDEX => "Metadata Index",
        op::SUMMARY_OFFSET => "Summary Offset",
        op::DATA_END => "Data End",
        other => return format!("unknown (opcode {other:#04x})"),
    };
    name.to_owned()
}

/// Opcode (1) + content length (8).
const RECORD_PREFIX: u64 = 9;
/// Footer content: summary_start, summary_offset_start, summary_crc.
const FOOTER_CONTENT: u64 = 8 + 8 + 4;
/// Message Index entry: log time, offset.
const MESSAGE_INDEX_ENTRY: u64 = 16;
/// What a damaged file's message ends with: the fix for a packed dataset and for a run's
/// recording.
const FIX: &str =
    "re-create it with `proood mcap pack` (a packed dataset) or record the run again (a recording)";

/// The Footer record.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Footer {
    /// Offset of the summary section; 0 when there is none.
    pub summary_start: u64,
    /// Offset of the summary offset section; 0 when there is none.
    pub summary_offset_start: u64,
    /// CRC-32 of the summary and summary offset sections and the footer up to this field.
    pub summary_crc: u32,
}

/// The Header record.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Header {
    /// Profile ("" = none; `proood mcap pack` writes "proood.kitti").
    pub profile: String,
    /// The library that wrote the file.
    pub library: String,
}

/// A Schema record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schema {
    /// Schema id (never 0).
    pub id: u16,
    /// Schema name.
    pub name: String,
    /// Schema encoding.
    pub encoding: String,
    /// Schema data.
    pub data: Vec<u8>,
}

/// A Channel record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Channel {
    /// Channel id.
    pub id: u16,
    /// Its schema (0 = none).
    pub schema_id: u16,
    /// Topic.
    pub topic: String,
    /// Message encoding.
    pub message_encoding: String,
    /// Channel metadata.
    pub metadata: BTreeMap<String, String>,
}

/// A Chunk Index record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkIndex {
    /// Earliest message log time in the chunk.
    pub message_start_time: u64,
    /// Latest message log time in the chunk.
    pub message_end_time: u64,
    /// File offset of the Chunk record.
    pub chunk_start_offset: u64,
    /// Bytes of the Chunk record (opcode and length included).
    pub chunk_length: u64,
    /// File offset of each channel's Message Index record for this chunk.
    pub message_index_offsets: BTreeMap<u16, u64>,
    /// Bytes of the message index records after the chunk.
    pub message_index_length: u64,
    /// Compression of the chunk ("" or "zstd", "lz4").
    pub compression: String,
    /// Compressed bytes of the chunk's records.
    pub compressed_size: u64,
    /// Uncompressed bytes of the chunk's records.
    pub uncompressed_size: u64,
}

/// An Attachment Index record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AttachmentIndex {
    /// File offset of the Attachment record.
    pub offset: u64,
    /// Bytes of the Attachment record (opcode and length included).
    pub length: u64,
    /// Log time.
    pub log_time: u64,
    /// Creation time.
    pub create_time: u64,
    /// Bytes of the attached data.
    pub data_size: u64,
    /// Attachment name.
    pub name: String,
    /// Media type.
    pub media_type: String,
}

/// A Metadata Index record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetadataIndex {
    /// File offset of the Metadata record.
    pub offset: u64,
    /// Bytes of the Metadata record (opcode and length included).
    pub length: u64,
    /// Metadata name.
    pub name: String,
}

/// The Statistics record.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Statistics {
    /// Messages in the file.
    pub message_count: u64,
    /// Schemas in the file.
    pub schema_count: u16,
    /// Channels in the file.
    pub channel_count: u32,
    /// Attachments in the file.
    pub attachment_count: u32,
    /// Metadata records in the file.
    pub metadata_count: u32,
    /// Chunks in the file.
    pub chunk_count: u32,
    /// Earliest message log time.
    pub message_start_time: u64,
    /// Latest message log time.
    pub message_end_time: u64,
    /// Messages per channel id.
    pub channel_message_counts: BTreeMap<u16, u64>,
}

/// A Summary Offset record: where one group of summary records lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SummaryOffset {
    /// Opcode of the group's records.
    pub group_opcode: u8,
    /// File offset of the group.
    pub group_start: u64,
    /// Bytes of the group.
    pub group_length: u64,
}

/// One entry of a Message Index record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageIndexEntry {
    /// Log time of the message.
    pub log_time: u64,
    /// Offset of the Message record in the chunk's uncompressed records.
    pub offset: u64,
}

/// A Metadata record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Metadata {
    /// Name.
    pub name: String,
    /// Key-value pairs.
    pub metadata: BTreeMap<String, String>,
}

/// An Attachment record, its data borrowed from the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Attachment<'a> {
    /// Log time.
    pub log_time: u64,
    /// Creation time.
    pub create_time: u64,
    /// Name.
    pub name: String,
    /// Media type.
    pub media_type: String,
    /// The attached bytes.
    pub data: &'a [u8],
}

/// The summary section of an MCAP file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Summary {
    /// The footer.
    pub footer: Footer,
    /// Schemas by id.
    pub schemas: BTreeMap<u16, Schema>,
    /// Channels by id.
    pub channels: BTreeMap<u16, Channel>,
    /// Chunk indexes, in file order.
    pub chunk_indexes: Vec<ChunkIndex>,
    /// Attachment indexes, in file order.
    pub attachment_indexes: Vec<AttachmentIndex>,
    /// Metadata indexes, in file order.
    pub metadata_indexes: Vec<MetadataIndex>,
    /// The statistics record, when there is one.
    pub statistics: Option<Statistics>,
    /// The summary offset section's records.
    pub summary_offsets: Vec<SummaryOffset>,
}

/// A String field: u32 length, then UTF-8 bytes.
fn string(c: &mut Cursor, what: &str) -> Result<String, String> {
    let len = c.u32(&format!("{what} length"))?;
    let bytes = c.take(u64::from(len), what)?;
    String::from_utf8(bytes.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
}

/// The bytes of a Map or Array field: u32 byte length, then that many bytes.
fn sized<'a>(c: &mut Cursor<'a>, what: &str) -> Result<Cursor<'a>, String> {
    let len = c.u32(&format!("{what} byte length"))?;
    Ok(Cursor::new(c.take(u64::from(len), what)?))
}

/// A Map<String, String> field; a repeated key is an error.
fn string_map(c: &mut Cursor, what: &str) -> Result<BTreeMap<String, String>, String> {
    let mut m = sized(c, what)?;
    let mut out = BTreeMap::new();
    while m.left() > 0 {
        let k = string(&mut m, &format!("{what} key"))?;
        let v = string(&mut m, &format!("{what} value for {k:?}"))?;
        if out.contains_key(&k) {
            return Err(format!("{what}: key {k:?} appears twice"));
        }
        out.insert(k, v);
    }
    Ok(out)
}

/// A Map<u16, u64> field; a repeated key is an error.
fn id_map(c: &mut Cursor, what: &str) -> Result<BTreeMap<u16, u64>, String> {
    let mut m = sized(c, what)?;
    let mut out = BTreeMap::new();
    while m.left() > 0 {
        let k = m.u16(&format!("{what} key"))?;
        let v = m.u64(&format!("{what} value for {k}"))?;
        if out.insert(k, v).is_some() {
            return Err(format!("{what}: key {k} appears twice"));
        }
    }
    Ok(out)
}

/// One record read from the file: opcode, content and the offset just after it.
struct Record<'a> {
    opcode: u8,
    body: &'a [u8],
    next: u64,
}

/// The record at file offset `at`, which must end by offset `end` (the end of its section,
/// of its index entry or of the file); `within` names that limit. The message does not name
/// the record: the caller knows what it expected there.
fn record_at<'a>(file: &'a [u8], at: u64, end: u64, within: &str) -> Result<Record<'a>, String> {
    let end = usize::try_from(end).map_or(file.len(), |e| e.min(file.len()));
    let start = usize::try_from(at)
        .ok()
        .filter(|&s| s <= end)
        .ok_or_else(|| format!("it starts past the end of the {within} (offset {end})"))?;
    let mut c = Cursor::new(&file[start..end]);
    let opcode = c
        .u8("opcode")
        .map_err(|_| format!("no record there, the {within} ends at offset {at}"))?;
    let len = c
        .u64("length")
        .map_err(|_| format!("the {within} ends inside its length field"))?;
    if len > c.left() as u64 {
        return Err(format!(
            "it declares {len} bytes, only {} remain in the {within}",
            c.left()
        ));
    }
    let body = c.take(len, "record")?;
    Ok(Record {
        opcode,
        body,
        next: at + RECORD_PREFIX + len,
    })
}

/// The footer of `file`, with both magics checked.
fn footer_of(file: &[u8]) -> Result<Footer, String> {
    let min = 2 * MAGIC.len() as u64 + RECORD_PREFIX + FOOTER_CONTENT;
    if (file.len() as u64) < min {
        return Err(format!(
            "{} bytes, fewer than the {min} of an empty MCAP file",
            file.len()
        ));
    }
    if &file[..MAGIC.len()] != MAGIC {
        return Err("it does not start with the MCAP magic bytes".to_owned());
    }
    if &file[file.len() - MAGIC.len()..] != MAGIC {
        return Err("it does not end with the MCAP magic bytes".to_owned());
    }
    let at = file.len() - MAGIC.len() - (RECORD_PREFIX + FOOTER_CONTENT) as usize;
    let mut c = Cursor::new(&file[at..file.len() - MAGIC.len()]);
    let opcode = c.u8("footer opcode")?;
    let len = c.u64("footer length")?;
    if opcode != op::FOOTER || len != FOOTER_CONTENT {
        return Err(format!(
            "no Footer record at offset {at} (opcode {opcode:#04x}, length {len}; a footer has opcode 0x02 and length {FOOTER_CONTENT})"
        ));
    }
    Ok(Footer {
        summary_start: c.u64("summary start")?,
        summary_offset_start: c.u64("summary offset start")?,
        summary_crc: c.u32("summary CRC")?,
    })
}

/// The footer of an MCAP file (both magic byte sequences checked).
pub fn footer(path: &Path, file: &[u8]) -> Result<Footer> {
    footer_of(file).map_err(|e| {
        FormatError::parse(
            path,
            format!("not a readable MCAP file ({e}); is it truncated? {FIX}"),
        )
    })
}

/// The Header record of an MCAP file: the first record after the leading magic, read within
/// its declared length (and that within the file).
pub fn header(path: &Path, file: &[u8]) -> Result<Header> {
    header_of(file).map_err(|e| {
        FormatError::parse(
            path,
            format!("not a readable MCAP file ({e}); is it truncated? {FIX}"),
        )
    })
}

fn header_of(file: &[u8]) -> Result<Header, String> {
    if file.len() < MAGIC.len() || &file[..MAGIC.len()] != MAGIC {
        return Err("it does not start with the MCAP magic bytes".to_owned());
    }
    let at = MAGIC.len() as u64;
    let r = record_at(file, at, file.len() as u64, "file")
        .map_err(|e| format!("Header record at offset {at}: {e}"))?;
    if r.opcode != op::HEADER {
        return Err(format!(
            "the first record (offset {at}) is a {} record, not a Header (opcode 0x01)",
            kind(r.opcode)
        ));
    }
    let mut c = Cursor::new(r.body);
    let read = |c: &mut Cursor| -> Result<Header, String> {
        Ok(Header {
            profile: string(c, "profile")?,
            library: string(c, "library")?,
        })
    };
    read(&mut c).map_err(|e| format!("Header record at offset {at}: {e}"))
}

/// The summary section of `file`, or `None` when the footer says it has none. Every record
/// is parsed within its declared length and every length within the section; schemas and
/// channels may repeat only identically, a channel's schema must exist; the summary CRC
/// is checked (after parsing) when it is not 0.
pub fn read_summary(path: &Path, file: &[u8]) -> Result<Option<Summary>> {
    summary_of(file).map_err(|e| {
        FormatError::parse(
            path,
            format!("not a readable MCAP file ({e}); is it truncated? {FIX}"),
        )
    })
}

fn summary_of(file: &[u8]) -> Result<Option<Summary>, String> {
    let footer = footer_of(file)?;
    if footer.summary_start == 0 {
        return Ok(None);
    }
    let footer_at = (file.len() - MAGIC.len()) as u64 - RECORD_PREFIX - FOOTER_CONTENT;
    let (start, offsets) = (footer.summary_start, footer.summary_offset_start);
    if start < MAGIC.len() as u64 || start > footer_at {
        return Err(format!(
            "the footer's summary start {start} is outside the file's records (offsets {} to {footer_at})",
            MAGIC.len()
        ));
    }
    if offsets != 0 && (offsets < start || offsets > footer_at) {
        return Err(format!(
            "the footer's summary offset start {offsets} is outside {start} (summary start) to {footer_at} (footer)"
        ));
    }
    let summary_end = if offsets != 0 { offsets } else { footer_at };
    let mut s = Summary {
        footer,
        ..Summary::default()
    };
    let mut at = start;
    while at < summary_end {
        let r = record_at(file, at, summary_end, "summary section")
            .map_err(|e| format!("{} record at offset {at}: {e}", kind(file[at as usize])))?;
        summary_record(&mut s, r.opcode, r.body)
            .map_err(|e| format!("{} record at offset {at}: {e}", kind(r.opcode)))?;
        at = r.next;
    }
    if offsets != 0 {
        let mut at = offsets;
        while at < footer_at {
            let r = record_at(file, at, footer_at, "summary offset section")
                .map_err(|e| format!("{} record at offset {at}: {e}", kind(file[at as usize])))?;
            if r.opcode == op::SUMMARY_OFFSET {
                s.summary_offsets.push(
                    summary_offset(r.body)
                        .map_err(|e| format!("Summary Offset record at offset {at}: {e}"))?,
                );
            }
            at = r.next;
        }
    }
    for ch in s.channels.values() {
        if ch.schema_id != 0 && !s.schemas.contains_key(&ch.schema_id) {
            return Err(format!(
                "channel {} ({}) refers to schema {}, which the summary does not have",
                ch.id, ch.topic, ch.schema_id
            ));
        }
    }
    if footer.summary_crc != 0 {
        let crc_end = file.len() - MAGIC.len() - 4;
        let found = crc32fast::hash(&file[start as usize..crc_end]);
        if found != footer.summary_crc {
            return Err(format!(
                "the summary section's CRC is {found:#010x}, the footer says {:#010x}",
                footer.summary_crc
            ));
        }
    }
    Ok(Some(s))
}

/// A Summary Offset record's content.
fn summary_offset(body: &[u8]) -> Result<SummaryOffset, String> {
    let mut c = Cursor::new(body);
    Ok(SummaryOffset {
        group_opcode: c.u8("group opcode")?,
        group_start: c.u64("group start")?,
        group_length: c.u64("group length")?,
    })
}

/// Adds one summary-section record to `s`; other opcodes are skipped.
fn summary_record(s: &mut Summary, opcode: u8, body: &[u8]) -> Result<(), String> {
    let mut c = Cursor::new(body);
    match opcode {
        op::SCHEMA => {
            let id = c.u16("id")?;
            if id == 0 {
                return Err("schema id 0 is reserved for \"no schema\"".to_owned());
            }
            let name = string(&mut c, "name")?;
            let encoding = string(&mut c, "encoding")?;
            let len = c.u32("data length")?;
            let data = c.take(u64::from(len), "data")?.to_vec();
            let schema = Schema {
                id,
                name,
                encoding,
                data,
            };
            match s.schemas.get(&id) {
                Some(old) if *old != schema => {
                    return Err(format!(
                        "schema {id} is defined twice, differently ({:?} and {:?})",
                        old.name, schema.name
                    ));
                }
                Some(_) => {}
                None => {
                    s.schemas.insert(id, schema);
                }
            }
        }
        op::CHANNEL => {
            let id = c.u16("id")?;
            let schema_id = c.u16("schema id")?;
            let topic = string(&mut c, "topic")?;
            let message_encoding = string(&mut c, "message encoding")?;
            let metadata = string_map(&mut c, "metadata")?;
            let channel = Channel {
                id,
                schema_id,
                topic,
                message_encoding,
                metadata,
            };
            match s.channels.get(&id) {
                Some(old) if *old != channel => {
                    return Err(format!(
                        "channel {id} is defined twice, differently ({:?} and {:?})",
                        old.topic, channel.topic
                    ));
                }
                Some(_) => {}
                None => {
                    s.channels.insert(id, channel);
                }
            }
        }
        op::CHUNK_INDEX => s.chunk_indexes.push(ChunkIndex {
            message_start_time: c.u64("message start time")?,
            message_end_time: c.u64("message end time")?,
            chunk_start_offset: c.u64("chunk start offset")?,
            chunk_length: c.u64("chunk length")?,
            message_index_offsets: id_map(&mut c, "message index offsets")?,
            message_index_length: c.u64("message index length")?,
            compression: string(&mut c, "compression")?,
            compressed_size: c.u64("compressed size")?,
            uncompressed_size: c.u64("uncompressed size")?,
        }),
        op::ATTACHMENT_INDEX => s.attachment_indexes.push(AttachmentIndex {
            offset: c.u64("offset")?,
            length: c.u64("length")?,
            log_time: c.u64("log time")?,
            create_time: c.u64("create time")?,
            data_size: c.u64("data size")?,
            name: string(&mut c, "name")?,
            media_type: string(&mut c, "media type")?,
        }),
        op::METADATA_INDEX => s.metadata_indexes.push(MetadataIndex {
            offset: c.u64("offset")?,
            length: c.u64("length")?,
            name: string(&mut c, "name")?,
        }),
        op::STATISTICS => {
            s.statistics = Some(Statistics {
                message_count: c.u64("message count")?,
                schema_count: c.u16("schema count")?,
                channel_count: c.u32("channel count")?,
                attachment_count: c.u32("attachment count")?,
                metadata_count: c.u32("metadata count")?,
                chunk_count: c.u32("chunk count")?,
                message_start_time: c.u64("message start time")?,
                message_end_time: c.u64("message end time")?,
                channel_message_counts: id_map(&mut c, "channel message counts")?,
            })
        }
        _ => {}
    }
    Ok(())
}

/// The record an index entry points to: at `offset`, exactly `length` bytes long (opcode and
/// length field included), inside the file, with the expected opcode.
fn indexed_record(file: &[u8], offset: u64, length: u64, expected: u8) -> Result<&[u8], String> {
    let end = offset.checked_add(length).filter(|&e| e <= file.len() as u64).ok_or_else(|| {
        format!("the index puts it at offset {offset}, {length} bytes long, past the end of the file ({} bytes)", file.len())
    })?;
    let r = record_at(file, offset, end, "bytes its index gives it")?;
    if r.opcode != expected {
        return Err(format!(
            "expected a {} record (opcode {expected:#04x}) at offset {offset}, found opcode {:#04x}",
            kind(expected),
            r.opcode
        ));
    }
    if r.next != end {
        return Err(format!(
            "the record at offset {offset} is {} bytes long, its index says {length}",
            r.next - offset
        ));
    }
    Ok(r.body)
}

/// The Metadata record `index` points to; its name must be the index's.
pub fn metadata(path: &Path, file: &[u8], index: &MetadataIndex) -> Result<Metadata> {
    let read = || -> Result<Metadata, String> {
        let mut c = Cursor::new(indexed_record(
            file,
            index.offset,
            index.length,
            op::METADATA,
        )?);
        let name = string(&mut c, "name")?;
        if name != index.name {
            return Err(format!(
                "the record is named {name:?}, its index says {:?}",
                index.name
            ));
        }
        Ok(Metadata {
            name,
            metadata: string_map(&mut c, "metadata")?,
        })
    };
    read().map_err(|e| {
        FormatError::parse(
            path,
            format!(
                "Metadata record {} at offset {}: {e}; the file is damaged, {FIX}",
                index.name, index.offset
            ),
        )
    })
}

/// The Attachment record `index` points to, its CRC checked when it is not 0; its name and
/// data size must be the index's.
pub fn attachment<'a>(
    path: &Path,
    file: &'a [u8],
    index: &AttachmentIndex,
) -> Result<Attachment<'a>> {
    let read = || -> Result<Attachment<'a>, String> {
        let body = indexed_record(file, index.offset, index.length, op::ATTACHMENT)?;
        let mut c = Cursor::new(body);
        let log_time = c.u64("log time")?;
        let create_time = c.u64("create time")?;
        let name = string(&mut c, "name")?;
        let media_type = string(&mut c, "media type")?;
        let len = c.u64("data length")?;
        let data = c.take(len, "data")?;
        let covered = c.position();
        let crc = c.u32("CRC")?;
        if crc != 0 {
            let found = crc32fast::hash(&body[..covered]);
            if found != crc {
                return Err(format!(
                    "CRC mismatch: the record says {crc:#010x}, its bytes give {found:#010x}"
                ));
            }
        }
        if name != index.name {
            return Err(format!(
                "the record is named {name:?}, its index says {:?}",
                index.name
            ));
        }
        if len != index.data_size {
            return Err(format!(
                "the record holds {len} bytes, its index says {}",
                index.data_size
            ));
        }
        Ok(Attachment {
            log_time,
            create_time,
            name,
            media_type,
            data,
        })
    };
    read().map_err(|e| {
        FormatError::parse(
            path,
            format!(
                "Attachment record {} at offset {}: {e}; the file is damaged, {FIX}",
                index.name, index.offset
            ),
        )
    })
}

impl Summary {
    /// The Message Index records of chunk `chunk` (its position in
    /// [`Summary::chunk_indexes`]), one per channel with its channel; a channel the summary
    /// does not have is an error. A chunk index without message index offsets (a chunk of
    /// only schema and channel records) gives none. (The mcap crate's
    /// `Summary::read_message_indexes` refuses such a chunk as a bad index.)
    pub fn message_indexes(
        &self,
        path: &Path,
        file: &[u8],
        chunk: usize,
    ) -> Result<Vec<(&Channel, Vec<MessageIndexEntry>)>> {
        let bad = |m: String| {
            FormatError::parse(
                path,
                format!("message index of chunk {chunk}: {m}; the file is damaged, {FIX}"),
            )
        };
        let index = self.chunk_indexes.get(chunk).ok_or_else(|| {
            bad(format!(
                "the summary has only {} chunk indexes",
                self.chunk_indexes.len()
            ))
        })?;
        let mut out = Vec::with_capacity(index.message_index_offsets.len());
        for (&channel_id, &offset) in &index.message_index_offsets {
            let read = || -> Result<(&Channel, Vec<MessageIndexEntry>), String> {
                let r = record_at(file, offset, file.len() as u64, "file")?;
                if r.opcode != op::MESSAGE_INDEX {
                    return Err(format!(
                        "expected a Message Index record (opcode 0x07), found opcode {:#04x}",
                        r.opcode
                    ));
                }
                let mut c = Cursor::new(r.body);
                let id = c.u16("channel id")?;
                if id != channel_id {
                    return Err(format!(
                        "the record is for channel {id}, the chunk index says {channel_id}"
                    ));
                }
                let channel = self
                    .channels
                    .get(&id)
                    .ok_or_else(|| format!("channel {id} is not in the summary"))?;
                let mut records = sized(&mut c, "records")?;
                // Bounded by the bytes really there: the array's length was checked above.
                let mut entries = Vec::with_capacity(records.left() / MESSAGE_INDEX_ENTRY as usize);
                while records.left() > 0 {
                    entries.push(MessageIndexEntry {
                        log_time: records.u64("entry log time")?,
                        offset: records.u64("entry offset")?,
                    });
                }
                Ok((channel, entries))
            };
            out.push(
                read().map_err(|e| bad(format!("Message Index record at offset {offset}: {e}")))?,
            );
        }
        Ok(out)
    }
}
