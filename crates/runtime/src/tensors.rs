//! libtorch tensors over message bytes, both ways, without serialisation:
//!
//! - [`wrap`]: a received tensor as a `tch::Tensor` over the message bytes in place
//!   (`Tensor::from_blob`, no copy), with the strides it was sent with;
//! - [`Outgoing`]: what a stage sends for one frame: libtorch results, tensors passed through
//!   from the input, and tensors the stage fills itself. It gives the [`MessageLayout`] to
//!   loan and then writes each tensor straight into the loaned bytes.
//!
//! Where bytes are copied: a libtorch result is computed into libtorch's own memory and
//! copied once into the loan (`copy_` into a tensor wrapped around the loan), because the
//! model's layers allocate their outputs and expose no `out=` form; a passed-through tensor
//! (`gt`, the image) is copied once per edge, because each edge has its own shared-memory
//! pool and a received sample cannot be re-published on another service.
//!
//! Layout: a result in a layout other than C order (e.g. channels-last) is written in its
//! own memory order with a `<name>.strides` companion, and [`wrap`] rebuilds the same
//! strides, so the consumer's libtorch kernels see exactly what they would see in one process.

use std::marker::PhantomData;
use std::ops::Deref;

use tch::{Device, Kind, Tensor};

use crate::message::{DType, MessageLayout, MessageView, MessageWriter, TensorSpec};
use crate::stage::StageError;

/// The companion tensor holding the strides of `name` (sent with a tensor whose memory order
/// is not C order).
pub fn strides_name(name: &str) -> String {
    format!("{name}.strides")
}

/// The libtorch kind of a message dtype.
pub fn kind_of(dtype: DType) -> Result<Kind, StageError> {
    Ok(match dtype {
        DType::U8 => Kind::Uint8,
        DType::Bool => Kind::Bool,
        DType::I32 => Kind::Int,
        DType::I64 => Kind::Int64,
        DType::F16 => Kind::Half,
        DType::F32 => Kind::Float,
        DType::F64 => Kind::Double,
        DType::U16 => {
            return Err(StageError::Frame(
                "a u16 tensor cannot be wrapped as a libtorch tensor".into(),
            ));
        }
    })
}

/// The message dtype of a libtorch kind.
pub fn dtype_of(kind: Kind) -> Result<DType, StageError> {
    Ok(match kind {
        Kind::Uint8 => DType::U8,
        Kind::Bool => DType::Bool,
        Kind::Int => DType::I32,
        Kind::Int64 => DType::I64,
        Kind::Half => DType::F16,
        Kind::Float => DType::F32,
        Kind::Double => DType::F64,
        k => {
            return Err(StageError::Fatal(format!(
                "libtorch kind {k:?} has no message dtype"
            )));
        }
    })
}

fn torch(e: tch::TchError) -> StageError {
    StageError::Frame(format!("libtorch: {e}"))
}

/// C-order strides of `size`.
pub fn contiguous_strides(size: &[i64]) -> Vec<i64> {
    let mut s = vec![1i64; size.len()];
    for i in (0..size.len().saturating_sub(1)).rev() {
        s[i] = s[i + 1] * size[i + 1].max(1);
    }
    s
}

/// Whether `stride` addresses every element of `size` exactly once over `numel` consecutive
/// elements (C order or any permutation of it). Dimensions of size 1 are ignored.
pub fn is_dense(size: &[i64], stride: &[i64]) -> bool {
    if size.len() != stride.len() {
        return false;
    }
    if size.contains(&0) {
        return true;
    }
    let mut dims: Vec<(i64, i64)> = size
        .iter()
        .zip(stride)
        .filter(|(s, _)| **s != 1)
        .map(|(&a, &b)| (a, b))
        .collect();
    dims.sort_by_key(|&(_, st)| st);
    let mut expected = 1i64;
    for (sz, st) in dims {
        if st != expected {
            return false;
        }
        expected *= sz;
    }
    true
}

/// Dense strides with the same dimension order as `stride` (outermost = largest stride).
fn dense_like(size: &[i64], stride: &[i64]) -> Vec<i64> {
    let mut order: Vec<usize> = (0..size.len()).collect();
    // Innermost first: smallest stride, later dimension first on ties (C order).
    order.sort_by(|&a, &b| stride[a].cmp(&stride[b]).then(b.cmp(&a)));
    let mut out = vec![0i64; size.len()];
    let mut next = 1i64;
    for d in order {
        out[d] = next;
        next *= size[d].max(1);
    }
    out
}

