//! Tests of the bounded MCAP summary reader (`proood_formats::mcap_summary`) on MCAP files
//! built here byte by byte from the spec's record layouts (so the expected values are known
//! by construction), damaged on purpose, and on a file written by the mcap crate (an
//! independent implementation) compared field by field with that crate's reader.
//!
//! A global allocator records the largest single allocation of the calling thread, so the
//! tests of damaged lengths check that nothing near the declared size was reserved.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::path::Path;

use proood_formats::mcap_summary::{
    self, AttachmentIndex, Channel, ChunkIndex, Footer, MAGIC, MessageIndexEntry, Metadata,
    MetadataIndex, Schema, Statistics, Summary, SummaryOffset, op,
};

/// Records the largest allocation made by the current thread (see `largest_allocation`).
struct Watch;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|c| c.set(c.get().max(size)));
}

// SAFETY: every call is forwarded unchanged to the system allocator.
unsafe impl GlobalAlloc for Watch {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Watch = Watch;

/// Runs `f` and returns its result with the largest allocation this thread made meanwhile.
fn largest_allocation<T>(f: impl FnOnce() -> T) -> (T, usize) {
    LARGEST.with(|c| c.set(0));
    let out = f();
    (out, LARGEST.with(Cell::get))
}

// ---- Byte-level builders (MCAP spec layouts, little endian) ----

fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
    [
        vec![opcode],
        (body.len() as u64).to_le_bytes().to_vec(),
        body.to_vec(),
    ]
    .concat()
}

fn string(s: &str) -> Vec<u8> {
    [
        (s.len() as u32).to_le_bytes().to_vec(),
        s.as_bytes().to_vec(),
    ]
    .concat()
}

fn string_map(pairs: &[(&str, &str)]) -> Vec<u8> {
    let entries: Vec<u8> = pairs
        .iter()
        .flat_map(|(k, v)| [string(k), string(v)].concat())
        .collect();
    [(entries.len() as u32).to_le_bytes().to_vec(), entries].concat()
}

fn id_map(pairs: &[(u16, u64)]) -> Vec<u8> {
    let entries: Vec<u8> = pairs
        .iter()
        .flat_map(|(k, v)| [k.to_le_bytes().to_vec(), v.to_le_bytes().to_vec()].concat())
        .collect();
    [(entries.len() as u32).to_le_bytes().to_vec(), entries].concat()
}

fn le(fields: &[u64]) -> Vec<u8> {
    fields.iter().flat_map(|f| f.to_le_bytes()).collect()
}

fn schema(id: u16, name: &str) -> Vec<u8> {
    record(
        op::SCHEMA,
        &[
            id.to_le_bytes().to_vec(),
            string(name),
            string(""),
            0u32.to_le_bytes().to_vec(),
        ]
        .concat(),
    )
}

fn channel(id: u16, schema_id: u16, topic: &str, meta: &[(&str, &str)]) -> Vec<u8> {
    let body = [
        id.to_le_bytes().to_vec(),
        schema_id.to_le_bytes().to_vec(),
        string(topic),
        string("proood.file"),
        string_map(meta),
    ]
    .concat();
    record(op::CHANNEL, &body)
}

fn metadata_record(name: &str, meta: &[(&str, &str)]) -> Vec<u8> {
    record(op::METADATA, &[string(name), string_map(meta)].concat())
}

/// An Attachment record; `crc` None = computed over the fields before it.
fn attachment_record(name: &str, data: &[u8], crc: Option<u32>) -> Vec<u8> {
    let fields = [
        le(&[5, 6]),
        string(name),
        string("application/toml"),
        le(&[data.len() as u64]),
        data.to_vec(),
    ]
    .concat();
    let crc = crc.unwrap_or_else(|| crc32fast::hash(&fields));
    record(
        op::ATTACHMENT,
        &[fields, crc.to_le_bytes().to_vec()].concat(),
    )
}

/// A whole file: magic, header, `data` records, then the summary records, optionally a
/// summary offset section, the footer (CRC computed, or 0) and the magic. Returns the bytes
/// and the file offset of every data and summary record.
struct Built {
    bytes: Vec<u8>,
    data_at: Vec<u64>,
    summary_at: Vec<u64>,
    summary_start: u64,
    offsets_start: u64,
}

