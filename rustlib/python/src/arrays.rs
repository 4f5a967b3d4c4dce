//! Validation and reading of numpy arguments: dtype (never silently cast),
//! shape, C-contiguity (refused, not copied: pass
//! `numpy.ascontiguousarray`), finiteness and index ranges. Every message
//! names the argument.
//!
//! Bulk inputs are read through the array's read-only view
//! (`readonly().as_slice()`): the checks run on numpy's own buffer, and the
//! values are copied exactly once, straight into the type the core keeps
//! (`Vec<Vec3>`, `Vec<[u32; 3]>`, `Vec<Mat4>`, one `Vec` per frame) by the
//! `read_*` functions' callbacks. That one copy is deliberate: the core
//! runs with the GIL released, when another Python thread may write to the
//! caller's arrays, so the core owns what it reads.

use glam::{Mat4, Vec3};
use numpy::{
    dtype, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::input;

/// Expected size of one axis.
#[derive(Clone, Copy)]
pub enum Dim {
    /// Any size (including 0 where the caller allows it).
    Any,
    Is(usize),
}

fn shape_text(dims: &[Dim]) -> String {
    let parts: Vec<String> = dims
        .iter()
        .map(|d| match d {
            Dim::Any => "N".to_string(),
            Dim::Is(n) => n.to_string(),
        })
        .collect();
    format!("[{}]", parts.join(", "))
}

/// Checks that `obj` is a C-contiguous numpy array of `dims`, and returns
/// it untyped together with its shape.
fn checked<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    dims: &[Dim],
    dtype_text: &str,
) -> PyResult<(Bound<'py, PyUntypedArray>, Vec<usize>)> {
    let py = obj.py();
    let arr = obj.cast::<PyUntypedArray>().map_err(|_| {
        let ty = obj
            .get_type()
            .name()
            .map(|n| n.to_string())
            .unwrap_or_default();
        input(
            py,
            format!(
                "{name} must be a numpy array of {dtype_text} with shape {}, got a {ty}",
                shape_text(dims)
            ),
        )
    })?;
    let shape = arr.shape().to_vec();
    let ok = shape.len() == dims.len()
        && shape.iter().zip(dims).all(|(s, d)| match d {
            Dim::Any => true,
            Dim::Is(n) => s == n,
        });
    if !ok {
        return Err(input(
            py,
            format!("{name} has shape {shape:?}, expected {}", shape_text(dims)),
        ));
    }
    if !arr.is_c_contiguous() {
        return Err(input(
            py,
            format!(
                "{name} is not C-contiguous (a strided view or a transpose); pass \
                 numpy.ascontiguousarray({name}) so no hidden copy is made"
            ),
        ));
    }
    Ok((arr.clone(), shape))
}

