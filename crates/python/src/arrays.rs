//! NumPy arrays in and out: every input is checked for its type, dtype,
//! shape and finiteness, and the error names the argument.

use crate::error::{Error, Result};
use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{
    Element, IntoPyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyFloat, PyList, PyTuple};

/// Side of the camera image, pixels.
pub const SIDE: usize = 32;
/// Values per image (`3 x 32 x 32`).
pub const IMAGE_LEN: usize = 3 * SIDE * SIDE;

/// The shape as Python prints it, `(n, 3, 32, 32)`.
fn shape_text(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The type name of a Python object, for messages.
fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map_or_else(|_| "?".to_string(), |n| n.to_string())
}

/// Reads `obj`, which must be a NumPy array of element type `T` and shape
/// `shape`, into a C-order vector; `dtype` names `T` in messages.
fn read_array<T: Element + Copy>(
    obj: &Bound<'_, PyAny>,
    name: &str,
    dtype: &str,
    shape: &[usize],
) -> Result<Vec<T>> {
    let untyped = obj.cast::<PyUntypedArray>().map_err(|_| {
        Error::Type(format!(
            "{name} must be a numpy.ndarray of {dtype} with shape {}, got {}",
            shape_text(shape),
            type_name(obj)
        ))
    })?;
    let py = obj.py();
    if !untyped.dtype().is_equiv_to(&numpy::dtype::<T>(py)) {
        let found = untyped
            .dtype()
            .str()
            .map_or_else(|_| "?".to_string(), |s| s.to_string());
        return Err(Error::Type(format!(
            "{name} must have dtype {dtype}, got {found} (convert with .astype(numpy.{dtype}))"
        )));
    }
    if untyped.shape() != shape {
        return Err(Error::Value(format!(
            "{name} must have shape {}, got {}",
            shape_text(shape),
            shape_text(untyped.shape())
        )));
    }
    let typed = obj
        .cast::<PyArrayDyn<T>>()
        .map_err(|e| Error::Type(format!("{name}: {e}")))?;
    let readonly = typed
        .try_readonly()
        .map_err(|e| Error::Value(format!("{name} cannot be read: {e}")))?;
    Ok(match readonly.as_slice() {
        Ok(slice) => slice.to_vec(),
        // not contiguous: copy in logical (C) order
        Err(_) => readonly.as_array().iter().copied().collect(),
    })
}

/// A float as Python prints it (`nan`, `inf`, `-inf`, `0.5`).
pub fn py_float(v: f64) -> String {
    if v.is_nan() {
        "nan".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{v:?}")
    }
}

/// The first non-finite entry of `values`, as a multi-index into `shape`.
fn first_non_finite(values: &[f64], shape: &[usize]) -> Option<String> {
    let flat = values.iter().position(|v| !v.is_finite())?;
    let mut index = vec![0; shape.len()];
    let mut rest = flat;
    for (i, &n) in shape.iter().enumerate().rev() {
        index[i] = rest % n.max(1);
        rest /= n.max(1);
    }
    Some(format!(
        "[{}] = {}",
        index
            .iter()
            .map(usize::to_string)
            .collect::<Vec<_>>()
            .join(", "),
        py_float(values[flat])
    ))
}

/// `batch` images, a float32 array of shape `(batch, 3, 32, 32)` with
/// finite values, as one buffer.
pub fn images(obj: &Bound<'_, PyAny>, name: &str, batch: usize) -> Result<Vec<f32>> {
    let shape = [batch, 3, SIDE, SIDE];
    let values: Vec<f32> = read_array(obj, name, "float32", &shape)?;
    if let Some(k) = values.iter().position(|v| !v.is_finite()) {
        let (b, rest) = (k / IMAGE_LEN, k % IMAGE_LEN);
        let (c, pixel) = (rest / (SIDE * SIDE), rest % (SIDE * SIDE));
        return Err(Error::Value(format!(
            "{name} must be finite: {name}[{b}, {c}, {}, {}] = {}",
            pixel / SIDE,
            pixel % SIDE,
            py_float(f64::from(values[k]))
        )));
    }
    Ok(values)
}

/// `batch` rows of `cols` finite float64 values, an array of shape
/// `(batch, cols)`.
pub fn rows(obj: &Bound<'_, PyAny>, name: &str, batch: usize, cols: usize) -> Result<Vec<f64>> {
    let shape = [batch, cols];
    let values: Vec<f64> = read_array(obj, name, "float64", &shape)?;
    if let Some(at) = first_non_finite(&values, &shape) {
        return Err(Error::Value(format!("{name} must be finite: {name}{at}")));
    }
    Ok(values)
}