fn build(
    data: &[Vec<u8>],
    summary: &[Vec<u8>],
    summary_offsets: &[Vec<u8>],
    with_crc: bool,
) -> Built {
    let mut bytes = MAGIC.to_vec();
    bytes.extend(record(
        op::HEADER,
        &[string("proood.kitti"), string("hand-built")].concat(),
    ));
    let mut data_at = Vec::new();
    for r in data {
        data_at.push(bytes.len() as u64);
        bytes.extend(r);
    }
    bytes.extend(record(op::DATA_END, &0u32.to_le_bytes()));
    let summary_start = if summary.is_empty() {
        0
    } else {
        bytes.len() as u64
    };
    let mut summary_at = Vec::new();
    for r in summary {
        summary_at.push(bytes.len() as u64);
        bytes.extend(r);
    }
    let offsets_start = if summary_offsets.is_empty() {
        0
    } else {
        bytes.len() as u64
    };
    for r in summary_offsets {
        bytes.extend(r);
    }
    let crc_from = if summary_start != 0 {
        summary_start
    } else {
        bytes.len() as u64
    } as usize;
    bytes.push(op::FOOTER);
    bytes.extend(20u64.to_le_bytes());
    bytes.extend(le(&[summary_start, offsets_start]));
    let crc = if with_crc {
        crc32fast::hash(&bytes[crc_from..])
    } else {
        0
    };
    bytes.extend(crc.to_le_bytes());
    bytes.extend(MAGIC);
    Built {
        bytes,
        data_at,
        summary_at,
        summary_start,
        offsets_start,
    }
}

const DESCRIPTOR: &[u8] = b"name = \"hand-built\"\n";

/// The records of the reference file and the summary they must give.
fn reference(with_offsets: bool, with_crc: bool) -> (Built, Summary) {
    let meta = metadata_record(
        "proood.pack.07",
        &[("frames", "0 1"), ("log_times_ns", "0 100")],
    );
    let att = attachment_record("dataset.toml", DESCRIPTOR, None);
    let mi_body = [
        1u16.to_le_bytes().to_vec(),
        (32u32).to_le_bytes().to_vec(),
        le(&[0, 0, 100, 40]),
    ]
    .concat();
    let mi = record(op::MESSAGE_INDEX, &mi_body);
    let data = vec![meta.clone(), att.clone(), mi];
    // First pass for the data offsets (they do not depend on the summary).
    let at = build(&data, &[], &[], false).data_at;
    let chunk_index = ChunkIndex {
        message_start_time: 0,
        message_end_time: 100,
        chunk_start_offset: 1234,
        chunk_length: 77,
        message_index_offsets: BTreeMap::from([(1, at[2])]),
        message_index_length: 9 + 2 + 4 + 32,
        compression: "zstd".into(),
        compressed_size: 50,
        uncompressed_size: 60,
    };
    let ci = [
        le(&[0, 100, 1234, 77]),
        id_map(&[(1, at[2])]),
        le(&[9 + 2 + 4 + 32]),
        string("zstd"),
        le(&[50, 60]),
    ]
    .concat();
    let ai = [
        le(&[at[1], att.len() as u64, 5, 6, DESCRIPTOR.len() as u64]),
        string("dataset.toml"),
        string("application/toml"),
    ]
    .concat();
    let mdi = [le(&[at[0], meta.len() as u64]), string("proood.pack.07")].concat();
    let stats = [
        le(&[2]),
        3u16.to_le_bytes().to_vec(),
        [2u32, 1, 1, 1]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        le(&[0, 100]),
        id_map(&[(1, 2)]),
    ]
    .concat();
    let summary = vec![
        schema(1, "proood.Png"),
        channel(
            1,
            1,
            "/kitti/07/image",
            &[("kind", "image"), ("sequence", "07")],
        ),
        record(0x80, b"an application's record"),
        channel(2, 0, "/other", &[]),
        schema(1, "proood.Png"), // an identical repeat is allowed
        record(op::CHUNK_INDEX, &ci),
        record(op::ATTACHMENT_INDEX, &ai),
        record(op::METADATA_INDEX, &mdi),
        record(op::STATISTICS, &stats),
    ];
    let offsets = if with_offsets {
        let group = [vec![op::SCHEMA], le(&[9999, 42])].concat();
        vec![record(op::SUMMARY_OFFSET, &group), record(0x81, &[1, 2, 3])]
    } else {
        vec![]
    };
    let built = build(&data, &summary, &offsets, with_crc);
    assert_eq!(built.data_at, at);
    let expected = Summary {
        footer: Footer {
            summary_start: built.summary_start,
            summary_offset_start: built.offsets_start,
            summary_crc: u32::from_le_bytes(
                built.bytes[built.bytes.len() - 12..built.bytes.len() - 8]
                    .try_into()
                    .unwrap(),
            ),
        },
        schemas: BTreeMap::from([(
            1,
            Schema {
                id: 1,
                name: "proood.Png".into(),
                encoding: String::new(),
                data: vec![],
            },
        )]),
        channels: BTreeMap::from([
            (
                1,
                Channel {
                    id: 1,
                    schema_id: 1,
                    topic: "/kitti/07/image".into(),
                    message_encoding: "proood.file".into(),
                    metadata: BTreeMap::from([
                        ("kind".into(), "image".into()),
                        ("sequence".into(), "07".into()),
                    ]),
                },
            ),
            (
                2,
                Channel {
                    id: 2,
                    schema_id: 0,
                    topic: "/other".into(),
                    message_encoding: "proood.file".into(),
                    metadata: BTreeMap::new(),
                },
            ),
        ]),
        chunk_indexes: vec![chunk_index],
        attachment_indexes: vec![AttachmentIndex {
            offset: at[1],
            length: att.len() as u64,
            log_time: 5,
            create_time: 6,
            data_size: DESCRIPTOR.len() as u64,
            name: "dataset.toml".into(),
            media_type: "application/toml".into(),
        }],
        metadata_indexes: vec![MetadataIndex {
            offset: at[0],
            length: meta.len() as u64,
            name: "proood.pack.07".into(),
        }],
        statistics: Some(Statistics {
            message_count: 2,
            schema_count: 3,
            channel_count: 2,
            attachment_count: 1,
            metadata_count: 1,
            chunk_count: 1,
            message_start_time: 0,
            message_end_time: 100,
            channel_message_counts: BTreeMap::from([(1, 2)]),
        }),
        summary_offsets: if with_offsets {
            vec![SummaryOffset {
                group_opcode: op::SCHEMA,
                group_start: 9999,
                group_length: 42,
            }]
        } else {
            vec![]
        },
    };
    (built, expected)
}

