//! The `touchdown` Python package's native module (`touchdown._native`), built by maturin.
//!
//! - [`pylog`]: `read_log` → `Log` with one `Table` of numpy columns per JSON channel, frames
//!   decoded on demand; backed by `record::read_selected` (the record crate's parallel
//!   reader, which leaves the frames' chunks closed until they are asked for) and [`columns`]
//!   (JSON → columns).
//! - [`pysim`]: `simulate`, `campaign`, `campaign_stats`: lockstep landings with config
//!   overrides, the GIL released, Ctrl-C honoured.
//! - [`pydetect`]: `Detector` and `PadTracker`.
//!
//! Nothing panics across the boundary: every entry point maps errors to Python exceptions
//! (ValueError, TypeError, FileNotFoundError) and turns a panic into RuntimeError.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod columns;
mod convert;
pub mod images;
mod pydetect;
mod pylog;
mod pysim;

use pyo3::prelude::*;

/// Native half of the touchdown package: logs to numpy, simulation, the detector and the
/// tracker. Import `touchdown`, not this module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(pylog::read_log, m)?)?;
    m.add_function(wrap_pyfunction!(pysim::simulate, m)?)?;
    m.add_function(wrap_pyfunction!(pysim::campaign, m)?)?;
    m.add_function(wrap_pyfunction!(pysim::campaign_stats, m)?)?;
    m.add_class::<pylog::PyLog>()?;
    m.add_class::<pylog::PyTable>()?;
    m.add_class::<pysim::PySimResult>()?;
    m.add_class::<pydetect::PyDetector>()?;
    m.add_class::<pydetect::PyPadTracker>()?;
    Ok(())
}