/// A tensor over the bytes of a received message. It borrows the message (`'a`): it cannot
/// outlive the [`MessageView`]'s bytes, which are released with the received message.
/// Tensors *computed* from it are independent of the message unless they are views of it;
/// a stage keeps such results only until it has written its output for that frame.
pub struct InPlace<'a> {
    tensor: Tensor,
    _bytes: PhantomData<&'a [u8]>,
}

impl Deref for InPlace<'_> {
    type Target = Tensor;
    fn deref(&self) -> &Tensor {
        &self.tensor
    }
}

impl InPlace<'_> {
    /// A shallow handle sharing the message bytes (the same lifetime rule applies).
    pub fn handle(&self) -> Tensor {
        self.tensor.shallow_clone()
    }
}

/// Wraps tensor `name` of `view` in place, with its `<name>.strides` if sent (C order
/// otherwise). Errors name the frame and the tensor.
pub fn wrap<'a>(view: &MessageView<'a>, name: &str) -> Result<InPlace<'a>, StageError> {
    let t = view.require(name)?;
    let kind = kind_of(t.dtype())?;
    let size: Vec<i64> = t.shape().iter().map(|&d| d as i64).collect();
    let stride = match view.tensor(&strides_name(name)) {
        Some(s) => s
            .as_slice::<i64>()
            .ok_or_else(|| {
                StageError::Frame(format!(
                    "frame {}: `{}.strides` is not i64",
                    view.frame(),
                    name
                ))
            })?
            .to_vec(),
        None => contiguous_strides(&size),
    };
    if stride.len() != size.len() || stride.iter().any(|&s| s < 0) || !is_dense(&size, &stride) {
        return Err(StageError::Frame(format!(
            "frame {}: tensor `{name}` of shape {size:?} was sent with strides {stride:?}, which do not address its bytes densely",
            view.frame()
        )));
    }
    let bytes = t.bytes();
    // SAFETY: `bytes` holds exactly numel * element-size bytes (validated by MessageView),
    // 64-byte aligned; the strides are dense (checked above), so every address the tensor
    // can form lies inside `bytes`. The tensor does not own the memory (no deleter) and is
    // tied to the message's lifetime by `InPlace<'a>`. Consumers only read it.
    let tensor = unsafe { Tensor::f_from_blob(bytes.as_ptr(), &size, &stride, kind, Device::Cpu) }
        .map_err(torch)?;
    Ok(InPlace {
        tensor,
        _bytes: PhantomData,
    })
}

/// Fills a tensor's slot of the loaned message (every byte), for tensors a stage writes itself.
type Fill<'f> = Box<dyn FnOnce(&mut [u8]) -> Result<(), StageError> + 'f>;

enum Item<'f> {
    Torch {
        spec: TensorSpec,
        tensor: Tensor,
        stride: Vec<i64>,
        with_strides: bool,
    },
    Pass {
        spec: TensorSpec,
    },
    Fill {
        spec: TensorSpec,
        fill: Fill<'f>,
    },
}

impl Item<'_> {
    fn name(&self) -> &str {
        match self {
            Item::Torch { spec, .. } | Item::Pass { spec } | Item::Fill { spec, .. } => &spec.name,
        }
    }
}

/// The tensors a stage sends for one frame (see the module docs). `'f` is the lifetime of
/// what [`Outgoing::fill`] closures borrow.
#[derive(Default)]
pub struct Outgoing<'f> {
    items: Vec<Item<'f>>,
}

