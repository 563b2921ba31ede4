//! [`AlignedBuf`]: an owned, zero-initialised byte buffer whose start is 64-byte aligned.
//!
//! `Vec<u8>` only guarantees alignment 1, but messages must start on a 64-byte boundary so
//! every tensor inside is 64-byte aligned (see [`crate::message`]). The in-process transport
//! passes these buffers through its channels and recycles them; tests and fuzzers use them to
//! hold message bytes.

use std::alloc::{self, Layout};
use std::ptr::NonNull;

use crate::message::ALIGN;

/// An owned, 64-byte-aligned byte buffer with a length and a capacity.
///
/// Every byte up to the capacity is initialised (zeroed on allocation), so growing the length
/// within the capacity exposes old contents, never uninitialised memory.
pub struct AlignedBuf {
    ptr: NonNull<u8>,
    len: usize,
    cap: usize,
}

// SAFETY: AlignedBuf owns its allocation exclusively, like Vec<u8>.
unsafe impl Send for AlignedBuf {}
// SAFETY: shared access only hands out `&[u8]`.
unsafe impl Sync for AlignedBuf {}

/// The allocator refused the request, or the size does not fit a `Layout`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("could not allocate a 64-byte-aligned buffer of {len} bytes")]
pub struct AllocError {
    /// Bytes requested.
    pub len: usize,
}

impl AlignedBuf {
    /// A buffer of `len` zero bytes.
    pub fn zeroed(len: usize) -> Result<AlignedBuf, AllocError> {
        // At least one aligned block, so the allocation is never zero-sized.
        let cap = len
            .max(1)
            .checked_next_multiple_of(ALIGN)
            .ok_or(AllocError { len })?;
        let layout = Layout::from_size_align(cap, ALIGN).map_err(|_| AllocError { len })?;
        // SAFETY: the layout has a non-zero size.
        let raw = unsafe { alloc::alloc_zeroed(layout) };
        let ptr = NonNull::new(raw).ok_or(AllocError { len })?;
        Ok(AlignedBuf { ptr, len, cap })
    }

    /// A buffer holding a copy of `bytes`.
    pub fn from_slice(bytes: &[u8]) -> Result<AlignedBuf, AllocError> {
        let mut b = AlignedBuf::zeroed(bytes.len())?;
        b.copy_from_slice(bytes);
        Ok(b)
    }

    /// Bytes the buffer can hold without reallocating.
    pub fn capacity(&self) -> usize {
        self.cap
    }

    /// Sets the length to `len` if it fits the capacity; returns whether it did. Bytes that
    /// become visible keep their earlier (initialised) contents.
    pub fn set_len(&mut self, len: usize) -> bool {
        if len <= self.cap {
            self.len = len;
            true
        } else {
            false
        }
    }

    /// Shortens the buffer to `len` bytes (no-op if already shorter).
    pub fn truncate(&mut self, len: usize) {
        self.len = self.len.min(len);
    }
}

impl std::ops::Deref for AlignedBuf {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        // SAFETY: ptr is valid for cap >= len initialised bytes, owned by self.
        unsafe { std::slice::from_raw_parts(self.ptr.as_ptr(), self.len) }
    }
}

impl std::ops::DerefMut for AlignedBuf {
    fn deref_mut(&mut self) -> &mut [u8] {
        // SAFETY: as in deref, with exclusive access through &mut self.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.as_ptr(), self.len) }
    }
}

impl Drop for AlignedBuf {
    fn drop(&mut self) {
        // SAFETY: allocated in `zeroed` with exactly this size and alignment.
        unsafe {
            alloc::dealloc(
                self.ptr.as_ptr(),
                Layout::from_size_align_unchecked(self.cap, ALIGN),
            )
        };
    }
}

impl std::fmt::Debug for AlignedBuf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AlignedBuf")
            .field("len", &self.len)
            .field("cap", &self.cap)
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aligned_zeroed_and_resizable_within_capacity() {
        for len in [0, 1, 63, 64, 65, 4097] {
            let b = AlignedBuf::zeroed(len).unwrap();
            assert_eq!(b.as_ptr() as usize % 64, 0);
            assert_eq!(b.len(), len);
            assert!(b.iter().all(|&x| x == 0));
        }
        let mut b = AlignedBuf::from_slice(&[1, 2, 3]).unwrap();
        assert_eq!(b.capacity(), 64);
        assert!(b.set_len(64));
        assert!(!b.set_len(65));
        assert_eq!(&b[..4], &[1, 2, 3, 0]);
        b.truncate(2);
        assert_eq!(&b[..], &[1, 2]);
    }
}
