//! SemanticKITTI voxel files: `.bin`, `.invalid`, `.occluded` are bit-packed uint8, most
//! significant bit first (byte b holds voxels 8b..8b+7, bit 7 = voxel 8b); `.label` is raw
//! uint16 little endian, one per voxel. The voxel count comes from the caller's grid.

use crate::atomic::{read_bytes, write_bytes};
use crate::{FormatError, Result};
use std::path::Path;

/// Packs one bool per voxel, MSB first. The last byte is zero-padded.
pub fn pack_bits(bits: &[bool]) -> Vec<u8> {
    let mut out = vec![0u8; bits.len().div_ceil(8)];
    for (byte, chunk) in out.iter_mut().zip(bits.chunks(8)) {
        for (i, &b) in chunk.iter().enumerate() {
            if b {
                *byte |= 0x80 >> i;
            }
        }
    }
    out
}

/// Unpacks `n` voxels from MSB-first packed bytes (which must hold at least `n` bits).
pub fn unpack_bits(bytes: &[u8], n: usize) -> Vec<bool> {
    (0..n)
        .map(|i| bytes[i / 8] & (0x80 >> (i % 8)) != 0)
        .collect()
}

/// Reads a bit-packed voxel file (`.bin`, `.invalid`, `.occluded`) of `n` voxels.
pub fn read_bits(path: &Path, n: usize) -> Result<Vec<bool>> {
    parse_bits(&read_bytes(path)?, n, path)
}

/// Unpacks the bytes of a bit-packed voxel file of `n` voxels; `path` names them in errors.
pub fn parse_bits(bytes: &[u8], n: usize, path: &Path) -> Result<Vec<bool>> {
    let expected = n.div_ceil(8) as u64;
    if bytes.len() as u64 != expected {
        return Err(FormatError::Size {
            path: path.to_owned(),
            what: format!("{n} voxels, bit-packed"),
            expected,
            found: bytes.len() as u64,
        });
    }
    Ok(unpack_bits(&bytes, n))
}

/// Writes a bit-packed voxel file atomically.
pub fn write_bits(path: &Path, bits: &[bool]) -> Result<()> {
    write_bytes(path, &pack_bits(bits))
}

/// Reads a `.label` file of `n` raw uint16 ids.
pub fn read_label(path: &Path, n: usize) -> Result<Vec<u16>> {
    parse_label(&read_bytes(path)?, n, path)
}

/// The raw ids in the bytes of a `.label` file of `n` voxels; `path` names them in errors.
pub fn parse_label(bytes: &[u8], n: usize, path: &Path) -> Result<Vec<u16>> {
    let expected = 2 * n as u64;
    if bytes.len() as u64 != expected {
        return Err(FormatError::Size {
            path: path.to_owned(),
            what: format!("{n} voxels, uint16"),
            expected,
            found: bytes.len() as u64,
        });
    }
    Ok(bytes
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect())
}

/// Writes a `.label` file of raw uint16 ids atomically.
pub fn write_label(path: &Path, labels: &[u16]) -> Result<()> {
    let bytes: Vec<u8> = labels.iter().flat_map(|l| l.to_le_bytes()).collect();
    write_bytes(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn msb_first_known_answer() {
        // voxel 0 -> bit 7 of byte 0; voxel 9 -> bit 6 of byte 1; 10 voxels -> 2 bytes.
        let mut bits = vec![false; 10];
        bits[0] = true;
        bits[7] = true;
        bits[9] = true;
        assert_eq!(pack_bits(&bits), vec![0b1000_0001, 0b0100_0000]);
        assert_eq!(unpack_bits(&[0b1000_0001, 0b0100_0000], 10), bits);
    }

    #[test]
    fn files_round_trip_and_wrong_sizes_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let bits: Vec<bool> = (0..77).map(|i| i % 3 == 0).collect();
        let p = dir.path().join("sub/000000.invalid");
        write_bits(&p, &bits).unwrap();
        assert_eq!(std::fs::metadata(&p).unwrap().len(), 10);
        assert_eq!(read_bits(&p, 77).unwrap(), bits);
        let err = read_bits(&p, 256 * 256 * 32).unwrap_err().to_string();
        assert!(
            err.contains("000000.invalid") && err.contains("262144") && err.contains("found 10"),
            "{err}"
        );

        let labels: Vec<u16> = (0..77u16).map(|i| i * 800).collect();
        let q = dir.path().join("000000.label");
        write_label(&q, &labels).unwrap();
        assert_eq!(
            std::fs::read(&q).unwrap()[2..4],
            [0x20, 0x03],
            "little endian"
        );
        assert_eq!(read_label(&q, 77).unwrap(), labels);
        assert!(
            read_label(&q, 78)
                .unwrap_err()
                .to_string()
                .contains("expected 156 bytes")
        );
    }
}
