//! Helpers shared by the integration tests (each test file that uses them says `mod common;`).
#![allow(dead_code)] // each test crate uses some of them
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use config::Config;

/// The repository: configs/, fixtures, the scripts.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// One of the shipped configs, e.g. `config("configs/marker.toml")`.
pub fn config(relative: impl AsRef<Path>) -> Config {
    Config::load(Some(&root().join(relative))).unwrap().config
}

/// The middle value (the upper of the two middles for an even count).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
