//! Every shipped config loads, and the default one is the built-in default.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use control::{ControlConfig, PaperTerms};
use touchdown::config::Config;

fn configs_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs")
}

#[test]
fn every_file_under_configs_loads() {
    let mut n = 0;
    for entry in std::fs::read_dir(configs_dir()).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let loaded =
                Config::load(Some(&path)).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
            // The pad template it names (if any) must exist and load.
            loaded
                .config
                .pad
                .load_template(&loaded.base_dir())
                .unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 1, "no configs found");
}

#[test]
fn default_toml_is_the_built_in_default() {
    let loaded = Config::load(Some(&configs_dir().join("default.toml"))).unwrap();
    assert_eq!(loaded.config, Config::default());
}

#[test]
fn paper_presets_are_the_papers_gains() {
    for (file, terms) in [
        ("paper-p.toml", PaperTerms::P),
        ("paper-pd.toml", PaperTerms::Pd),
        ("paper-pid.toml", PaperTerms::Pid),
    ] {
        let loaded = Config::load(Some(&configs_dir().join(file))).unwrap();
        assert_eq!(loaded.config.control, ControlConfig::paper(terms), "{file}");
    }
}