fn p() -> &'static Path {
    Path::new("/data/hand-built.mcap")
}

fn err<T: std::fmt::Debug>(r: proood_formats::Result<T>) -> String {
    let e = r.expect_err("must be an error").to_string();
    assert!(
        e.starts_with("/data/hand-built.mcap: "),
        "the error must name the file: {e}"
    );
    e
}

/// Overwrites 4 bytes at `at` with `v` (a u32 length field).
fn put_u32(bytes: &mut [u8], at: u64, v: u32) {
    bytes[at as usize..at as usize + 4].copy_from_slice(&v.to_le_bytes());
}

#[test]
fn the_allocation_watch_sees_a_large_allocation() {
    let (v, largest) = largest_allocation(|| vec![1u8; 3 << 20]);
    assert_eq!(v.len(), 3 << 20);
    assert!(largest >= 3 << 20, "{largest}");
}

#[test]
fn the_crc_implementation_is_the_standard_crc32() {
    // The CRC-32 (IEEE) check value of the ASCII digits, as the MCAP spec's CRCs use.
    assert_eq!(crc32fast::hash(b"123456789"), 0xCBF4_3926);
}

#[test]
fn reads_a_hand_built_summary_with_every_record_kind_and_skips_unknown_opcodes() {
    for (with_offsets, with_crc) in [(true, true), (false, true), (true, false), (false, false)] {
        let (built, expected) = reference(with_offsets, with_crc);
        let summary = mcap_summary::read_summary(p(), &built.bytes)
            .unwrap()
            .expect("a summary");
        assert_eq!(summary, expected, "offsets {with_offsets}, crc {with_crc}");
        assert_eq!(
            mcap_summary::footer(p(), &built.bytes).unwrap(),
            expected.footer
        );
        assert_eq!(
            mcap_summary::metadata(p(), &built.bytes, &summary.metadata_indexes[0]).unwrap(),
            Metadata {
                name: "proood.pack.07".into(),
                metadata: BTreeMap::from([
                    ("frames".into(), "0 1".into()),
                    ("log_times_ns".into(), "0 100".into())
                ])
            }
        );
        let a =
            mcap_summary::attachment(p(), &built.bytes, &summary.attachment_indexes[0]).unwrap();
        assert_eq!(
            (
                a.data,
                a.name.as_str(),
                a.media_type.as_str(),
                a.log_time,
                a.create_time
            ),
            (DESCRIPTOR, "dataset.toml", "application/toml", 5, 6)
        );
        let mi = summary.message_indexes(p(), &built.bytes, 0).unwrap();
        assert_eq!(mi.len(), 1);
        assert_eq!(mi[0].0.topic, "/kitti/07/image");
        assert_eq!(
            mi[0].1,
            vec![
                MessageIndexEntry {
                    log_time: 0,
                    offset: 0
                },
                MessageIndexEntry {
                    log_time: 100,
                    offset: 40
                }
            ]
        );
    }
}

