//! NumPy `.npy` arrays (format versions 1.0, 2.0 and 3.0; C order; little endian), as the
//! SSC code bases store labels, depth maps and score grids. Reading memory-maps the file, so
//! a 2 M-voxel grid is not copied until the caller asks for a typed vector.

use crate::atomic::write_with;
use crate::{FormatError, Result};
use half::f16;
use memmap2::Mmap;
use std::path::{Path, PathBuf};

/// Element types this crate reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    /// `|b1`
    Bool,
    /// `|u1`
    U8,
    /// `<u2`
    U16,
    /// `<i4`
    I32,
    /// `<i8`
    I64,
    /// `<f2`
    F16,
    /// `<f4`
    F32,
    /// `<f8`
    F64,
}

impl DType {
    /// The numpy `descr` string.
    pub fn descr(self) -> &'static str {
        match self {
            DType::Bool => "|b1",
            DType::U8 => "|u1",
            DType::U16 => "<u2",
            DType::I32 => "<i4",
            DType::I64 => "<i8",
            DType::F16 => "<f2",
            DType::F32 => "<f4",
            DType::F64 => "<f8",
        }
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::Bool | DType::U8 => 1,
            DType::U16 | DType::F16 => 2,
            DType::I32 | DType::F32 => 4,
            DType::I64 | DType::F64 => 8,
        }
    }

    fn from_descr(descr: &str) -> Option<DType> {
        Some(match descr {
            "|b1" | "b1" | "?" | "|?" => DType::Bool,
            "|u1" | "u1" | "<u1" => DType::U8,
            "<u2" => DType::U16,
            "<i4" => DType::I32,
            "<i8" => DType::I64,
            "<f2" => DType::F16,
            "<f4" => DType::F32,
            "<f8" => DType::F64,
            _ => return None,
        })
    }
}

/// A Rust type stored in `.npy` files.
pub trait NpyElement: Copy + Send + Sync + 'static {
    /// Its numpy dtype.
    const DTYPE: DType;
    /// Decodes one element from little-endian bytes.
    fn from_le(bytes: &[u8]) -> Self;
    /// Appends its little-endian bytes.
    fn write_le(self, out: &mut Vec<u8>);
}

macro_rules! npy_element {
    ($t:ty, $d:expr) => {
        impl NpyElement for $t {
            const DTYPE: DType = $d;
            #[inline]
            fn from_le(bytes: &[u8]) -> Self {
                let mut a = [0u8; std::mem::size_of::<$t>()];
                a.copy_from_slice(bytes);
                <$t>::from_le_bytes(a)
            }
            #[inline]
            fn write_le(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
        }
    };
}
npy_element!(u8, DType::U8);
npy_element!(u16, DType::U16);
npy_element!(i32, DType::I32);
npy_element!(i64, DType::I64);
npy_element!(f32, DType::F32);
npy_element!(f64, DType::F64);
npy_element!(f16, DType::F16);

#[inline]
fn le<T: NpyElement>(bytes: &[u8]) -> T {
    T::from_le(bytes)
}

/// The bytes of the header (magic, version, length, dict, padding) for an array.
pub fn header_bytes(dtype: DType, shape: &[usize]) -> Vec<u8> {
    let shape_str = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut dict = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {}, }}",
        dtype.descr(),
        shape_str
    );
    // Version 1.0 if the header fits a u16 length, padded so the data starts 64-aligned.
    let (version, len_bytes) = if dict.len() + 11 < 65_000 {
        (1u8, 2usize)
    } else {
        (2u8, 4usize)
    };
    let unpadded = 6 + 2 + len_bytes + dict.len() + 1;
    let pad = (64 - unpadded % 64) % 64;
    dict.push_str(&" ".repeat(pad));
    dict.push('\n');
    let mut out = Vec::with_capacity(unpadded + pad);
    out.extend_from_slice(b"\x93NUMPY");
    out.extend_from_slice(&[version, 0]);
    if len_bytes == 2 {
        out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(dict.len() as u32).to_le_bytes());
    }
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Encodes a whole `.npy` file in memory.
pub fn encode_npy<T: NpyElement>(shape: &[usize], data: &[T]) -> Result<Vec<u8>> {
    check_len(shape, data.len())?;
    let mut out = header_bytes(T::DTYPE, shape);
    out.reserve(data.len() * T::DTYPE.size());
    for &v in data {
        v.write_le(&mut out);
    }
    Ok(out)
}