fn dtype_name(arr: &Bound<'_, PyUntypedArray>) -> String {
    arr.dtype()
        .str()
        .map(|s| s.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// Flat index of the first NaN or infinite value. Blocks are tested with a
/// branch-free fold that vectorises (the all-finite case is the common
/// one); only a failing block is searched element by element.
fn first_non_finite(data: &[f32]) -> Option<usize> {
    const BLOCK: usize = 4096;
    data.chunks(BLOCK).enumerate().find_map(|(b, chunk)| {
        if chunk.iter().fold(true, |ok, x| ok & x.is_finite()) {
            None
        } else {
            chunk
                .iter()
                .position(|x| !x.is_finite())
                .map(|i| b * BLOCK + i)
        }
    })
}

/// Reads a float32 array through its read-only numpy view: checks dtype,
/// shape, C-contiguity and that every value is finite on numpy's own
/// buffer, then hands `read` the flat values (C order) and the shape, so
/// the caller builds the value it keeps (a `Vec<Vec3>`, rows, matrices) in
/// one pass with no intermediate copy.
pub fn read_f32s<R>(
    obj: &Bound<'_, PyAny>,
    name: &str,
    dims: &[Dim],
    read: impl FnOnce(&[f32], &[usize]) -> R,
) -> PyResult<R> {
    let py = obj.py();
    let (arr, shape) = checked(obj, name, dims, "float32")?;
    if !arr.dtype().is_equiv_to(&dtype::<f32>(py)) {
        return Err(input(
            py,
            format!(
                "{name} has dtype {}, expected float32; convert with {name}.astype(numpy.float32)",
                dtype_name(&arr)
            ),
        ));
    }
    let typed = arr.cast::<PyArrayDyn<f32>>()?;
    let ro = typed.readonly();
    let data = ro
        .as_slice()
        .map_err(|e| input(py, format!("{name}: {e}")))?;
    if let Some(i) = first_non_finite(data) {
        let row: usize = shape.iter().skip(1).product::<usize>().max(1);
        return Err(input(
            py,
            format!(
                "{name} holds a non-finite value ({}) at row {} (flat index {i}); NaN and \
                 infinite values are not allowed",
                data[i],
                i / row
            ),
        ));
    }
    Ok(read(data, &shape))
}

/// A float32 array's values (one copy, for a core field that is a flat
/// `Vec<f32>`) and its shape; see [`read_f32s`].
pub fn f32s(obj: &Bound<'_, PyAny>, name: &str, dims: &[Dim]) -> PyResult<(Vec<f32>, Vec<usize>)> {
    read_f32s(obj, name, dims, |data, shape| {
        (data.to_vec(), shape.to_vec())
    })
}

/// Points: a float32 array whose last axis is 3, read straight into
/// `Vec3`s (one copy); `dims` must end in `Dim::Is(3)`.
pub fn points(obj: &Bound<'_, PyAny>, name: &str, dims: &[Dim]) -> PyResult<Vec<Vec3>> {
    read_f32s(obj, name, dims, |data, _| vec3s(data))
}

/// Rows of `N` floats: a float32 array whose last axis is `N`, read
/// straight into `[f32; N]`s (one copy); `dims` must end in `Dim::Is(N)`.
pub fn f32_rows<const N: usize>(
    obj: &Bound<'_, PyAny>,
    name: &str,
    dims: &[Dim],
) -> PyResult<(Vec<[f32; N]>, Vec<usize>)> {
    read_f32s(obj, name, dims, |data, shape| (rows(data), shape.to_vec()))
}

/// 4x4 matrices stored rows first: a float32 array ending in `[4, 4]`,
/// read straight into glam's `Mat4`s (one copy); see [`mat4s`].
pub fn matrices(obj: &Bound<'_, PyAny>, name: &str, dims: &[Dim]) -> PyResult<Vec<Mat4>> {
    read_f32s(obj, name, dims, |data, _| mat4s(data))
}

/// One 4x4 matrix, rows first, as a float32[4, 4] array.
pub fn matrix(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Mat4> {
    read_f32s(obj, name, &[Dim::Is(4), Dim::Is(4)], |data, _| {
        mat4_rows_first(data)
    })
}

/// The values of a validated index array, borrowed from numpy.
#[derive(Clone, Copy)]
pub enum IndexSlice<'a> {
    U32(&'a [u32]),
    /// Every value checked to be `>= 0`.
    I32(&'a [i32]),
}

impl IndexSlice<'_> {
    /// The value at flat index `i`.
    pub fn get(self, i: usize) -> u32 {
        match self {
            IndexSlice::U32(s) => s[i],
            // Non-negative (checked when the slice was made).
            IndexSlice::I32(s) => s[i] as u32,
        }
    }

    fn position(self, pred: impl Fn(u32) -> bool) -> Option<usize> {
        match self {
            IndexSlice::U32(s) => s.iter().position(|&x| pred(x)),
            IndexSlice::I32(s) => s.iter().position(|&x| pred(x as u32)),
        }
    }

    /// The values as `u32`s (one copy).
    pub fn to_vec(self) -> Vec<u32> {
        match self {
            IndexSlice::U32(s) => s.to_vec(),
            IndexSlice::I32(s) => s.iter().map(|&x| x as u32).collect(),
        }
    }

    /// Rows of `N` indices (one copy).
    pub fn rows<const N: usize>(self) -> Vec<[u32; N]> {
        match self {
            IndexSlice::U32(s) => s
                .chunks_exact(N)
                .map(|c| std::array::from_fn(|k| c[k]))
                .collect(),
            IndexSlice::I32(s) => s
                .chunks_exact(N)
                .map(|c| std::array::from_fn(|k| c[k] as u32))
                .collect(),
        }
    }
}

/// Reads an index array of dtype uint32 or int32 through its read-only
/// view: negative values are refused, and with `bound`, values `>= bound`
/// too (`what` names what they index); `read` gets the values and shape.
pub fn read_indices<R>(
    obj: &Bound<'_, PyAny>,
    name: &str,
    dims: &[Dim],
    bound: Option<(usize, &str)>,
    read: impl FnOnce(IndexSlice<'_>, &[usize]) -> R,
) -> PyResult<R> {
    let py = obj.py();
    let (arr, shape) = checked(obj, name, dims, "uint32 or int32")?;
    let descr = arr.dtype();
    let check_bound = |values: IndexSlice<'_>| -> PyResult<()> {
        if let Some((n, what)) = bound {
            if let Some(i) = values.position(|x| x as usize >= n) {
                return Err(input(
                    py,
                    format!(
                        "{name} holds index {} at flat index {i}, but there are only {n} {what}",
                        values.get(i)
                    ),
                ));
            }
        }
        Ok(())
    };
    if descr.is_equiv_to(&dtype::<u32>(py)) {
        let t = arr.cast::<PyArrayDyn<u32>>()?.readonly();
        let s = t
            .as_slice()
            .map_err(|e| input(py, format!("{name}: {e}")))?;
        let values = IndexSlice::U32(s);
        check_bound(values)?;
        Ok(read(values, &shape))
    } else if descr.is_equiv_to(&dtype::<i32>(py)) {
        let t = arr.cast::<PyArrayDyn<i32>>()?.readonly();
        let s = t
            .as_slice()
            .map_err(|e| input(py, format!("{name}: {e}")))?;
        if let Some(i) = s.iter().position(|&x| x < 0) {
            return Err(input(
                py,
                format!("{name} holds a negative index ({}) at flat index {i}", s[i]),
            ));
        }
        let values = IndexSlice::I32(s);
        check_bound(values)?;
        Ok(read(values, &shape))
    } else {
        Err(input(
            py,
            format!(
                "{name} has dtype {}, expected uint32 or int32; convert with \
                 {name}.astype(numpy.uint32)",
                dtype_name(&arr)
            ),
        ))
    }
}

/// An index array's values as `u32`s (one copy) and its shape; see
/// [`read_indices`].
pub fn indices(
    obj: &Bound<'_, PyAny>,
    name: &str,
    dims: &[Dim],
    bound: Option<(usize, &str)>,
) -> PyResult<(Vec<u32>, Vec<usize>)> {
    read_indices(obj, name, dims, bound, |values, shape| {
        (values.to_vec(), shape.to_vec())
    })
}

/// Rows of `N` indices, read straight into `[u32; N]`s (one copy); `dims`
/// must end in `Dim::Is(N)`. See [`read_indices`].
pub fn index_rows<const N: usize>(
    obj: &Bound<'_, PyAny>,
    name: &str,
    dims: &[Dim],
    bound: Option<(usize, &str)>,
) -> PyResult<Vec<[u32; N]>> {
    read_indices(obj, name, dims, bound, |values, _| values.rows::<N>())
}

/// Parent indices: int32, -1 for roots, otherwise in `[0, count)`.
pub fn parents(obj: &Bound<'_, PyAny>, name: &str, count: usize) -> PyResult<Vec<Option<usize>>> {
    let py = obj.py();
    let (arr, _) = checked(obj, name, &[Dim::Is(count)], "int32")?;
    if !arr.dtype().is_equiv_to(&dtype::<i32>(py)) {
        return Err(input(
            py,
            format!(
                "{name} has dtype {}, expected int32 (-1 for a root)",
                dtype_name(&arr)
            ),
        ));
    }
    let t = arr.cast::<PyArrayDyn<i32>>()?.readonly();
    let s = t
        .as_slice()
        .map_err(|e| input(py, format!("{name}: {e}")))?;
    s.iter()
        .enumerate()
        .map(|(i, &p)| match p {
            -1 => Ok(None),
            p if p >= 0 && (p as usize) < count => Ok(Some(p as usize)),
            p => Err(input(
                py,
                format!("{name}[{i}] is {p}; use -1 for a root or a bone index below {count}"),
            )),
        })
        .collect()
}

/// A bool array.
pub fn bools(obj: &Bound<'_, PyAny>, name: &str, count: usize) -> PyResult<Vec<bool>> {
    let py = obj.py();
    let (arr, _) = checked(obj, name, &[Dim::Is(count)], "bool")?;
    if !arr.dtype().is_equiv_to(&dtype::<bool>(py)) {
        return Err(input(
            py,
            format!("{name} has dtype {}, expected bool", dtype_name(&arr)),
        ));
    }
    let t = arr.cast::<PyArrayDyn<bool>>()?.readonly();
    Ok(t.as_slice()
        .map_err(|e| input(py, format!("{name}: {e}")))?
        .to_vec())
}

/// A mask array: uint8 (values 0 or 1) or bool, C-contiguous, any shape
/// matching `dims`. Returns the values as 0/1 bytes and the shape.
pub fn mask_u8s(
    obj: &Bound<'_, PyAny>,
    name: &str,
    dims: &[Dim],
) -> PyResult<(Vec<u8>, Vec<usize>)> {
    let py = obj.py();
    let (arr, shape) = checked(obj, name, dims, "uint8 or bool")?;
    let data: Vec<u8> = if arr.dtype().is_equiv_to(&dtype::<u8>(py)) {
        let t = arr.cast::<PyArrayDyn<u8>>()?.readonly();
        t.as_slice()
            .map_err(|e| input(py, format!("{name}: {e}")))?
            .to_vec()
    } else if arr.dtype().is_equiv_to(&dtype::<bool>(py)) {
        let t = arr.cast::<PyArrayDyn<bool>>()?.readonly();
        t.as_slice()
            .map_err(|e| input(py, format!("{name}: {e}")))?
            .iter()
            .map(|&b| b as u8)
            .collect()
    } else {
        return Err(input(
            py,
            format!(
                "{name} has dtype {}, expected uint8 (0 or 1) or bool",
                dtype_name(&arr)
            ),
        ));
    };
    if let Some(i) = data.iter().position(|&v| v > 1) {
        return Err(input(
            py,
            format!(
                "{name} holds {} at flat index {i}; a mask holds 0 or 1 (use mask > 0)",
                data[i]
            ),
        ));
    }
    Ok((data, shape))
}

/// Rows of three floats as points.
pub fn vec3s(flat: &[f32]) -> Vec<Vec3> {
    flat.chunks_exact(3).map(Vec3::from_slice).collect()
}

/// Rows of `N` floats.
pub fn rows<const N: usize>(flat: &[f32]) -> Vec<[f32; N]> {
    flat.chunks_exact(N)
        .map(|c| std::array::from_fn(|k| c[k]))
        .collect()
}

/// One 4x4 matrix stored rows first (`m[row, col]`, numpy's and
/// `numpy.array(blender_matrix)`'s order) as glam's column-major `Mat4`.
fn mat4_rows_first(c: &[f32]) -> Mat4 {
    let mut a = [0f32; 16];
    a.copy_from_slice(&c[..16]);
    Mat4::from_cols_array(&a).transpose()
}

/// 4x4 matrices stored rows first (`m[row, col]`, numpy's and
/// `numpy.array(blender_matrix)`'s order) into glam's column-major `Mat4`.
pub fn mat4s(flat: &[f32]) -> Vec<Mat4> {
    flat.chunks_exact(16).map(mat4_rows_first).collect()
}

/// A required item of a dict argument.
pub fn item<'py>(
    d: &Bound<'py, PyDict>,
    dict_name: &str,
    key: &str,
) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)?
        .filter(|v| !v.is_none())
        .ok_or_else(|| input(d.py(), format!("{dict_name}[{key:?}] is missing")))
}

