//! Sorted score runs: their byte encoding, in memory and in zstd-compressed files.
//!
//! A run is a list of entries with strictly increasing keys (see [`super::key`]); an entry is
//! one distinct score with its `stride` counts ((positives, negatives) per label set).
//!
//! Entry encoding: LEB128 varint of the key delta to the previous entry of the run (the first
//! entry stores its key), then ceil(stride / 8) mask bytes (bit j of the mask set iff count j
//! is non-zero, least significant bit first), then a LEB128 varint per non-zero count. Keys of
//! neighbouring distinct scores are close and most counts are 0 or 1, so entries take a few
//! bytes each.
//!
//! In memory a run is the bare entry bytes. On disk it is one zstd frame (with content
//! checksum) holding blocks `varint entries, varint byte length, entry bytes`, closed by a
//! block of 0 entries and 0 bytes. Block payloads are bounded, so readers hold one block.

use std::fs::File;
use std::io::{self, BufReader, Read, Write};

use crate::error::{MetricsError, Result};

/// Target size of a block's entry bytes.
const BLOCK_BYTES: usize = 1 << 16;
/// Largest block a reader accepts (corruption guard).
const MAX_BLOCK_BYTES: u64 = 1 << 24;

/// Appends `v` as a LEB128 varint.
#[inline]
pub(crate) fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Reads a LEB128 varint at `*pos`.
#[inline]
fn get_varint(buf: &[u8], pos: &mut usize) -> std::result::Result<u64, &'static str> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let b = *buf
            .get(*pos)
            .ok_or("entry runs past the end of its block")?;
        *pos += 1;
        v |= ((b & 0x7F) as u64) << shift;
        if b & 0x80 == 0 {
            return Ok(v);
        }
    }
    Err("varint longer than 10 bytes")
}

fn read_varint(r: &mut impl Read) -> io::Result<u64> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let mut b = [0u8; 1];
        r.read_exact(&mut b)?;
        v |= ((b[0] & 0x7F) as u64) << shift;
        if b[0] & 0x80 == 0 {
            return Ok(v);
        }
    }
    Err(io::Error::new(
        io::ErrorKind::InvalidData,
        "varint longer than 10 bytes",
    ))
}

/// Encodes entries of one run.
#[derive(Debug)]
pub(crate) struct EntryEncoder {
    prev: Option<u32>,
    stride: usize,
}

impl EntryEncoder {
    pub fn new(stride: usize) -> Self {
        EntryEncoder { prev: None, stride }
    }

    /// Appends one entry; keys must strictly increase.
    #[inline]
    pub fn push(&mut self, out: &mut Vec<u8>, key: u32, counts: &[u64]) {
        debug_assert_eq!(counts.len(), self.stride);
        let delta = match self.prev {
            None => key as u64,
            Some(p) => {
                debug_assert!(key > p);
                (key - p) as u64
            }
        };
        self.prev = Some(key);
        put_varint(out, delta);
        for group in counts.chunks(8) {
            let mut mask = 0u8;
            for (j, &c) in group.iter().enumerate() {
                mask |= ((c != 0) as u8) << j;
            }
            out.push(mask);
        }
        for &c in counts {
            if c != 0 {
                put_varint(out, c);
            }
        }
    }
}

/// Decodes entries of one run.
#[derive(Debug)]
struct EntryDecoder {
    prev: Option<u32>,
}

impl EntryDecoder {
    /// Decodes the entry at `*pos` into `counts` (all `stride` of them) and returns its key.
    #[inline]
    fn next(
        &mut self,
        buf: &[u8],
        pos: &mut usize,
        counts: &mut [u64],
    ) -> std::result::Result<u32, &'static str> {
        let delta = get_varint(buf, pos)?;
        let key = match self.prev {
            None => delta,
            Some(p) => {
                if delta == 0 {
                    return Err("keys are not strictly increasing");
                }
                p as u64 + delta
            }
        };
        let key = u32::try_from(key).map_err(|_| "key exceeds 32 bits")?;
        self.prev = Some(key);
        let n_masks = counts.len().div_ceil(8);
        let masks = buf
            .get(*pos..*pos + n_masks)
            .ok_or("entry runs past the end of its block")?;
        *pos += n_masks;
        if masks.iter().all(|&m| m == 0) {
            return Err("entry without any count");
        }
        for (g, group) in counts.chunks_mut(8).enumerate() {
            let mask = masks[g];
            for (j, c) in group.iter_mut().enumerate() {
                *c = if mask & (1 << j) != 0 {
                    get_varint(buf, pos)?
                } else {
                    0
                };
            }
        }
        Ok(key)
    }
}