fn check_len(shape: &[usize], len: usize) -> Result<()> {
    let n: usize = shape.iter().product();
    if n != len {
        return Err(FormatError::Invalid(format!(
            "npy: shape {shape:?} holds {n} elements but {len} were given"
        )));
    }
    Ok(())
}

/// Writes `data` with `shape` (C order) to `path` atomically.
pub fn write_npy<T: NpyElement>(path: &Path, shape: &[usize], data: &[T]) -> Result<()> {
    check_len(shape, data.len())?;
    write_with(path, |out| {
        out.write_all(&header_bytes(T::DTYPE, shape))?;
        let mut buf = Vec::with_capacity(1 << 16);
        for chunk in data.chunks(1 << 14) {
            buf.clear();
            for &v in chunk {
                v.write_le(&mut buf);
            }
            out.write_all(&buf)?;
        }
        Ok(())
    })
}

/// A memory-mapped `.npy` file.
pub struct NpyFile {
    path: PathBuf,
    dtype: DType,
    shape: Vec<usize>,
    map: Storage,
    data_offset: usize,
}

/// The bytes of an `.npy`: a mapped file, or bytes read from a container (an MCAP entry).
enum Storage {
    Map(Mmap),
    Owned(Vec<u8>),
}

impl std::ops::Deref for Storage {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        match self {
            Storage::Map(m) => m,
            Storage::Owned(v) => v,
        }
    }
}

impl std::fmt::Debug for NpyFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NpyFile")
            .field("path", &self.path)
            .field("dtype", &self.dtype)
            .field("shape", &self.shape)
            .finish()
    }
}

impl NpyFile {
    /// Opens and validates `path`: header, dtype, order and byte count.
    pub fn open(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
        // SAFETY: the map is read-only; a file truncated by another process while mapped is
        // outside what this reader defends against (as with any mmap reader).
        let map = unsafe { Mmap::map(&file) }.map_err(|e| FormatError::io(path, e))?;
        Self::from_storage(Storage::Map(map), path)
    }

    /// Validates `.npy` bytes held in memory (e.g. an entry of a packed MCAP dataset);
    /// `origin` names them in errors.
    pub fn from_bytes(bytes: Vec<u8>, origin: &Path) -> Result<Self> {
        Self::from_storage(Storage::Owned(bytes), origin)
    }

