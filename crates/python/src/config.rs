//! `Config`: the experiment configuration of `cargo xtask config`, with item
//! access to every key under the same validation as `config --check`.

use crate::arrays;
use crate::error::{Error, Result};
use aif_experiments::experiment::ExperimentConfig;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyList, PyString, PyTuple};
use std::path::PathBuf;

/// The experiment configuration: every duration, trial count, model
/// constant, the convention, the seed and each task's code state; the
/// document `cargo xtask config --print-default` prints.
///
/// Keys are dotted paths into the TOML document (``config["agent.dt"]``,
/// ``config["posner.camera"]``, ``config["ctoas"]``); ``config.keys()``
/// lists every one. Setting a key checks the value's type (``TypeError``)
/// and then the whole configuration as ``cargo xtask config --check``
/// does (``ValueError`` naming the key); a key that does not exist is a
/// ``KeyError``. A refused value leaves the configuration unchanged.
#[pyclass(module = "aif_attention", name = "Config", eq, from_py_object)]
#[derive(Clone, PartialEq)]
pub struct Config {
    pub(crate) inner: ExperimentConfig,
}

/// The configuration as a TOML value tree.
fn tree(config: &ExperimentConfig) -> Result<toml::Value> {
    toml::Value::try_from(config)
        .map_err(|e| Error::Runtime(format!("internal error: the config as TOML: {e}")))
}

/// Parses and validates a TOML document; `origin` names it in messages.
fn parse(text: &str, origin: &str) -> Result<ExperimentConfig> {
    let config = toml::from_str::<ExperimentConfig>(text)
        .map_err(|e| Error::Value(format!("could not parse the config {origin}: {e}")))?;
    config
        .validate()
        .map_err(|e| Error::Value(format!("config {origin}: {e}")))?;
    Ok(config)
}

/// Every leaf key under `prefix` of `value`, in document order.
fn leaf_keys(value: &toml::Value, prefix: &str, out: &mut Vec<String>) {
    match value {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                leaf_keys(v, &key, out);
            }
        }
        _ => out.push(prefix.to_string()),
    }
}

/// The value at dotted `key`, or a `KeyError` naming the keys beside it.
fn lookup<'a>(root: &'a toml::Value, key: &str) -> Result<&'a toml::Value> {
    let mut node = root;
    let mut walked = String::new();
    for part in key.split('.') {
        let next = match node {
            toml::Value::Table(t) => t.get(part),
            _ => None,
        };
        match next {
            Some(v) => node = v,
            None => return Err(unknown_key(node, key, &walked)),
        }
        if !walked.is_empty() {
            walked.push('.');
        }
        walked.push_str(part);
    }
    Ok(node)
}

fn unknown_key(parent: &toml::Value, key: &str, walked: &str) -> Error {
    let siblings = match parent {
        toml::Value::Table(t) => t.keys().cloned().collect::<Vec<_>>().join(", "),
        _ => String::new(),
    };
    let place = if walked.is_empty() {
        "at the top level".to_string()
    } else {
        format!("under '{walked}'")
    };
    Error::Key(format!(
        "unknown config key '{key}' (keys {place}: {siblings}; Config.keys() lists every key)"
    ))
}

/// Replaces the value at dotted `key` (which exists).
fn replace(root: &mut toml::Value, key: &str, value: toml::Value) -> Result<()> {
    let mut node = root;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let toml::Value::Table(t) = node else {
            return Err(Error::Key(format!("unknown config key '{key}'")));
        };
        let Some(slot) = t.get_mut(*part) else {
            return Err(Error::Key(format!("unknown config key '{key}'")));
        };
        if i + 1 == parts.len() {
            *slot = value;
            return Ok(());
        }
        node = slot;
    }
    Err(Error::Key(format!("unknown config key '{key}'")))
}

