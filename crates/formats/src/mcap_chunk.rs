//! Bounded reading of one message out of an MCAP chunk, for packed datasets.
//!
//! The mcap crate trusts the length fields inside a decompressed chunk and allocates what
//! they declare, so one damaged byte can make it ask for exabytes and abort the process
//! (found by the `mcap` fuzz target). Here every length is checked against the bytes that
//! are really there: the chunk record is parsed from the memory map, decompressed into a
//! buffer of at most the declared (and capped) size, its CRC checked, and the message record
//! at the index entry's offset sliced out. Layout (MCAP spec, little endian):
//! Chunk = opcode 0x06, u64 record length, u64 start time, u64 end time, u64 uncompressed
//! size, u32 uncompressed CRC (0 = none), u32-prefixed compression name, u64-prefixed records;
//! Message = opcode 0x05, u64 record length, u16 channel, u32 sequence, u64 log time,
//! u64 publish time, then the data.

/// A little-endian cursor over a byte slice that never reads past its end: every length is
/// checked against the bytes that remain before anything is sliced or allocated. Shared
/// with [`crate::mcap_summary`].
pub(crate) struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    /// A cursor at the start of `bytes`.
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        Cursor { bytes, at: 0 }
    }

    /// Bytes not read yet.
    pub(crate) fn left(&self) -> usize {
        self.bytes.len() - self.at
    }

    /// Bytes read so far.
    pub(crate) fn position(&self) -> usize {
        self.at
    }

    /// The next `n` bytes; an error naming `what` when fewer remain.
    pub(crate) fn take(&mut self, n: u64, what: &str) -> Result<&'a [u8], String> {
        let n =
            usize::try_from(n).map_err(|_| format!("{what}: length {n} does not fit in memory"))?;
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| {
                format!(
                    "{what}: needs {n} bytes at offset {}, only {} left",
                    self.at,
                    self.bytes.len() - self.at
                )
            })?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    pub(crate) fn u8(&mut self, what: &str) -> Result<u8, String> {
        Ok(self.take(1, what)?[0])
    }

    pub(crate) fn u16(&mut self, what: &str) -> Result<u16, String> {
        let b = self.take(2, what)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    pub(crate) fn u32(&mut self, what: &str) -> Result<u32, String> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    pub(crate) fn u64(&mut self, what: &str) -> Result<u64, String> {
        let b = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
}

const OP_CHUNK: u8 = 0x06;
const OP_MESSAGE: u8 = 0x05;

/// The data of the message record at `offset` in the uncompressed records of the chunk
/// that starts at `chunk_start` in `file`; chunks declaring more than `max_uncompressed`
/// bytes are refused. Errors say which field is damaged.
pub(crate) fn message_data(
    file: &[u8],
    chunk_start: u64,
    offset: u64,
    max_uncompressed: u64,
) -> Result<Vec<u8>, String> {
    let start = usize::try_from(chunk_start)
        .ok()
        .filter(|&s| s < file.len())
        .ok_or_else(|| format!("chunk offset {chunk_start} is past the end of the file"))?;
    let mut c = Cursor::new(&file[start..]);
    let op = c.u8("chunk opcode")?;
    if op != OP_CHUNK {
        return Err(format!(
            "expected a chunk record (opcode 0x06) at offset {chunk_start}, found opcode {op:#04x}"
        ));
    }
    let len = c.u64("chunk record length")?;
    let mut body = Cursor::new(c.take(len, "chunk record")?);
    body.u64("chunk start time")?;
    body.u64("chunk end time")?;
    let size = body.u64("chunk uncompressed size")?;
    if size > max_uncompressed {
        return Err(format!(
            "the chunk declares {size} bytes uncompressed, more than the {max_uncompressed} a packed chunk may have"
        ));
    }
    let crc = body.u32("chunk CRC")?;
    let name_len = body.u32("chunk compression name length")?;
    let name = std::str::from_utf8(body.take(u64::from(name_len), "chunk compression name")?)
        .map_err(|_| "the chunk's compression name is not UTF-8".to_owned())?;
    let records_len = body.u64("chunk records length")?;
    let compressed = body.take(records_len, "chunk records")?;
    let records = match name {
        "" => compressed.to_vec(),
        // `size` is capped above, so the output buffer is bounded whatever the data says.
        "zstd" => zstd::bulk::decompress(compressed, size as usize).map_err(|e| {
            format!(
                "the chunk's zstd data does not decompress within its declared {size} bytes: {e}"
            )
        })?,
        other => {
            return Err(format!(
                "chunk compression {other:?} is not supported (packed datasets use zstd)"
            ));
        }
    };
    if records.len() as u64 != size {
        return Err(format!(
            "the chunk decompresses to {} bytes, not the {size} it declares",
            records.len()
        ));
    }
    if crc != 0 && crc32fast::hash(&records) != crc {
        return Err("the chunk's CRC does not match its contents".to_owned());
    }
    let at = usize::try_from(offset)
        .ok()
        .filter(|&o| o < records.len())
        .ok_or_else(|| {
            format!(
                "message offset {offset} is past the chunk's {} bytes",
                records.len()
            )
        })?;
    let mut m = Cursor::new(&records[at..]);
    let op = m.u8("message opcode")?;
    if op != OP_MESSAGE {
        return Err(format!(
            "expected a message record (opcode 0x05) at chunk offset {offset}, found opcode {op:#04x}"
        ));
    }
    let len = m.u64("message record length")?;
    let mut body = Cursor::new(m.take(len, "message record")?);
    body.take(2 + 4 + 8 + 8, "message header")?;
    Ok(body.bytes[body.at..].to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk(records: &[u8], compression: &str, crc: u32, declared: u64) -> Vec<u8> {
        let data = if compression == "zstd" {
            zstd::bulk::compress(records, 1).unwrap()
        } else {
            records.to_vec()
        };
        let mut body = Vec::new();
        body.extend_from_slice(&0u64.to_le_bytes());
        body.extend_from_slice(&0u64.to_le_bytes());
        body.extend_from_slice(&declared.to_le_bytes());
        body.extend_from_slice(&crc.to_le_bytes());
        body.extend_from_slice(&(compression.len() as u32).to_le_bytes());
        body.extend_from_slice(compression.as_bytes());
        body.extend_from_slice(&(data.len() as u64).to_le_bytes());
        body.extend_from_slice(&data);
        let mut out = vec![OP_CHUNK];
        out.extend_from_slice(&(body.len() as u64).to_le_bytes());
        out.extend_from_slice(&body);
        out
    }

    fn message(data: &[u8], declared_len: Option<u64>) -> Vec<u8> {
        let mut m = vec![OP_MESSAGE];
        m.extend_from_slice(&declared_len.unwrap_or(22 + data.len() as u64).to_le_bytes());
        m.extend_from_slice(&[0u8; 22]);
        m.extend_from_slice(data);
        m
    }

    #[test]
    fn reads_the_message_at_its_offset_in_both_compressions() {
        let mut records = message(b"first", None);
        let second = records.len() as u64;
        records.extend(message(b"second message", None));
        for comp in ["", "zstd"] {
            let file = [
                b"junk".to_vec(),
                chunk(
                    &records,
                    comp,
                    crc32fast::hash(&records),
                    records.len() as u64,
                ),
            ]
            .concat();
            assert_eq!(message_data(&file, 4, 0, 1 << 20).unwrap(), b"first");
            assert_eq!(
                message_data(&file, 4, second, 1 << 20).unwrap(),
                b"second message"
            );
        }
    }

    #[test]
    fn damaged_lengths_are_errors_not_allocations() {
        let records = message(b"abc", Some(u64::MAX - 3));
        let file = chunk(&records, "zstd", 0, records.len() as u64);
        let e = message_data(&file, 0, 0, 1 << 20).unwrap_err();
        assert!(e.contains("message record"), "{e}");
        let ok = message(b"abc", None);
        let huge = chunk(&ok, "zstd", 0, u64::MAX);
        assert!(
            message_data(&huge, 0, 0, 1 << 20)
                .unwrap_err()
                .contains("declares")
        );
        let lying = chunk(&ok, "zstd", 0, 5);
        assert!(message_data(&lying, 0, 0, 1 << 20).is_err());
        let bad_crc = chunk(&ok, "", 1234, ok.len() as u64);
        assert!(
            message_data(&bad_crc, 0, 0, 1 << 20)
                .unwrap_err()
                .contains("CRC")
        );
        let plain = chunk(&ok, "", 0, ok.len() as u64);
        assert!(
            message_data(&plain, 0, 999, 1 << 20)
                .unwrap_err()
                .contains("past the chunk")
        );
        assert!(
            message_data(&plain, 10_000, 0, 1 << 20)
                .unwrap_err()
                .contains("past the end")
        );
        assert!(
            message_data(&plain, 1, 0, 1 << 20)
                .unwrap_err()
                .contains("opcode")
        );
        let mut truncated = chunk(&ok, "", 0, ok.len() as u64);
        truncated.truncate(truncated.len() - 2);
        assert!(
            message_data(&truncated, 0, 0, 1 << 20)
                .unwrap_err()
                .contains("chunk record")
        );
    }
}