    fn from_storage(map: Storage, path: &Path) -> Result<Self> {
        let (dtype, shape, data_offset) =
            parse_header(&map).map_err(|m| FormatError::parse(path, m))?;
        let n: usize = shape.iter().product();
        let expected = (data_offset + n * dtype.size()) as u64;
        if map.len() as u64 != expected {
            return Err(FormatError::Size {
                path: path.to_owned(),
                what: format!("npy header + {n} x {} for shape {shape:?}", dtype.descr()),
                expected,
                found: map.len() as u64,
            });
        }
        Ok(NpyFile {
            path: path.to_owned(),
            dtype,
            shape,
            map,
            data_offset,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Element type.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// Shape (C order).
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// True when the array has no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The raw little-endian element bytes.
    pub fn data_bytes(&self) -> &[u8] {
        &self.map[self.data_offset..]
    }

    /// Checks the shape, with an error naming the file, the expected and the found shape.
    pub fn expect_shape(&self, shape: &[usize]) -> Result<()> {
        if self.shape != shape {
            return Err(FormatError::parse(
                &self.path,
                format!("expected shape {shape:?}, found {:?}", self.shape),
            ));
        }
        Ok(())
    }

    /// The elements as `T`; the dtype must be `T`'s.
    pub fn to_vec<T: NpyElement>(&self) -> Result<Vec<T>> {
        if self.dtype != T::DTYPE {
            return Err(FormatError::parse(
                &self.path,
                format!(
                    "expected dtype {}, found {}",
                    T::DTYPE.descr(),
                    self.dtype.descr()
                ),
            ));
        }
        let size = self.dtype.size();
        Ok(self
            .data_bytes()
            .chunks_exact(size)
            .map(T::from_le)
            .collect())
    }

    /// The elements converted to f32 (from any numeric dtype).
    pub fn to_f32(&self) -> Result<Vec<f32>> {
        let b = self.data_bytes();
        Ok(match self.dtype {
            DType::F32 => b.chunks_exact(4).map(le::<f32>).collect(),
            DType::F16 => b.chunks_exact(2).map(|c| le::<f16>(c).to_f32()).collect(),
            DType::F64 => b.chunks_exact(8).map(|c| le::<f64>(c) as f32).collect(),
            DType::U8 | DType::Bool => b.iter().map(|&v| f32::from(v)).collect(),
            DType::U16 => b.chunks_exact(2).map(|c| f32::from(le::<u16>(c))).collect(),
            DType::I32 => b.chunks_exact(4).map(|c| le::<i32>(c) as f32).collect(),
            DType::I64 => b.chunks_exact(8).map(|c| le::<i64>(c) as f32).collect(),
        })
    }

    /// Label grids as u8 ids, from u8 or from any integer or float dtype holding integral
    /// values in 0..=255 (the released preprocessing stores `_1_1` labels as float32).
    pub fn to_labels_u8(&self) -> Result<Vec<u8>> {
        self.try_labels_u8().map_err(|(i, v)| {
            FormatError::parse(
                &self.path,
                format!("label {v} at element {i} is not an integer id in 0..=255"),
            )
        })
    }

    /// As [`NpyFile::to_labels_u8`], the error being the first element that is not an
    /// integral id in 0..=255, as (index, value), for callers that name it themselves.
    pub fn try_labels_u8(&self) -> std::result::Result<Vec<u8>, (usize, f64)> {
        if self.dtype == DType::U8 {
            return Ok(self.data_bytes().to_vec());
        }
        let values = self.to_f64_values();
        let mut out = Vec::with_capacity(values.len());
        for (i, v) in values.into_iter().enumerate() {
            if !(v >= 0.0 && v <= 255.0 && v.fract() == 0.0) {
                return Err((i, v));
            }
            out.push(v as u8);
        }
        Ok(out)
    }

    fn to_f64_values(&self) -> Vec<f64> {
        let b = self.data_bytes();
        match self.dtype {
            DType::F64 => b.chunks_exact(8).map(le::<f64>).collect(),
            DType::I64 => b.chunks_exact(8).map(|c| le::<i64>(c) as f64).collect(),
            DType::I32 => b.chunks_exact(4).map(|c| f64::from(le::<i32>(c))).collect(),
            DType::U16 => b.chunks_exact(2).map(|c| f64::from(le::<u16>(c))).collect(),
            DType::F16 => b
                .chunks_exact(2)
                .map(|c| f64::from(le::<f16>(c).to_f32()))
                .collect(),
            DType::F32 => b.chunks_exact(4).map(|c| f64::from(le::<f32>(c))).collect(),
            DType::U8 | DType::Bool => b.iter().map(|&v| f64::from(v)).collect(),
        }
    }
}

/// Reads a whole `.npy` as `T`, checking the shape when given.
pub fn read_npy<T: NpyElement>(path: &Path, shape: Option<&[usize]>) -> Result<Vec<T>> {
    let f = NpyFile::open(path)?;
    if let Some(s) = shape {
        f.expect_shape(s)?;
    }
    f.to_vec()
}

/// Parses the header; returns (dtype, shape, offset of the data).
fn parse_header(bytes: &[u8]) -> std::result::Result<(DType, Vec<usize>, usize), String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file (missing the \\x93NUMPY magic)".into());
    }
    let major = bytes[6];
    let (len, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10usize),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err("truncated .npy header".into());
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => return Err(format!("unsupported .npy format version {v}.{}", bytes[7])),
    };
    let end = start
        .checked_add(len)
        .filter(|&e| e <= bytes.len())
        .ok_or("truncated .npy header")?;
    let dict =
        std::str::from_utf8(&bytes[start..end]).map_err(|_| "the .npy header is not text")?;
    let descr = dict_value(dict, "descr").ok_or("the .npy header has no 'descr'")?;
    let descr = descr.trim().trim_matches(|c| c == '\'' || c == '"');
    let dtype = DType::from_descr(descr).ok_or_else(|| {
        format!("unsupported dtype '{descr}' (supported: bool, uint8, uint16 and int32/int64/float16/float32/float64, little endian)")
    })?;
    let fortran =
        dict_value(dict, "fortran_order").ok_or("the .npy header has no 'fortran_order'")?;
    match fortran.trim() {
        "False" => {}
        "True" => {
            return Err(
                "Fortran-ordered arrays are not supported: save with np.ascontiguousarray".into(),
            );
        }
        other => return Err(format!("bad fortran_order value '{other}'")),
    }
    let shape_str = dict_value(dict, "shape").ok_or("the .npy header has no 'shape'")?;
    let inner = shape_str
        .trim()
        .strip_prefix('(')
        .and_then(|s| s.strip_suffix(')'))
        .ok_or("bad shape in the .npy header")?;
    let mut shape = Vec::new();
    for part in inner.split(',') {
        let p = part.trim();
        if p.is_empty() {
            continue;
        }
        shape.push(
            p.parse::<usize>()
                .map_err(|_| format!("bad dimension '{p}' in the .npy shape"))?,
        );
    }
    // Elements, then bytes, then header + bytes: each must fit (fuzzing found a shape whose
    // element count fits a usize but whose byte count does not).
    shape
        .iter()
        .try_fold(dtype.size(), |acc, &d| acc.checked_mul(d))
        .and_then(|bytes| bytes.checked_add(end))
        .ok_or("the .npy shape overflows (its byte count does not fit in memory)")?;
    Ok((dtype, shape, end))
}