#[test]
fn an_attachment_with_crc_zero_is_not_checked() {
    let att = attachment_record("a.bin", b"xyz", Some(0));
    let built = build(std::slice::from_ref(&att), &[], &[], false);
    let index = AttachmentIndex {
        offset: built.data_at[0],
        length: att.len() as u64,
        log_time: 5,
        create_time: 6,
        data_size: 3,
        name: "a.bin".into(),
        media_type: String::new(),
    };
    assert_eq!(
        mcap_summary::attachment(p(), &built.bytes, &index)
            .unwrap()
            .data,
        b"xyz"
    );
}

#[test]
fn a_file_without_summary_gives_none() {
    let built = build(&[metadata_record("m", &[])], &[], &[], false);
    assert_eq!(mcap_summary::read_summary(p(), &built.bytes).unwrap(), None);
}

#[test]
fn a_string_length_larger_than_its_record_is_an_error_without_allocating_it() {
    let (built, _) = reference(true, true);
    // Channel 1 is the second summary record; its topic length is at body offset 4.
    let at = built.summary_at[1];
    for declared in [u32::MAX, 0xFFFF_FF02, 1_000_000, 70] {
        let mut bytes = built.bytes.clone();
        put_u32(&mut bytes, at + 9 + 4, declared);
        let (r, largest) = largest_allocation(|| mcap_summary::read_summary(p(), &bytes));
        let e = err(r);
        assert!(
            e.contains(&format!(
                "Channel record at offset {at}: topic: needs {declared} bytes"
            )),
            "{e}"
        );
        assert!(
            largest < 64 << 10,
            "{largest} bytes were allocated for a damaged length of {declared}"
        );
    }
    // The last metadata value's length (just before the value "07").
    let mut bytes = built.bytes.clone();
    let channel_len =
        u64::from_le_bytes(bytes[at as usize + 1..at as usize + 9].try_into().unwrap());
    put_u32(&mut bytes, at + 9 + channel_len - 2 - 4, 0xFFFF_FFF0);
    let (r, largest) = largest_allocation(|| mcap_summary::read_summary(p(), &bytes));
    let e = err(r);
    assert!(
        e.contains(&format!(
            "Channel record at offset {at}: metadata value for \"sequence\": needs 4294967280 bytes"
        )),
        "{e}"
    );
    assert!(largest < 64 << 10, "{largest}");
    // The map's byte length itself.
    let mut bytes = built.bytes.clone();
    let map_at =
        at + 9 + 2 + 2 + 4 + "/kitti/07/image".len() as u64 + 4 + "proood.file".len() as u64;
    put_u32(&mut bytes, map_at, u32::MAX);
    let e = err(mcap_summary::read_summary(p(), &bytes));
    assert!(e.contains("metadata: needs 4294967295 bytes"), "{e}");
    // In the data section: the Metadata record's name and the Attachment's data.
    let (summary_ok, _) = reference(true, true);
    let summary = mcap_summary::read_summary(p(), &summary_ok.bytes)
        .unwrap()
        .unwrap();
    let mut bytes = built.bytes.clone();
    put_u32(&mut bytes, built.data_at[0] + 9, u32::MAX);
    let (r, largest) =
        largest_allocation(|| mcap_summary::metadata(p(), &bytes, &summary.metadata_indexes[0]));
    let e = err(r);
    assert!(
        e.contains(&format!(
            "Metadata record proood.pack.07 at offset {}: name: needs 4294967295 bytes",
            built.data_at[0]
        )),
        "{e}"
    );
    assert!(largest < 64 << 10, "{largest}");
    let mut bytes = built.bytes.clone();
    let data_len_at = built.data_at[1]
        + 9
        + 16
        + 4
        + "dataset.toml".len() as u64
        + 4
        + "application/toml".len() as u64;
    bytes[data_len_at as usize..data_len_at as usize + 8].copy_from_slice(&u64::MAX.to_le_bytes());
    let (r, largest) = largest_allocation(|| {
        mcap_summary::attachment(p(), &bytes, &summary.attachment_indexes[0])
    });
    let e = err(r);
    assert!(
        e.contains("Attachment record dataset.toml") && e.contains("data: needs"),
        "{e}"
    );
    assert!(largest < 64 << 10, "{largest}");
}