/// A TOML value as a Python object (tables as dicts, arrays as lists).
fn to_python(py: Python<'_>, value: &toml::Value) -> PyResult<Py<PyAny>> {
    Ok(match value {
        toml::Value::String(s) => s.into_pyobject(py)?.into_any().unbind(),
        toml::Value::Integer(i) => i.into_pyobject(py)?.into_any().unbind(),
        toml::Value::Float(f) => f.into_pyobject(py)?.into_any().unbind(),
        toml::Value::Boolean(b) => PyBool::new(py, *b).to_owned().into_any().unbind(),
        toml::Value::Datetime(d) => d.to_string().into_pyobject(py)?.into_any().unbind(),
        toml::Value::Array(a) => {
            let items = a
                .iter()
                .map(|v| to_python(py, v))
                .collect::<PyResult<Vec<_>>>()?;
            PyList::new(py, items)?.into_any().unbind()
        }
        toml::Value::Table(t) => {
            let d = PyDict::new(py);
            for (k, v) in t {
                d.set_item(k, to_python(py, v)?)?;
            }
            d.into_any().unbind()
        }
    })
}

/// The TOML type of a value, for messages.
fn kind(value: &toml::Value) -> &'static str {
    match value {
        toml::Value::String(_) => "a string",
        toml::Value::Integer(_) => "an integer",
        toml::Value::Float(_) => "a number",
        toml::Value::Boolean(_) => "a bool",
        toml::Value::Datetime(_) => "a date",
        toml::Value::Array(_) => "a list",
        toml::Value::Table(_) => "a table",
    }
}

/// Converts `obj` into a TOML value of the type of `like` (the value it
/// replaces): an int is taken for a number, nothing else is converted.
fn from_python(obj: &Bound<'_, PyAny>, like: &toml::Value, name: &str) -> Result<toml::Value> {
    let wrong = || {
        let found = obj
            .get_type()
            .name()
            .map_or_else(|_| "?".to_string(), |n| n.to_string());
        Error::Type(format!("{name} must be {}, got {found}", kind(like)))
    };
    Ok(match like {
        toml::Value::Float(_) => toml::Value::Float(arrays::number(obj, name)?),
        toml::Value::Integer(_) => toml::Value::Integer(arrays::integer(obj, name)?),
        toml::Value::Boolean(_) => {
            if !obj.is_instance_of::<PyBool>() {
                return Err(wrong());
            }
            toml::Value::Boolean(obj.extract::<bool>().map_err(|_| wrong())?)
        }
        toml::Value::String(_) | toml::Value::Datetime(_) => {
            if !obj.is_instance_of::<PyString>() {
                return Err(wrong());
            }
            toml::Value::String(obj.extract::<String>().map_err(|_| wrong())?)
        }
        toml::Value::Array(items) => {
            // a NumPy array is taken as its list
            let obj = if obj.cast::<numpy::PyUntypedArray>().is_ok() {
                obj.call_method0("tolist").map_err(|_| wrong())?
            } else {
                obj.clone()
            };
            if !(obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>()) {
                return Err(wrong());
            }
            let element = items.first().cloned().unwrap_or(toml::Value::Integer(0));
            let values: Vec<Bound<'_, PyAny>> = obj
                .try_iter()
                .map_err(|_| wrong())?
                .collect::<PyResult<_>>()
                .map_err(|_| wrong())?;
            toml::Value::Array(
                values
                    .iter()
                    .enumerate()
                    .map(|(i, v)| from_python(v, &element, &format!("{name}[{i}]")))
                    .collect::<Result<_>>()?,
            )
        }
        toml::Value::Table(_) => {
            return Err(Error::Type(format!(
                "{name} is a table: set its keys one by one (Config.keys() lists them)"
            )))
        }
    })
}

impl Config {
    /// Sets dotted `key` to `obj` under the checks of the class docs.
    fn set(&mut self, key: &str, obj: &Bound<'_, PyAny>) -> Result<()> {
        let mut root = tree(&self.inner)?;
        let name = format!("config['{key}']");
        let like = lookup(&root, key)?.clone();
        let value = from_python(obj, &like, &name)?;
        replace(&mut root, key, value)?;
        let candidate: ExperimentConfig = root
            .try_into()
            .map_err(|e: toml::de::Error| Error::Value(format!("{name}: {}", e.message())))?;
        candidate
            .validate()
            .map_err(|e| Error::Value(format!("{name}: {e}")))?;
        self.inner = candidate;
        Ok(())
    }
}

