//! Tensor element types of the message format and the Rust element types that may view
//! them in place.

use std::fmt;

/// Element type of a tensor in a message (the descriptor's `dtype` byte).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum DType {
    /// Unsigned 8-bit integer.
    U8 = 1,
    /// Unsigned 16-bit integer (e.g. SemanticKITTI labels).
    U16 = 2,
    /// Signed 32-bit integer.
    I32 = 3,
    /// Signed 64-bit integer.
    I64 = 4,
    /// IEEE half precision float, stored as its 16 bits.
    F16 = 5,
    /// IEEE single precision float.
    F32 = 6,
    /// IEEE double precision float.
    F64 = 7,
    /// Boolean, one byte per element, 0 or 1 (other values are rejected by the parser).
    Bool = 8,
}

impl DType {
    /// Every dtype, in code order.
    pub const ALL: [DType; 8] = [
        DType::U8,
        DType::U16,
        DType::I32,
        DType::I64,
        DType::F16,
        DType::F32,
        DType::F64,
        DType::Bool,
    ];

    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            DType::U8 | DType::Bool => 1,
            DType::U16 | DType::F16 => 2,
            DType::I32 | DType::F32 => 4,
            DType::I64 | DType::F64 => 8,
        }
    }

    /// The descriptor code of this dtype.
    pub const fn code(self) -> u8 {
        self as u8
    }

    /// The dtype of a descriptor code, `None` for unknown codes.
    pub fn from_code(code: u8) -> Option<DType> {
        DType::ALL.iter().copied().find(|d| d.code() == code)
    }

    /// Lower-case name (`"f32"`, `"bool"`, ...).
    pub const fn name(self) -> &'static str {
        match self {
            DType::U8 => "u8",
            DType::U16 => "u16",
            DType::I32 => "i32",
            DType::I64 => "i64",
            DType::F16 => "f16",
            DType::F32 => "f32",
            DType::F64 => "f64",
            DType::Bool => "bool",
        }
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

mod sealed {
    pub trait Sealed {}
}

/// A plain Rust element type that can view tensor bytes in place.
///
/// Implemented only for types where every bit pattern is a valid value and whose alignment
/// divides 64, so casting 64-byte-aligned message bytes to `&[T]` is sound.
/// `u16` views both `U16` and `F16` (the raw half bits); `u8` views `U8` and `Bool`.
pub trait Element: sealed::Sealed + Copy + 'static {
    /// Whether a tensor of `dtype` may be viewed as `[Self]`.
    fn matches(dtype: DType) -> bool;
    /// Name for error messages.
    const NAME: &'static str;
}

macro_rules! element {
    ($t:ty, $name:literal, $($d:path),+) => {
        impl sealed::Sealed for $t {}
        impl Element for $t {
            fn matches(dtype: DType) -> bool {
                matches!(dtype, $($d)|+)
            }
            const NAME: &'static str = $name;
        }
    };
}

element!(u8, "u8", DType::U8, DType::Bool);
element!(u16, "u16", DType::U16, DType::F16);
element!(i32, "i32", DType::I32);
element!(i64, "i64", DType::I64);
element!(f32, "f32", DType::F32);
element!(f64, "f64", DType::F64);

/// Views `bytes` as `[T]`; `None` if the length or alignment does not fit.
pub(crate) fn cast_slice<T: Element>(bytes: &[u8]) -> Option<&[T]> {
    let size = core::mem::size_of::<T>();
    if !bytes.len().is_multiple_of(size)
        || !(bytes.as_ptr() as usize).is_multiple_of(core::mem::align_of::<T>())
    {
        return None;
    }
    // SAFETY: length and alignment checked above; `Element` is only implemented for types
    // where every bit pattern is valid; the lifetime is tied to `bytes`.
    Some(unsafe { core::slice::from_raw_parts(bytes.as_ptr().cast::<T>(), bytes.len() / size) })
}

/// Mutable counterpart of [`cast_slice`].
pub(crate) fn cast_slice_mut<T: Element>(bytes: &mut [u8]) -> Option<&mut [T]> {
    let size = core::mem::size_of::<T>();
    if !bytes.len().is_multiple_of(size)
        || !(bytes.as_ptr() as usize).is_multiple_of(core::mem::align_of::<T>())
    {
        return None;
    }
    // SAFETY: as in `cast_slice`; the exclusive borrow of `bytes` is moved into the result.
    Some(unsafe {
        core::slice::from_raw_parts_mut(bytes.as_mut_ptr().cast::<T>(), bytes.len() / size)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip_and_sizes_are_the_documented_ones() {
        let sizes = [1, 2, 4, 8, 2, 4, 8, 1];
        for (d, s) in DType::ALL.iter().zip(sizes) {
            assert_eq!(DType::from_code(d.code()), Some(*d));
            assert_eq!(d.size(), s, "{d}");
        }
        assert_eq!(DType::from_code(0), None);
        assert_eq!(DType::from_code(9), None);
    }

    #[test]
    fn cast_rejects_bad_length_and_alignment() {
        let v = [0u64; 4];
        // SAFETY: reinterpreting initialised u64 storage as bytes.
        let bytes = unsafe { core::slice::from_raw_parts(v.as_ptr().cast::<u8>(), 32) };
        assert_eq!(cast_slice::<f32>(bytes).map(|s| s.len()), Some(8));
        assert!(cast_slice::<f32>(&bytes[1..5]).is_none());
        assert!(cast_slice::<f32>(&bytes[..6]).is_none());
    }
}