#[test]
fn a_record_length_beyond_its_section_or_the_file_is_an_error() {
    let (built, expected) = reference(true, true);
    let at = built.summary_at[5]; // the chunk index
    for declared in [u64::MAX, u64::MAX - 8, 1 << 40, 10_000] {
        let mut bytes = built.bytes.clone();
        bytes[at as usize + 1..at as usize + 9].copy_from_slice(&declared.to_le_bytes());
        let (r, largest) = largest_allocation(|| mcap_summary::read_summary(p(), &bytes));
        let e = err(r);
        assert!(
            e.contains(&format!(
                "Chunk Index record at offset {at}: it declares {declared} bytes, only"
            )) && e.contains("in the summary section"),
            "{e}"
        );
        assert!(largest < 64 << 10, "{largest}");
    }
    // Index entries pointing past the end of the file.
    let mut index = expected.metadata_indexes[0].clone();
    index.length = u64::MAX;
    let e = err(mcap_summary::metadata(p(), &built.bytes, &index));
    assert!(e.contains("past the end of the file"), "{e}");
    index.offset = built.bytes.len() as u64 + 5;
    index.length = 10;
    assert!(
        err(mcap_summary::metadata(p(), &built.bytes, &index)).contains("past the end of the file")
    );
    // An index length that is not the record's.
    let mut index = expected.attachment_indexes[0].clone();
    index.length -= 1;
    let e = err(mcap_summary::attachment(p(), &built.bytes, &index));
    assert!(
        e.contains("declares") || e.contains("its index says"),
        "{e}"
    );
    // An index pointing at another kind of record.
    let mut index = expected.metadata_indexes[0].clone();
    index.offset = expected.attachment_indexes[0].offset;
    index.length = expected.attachment_indexes[0].length;
    assert!(
        err(mcap_summary::metadata(p(), &built.bytes, &index))
            .contains("expected a Metadata record (opcode 0x0c)")
    );
    // A message index record whose length runs past the file.
    let mut bytes = built.bytes.clone();
    let mi = built.data_at[2] as usize;
    bytes[mi + 1..mi + 9].copy_from_slice(&(1u64 << 50).to_le_bytes());
    let e = err(expected.message_indexes(p(), &bytes, 0));
    assert!(
        e.contains("message index of chunk 0") && e.contains("declares 1125899906842624 bytes"),
        "{e}"
    );
    // Footer offsets outside the file.
    let mut bytes = built.bytes.clone();
    let n = bytes.len();
    bytes[n - 8 - 20..n - 8 - 12].copy_from_slice(&(n as u64 * 2).to_le_bytes());
    assert!(err(mcap_summary::read_summary(p(), &bytes)).contains("summary start"));
}

#[test]
fn an_attachment_crc_mismatch_is_an_error() {
    let (built, expected) = reference(true, true);
    let mut bytes = built.bytes.clone();
    // One byte of the attached data (outside the summary, so the summary CRC still holds).
    let last_data_byte = (expected.attachment_indexes[0].offset
        + expected.attachment_indexes[0].length
        - 5) as usize;
    bytes[last_data_byte] ^= 0x20;
    let summary = mcap_summary::read_summary(p(), &bytes).unwrap().unwrap();
    let e = err(mcap_summary::attachment(
        p(),
        &bytes,
        &summary.attachment_indexes[0],
    ));
    assert!(
        e.contains(&format!(
            "Attachment record dataset.toml at offset {}: CRC mismatch",
            expected.attachment_indexes[0].offset
        )),
        "{e}"
    );
}

