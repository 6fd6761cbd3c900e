//! Whole simulated landings through the binary.
#![cfg(feature = "sim")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

use serde_json::Value;

fn touchdown(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_touchdown"))
        .args(args)
        .output()
        .unwrap()
}

fn last_json(out: &std::process::Output) -> Value {
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().unwrap_or_else(|| {
        panic!(
            "no output; stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    serde_json::from_str(line).unwrap_or_else(|e| panic!("last line is not JSON ({e}): {line}"))
}

/// A short landing: 2 m up, 0.3–0.6 m off; its logs go into `dir`.
fn short_config(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("short.toml");
    let logs = dir.join("runs");
    std::fs::write(&path, format!("[scenario]\nstart_height_m = [2.0, 2.0]\nstart_offset_m = [0.3, 0.6]\nstart_yaw_deg = [-20.0, 20.0]\ntimeout_s = 40.0\n[log]\ndir = {:?}\n", logs.display().to_string())).unwrap();
    path
}

#[test]
fn a_short_landing_lands_on_the_pad() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = short_config(dir.path());
    let out = touchdown(&[
        "sim",
        "--config",
        cfg.to_str().unwrap(),
        "--seed",
        "3",
        "--json",
    ]);
    let s = last_json(&out);
    assert!(
        out.status.success(),
        "{s}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(s["landed"], true, "{s}");
    for key in [
        "reason",
        "time_s",
        "error_x_m",
        "error_y_m",
        "error_m",
        "heading_error_deg",
        "centroid_rmse_px",
        "detection_rate",
    ] {
        assert!(!s[key].is_null(), "{key} missing: {s}");
    }
    assert!(s["error_m"].as_f64().unwrap() < 0.10, "{s}");
    assert!(s["heading_error_deg"].as_f64().unwrap().abs() < 3.0, "{s}");
    assert!(s["detection_rate"].as_f64().unwrap() > 0.8, "{s}");
}

#[test]
fn one_seed_one_landing_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = short_config(dir.path());
    let a = last_json(&touchdown(&[
        "sim",
        "--config",
        cfg.to_str().unwrap(),
        "--seed",
        "5",
        "--json",
    ]));
    let b = last_json(&touchdown(&[
        "sim",
        "--config",
        cfg.to_str().unwrap(),
        "--seed",
        "5",
        "--json",
    ]));
    let strip = |mut v: Value| {
        // Wall-clock measurements (and the log's file name) are the only fields allowed to
        // differ.
        v.as_object_mut().unwrap().remove("wall_s");
        v.as_object_mut().unwrap().remove("frame_ms");
        v.as_object_mut().unwrap().remove("log");
        v
    };
    assert_eq!(strip(a.clone()), strip(b), "same seed, different landing");
    let c = last_json(&touchdown(&[
        "sim",
        "--config",
        cfg.to_str().unwrap(),
        "--seed",
        "6",
        "--json",
    ]));
    assert_ne!(
        a["frames_hash"], c["frames_hash"],
        "another seed must give other frames"
    );
}

#[test]
fn a_bad_scenario_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[scenario]\nstart_height_m = [5.0, 1.0]\n").unwrap();
    let out = touchdown(&["sim", "--config", path.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("start_height_m") && err.contains("bad.toml"),
        "{err}"
    );
}

#[test]
fn a_small_campaign_writes_its_table_csv_and_picture() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = short_config(dir.path());
    let out_dir = dir.path().join("runs");
    let out = touchdown(&[
        "campaign",
        "--config",
        cfg.to_str().unwrap(),
        "--episodes",
        "3",
        "--seed",
        "10",
        "--out",
        out_dir.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = last_json(&out);
    assert_eq!(s["episodes"], 3);
    for key in [
        "success_rate",
        "error_m_mean",
        "error_m_p95",
        "heading_error_deg_mean",
        "time_s_mean",
    ] {
        assert!(s[key].as_f64().is_some(), "{key}: {s}");
    }
    assert!(s["success_rate"].as_f64().unwrap() >= 2.0 / 3.0, "{s}");
    let csv = std::fs::read_to_string(s["csv"].as_str().unwrap()).unwrap();
    assert_eq!(csv.lines().count(), 4, "header + 3 episodes:\n{csv}");
    assert!(csv.lines().nth(1).unwrap().starts_with("10,"), "{csv}");
    assert!(std::path::Path::new(s["png"].as_str().unwrap()).is_file());
}

/// A landing on a pad carried along: the short start, the pad on a rover at `speed` m/s
/// heading east (a `path`), seed 3.
fn moving_landing(dir: &std::path::Path, speed: f64, path: &str) -> (std::process::Output, Value) {
    let cfg = dir.join("moving.toml");
    std::fs::write(
        &cfg,
        format!(
            "[scenario]\nstart_height_m = [2.5, 2.5]\nstart_offset_m = [0.3, 0.6]\nstart_yaw_deg = [-20.0, 20.0]\ntimeout_s = 40.0\npad_speed_mps = [{speed}, {speed}]\npad_heading_deg = [90.0, 90.0]\npad_path = \"{path}\"\n[log]\ndir = {:?}\n",
            dir.join("runs").display().to_string()
        ),
    )
    .unwrap();
    let out = touchdown(&[
        "sim",
        "--config",
        cfg.to_str().unwrap(),
        "--seed",
        "3",
        "--json",
    ]);
    let s = last_json(&out);
    (out, s)
}

#[test]
fn a_pad_on_a_moving_rover_is_landed_on_and_ridden() {
    let dir = tempfile::tempdir().unwrap();
    let (out, s) = moving_landing(dir.path(), 1.0, "straight");
    assert!(out.status.success(), "{s}");
    assert_eq!(s["landed"], true, "{s}");
    // Scored against where the pad was at the first contact: on it, not behind it.
    let error_m = s["error_m"].as_f64().unwrap();
    assert!(error_m < 0.1, "{s}");
    // The deck carries the vehicle: at contact it moves with the pad, not 1 m/s over it.
    let over_pad = s["touchdown_speed_over_pad_mps"].as_f64().unwrap();
    assert!(over_pad.is_finite() && over_pad < 0.5, "{s}");
}

#[test]
fn a_pad_too_fast_to_follow_aborts_with_that_reason() {
    let dir = tempfile::tempdir().unwrap();
    let (_, s) = moving_landing(dir.path(), 2.5, "straight");
    assert_eq!(s["landed"], false, "{s}");
    let reason = s["reason"].as_str().unwrap();
    assert!(reason.contains("faster than this vehicle follows"), "{s}");
    // Never a touchdown off the pad: the abort lands where the vehicle is, and no episode
    // counts it as a landing (checked above); it did not reach Final either.
    let phases = s["phases"].as_array().unwrap();
    assert!(
        !phases.iter().any(|p| p[1] == "final"),
        "it committed to a touchdown: {s}"
    );
}
