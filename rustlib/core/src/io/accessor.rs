//! Bounds-checked glTF accessor decoding.
//!
//! The `gltf` crate's own readers trust byte strides and offsets and can
//! panic on hostile files (a stride shorter than the element, a zero count),
//! so Limber decodes accessors itself: every offset, stride and sparse index
//! is checked against the buffer before a byte is read, and every failure is
//! an [`Error::Format`] naming the accessor.

use ::gltf::accessor::{DataType, Dimensions};
use ::gltf::Accessor;

use crate::error::{Error, Result};

/// Number of components of an accessor element.
fn component_count(dims: Dimensions) -> usize {
    match dims {
        Dimensions::Scalar => 1,
        Dimensions::Vec2 => 2,
        Dimensions::Vec3 => 3,
        Dimensions::Vec4 => 4,
        Dimensions::Mat2 => 4,
        Dimensions::Mat3 => 9,
        Dimensions::Mat4 => 16,
    }
}

fn component_size(ty: DataType) -> usize {
    match ty {
        DataType::I8 | DataType::U8 => 1,
        DataType::I16 | DataType::U16 => 2,
        DataType::U32 | DataType::F32 => 4,
    }
}

/// Reads component `k` of type `ty` at `bytes[0..]`, as f64. `normalized`
/// maps integers to [0, 1] or [-1, 1] as glTF 2.0 section 3.11 specifies.
fn decode(bytes: &[u8], ty: DataType, normalized: bool) -> f64 {
    let raw = match ty {
        DataType::I8 => i8::from_le_bytes([bytes[0]]) as f64,
        DataType::U8 => bytes[0] as f64,
        DataType::I16 => i16::from_le_bytes([bytes[0], bytes[1]]) as f64,
        DataType::U16 => u16::from_le_bytes([bytes[0], bytes[1]]) as f64,
        DataType::U32 => u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as f64,
        DataType::F32 => f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as f64,
    };
    if !normalized {
        return raw;
    }
    match ty {
        DataType::I8 => (raw / 127.0).max(-1.0),
        DataType::U8 => raw / 255.0,
        DataType::I16 => (raw / 32767.0).max(-1.0),
        DataType::U16 => raw / 65535.0,
        DataType::U32 | DataType::F32 => raw,
    }
}

/// Returns `buffer[start..start+len]` or a Format error naming `what`.
fn slice<'b>(data: &'b [u8], start: usize, len: usize, what: &str) -> Result<&'b [u8]> {
    start
        .checked_add(len)
        .and_then(|end| data.get(start..end))
        .ok_or_else(|| {
            Error::format(format!(
                "{what} reads bytes {start}..{} but its buffer holds only {} bytes; the file is truncated or corrupt",
                start.saturating_add(len),
                data.len()
            ))
        })
}

/// The bytes of a buffer view, checked against its buffer.
fn view_bytes<'b>(
    view: &::gltf::buffer::View,
    buffers: &'b [Vec<u8>],
    what: &str,
) -> Result<&'b [u8]> {
    let data = buffers.get(view.buffer().index()).ok_or_else(|| {
        Error::format(format!(
            "{what}: buffer {} is missing",
            view.buffer().index()
        ))
    })?;
    slice(
        data,
        view.offset(),
        view.length(),
        &format!("{what} (buffer view {})", view.index()),
    )
}

/// Decodes `count` elements of `ncomp` components each from `bytes` with the
/// given stride into `out[first*ncomp..]`.
#[allow(clippy::too_many_arguments)]
fn decode_strided(
    bytes: &[u8],
    offset: usize,
    stride: usize,
    count: usize,
    ncomp: usize,
    ty: DataType,
    normalized: bool,
    what: &str,
) -> Result<Vec<f64>> {
    let csize = component_size(ty);
    let elem = csize * ncomp;
    if count == 0 {
        return Ok(Vec::new());
    }
    if stride < elem {
        return Err(Error::format(format!(
            "{what}: byte stride {stride} is shorter than one element ({elem} bytes)"
        )));
    }
    let span = stride
        .checked_mul(count - 1)
        .and_then(|s| s.checked_add(elem))
        .ok_or_else(|| Error::format(format!("{what}: element count {count} overflows")))?;
    let region = slice(bytes, offset, span, what)?;
    let mut out = Vec::with_capacity(count * ncomp);
    for i in 0..count {
        let base = i * stride;
        for c in 0..ncomp {
            let at = base + c * csize;
            out.push(decode(&region[at..at + csize], ty, normalized));
        }
    }
    Ok(out)
}

