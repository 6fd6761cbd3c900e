//! Conversions between Python objects and JSON / TOML values, and error mapping.

use pyo3::exceptions::{PyFileNotFoundError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

/// A JSON value as a Python object: objects → dict, arrays → list, null → None.
pub fn json_to_py<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    use serde_json::Value;
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => PyBool::new(py, *b).to_owned().into_any(),
        Value::Number(n) => {
            if let Some(i) = n.as_i64() {
                i.into_pyobject(py)?.into_any()
            } else if let Some(u) = n.as_u64() {
                u.into_pyobject(py)?.into_any()
            } else {
                n.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any()
            }
        }
        Value::String(s) => PyString::new(py, s).into_any(),
        Value::Array(a) => {
            let list = PyList::empty(py);
            for x in a {
                list.append(json_to_py(py, x)?)?;
            }
            list.into_any()
        }
        Value::Object(o) => {
            let dict = PyDict::new(py);
            for (k, x) in o {
                dict.set_item(k, json_to_py(py, x)?)?;
            }
            dict.into_any()
        }
    })
}

/// Any serialisable value as a Python object (through JSON: non-finite numbers become None).
pub fn to_py<'py, T: serde::Serialize>(py: Python<'py>, v: &T) -> PyResult<Bound<'py, PyAny>> {
    let value = serde_json::to_value(v)
        .map_err(|e| PyRuntimeError::new_err(format!("internal: cannot convert a value: {e}")))?;
    json_to_py(py, &value)
}

/// Python's type name of `obj`, for messages.
pub fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// A Python value as JSON (dict, list/tuple, str, int, float, bool, None; numpy scalars
/// through `__float__`/`__index__`). `what` names the value in errors.
pub fn py_to_json(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<serde_json::Value> {
    use serde_json::Value;
    if obj.is_none() {
        return Ok(Value::Null);
    }
    if let Ok(b) = obj.cast::<PyBool>() {
        return Ok(Value::Bool(b.is_true()));
    }
    if obj.is_instance_of::<PyInt>() {
        if let Ok(i) = obj.extract::<i64>() {
            return Ok(Value::from(i));
        }
        if let Ok(u) = obj.extract::<u64>() {
            return Ok(Value::from(u));
        }
        return Err(PyValueError::new_err(format!(
            "{what}: integer out of range"
        )));
    }
    if let Ok(s) = obj.cast::<PyString>() {
        return Ok(Value::String(s.to_cow()?.into_owned()));
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        let mut map = serde_json::Map::new();
        for (k, v) in d.iter() {
            let key: String = k.extract().map_err(|_| {
                PyTypeError::new_err(format!("{what}: keys must be str, got {}", type_name(&k)))
            })?;
            let value = py_to_json(&v, &format!("{what}.{key}"))?;
            map.insert(key, value);
        }
        return Ok(Value::Object(map));
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() || has_array_interface(obj)
    {
        let mut out = Vec::new();
        for (i, x) in obj.try_iter()?.enumerate() {
            out.push(py_to_json(&x?, &format!("{what}.{i}"))?);
        }
        return Ok(Value::Array(out));
    }
    if obj.is_instance_of::<PyFloat>() || obj.hasattr("__float__")? {
        if obj.hasattr("__index__")?
            && !obj.is_instance_of::<PyFloat>()
            && let Ok(i) = obj.call_method0("__index__")?.extract::<i64>()
        {
            return Ok(Value::from(i));
        }
        let f: f64 = obj
            .extract()
            .or_else(|_| obj.call_method0("__float__")?.extract())?;
        return Ok(serde_json::Number::from_f64(f)
            .map(Value::Number)
            .unwrap_or(Value::Null));
    }
    Err(PyTypeError::new_err(format!(
        "{what}: cannot use a {} here (expected a number, bool, str, list or dict)",
        type_name(obj)
    )))
}

fn has_array_interface(obj: &Bound<'_, PyAny>) -> bool {
    obj.hasattr("__array_interface__").unwrap_or(false) && obj.hasattr("__len__").unwrap_or(false)
}

/// A Python value as TOML (for config overrides). None is not a TOML value: callers handle it.
pub fn py_to_toml(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<toml::Value> {
    use serde_json::Value;
    fn convert(v: Value, what: &str) -> PyResult<toml::Value> {
        Ok(match v {
            Value::Null => {
                return Err(PyValueError::new_err(format!(
                    "{what}: None (or NaN) has no TOML form here"
                )));
            }
            Value::Bool(b) => toml::Value::Boolean(b),
            Value::Number(n) => match n.as_i64() {
                Some(i) => toml::Value::Integer(i),
                None => toml::Value::Float(n.as_f64().unwrap_or(f64::NAN)),
            },
            Value::String(s) => toml::Value::String(s),
            Value::Array(a) => toml::Value::Array(
                a.into_iter()
                    .enumerate()
                    .map(|(i, x)| convert(x, &format!("{what}[{i}]")))
                    .collect::<PyResult<_>>()?,
            ),
            Value::Object(o) => {
                let mut t = toml::Table::new();
                for (k, x) in o {
                    let value = convert(x, &format!("{what}.{k}"))?;
                    t.insert(k, value);
                }
                toml::Value::Table(t)
            }
        })
    }
    // NaN and infinity are valid TOML floats: keep them rather than losing them in JSON.
    if obj.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(obj.extract()?));
    }
    convert(py_to_json(obj, what)?, what)
}

/// An error from the Rust side as a ValueError with its whole chain of context.
pub fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// `anyhow::Error` → ValueError (FileNotFoundError when the root cause is a missing file).
pub fn anyhow_error(e: anyhow::Error) -> PyErr {
    let text = format!("{e:#}").trim_end().to_string();
    let missing = e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::NotFound)
    });
    if missing {
        PyFileNotFoundError::new_err(text)
    } else {
        PyValueError::new_err(text)
    }
}

/// Runs `f`, turning a panic into a RuntimeError instead of letting it cross into Python.
pub fn guard<T>(f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let what = payload
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            Err(PyRuntimeError::new_err(format!(
                "internal error in touchdown (please report it): {what}"
            )))
        }
    }
}