/// The items of a list or tuple `obj`; `None` when it is neither. A
/// failure while iterating is a `TypeError` naming `name`.
pub fn sequence_items<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> Result<Option<Vec<Bound<'py, PyAny>>>> {
    if !(obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>()) {
        return Ok(None);
    }
    let items = obj
        .try_iter()
        .map_err(|e| Error::Type(format!("{name}: {e}")))?
        .collect::<PyResult<_>>()
        .map_err(|e| Error::Type(format!("{name}: {e}")))?;
    Ok(Some(items))
}

/// A short vector of `N` finite numbers: a float64 array of shape `(N,)`
/// (or `(1, N)`, one agent's row of a batch), or a list or tuple of
/// numbers.
pub fn vector<const N: usize>(obj: &Bound<'_, PyAny>, name: &str) -> Result<[f64; N]> {
    let values: Vec<f64> = if let Ok(untyped) = obj.cast::<PyUntypedArray>() {
        let shape = if untyped.ndim() == 2 {
            vec![1, N]
        } else {
            vec![N]
        };
        read_array(obj, name, "float64", &shape)?
    } else if let Some(items) = sequence_items(obj, name)? {
        if items.len() != N {
            return Err(Error::Value(format!(
                "{name} must have {N} values, got {}",
                items.len()
            )));
        }
        items
            .iter()
            .enumerate()
            .map(|(i, v)| number(v, &format!("{name}[{i}]")))
            .collect::<Result<_>>()?
    } else {
        return Err(Error::Type(format!(
            "{name} must be a numpy.ndarray of float64 with shape ({N},) or a list of {N} numbers, got {}",
            type_name(obj)
        )));
    };
    if let Some(at) = first_non_finite(&values, &[values.len()]) {
        return Err(Error::Value(format!("{name} must be finite: {name}{at}")));
    }
    let mut out = [0.0; N];
    out.copy_from_slice(&values);
    Ok(out)
}

/// A real number (an int or a float, not a bool).
pub fn number(obj: &Bound<'_, PyAny>, name: &str) -> Result<f64> {
    if obj.is_instance_of::<pyo3::types::PyBool>() {
        return Err(Error::Type(format!("{name} must be a number, got bool")));
    }
    if obj.is_instance_of::<PyFloat>() || obj.is_instance_of::<pyo3::types::PyInt>() {
        return obj
            .extract::<f64>()
            .map_err(|e| Error::Type(format!("{name}: {e}")));
    }
    // NumPy scalars and other numbers with __float__
    if obj.hasattr("__float__").unwrap_or(false) && !obj.is_instance_of::<pyo3::types::PyString>() {
        return obj
            .extract::<f64>()
            .map_err(|e| Error::Type(format!("{name}: {e}")));
    }
    Err(Error::Type(format!(
        "{name} must be a number, got {}",
        type_name(obj)
    )))
}

/// A non-negative integer that fits `usize` (an int, or a NumPy integer;
/// not a bool or a float).
pub fn count(obj: &Bound<'_, PyAny>, name: &str) -> Result<usize> {
    let i = integer(obj, name)?;
    usize::try_from(i).map_err(|_| Error::Value(format!("{name} must be >= 0, got {i}")))
}

/// An integer that fits `i64` (an int, or a NumPy integer; not a bool or
/// a float).
pub fn integer(obj: &Bound<'_, PyAny>, name: &str) -> Result<i64> {
    let i = integer_wide(obj, name)?;
    i64::try_from(i).map_err(|_| Error::Value(format!("{name} is too large: {i}")))
}

/// An integer (an int, or a NumPy integer; not a bool or a float), as
/// `i128` so that every `u64` fits.
pub fn integer_wide(obj: &Bound<'_, PyAny>, name: &str) -> Result<i128> {
    if obj.is_instance_of::<pyo3::types::PyBool>() || obj.is_instance_of::<PyFloat>() {
        return Err(Error::Type(format!(
            "{name} must be an integer, got {}",
            type_name(obj)
        )));
    }
    if obj.is_instance_of::<pyo3::types::PyInt>() || obj.hasattr("__index__").unwrap_or(false) {
        // an int beyond i128 is out of every range asked for
        return obj
            .extract::<i128>()
            .map_err(|_| Error::Value(format!("{name} is too large")));
    }
    Err(Error::Type(format!(
        "{name} must be an integer, got {}",
        type_name(obj)
    )))
}

/// A new NumPy array of `shape` holding `values` (C order).
pub fn new_array<'py, T: Element>(
    py: Python<'py>,
    values: Vec<T>,
    shape: &[usize],
) -> Result<Bound<'py, PyArrayDyn<T>>> {
    let array = ArrayD::from_shape_vec(IxDyn(shape), values)
        .map_err(|e| Error::Runtime(format!("internal error: output of shape {shape:?}: {e}")))?;
    Ok(array.into_pyarray(py))
}