/// Matrices of 1- and 2-byte components carry column padding in glTF; Limber
/// only meets float matrices (inverse bind matrices), so it rejects the rest.
fn check_layout(accessor: &Accessor, what: &str) -> Result<()> {
    let small = component_size(accessor.data_type()) < 4;
    if small
        && matches!(
            accessor.dimensions(),
            Dimensions::Mat2 | Dimensions::Mat3 | Dimensions::Mat4
        )
    {
        return Err(Error::format(format!(
            "{what}: matrices with {:?} components are not supported; store them as floats",
            accessor.data_type()
        )));
    }
    Ok(())
}

/// Decodes an accessor into a flat `Vec<f64>` (`count * components` values),
/// applying sparse substitution and integer normalisation.
///
/// Contract: never reads out of bounds; returns [`Error::Format`] naming
/// `what` for truncated data, bad strides, sparse indices out of range, or
/// non-finite floats.
pub(crate) fn read_f64(
    accessor: &Accessor,
    buffers: &[Vec<u8>],
    what: &str,
) -> Result<(Vec<f64>, usize)> {
    let what = format!("{what} (accessor {})", accessor.index());
    check_layout(accessor, &what)?;
    let ncomp = component_count(accessor.dimensions());
    let ty = accessor.data_type();
    let count = accessor.count();
    let elem = component_size(ty) * ncomp;
    let mut values = match accessor.view() {
        Some(view) => {
            let bytes = view_bytes(&view, buffers, &what)?;
            let stride = view.stride().unwrap_or(elem);
            decode_strided(
                bytes,
                accessor.offset(),
                stride,
                count,
                ncomp,
                ty,
                accessor.normalized(),
                &what,
            )?
        }
        None => {
            let len = count
                .checked_mul(ncomp)
                .filter(|&n| n <= 1 << 28)
                .ok_or_else(|| {
                    Error::format(format!(
                        "{what}: element count {count} is implausibly large"
                    ))
                })?;
            vec![0.0; len]
        }
    };
    if let Some(sparse) = accessor.sparse() {
        let n = sparse.count();
        let indices = sparse.indices();
        let index_ty = match indices.index_type() {
            ::gltf::accessor::sparse::IndexType::U8 => DataType::U8,
            ::gltf::accessor::sparse::IndexType::U16 => DataType::U16,
            ::gltf::accessor::sparse::IndexType::U32 => DataType::U32,
        };
        let ibytes = view_bytes(&indices.view(), buffers, &format!("{what} sparse indices"))?;
        let isize = component_size(index_ty);
        let idx = decode_strided(
            ibytes,
            indices.offset(),
            isize,
            n,
            1,
            index_ty,
            false,
            &what,
        )?;
        let vals = sparse.values();
        let vbytes = view_bytes(&vals.view(), buffers, &format!("{what} sparse values"))?;
        let sv = decode_strided(
            vbytes,
            vals.offset(),
            elem,
            n,
            ncomp,
            ty,
            accessor.normalized(),
            &what,
        )?;
        for (k, &i) in idx.iter().enumerate() {
            let i = i as usize;
            if i >= count {
                return Err(Error::format(format!(
                    "{what}: sparse index {i} is outside the accessor's {count} elements"
                )));
            }
            values[i * ncomp..(i + 1) * ncomp].copy_from_slice(&sv[k * ncomp..(k + 1) * ncomp]);
        }
    }
    if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
        return Err(Error::format(format!(
            "{what} holds a NaN or infinite value at element {}; the file is corrupt",
            bad / ncomp.max(1)
        )));
    }
    Ok((values, ncomp))
}

/// Like [`read_f64`] but as f32, and checks the element has `want` components.
pub(crate) fn read_f32(
    accessor: &Accessor,
    buffers: &[Vec<u8>],
    want: &[usize],
    what: &str,
) -> Result<Vec<f32>> {
    let (values, ncomp) = read_f64(accessor, buffers, what)?;
    if !want.contains(&ncomp) {
        return Err(Error::format(format!(
            "{what} (accessor {}) has {ncomp} components per element; expected {want:?}",
            accessor.index()
        )));
    }
    Ok(values.into_iter().map(|v| v as f32).collect())
}

/// Reads an unsigned-integer accessor (indices, joints) with `want` components.
pub(crate) fn read_u32(
    accessor: &Accessor,
    buffers: &[Vec<u8>],
    want: usize,
    what: &str,
) -> Result<Vec<u32>> {
    if !matches!(
        accessor.data_type(),
        DataType::U8 | DataType::U16 | DataType::U32
    ) || accessor.normalized()
    {
        return Err(Error::format(format!(
            "{what} (accessor {}) must hold unsigned integers, not {:?}",
            accessor.index(),
            accessor.data_type()
        )));
    }
    let (values, ncomp) = read_f64(accessor, buffers, what)?;
    if ncomp != want {
        return Err(Error::format(format!(
            "{what} (accessor {}) has {ncomp} components per element; expected {want}",
            accessor.index()
        )));
    }
    Ok(values.into_iter().map(|v| v as u32).collect())
}