/// The text of `'key': value` in a Python dict literal, up to the next top-level comma.
fn dict_value<'a>(dict: &'a str, key: &str) -> Option<&'a str> {
    let pos = dict
        .find(&format!("'{key}'"))
        .or_else(|| dict.find(&format!("\"{key}\"")))?;
    let rest = &dict[pos + key.len() + 2..];
    let rest = rest.trim_start().strip_prefix(':')?.trim_start();
    let mut depth = 0i32;
    for (i, c) in rest.char_indices() {
        match c {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' | '}' if depth == 0 => return Some(&rest[..i]),
            _ => {}
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fuzzing regression (`fuzz/corpus/npy/regression-byte-count-overflow.npy`): a float16
    /// shape of 1.3e19 elements fits a usize, its 2.6e19 bytes do not; the byte count
    /// overflowed (a panic with overflow checks) instead of being an error.
    #[test]
    fn a_byte_count_beyond_usize_is_an_error() {
        let bytes =
            include_bytes!("../../../fuzz/corpus/npy/regression-byte-count-overflow.npy").to_vec();
        let e = NpyFile::from_bytes(bytes, Path::new("overflow.npy"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("overflow.npy") && e.contains("overflows"), "{e}");
        // The smallest such case, written by hand: u16 (2 bytes) x 2^63 elements.
        let mut h = header_bytes(DType::U16, &[1usize << 63]);
        h.extend_from_slice(&[0; 4]);
        let e = NpyFile::from_bytes(h, Path::new("small.npy"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("overflows"), "{e}");
    }

    #[test]
    fn header_is_64_aligned_and_known() {
        let h = header_bytes(DType::F32, &[2, 3]);
        assert_eq!(h.len() % 64, 0);
        let text = std::str::from_utf8(&h[10..]).unwrap();
        assert!(text.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }"));
        assert!(text.ends_with('\n'));
        let h1 = header_bytes(DType::U8, &[5]);
        assert!(
            std::str::from_utf8(&h1[10..])
                .unwrap()
                .contains("'shape': (5,)")
        );
    }

    #[test]
    fn round_trips_every_dtype() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        write_npy(&p, &[2, 2], &[1.5f32, -2.0, 0.0, 7.25]).unwrap();
        assert_eq!(
            read_npy::<f32>(&p, Some(&[2, 2])).unwrap(),
            vec![1.5, -2.0, 0.0, 7.25]
        );
        write_npy(
            &p,
            &[3],
            &[f16::from_f32(0.5), f16::from_f32(-1.0), f16::from_f32(3.0)],
        )
        .unwrap();
        assert_eq!(
            NpyFile::open(&p).unwrap().to_f32().unwrap(),
            vec![0.5, -1.0, 3.0]
        );
        write_npy(&p, &[1, 3], &[1u16, 255, 65535]).unwrap();
        assert_eq!(read_npy::<u16>(&p, None).unwrap(), vec![1, 255, 65535]);
        write_npy(&p, &[2], &[0u8, 255]).unwrap();
        assert_eq!(
            NpyFile::open(&p).unwrap().to_labels_u8().unwrap(),
            vec![0, 255]
        );
        write_npy(&p, &[3], &[0.0f32, 20.0, 255.0]).unwrap();
        assert_eq!(
            NpyFile::open(&p).unwrap().to_labels_u8().unwrap(),
            vec![0, 20, 255]
        );
        write_npy(&p, &[2], &[3.5f32, 1.0]).unwrap();
        let e = NpyFile::open(&p)
            .unwrap()
            .to_labels_u8()
            .unwrap_err()
            .to_string();
        assert!(e.contains("3.5") && e.contains("element 0"), "{e}");
    }

    #[test]
    fn bad_files_give_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.npy");
        std::fs::write(&p, b"hello").unwrap();
        assert!(NpyFile::open(&p).unwrap_err().to_string().contains("magic"));
        let mut bytes = encode_npy(&[4], &[1.0f32, 2.0, 3.0, 4.0]).unwrap();
        bytes.truncate(bytes.len() - 3);
        std::fs::write(&p, &bytes).unwrap();
        let e = NpyFile::open(&p).unwrap_err().to_string();
        assert!(
            e.contains("bad.npy") && e.contains("expected 144 bytes") && e.contains("found 141"),
            "{e}"
        );
        let mut big = header_bytes(DType::F32, &[1]);
        let s = String::from_utf8(big[10..].to_vec())
            .unwrap()
            .replace("<f4", ">f4");
        big.truncate(10);
        big.extend_from_slice(s.as_bytes());
        big.extend_from_slice(&[0; 4]);
        std::fs::write(&p, &big).unwrap();
        assert!(
            NpyFile::open(&p)
                .unwrap_err()
                .to_string()
                .contains("unsupported dtype '>f4'")
        );
        write_npy(&p, &[2], &[1.0f32, 2.0]).unwrap();
        assert!(
            NpyFile::open(&p)
                .unwrap()
                .expect_shape(&[3])
                .unwrap_err()
                .to_string()
                .contains("expected shape [3], found [2]")
        );
        assert!(
            read_npy::<u8>(&p, None)
                .unwrap_err()
                .to_string()
                .contains("expected dtype |u1, found <f4")
        );
    }
}