#[test]
fn other_damage_is_an_error_naming_what_is_wrong() {
    let (built, expected) = reference(true, true);
    // A changed summary byte (a topic character): the summary CRC.
    let mut bytes = built.bytes.clone();
    bytes[built.summary_at[1] as usize + 9 + 4 + 4 + 1] = b'K';
    assert!(err(mcap_summary::read_summary(p(), &bytes)).contains("the summary section's CRC"));
    // Magic bytes, a truncated file, a too-short file.
    let mut bytes = built.bytes.clone();
    bytes[0] = b'X';
    assert!(
        err(mcap_summary::read_summary(p(), &bytes)).contains("does not start with the MCAP magic")
    );
    assert!(
        err(mcap_summary::read_summary(
            p(),
            &built.bytes[..built.bytes.len() - 3]
        ))
        .contains("does not end with the MCAP magic")
    );
    assert!(err(mcap_summary::read_summary(p(), &built.bytes[..20])).contains("fewer than"));
    // Duplicate map keys; schema id 0; a channel with an unknown schema; conflicting repeats.
    for (summary, want) in [
        (
            vec![channel(1, 0, "/t", &[("k", "a"), ("k", "b")])],
            "key \"k\" appears twice",
        ),
        (vec![schema(0, "s")], "schema id 0"),
        (vec![channel(1, 7, "/t", &[])], "refers to schema 7"),
        (
            vec![schema(1, "a"), schema(1, "b")],
            "schema 1 is defined twice",
        ),
        (
            vec![channel(1, 0, "/a", &[]), channel(1, 0, "/b", &[])],
            "channel 1 is defined twice",
        ),
    ] {
        let b = build(&[], &summary, &[], true);
        let e = err(mcap_summary::read_summary(p(), &b.bytes));
        assert!(e.contains(want), "{want}: {e}");
    }
    // A message index for a channel the summary lacks, or for another channel than the index says.
    let mut s = expected.clone();
    s.channels.remove(&1);
    assert!(
        err(s.message_indexes(p(), &built.bytes, 0)).contains("channel 1 is not in the summary")
    );
    let mut s = expected.clone();
    let off = s.chunk_indexes[0].message_index_offsets[&1];
    s.chunk_indexes[0].message_index_offsets = BTreeMap::from([(2, off)]);
    assert!(
        err(s.message_indexes(p(), &built.bytes, 0))
            .contains("the record is for channel 1, the chunk index says 2")
    );
    s.chunk_indexes[0].message_index_offsets.clear();
    assert!(
        s.message_indexes(p(), &built.bytes, 0).unwrap().is_empty(),
        "a chunk without message index records indexes no message"
    );
    assert!(err(s.message_indexes(p(), &built.bytes, 3)).contains("only 1 chunk indexes"));
}