impl<'f> Outgoing<'f> {
    /// Nothing yet.
    pub fn new() -> Outgoing<'f> {
        Outgoing { items: Vec::new() }
    }

    /// A libtorch result, sent in its own memory order (copied once into the loan).
    pub fn tensor(mut self, name: &str, tensor: Tensor) -> Result<Outgoing<'f>, StageError> {
        let size = tensor.size();
        let kind = tensor.kind();
        let dtype = dtype_of(kind)?;
        let own = tensor.stride();
        let stride = if is_dense(&size, &own) {
            own
        } else {
            dense_like(&size, &own)
        };
        let with_strides = stride != contiguous_strides(&size);
        let shape: Vec<u64> = size.iter().map(|&d| d.max(0) as u64).collect();
        self.items.push(Item::Torch {
            spec: TensorSpec::new(name, dtype, &shape),
            tensor,
            stride,
            with_strides,
        });
        Ok(self)
    }

    /// Passes tensor `name` (and its strides companion) of the input through unchanged, if
    /// the input has it and this message does not hold it already.
    pub fn pass(mut self, input: &MessageView<'_>, name: &str) -> Outgoing<'f> {
        for n in [name.to_owned(), strides_name(name)] {
            if self.has(&n) {
                continue;
            }
            if let Some(t) = input.tensor(&n) {
                self.items.push(Item::Pass {
                    spec: TensorSpec::new(&n, t.dtype(), t.shape()),
                });
            }
        }
        self
    }

    /// A tensor of `dtype` and `shape` that `fill` writes straight into the loaned message
    /// (every byte of the slot it is given), when the message is written.
    pub fn fill(
        mut self,
        name: &str,
        dtype: DType,
        shape: &[u64],
        fill: impl FnOnce(&mut [u8]) -> Result<(), StageError> + 'f,
    ) -> Outgoing<'f> {
        self.items.push(Item::Fill {
            spec: TensorSpec::new(name, dtype, shape),
            fill: Box::new(fill),
        });
        self
    }

    /// A tensor of `dtype` copied from `values` (host memory) into the loan.
    pub fn values<T: crate::message::Element>(
        self,
        name: &str,
        dtype: DType,
        shape: &[u64],
        values: Vec<T>,
    ) -> Outgoing<'f> {
        let name_owned = name.to_owned();
        self.fill(name, dtype, shape, move |dst| {
            if !T::matches(dtype) {
                return Err(StageError::Fatal(format!(
                    "internal: `{name_owned}` is {dtype}, its values are {}",
                    T::NAME
                )));
            }
            let dst = crate::message::cast_mut::<T>(dst).ok_or_else(|| {
                StageError::Fatal(format!(
                    "internal: the slot of `{name_owned}` is not {}-aligned",
                    T::NAME
                ))
            })?;
            if dst.len() != values.len() {
                return Err(StageError::Fatal(format!(
                    "internal: `{name_owned}` has {} values, its slot {}",
                    values.len(),
                    dst.len()
                )));
            }
            dst.copy_from_slice(&values);
            Ok(())
        })
    }

    /// Whether the message holds a tensor of this name.
    pub fn has(&self, name: &str) -> bool {
        self.items.iter().any(|i| i.name() == name)
    }

    /// The names of the tensors the stage itself made (not passed through), in order.
    pub fn made(&self) -> Vec<&str> {
        self.items
            .iter()
            .filter(|i| !matches!(i, Item::Pass { .. }))
            .map(Item::name)
            .collect()
    }

    /// The message layout to loan.
    pub fn layout(&self) -> Result<MessageLayout, StageError> {
        let mut specs = Vec::new();
        for item in &self.items {
            match item {
                Item::Torch {
                    spec, with_strides, ..
                } => {
                    specs.push(spec.clone());
                    if *with_strides {
                        specs.push(TensorSpec::new(
                            &strides_name(&spec.name),
                            DType::I64,
                            &[spec.shape.len() as u64],
                        ));
                    }
                }
                Item::Pass { spec } | Item::Fill { spec, .. } => specs.push(spec.clone()),
            }
        }
        Ok(MessageLayout::new(&specs)?)
    }

    /// Writes every tensor into the loaned message. Consumes `self`, so no result (which may
    /// view the input message) is kept past the frame.
    pub fn write(
        self,
        input: Option<&MessageView<'_>>,
        out: &mut MessageWriter<'_>,
    ) -> Result<(), StageError> {
        for item in self.items {
            match item {
                Item::Torch {
                    spec,
                    tensor,
                    stride,
                    with_strides,
                } => {
                    let kind = tensor.kind();
                    let size = tensor.size();
                    let dst = out.tensor_by_name_mut(&spec.name)?;
                    // SAFETY: `dst` is this tensor's slot in the loan: numel * element-size
                    // bytes, 64-byte aligned, exclusively borrowed for this block; `stride` is
                    // dense, so every address lies inside it. The wrapper is dropped before
                    // the borrow ends.
                    let mut target = unsafe {
                        Tensor::f_from_blob(dst.as_mut_ptr(), &size, &stride, kind, Device::Cpu)
                    }
                    .map_err(torch)?;
                    target.f_copy_(&tensor).map_err(torch)?;
                    drop(target);
                    if with_strides {
                        let i = out
                            .layout()
                            .index_of(&strides_name(&spec.name))
                            .ok_or_else(|| {
                                StageError::Fatal(format!(
                                    "internal: no slot for `{}.strides`",
                                    spec.name
                                ))
                            })?;
                        out.tensor_as_mut::<i64>(i)?.copy_from_slice(&stride);
                    }
                }
                Item::Pass { spec } => {
                    let input = input.ok_or_else(|| {
                        StageError::Fatal(format!(
                            "internal: `{}` passed through without an input",
                            spec.name
                        ))
                    })?;
                    let src = input.require(&spec.name)?.bytes();
                    out.tensor_by_name_mut(&spec.name)?.copy_from_slice(src);
                }
                Item::Fill { spec, fill } => fill(out.tensor_by_name_mut(&spec.name)?)?,
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::AlignedBuf;
    use crate::message::FrameMeta;

    #[test]
    fn density_and_orders() {
        assert!(is_dense(&[2, 3, 4], &[12, 4, 1]));
        // channels-last [C, X, Y, Z] = [2, 3, 4, 5]: C fastest.
        assert!(is_dense(&[2, 3, 4, 5], &[1, 40, 10, 2]));
        assert!(!is_dense(&[2, 3], &[6, 1]), "a slice of a wider tensor");
        assert!(is_dense(&[1, 3], &[999, 1]), "size-1 dims are ignored");
        assert_eq!(contiguous_strides(&[2, 3, 4]), vec![12, 4, 1]);
        assert_eq!(dense_like(&[2, 3], &[1, 4]), vec![1, 2]);
    }

    #[test]
    fn a_channels_last_tensor_round_trips_with_its_strides_and_values() {
        let base = Tensor::arange(2 * 3 * 4, (Kind::Float, Device::Cpu)).view([1, 2, 3, 4]);
        // channels-last storage, as the backbone produces it.
        let cl = base
            .permute([0, 2, 3, 1])
            .contiguous()
            .permute([0, 3, 1, 2])
            .squeeze_dim(0);
        assert!(!cl.is_contiguous());
        let gt = Tensor::from_slice(&[7u8, 8, 9]);
        let out = Outgoing::new()
            .tensor("f", cl.shallow_clone())
            .unwrap()
            .tensor("g", gt)
            .unwrap()
            .values::<u8>("x", DType::U8, &[2], vec![1, 2]);
        let layout = out.layout().unwrap();
        assert_eq!(layout.len(), 4, "f, f.strides, g, x");
        let mut buf = AlignedBuf::zeroed(layout.total_len()).unwrap();
        let mut w = layout.write(&FrameMeta::frame(0, 5), &mut buf[..]).unwrap();
        out.write(None, &mut w).unwrap();
        let view = MessageView::parse(&buf).unwrap();
        let f = wrap(&view, "f").unwrap();
        assert_eq!(f.stride(), cl.stride());
        assert_eq!(f.size(), vec![2, 3, 4]);
        assert!(f.equal(&cl));
        assert_eq!(
            Vec::<u8>::try_from(&*wrap(&view, "g").unwrap()).unwrap(),
            vec![7, 8, 9]
        );
        // A passed-through tensor keeps its strides companion.
        let next = Outgoing::new().pass(&view, "f").pass(&view, "absent");
        let l2 = next.layout().unwrap();
        let mut b2 = AlignedBuf::zeroed(l2.total_len()).unwrap();
        let mut w2 = l2.write(&FrameMeta::frame(0, 5), &mut b2[..]).unwrap();
        next.write(Some(&view), &mut w2).unwrap();
        let v2 = MessageView::parse(&b2).unwrap();
        assert!(wrap(&v2, "f").unwrap().equal(&cl));
        assert!(wrap(&v2, "absent").is_err());
    }
}