/// A sorted run held in memory (the encoded entries of one frame, or of a merge).
#[derive(Debug, Default)]
pub(crate) struct MemRun {
    pub bytes: Vec<u8>,
    pub entries: u64,
}

/// A sorted run in a file: a zstd frame of blocks starting at `offset`.
#[derive(Debug)]
pub(crate) struct DiskRun {
    pub file: File,
    pub offset: u64,
    /// LSM level: 0 for a spill of in-memory runs, one more than its inputs for a merge.
    pub level: u32,
    /// Where it lives, for error messages ("a spill file in /tmp", "state file x.pmstate").
    pub origin: String,
}

/// Writes one run as a zstd frame of blocks.
pub(crate) struct RunWriter<W: Write> {
    z: zstd::stream::write::Encoder<'static, W>,
    enc: EntryEncoder,
    block: Vec<u8>,
    block_entries: u64,
    head: Vec<u8>,
}

impl<W: Write> RunWriter<W> {
    pub fn new(w: W, level: i32, stride: usize) -> io::Result<Self> {
        let mut z = zstd::stream::write::Encoder::new(w, level)?;
        z.include_checksum(true)?;
        Ok(RunWriter {
            z,
            enc: EntryEncoder::new(stride),
            block: Vec::with_capacity(BLOCK_BYTES + 256),
            block_entries: 0,
            head: Vec::with_capacity(20),
        })
    }

    #[inline]
    pub fn push(&mut self, key: u32, counts: &[u64]) -> io::Result<()> {
        self.enc.push(&mut self.block, key, counts);
        self.block_entries += 1;
        if self.block.len() >= BLOCK_BYTES {
            self.flush_block()?;
        }
        Ok(())
    }

    fn flush_block(&mut self) -> io::Result<()> {
        self.head.clear();
        put_varint(&mut self.head, self.block_entries);
        put_varint(&mut self.head, self.block.len() as u64);
        self.z.write_all(&self.head)?;
        self.z.write_all(&self.block)?;
        self.block.clear();
        self.block_entries = 0;
        Ok(())
    }

    /// Writes the last block and the end marker, closes the zstd frame.
    pub fn finish(mut self) -> io::Result<W> {
        if self.block_entries > 0 {
            self.flush_block()?;
        }
        self.z.write_all(&[0, 0])?;
        self.z.finish()
    }
}

/// Reads a file from an offset with positional reads, so several readers (or threads) never
/// share a file cursor.
struct PosReader<'a> {
    file: &'a File,
    pos: u64,
}

impl Read for PosReader<'_> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        #[cfg(unix)]
        let n = std::os::unix::fs::FileExt::read_at(self.file, buf, self.pos)?;
        #[cfg(windows)]
        let n = std::os::windows::fs::FileExt::seek_read(self.file, buf, self.pos)?;
        #[cfg(not(any(unix, windows)))]
        let n: usize = {
            let _ = buf;
            return Err(io::Error::new(
                io::ErrorKind::Unsupported,
                "positional file reads",
            ));
        };
        self.pos += n as u64;
        Ok(n)
    }
}

enum Source<'a> {
    Mem(&'a [u8]),
    Disk {
        z: zstd::stream::read::Decoder<'static, BufReader<PosReader<'a>>>,
        block: Vec<u8>,
    },
}

/// Streams the entries of one run; after [`RunReader::advance`] `key`/`counts` hold the
/// current entry unless `done`.
pub(crate) struct RunReader<'a> {
    source: Source<'a>,
    dec: EntryDecoder,
    pos: usize,
    left: u64,
    pub key: u32,
    pub counts: Vec<u64>,
    pub done: bool,
    origin: &'a str,
}

impl<'a> RunReader<'a> {
    pub fn mem(run: &'a MemRun, stride: usize) -> Self {
        RunReader {
            source: Source::Mem(&run.bytes),
            dec: EntryDecoder { prev: None },
            pos: 0,
            left: run.entries,
            key: 0,
            counts: vec![0; stride],
            done: false,
            origin: "an in-memory run",
        }
    }

    pub fn disk(run: &'a DiskRun, stride: usize) -> Result<Self> {
        let reader = PosReader {
            file: &run.file,
            pos: run.offset,
        };
        let z = zstd::stream::read::Decoder::new(reader)
            .map_err(|e| MetricsError::Corrupt {
                source_name: run.origin.clone(),
                detail: format!("zstd: {e}"),
            })?
            .single_frame();
        Ok(RunReader {
            source: Source::Disk {
                z,
                block: Vec::new(),
            },
            dec: EntryDecoder { prev: None },
            pos: 0,
            left: 0,
            key: 0,
            counts: vec![0; stride],
            done: false,
            origin: &run.origin,
        })
    }

