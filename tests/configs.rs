//! Every shipped config loads, and the default one is the built-in default.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use config::Config;
use control::{ControlConfig, PaperTerms};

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

/// The default config with every optional numeric key set too, as TOML.
fn everything() -> toml::Value {
    let mut config = Config::default();
    config.tracker.p0_diag = Some(track::PAPER_P0_DIAG);
    config.tracker.q_diag = Some(track::PAPER_Q_DIAG);
    config.tracker.r_diag = Some(track::PAPER_R_DIAG);
    config.log.record.image_encoding = record::ImageEncoding::Jpeg { quality: 85 };
    config.camera.fx_px = Some(400.0);
    config.camera.fy_px = Some(400.0);
    config.camera.cx_px = Some(320.0);
    config.camera.cy_px = Some(240.0);
    config.camera.distortion = [-0.1, 0.01, 0.0, 0.0, 0.0];
    config.pad.marker = Some(detect::MarkerSpec::default());
    #[cfg(feature = "sim")]
    config
        .sitl
        .autopilot
        .params
        .insert("PLND_ENABLED".into(), 1.0);
    toml::Value::try_from(&config).unwrap()
}

#[test]
fn every_numeric_key_has_a_range_and_its_default_is_in_it() {
    use config::ranges;
    let value = everything();
    let missing = ranges::unranged(&value);
    assert!(
        missing.is_empty(),
        "numeric keys without a range in crates/config/src/ranges.rs: {missing:?}"
    );
    ranges::check(&value).unwrap();
    // And the table names no key that does not exist (the simulator's sections exist only
    // in a build with it).
    if !cfg!(feature = "sim") {
        return;
    }
    let keys: Vec<String> = ranges::settings(&value)
        .into_iter()
        .map(|s| s.range_key)
        .collect();
    for (key, _) in ranges::RANGES.iter() {
        assert!(
            keys.contains(key),
            "{key} is in the range table but not in the config"
        );
    }
}

/// Loads `text` from a file and returns the error, which must name the file.
fn load_error(text: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad-config.toml");
    std::fs::write(&path, text).unwrap();
    let err = Config::load(Some(&path)).expect_err(text);
    let message = format!("{err:#}");
    assert!(
        message.contains(&path.display().to_string()),
        "{text:?}: the error does not name the file: {message}"
    );
    message
}

#[test]
fn bad_values_name_the_file_the_full_key_and_the_range() {
    for (text, key, range) in [
        (
            "[control.pid_x]\nkp = 1e300\n",
            "control.pid_x.kp = 1e300",
            "[0, 1]",
        ),
        (
            "[control.pid_yaw]\nkd = nan\n",
            "control.pid_yaw.kd = NaN",
            "[0, 1]",
        ),
        (
            "[control.pid_y]\nki = -0.5\n",
            "control.pid_y.ki = -0.5",
            "[0, 1]",
        ),
        (
            "[sim.wind]\nmean_ned_mps = [1e300, 0, 0]\n",
            "sim.wind.mean_ned_mps[0] = 1e300",
            "[-30, 30]",
        ),
        (
            "[sim]\nphysics_rate_hz = 1e9\n",
            "sim.physics_rate_hz",
            "[50, 2000]",
        ),
        (
            "[sim.vehicle]\nmass_kg = -1\n",
            "sim.vehicle.mass_kg = -1",
            "[0.05, 50]",
        ),
        (
            "[sim.px4]\nmpc_xy_p = inf\n",
            "sim.px4.mpc_xy_p = inf",
            "[0, 5]",
        ),
        (
            "[render]\nnoise_sigma = 1e6\n",
            "render.noise_sigma",
            "[0, 255]",
        ),
        (
            "[scenario]\ntimeout_s = 0\n",
            "scenario.timeout_s = 0",
            "(0, 3600]",
        ),
        (
            "[scenario]\nstart_height_m = [3, 1e9]\n",
            "scenario.start_height_m[1]",
            "[0.3, 120]",
        ),
        (
            "[camera]\nrate_hz = -10\n",
            "camera.rate_hz = -10",
            "(0, 1000]",
        ),
        (
            "[link]\nsetpoint_rate_hz = 5\n",
            "link.setpoint_rate_hz = 5",
            "[20, 200]",
        ),
        ("[daemon]\ntick_hz = 0\n", "daemon.tick_hz = 0", "[1, 1000]"),
        (
            "[tracker]\ncoast_time_s = 1e9\n",
            "tracker.coast_time_s",
            "[0, 60]",
        ),
        (
            "[detector.roi]\nmin_window_px = 1\n",
            "detector.roi.min_window_px = 1",
            "[8, 16384]",
        ),
        (
            "[log.record]\nflush_interval_s = 5\n",
            "log.record.flush_interval_s = 5",
            "(0, 1]",
        ),
        (
            "[sitl.mavlink]\nhome_lat_deg = 91\n",
            "sitl.mavlink.home_lat_deg = 91",
            "[-90, 90]",
        ),
        (
            "[control.failsafe]\nsearch_height_m = 500\n",
            "control.failsafe.search_height_m",
            "(0, 120]",
        ),
    ] {
        let message = load_error(text);
        assert!(
            message.contains(key) && message.contains(range),
            "{text:?}: expected {key} and {range} in: {message}"
        );
    }
}

#[test]
fn wrong_types_and_checks_between_keys_name_the_full_key() {
    for (text, key) in [
        ("[control.pid_x]\nkp = \"fast\"\n", "control.pid_x.kp"),
        ("[sim.vehicle]\nmass_kg = [1]\n", "sim.vehicle.mass_kg"),
        (
            "[control.phases]\nacquire_locked_frames = -1\n",
            "control.phases.acquire_locked_frames",
        ),
        // Checks between keys, worded by each section's crate, with the section in the key.
        ("[sim.vehicle]\nmass_kg = 10\n", "sim.vehicle.mass_kg"),
        (
            "[sim.px4]\nmpc_thr_min = 0.5\nmpc_thr_max = 0.4\n",
            "sim.px4.mpc_thr_min",
        ),
        (
            "[control.failsafe]\nframe_abort_s = 0.1\n",
            "control.failsafe.frame_abort_s",
        ),
        ("[render]\nground_tile_px = 1000\n", "render.ground_tile_px"),
        (
            "[detector.roi]\nmax_pad_px = 10\n",
            "detector.roi.max_pad_px",
        ),
    ] {
        let message = load_error(text);
        assert!(
            message.contains(key),
            "{text:?}: expected {key} in: {message}"
        );
    }
}

#[cfg(feature = "sim")]
#[test]
fn a_sim_wind_the_scenario_replaces_is_warned_about_at_load() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("windy-sim.toml");
    std::fs::write(&path, "[sim.wind]\nmean_ned_mps = [3.0, 0.0, 0.0]\n").unwrap();
    let run = |path: &std::path::Path| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_touchdown"))
            .args(["config", "--config"])
            .arg(path)
            .env_remove("RUST_LOG")
            .output()
            .unwrap();
        assert!(out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let stderr = run(&path);
    assert!(
        stderr.contains("[sim.wind]")
            && stderr.contains("[scenario]")
            && stderr.contains("wind_speed_mps"),
        "{stderr}"
    );
    // The shipped files say nothing.
    assert!(!run(&configs_dir().join("default.toml")).contains("[sim.wind]"));
    assert!(!run(&configs_dir().join("windy.toml")).contains("[sim.wind]"));
}