/// A file written by the mcap crate's writer (zstd chunks, like `proood mcap pack`) reads the
/// same through both readers.
#[test]
fn agrees_with_the_mcap_crate_on_a_file_it_wrote() {
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(300))
        .profile("proood.kitti")
        .create(std::io::Cursor::new(Vec::new()))
        .unwrap();
    let mut ids = Vec::new();
    for (i, kind) in ["image", "calib", "depth"].iter().enumerate() {
        let schema = w.add_schema(&format!("proood.S{i}"), "", &[]).unwrap();
        let meta = BTreeMap::from([
            ("sequence".to_owned(), "07".to_owned()),
            ("kind".to_owned(), (*kind).to_owned()),
        ]);
        ids.push(
            w.add_channel(schema, &format!("/kitti/07/{kind}"), "proood.file", &meta)
                .unwrap(),
        );
    }
    ids.push(
        w.add_channel(0, "/no-schema", "json", &BTreeMap::new())
            .unwrap(),
    );
    for frame in 0..12u32 {
        for &id in &ids {
            let header = mcap::records::MessageHeader {
                channel_id: id,
                sequence: frame,
                log_time: u64::from(frame) * 100,
                publish_time: 0,
            };
            w.write_to_known_channel(&header, &vec![frame as u8; 40 + frame as usize])
                .unwrap();
        }
    }
    let meta = BTreeMap::from([
        ("frames".to_owned(), "0 1 2".to_owned()),
        ("log_times_ns".to_owned(), "0 100 200".to_owned()),
    ]);
    w.write_metadata(&mcap::records::Metadata {
        name: "proood.pack.07".into(),
        metadata: meta,
    })
    .unwrap();
    w.attach(&mcap::Attachment {
        log_time: 3,
        create_time: 4,
        name: "dataset.toml".into(),
        media_type: "application/toml".into(),
        data: DESCRIPTOR.into(),
    })
    .unwrap();
    w.finish().unwrap();
    let bytes = w.into_inner().into_inner();

    let ours = mcap_summary::read_summary(p(), &bytes).unwrap().unwrap();
    let theirs = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(
        ours.chunk_indexes.len() > 2,
        "several chunks: {}",
        ours.chunk_indexes.len()
    );
    assert_eq!(ours.chunk_indexes.len(), theirs.chunk_indexes.len());
    for (a, b) in ours.chunk_indexes.iter().zip(&theirs.chunk_indexes) {
        assert_eq!(
            (
                a.message_start_time,
                a.message_end_time,
                a.chunk_start_offset,
                a.chunk_length,
                &a.message_index_offsets,
                a.message_index_length
            ),
            (
                b.message_start_time,
                b.message_end_time,
                b.chunk_start_offset,
                b.chunk_length,
                &b.message_index_offsets,
                b.message_index_length
            )
        );
        assert_eq!(
            (
                a.compression.as_str(),
                a.compressed_size,
                a.uncompressed_size
            ),
            (
                b.compression.as_str(),
                b.compressed_size,
                b.uncompressed_size
            )
        );
    }
    assert_eq!(ours.channels.len(), theirs.channels.len());
    for (id, c) in &ours.channels {
        let t = &theirs.channels[id];
        assert_eq!(
            (&c.topic, &c.message_encoding, &c.metadata),
            (&t.topic, &t.message_encoding, &t.metadata)
        );
        assert_eq!(c.schema_id, t.schema.as_ref().map_or(0, |s| s.id));
    }
    let names: BTreeMap<u16, &str> = theirs
        .schemas
        .iter()
        .map(|(id, s)| (*id, s.name.as_str()))
        .collect();
    assert_eq!(
        ours.schemas
            .iter()
            .map(|(id, s)| (*id, s.name.as_str()))
            .collect::<BTreeMap<_, _>>(),
        names
    );
    let (s, t) = (
        ours.statistics.as_ref().unwrap(),
        theirs.stats.as_ref().unwrap(),
    );
    assert_eq!(
        (
            s.message_count,
            s.channel_count,
            s.chunk_count,
            &s.channel_message_counts
        ),
        (
            t.message_count,
            t.channel_count,
            t.chunk_count,
            &t.channel_message_counts
        )
    );
    assert_eq!(s.message_count, 48);

    let (mi, ti) = (&ours.metadata_indexes[0], &theirs.metadata_indexes[0]);
    assert_eq!(
        (mi.offset, mi.length, &mi.name),
        (ti.offset, ti.length, &ti.name)
    );
    assert_eq!(
        mcap_summary::metadata(p(), &bytes, mi).unwrap().metadata,
        mcap::read::metadata(&bytes, ti).unwrap().metadata
    );
    let (ai, ta) = (&ours.attachment_indexes[0], &theirs.attachment_indexes[0]);
    assert_eq!(
        (ai.offset, ai.length, ai.data_size, &ai.name, &ai.media_type),
        (ta.offset, ta.length, ta.data_size, &ta.name, &ta.media_type)
    );
    assert_eq!(
        mcap_summary::attachment(p(), &bytes, ai).unwrap().data,
        &*mcap::read::attachment(&bytes, ta).unwrap().data
    );

    let mut compared = 0;
    for (ci, chunk) in theirs.chunk_indexes.iter().enumerate() {
        if chunk.message_index_offsets.is_empty() {
            // A chunk of only schema and channel records (the writer's first, here): the mcap
            // crate refuses it (BadIndex), for us it indexes no message.
            assert!(ours.message_indexes(p(), &bytes, ci).unwrap().is_empty());
            continue;
        }
        compared += 1;
        let mut want: Vec<(String, Vec<(u64, u64)>)> = theirs
            .read_message_indexes(&bytes, chunk)
            .unwrap()
            .into_iter()
            .map(|(c, e)| {
                (
                    c.topic.clone(),
                    e.iter().map(|e| (e.log_time, e.offset)).collect(),
                )
            })
            .collect();
        want.sort();
        let mut got: Vec<(String, Vec<(u64, u64)>)> = ours
            .message_indexes(p(), &bytes, ci)
            .unwrap()
            .into_iter()
            .map(|(c, e)| {
                (
                    c.topic.clone(),
                    e.iter().map(|e| (e.log_time, e.offset)).collect(),
                )
            })
            .collect();
        got.sort();
        assert_eq!(got, want, "chunk {ci}");
    }
    assert!(compared >= 2, "{compared} chunks with messages");
}