    fn corrupt(&self, detail: impl Into<String>) -> MetricsError {
        MetricsError::Corrupt {
            source_name: self.origin.to_string(),
            detail: detail.into(),
        }
    }

    /// Moves to the next entry (or sets `done`).
    pub fn advance(&mut self) -> Result<()> {
        loop {
            if self.left > 0 {
                let buf: &[u8] = match &self.source {
                    Source::Mem(b) => b,
                    Source::Disk { block, .. } => block,
                };
                let key = match self.dec.next(buf, &mut self.pos, &mut self.counts) {
                    Ok(k) => k,
                    Err(e) => return Err(self.corrupt(e)),
                };
                let len = buf.len();
                self.key = key;
                self.left -= 1;
                if self.left == 0 && self.pos != len {
                    return Err(self.corrupt(format!(
                        "{} bytes left over after the last entry",
                        len - self.pos
                    )));
                }
                return Ok(());
            }
            let (n, len) = match &mut self.source {
                Source::Mem(_) => {
                    self.done = true;
                    return Ok(());
                }
                Source::Disk { z, .. } => {
                    let n = read_varint(z);
                    let len = read_varint(z);
                    (n, len)
                }
            };
            let (n, len) = match (n, len) {
                (Ok(n), Ok(len)) => (n, len),
                (Err(e), _) | (_, Err(e)) => {
                    return Err(self.corrupt(format!("reading a block header: {e}")));
                }
            };
            if n == 0 {
                if len != 0 {
                    return Err(self.corrupt("end marker with a non-zero length"));
                }
                self.done = true;
                return Ok(());
            }
            if len > MAX_BLOCK_BYTES || len < n {
                return Err(self.corrupt(format!("block of {n} entries in {len} bytes")));
            }
            let res = match &mut self.source {
                Source::Disk { z, block } => {
                    block.resize(len as usize, 0);
                    z.read_exact(block)
                }
                Source::Mem(_) => Ok(()),
            };
            if let Err(e) = res {
                return Err(self.corrupt(format!("reading a block of {len} bytes: {e}")));
            }
            self.pos = 0;
            self.left = n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(stride: usize) -> Vec<(u32, Vec<u64>)> {
        let mut s = 99u64;
        let mut key = 3u32;
        (0..20_000)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                key += 1 + (s >> 58) as u32;
                let mut counts: Vec<u64> = (0..stride)
                    .map(|j| ((s >> ((j * 3) % 60)) & 3) * (j as u64 + 1))
                    .collect();
                if counts.iter().all(|&c| c == 0) {
                    counts[0] = u32::MAX as u64 * 7;
                }
                (key, counts)
            })
            .collect()
    }

    #[test]
    fn mem_and_disk_roundtrip() {
        for stride in [2usize, 8, 10, 34] {
            let entries = sample(stride);
            let mut mem = MemRun::default();
            let mut enc = EntryEncoder::new(stride);
            for (k, c) in &entries {
                enc.push(&mut mem.bytes, *k, c);
                mem.entries += 1;
            }
            let mut r = RunReader::mem(&mem, stride);
            for (k, c) in &entries {
                r.advance().unwrap();
                assert!(!r.done);
                assert_eq!((r.key, &r.counts), (*k, c));
            }
            r.advance().unwrap();
            assert!(r.done);

            let mut w = RunWriter::new(tempfile::tempfile().unwrap(), 1, stride).unwrap();
            for (k, c) in &entries {
                w.push(*k, c).unwrap();
            }
            let file = w.finish().unwrap();
            let disk = DiskRun {
                file,
                offset: 0,
                level: 0,
                origin: "test".into(),
            };
            let mut r = RunReader::disk(&disk, stride).unwrap();
            for (k, c) in &entries {
                r.advance().unwrap();
                assert_eq!((r.key, &r.counts), (*k, c));
            }
            r.advance().unwrap();
            assert!(r.done);
        }
    }

    #[test]
    fn truncated_file_is_an_error() {
        let entries = sample(8);
        let mut w = RunWriter::new(Vec::new(), 1, 8).unwrap();
        for (k, c) in &entries {
            w.push(*k, c).unwrap();
        }
        let bytes = w.finish().unwrap();
        let mut f = tempfile::tempfile().unwrap();
        f.write_all(&bytes[..bytes.len() / 2]).unwrap();
        let disk = DiskRun {
            file: f,
            offset: 0,
            level: 0,
            origin: "half a file".into(),
        };
        let mut r = RunReader::disk(&disk, 8).unwrap();
        let err = loop {
            match r.advance() {
                Ok(()) if r.done => panic!("truncated run read to the end"),
                Ok(()) => {}
                Err(e) => break e,
            }
        };
        assert!(err.to_string().contains("half a file"), "{err}");
    }
}
