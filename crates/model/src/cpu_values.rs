//! A contiguous CPU tensor's values as a borrowed slice, for the passes written in Rust that
//! read libtorch's outputs in place (a copy of a 168 MB softmax would cost more than the pass).

use tch::Tensor;
use tch::kind::Element;

/// The values of `t` when it is a contiguous CPU tensor of `T`'s kind; `None` otherwise.
///
/// # Safety
///
/// Tensors are shared handles: the caller must keep `t` alive and let nothing write to its
/// storage (through `t` or another handle of it) while the slice is in use.
pub unsafe fn cpu_values<T: Element>(t: &Tensor) -> Option<&[T]> {
    if t.kind() != T::KIND || t.device() != tch::Device::Cpu || !t.is_contiguous() {
        return None;
    }
    // SAFETY: a contiguous CPU tensor of numel elements of T; the caller upholds the rest.
    Some(unsafe { std::slice::from_raw_parts(t.data_ptr() as *const T, t.numel()) })
}

/// The values of `t` for writing, when it is a contiguous CPU tensor of `T`'s kind (made by
/// the caller, e.g. with `Tensor::empty`, for a pass written in Rust to fill); `None`
/// otherwise.
///
/// # Safety
///
/// As [`cpu_values`], and no other handle of `t`'s storage may be read while the slice is in
/// use.
pub unsafe fn cpu_values_mut<T: Element>(t: &mut Tensor) -> Option<&mut [T]> {
    if t.kind() != T::KIND || t.device() != tch::Device::Cpu || !t.is_contiguous() {
        return None;
    }
    // SAFETY: a contiguous CPU tensor of numel elements of T; the caller upholds the rest.
    Some(unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut T, t.numel()) })
}