/// An optional item of a dict argument (`None` counts as absent).
pub fn opt_item<'py>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<Option<Bound<'py, PyAny>>> {
    Ok(d.get_item(key)?.filter(|v| !v.is_none()))
}

/// A dict argument.
pub fn dict<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Bound<'py, PyDict>> {
    obj.cast::<PyDict>()
        .cloned()
        .map_err(|_| input(obj.py(), format!("{name} must be a dict")))
}

/// A list of strings of a given length.
pub fn strings(obj: &Bound<'_, PyAny>, name: &str, count: Option<usize>) -> PyResult<Vec<String>> {
    let v: Vec<String> = obj
        .extract()
        .map_err(|_| input(obj.py(), format!("{name} must be a list of str")))?;
    if let Some(n) = count {
        if v.len() != n {
            return Err(input(
                obj.py(),
                format!("{name} has {} names, expected {n}", v.len()),
            ));
        }
    }
    Ok(v)
}

/// Extracts a scalar with a named error.
pub fn scalar<'py, T: pyo3::conversion::FromPyObjectOwned<'py>>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    what: &str,
) -> PyResult<T> {
    obj.extract::<T>()
        .map_err(|_| input(obj.py(), format!("{name} must be {what}")))
}

/// A mesh's bulk arrays, validated and read straight into the core's
/// types: `positions` f32[V, 3] with V >= 1 and `triangles` [T, 3] (uint32
/// or int32) with T >= 1, every index < V.
pub fn mesh(
    py: Python<'_>,
    positions: &Bound<'_, PyAny>,
    triangles: &Bound<'_, PyAny>,
) -> PyResult<(Vec<Vec3>, Vec<[u32; 3]>)> {
    let p = points(positions, "positions", &[Dim::Any, Dim::Is(3)])?;
    if p.is_empty() {
        return Err(input(py, "positions is empty: the mesh has no vertices"));
    }
    let t = index_rows::<3>(
        triangles,
        "triangles",
        &[Dim::Any, Dim::Is(3)],
        Some((p.len(), "vertices")),
    )?;
    if t.is_empty() {
        return Err(input(py, "triangles is empty: the mesh has no faces"));
    }
    Ok((p, t))
}