#[pymethods]
impl Config {
    /// The default configuration (the paper's trial counts, seed 0, each
    /// task in the reference implementation's code state).
    #[new]
    fn py_new() -> Self {
        Self {
            inner: ExperimentConfig::default(),
        }
    }

    /// The default configuration (the same as ``Config()``).
    #[staticmethod]
    fn default() -> Self {
        Self::py_new()
    }

    /// Reads and validates a TOML file as ``cargo xtask config --check``
    /// does: unknown keys and out-of-range values raise ``ValueError``
    /// naming the key; a missing file raises ``FileNotFoundError``.
    #[staticmethod]
    fn from_toml(path: PathBuf) -> PyResult<Self> {
        let text = std::fs::read_to_string(&path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => {
                Error::NotFound(format!("no config file {}", path.display()))
            }
            _ => Error::Io(format!("could not read the config {}: {e}", path.display())),
        })?;
        Ok(Self {
            inner: parse(&text, &path.display().to_string())?,
        })
    }

    /// Parses and validates a TOML document given as a string (see
    /// ``from_toml``).
    #[staticmethod]
    fn from_toml_str(text: &str) -> PyResult<Self> {
        Ok(Self {
            inner: parse(text, "(string)")?,
        })
    }

    /// The configuration as a TOML document (what ``from_toml`` reads back
    /// and ``cargo xtask reproduce --config`` takes).
    fn to_toml(&self) -> PyResult<String> {
        Ok(toml::to_string_pretty(&self.inner)
            .map_err(|e| Error::Runtime(format!("internal error: the config as TOML: {e}")))?)
    }

    /// Every key, dotted, in document order.
    fn keys(&self) -> PyResult<Vec<String>> {
        let mut out = Vec::new();
        leaf_keys(&tree(&self.inner)?, "", &mut out);
        Ok(out)
    }

    /// The configuration as nested dicts.
    fn to_dict(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        to_python(py, &tree(&self.inner)?)
    }

    /// A copy.
    fn copy(&self) -> Self {
        self.clone()
    }

    fn __copy__(&self) -> Self {
        self.clone()
    }

    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.clone()
    }

    fn __getitem__(&self, py: Python<'_>, key: &str) -> PyResult<Py<PyAny>> {
        let root = tree(&self.inner)?;
        to_python(py, lookup(&root, key)?)
    }

    fn __setitem__(&mut self, key: &str, value: &Bound<'_, PyAny>) -> PyResult<()> {
        Ok(self.set(key, value)?)
    }

    fn __contains__(&self, key: &str) -> PyResult<bool> {
        let root = tree(&self.inner)?;
        Ok(lookup(&root, key).is_ok())
    }

    fn __iter__(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        let keys = PyList::new(py, self.keys()?)?;
        Ok(keys.try_iter()?.into_any().unbind())
    }

    fn __len__(&self) -> PyResult<usize> {
        Ok(self.keys()?.len())
    }

    fn __repr__(&self) -> String {
        let c = &self.inner;
        format!(
            "Config(convention='{}', trials_per_condition={}, ctoas={:?}, reach_trials={}, seed={})",
            c.agent.convention, c.trials_per_condition, c.ctoas, c.reach_trials, c.seed
        )
    }
}

/// The configuration given to a function: a `Config`, or `None` for the
/// default.
pub fn config_arg(obj: Option<&Bound<'_, PyAny>>, name: &str) -> Result<ExperimentConfig> {
    match obj {
        None => Ok(ExperimentConfig::default()),
        Some(o) if o.is_none() => Ok(ExperimentConfig::default()),
        Some(o) => match o.cast::<Config>() {
            Ok(c) => Ok(c.borrow().inner.clone()),
            Err(_) => Err(Error::Type(format!(
                "{name} must be an aif_attention.Config or None, got {}",
                o.get_type()
                    .name()
                    .map_or_else(|_| "?".to_string(), |n| n.to_string())
            ))),
        },
    }
}
