//! Python bindings of the project: the extension module
//! `aif_attention._native`, which the Python package `aif_attention`
//! re-exports (`python/aif_attention/`). Built by maturin:
//! `pip install ./crates/python`.
//!
//! It exposes, with NumPy arrays in and out:
//!
//! * `Config`: the experiment configuration (`aif_experiments::experiment::ExperimentConfig`)
//!   with item access to every key, validated as `cargo xtask config --check` does;
//! * `Agent`: a lockstep batch of the paper's agents (`aif_agent::Agent`);
//! * `SimulatedWorld`: the experiments' scene with its camera model
//!   (`aif_scene`), staged step by step;
//! * `run_trials` and `reproduce`: the experiments' lockstep runner
//!   (`aif_experiments`), with the GIL released and the progress on
//!   `sys.stderr`.
//!
//! Every input is checked (type, dtype, shape, finiteness) with a message
//! that names the argument (the `error` module maps each failure to its
//! Python exception), and every call into the model runs under
//! `error::guarded`, so a Rust panic reaches Python as a `RuntimeError`,
//! never as an unwinding panic. No other crate of the workspace knows about
//! Python.

mod agent;
mod arrays;
mod config;
mod error;
mod trials;
mod weights;
mod world;

use pyo3::prelude::*;

/// The native module of `aif_attention`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<config::Config>()?;
    m.add_class::<agent::Agent>()?;
    m.add_class::<world::SimulatedWorld>()?;
    m.add_function(wrap_pyfunction!(trials::run_trials, m)?)?;
    m.add_function(wrap_pyfunction!(trials::plan_trials, m)?)?;
    m.add_function(wrap_pyfunction!(trials::reproduce, m)?)?;
    m.add_function(wrap_pyfunction!(trials::default_weights, m)?)?;
    m.add_function(wrap_pyfunction!(error::_panic_inside_guard, m)?)?;
    m.add("WEIGHTS_DIR_VAR", weights::WEIGHTS_DIR_VAR)?;
    m.add("MAX_BATCH", agent::MAX_BATCH)?;
    Ok(())
}
