//! The binary as a user runs it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use detect::scene::{PadPose, SceneSpec, render, scene_mat};
use serde_json::Value;

fn touchdown(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_touchdown"))
        .args(args)
        .output()
        .unwrap()
}

fn json_lines(out: &Output) -> Vec<Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON: {l}: {e}")))
        .collect()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn write_scene(dir: &Path, name: &str, pose: Option<PadPose>) -> (PathBuf, Option<[f64; 2]>) {
    let scene = render(&SceneSpec::new(640, 480, pose), None).unwrap();
    let path = dir.join(name);
    opencv::imgcodecs::imwrite_def(path.to_str().unwrap(), &scene_mat(&scene).unwrap()).unwrap();
    (path, scene.centre_px)
}

#[test]
fn demo_finds_every_pad_and_rejects_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let out = touchdown(&["detect", "--demo", "--save", dir.path().to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 6);
    for l in &lines {
        let name = l["image"].as_str().unwrap();
        let expect_found = !name.contains("mirrored") && !name.contains("no-pad");
        assert_eq!(l["found"].as_bool(), Some(expect_found), "{l}");
        if expect_found {
            assert!(l["centre_error_px"].as_f64().unwrap() < 1.0, "{l}");
            assert_eq!(l["corners_px"].as_array().unwrap().len(), 4);
            for key in [
                "centre_px",
                "width_px",
                "height_px",
                "theta_deg",
                "inliers",
                "ms",
            ] {
                assert!(!l[key].is_null(), "{key} missing in {l}");
            }
        } else {
            assert!(l["reason"].as_str().is_some_and(|r| !r.is_empty()), "{l}");
            assert!(l["reason_code"].is_string(), "{l}");
        }
        assert!(dir.path().join(format!("{name}.detect.png")).is_file());
    }
    assert!(stderr(&out).contains("found 4/4"), "{}", stderr(&out));
}

#[test]
fn printed_pad_is_the_detector_template() {
    let dir = tempfile::tempdir().unwrap();
    let pad = dir.path().join("pad.png");
    let out = touchdown(&["pad", "--out", pad.to_str().unwrap(), "--pixels", "800"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let pose = PadPose {
        yaw_deg: 63.0,
        ..PadPose::centred(640, 480, 120.0)
    };
    let (image, truth) = write_scene(dir.path(), "scene.png", Some(pose));
    let out = touchdown(&[
        "detect",
        "--template",
        pad.to_str().unwrap(),
        "--pad-size-m",
        "0.5",
        image.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let l = &json_lines(&out)[0];
    assert_eq!(l["found"], true, "{l}");
    let c = l["centre_px"].as_array().unwrap();
    let t = truth.unwrap();
    let err = (c[0].as_f64().unwrap() - t[0]).hypot(c[1].as_f64().unwrap() - t[1]);
    assert!(err < 1.0, "centre off by {err}");
}

#[test]
fn unreadable_images_are_named_and_the_rest_still_run() {
    let dir = tempfile::tempdir().unwrap();
    let (good, _) = write_scene(
        dir.path(),
        "good.png",
        Some(PadPose::centred(640, 480, 100.0)),
    );
    let garbage = dir.path().join("garbage.png");
    std::fs::write(&garbage, b"\x89PNG\r\n\x1a\nthis is not really a png").unwrap();
    let missing = dir.path().join("missing.jpg");
    let out = touchdown(&[
        "detect",
        garbage.to_str().unwrap(),
        good.to_str().unwrap(),
        missing.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("garbage.png") && err.contains("missing.jpg"),
        "{err}"
    );
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 1, "the good image is still reported");
    assert_eq!(lines[0]["found"], true);
}

#[test]
fn a_miss_is_exit_zero_with_a_reason() {
    let dir = tempfile::tempdir().unwrap();
    let (grass, _) = write_scene(dir.path(), "grass.png", None);
    let out = touchdown(&["detect", "--detector", "orb", grass.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let l = &json_lines(&out)[0];
    assert_eq!(l["found"], false);
    assert!(l["reason"].is_string());
}

#[test]
fn bad_template_and_bad_config_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (img, _) = write_scene(dir.path(), "x.png", None);
    let out = touchdown(&[
        "detect",
        "--template",
        "/nonexistent/pad.png",
        img.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("/nonexistent/pad.png"),
        "{}",
        stderr(&out)
    );

    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[detector]\nkind = \"sift\"\nratoi = 0.7\n").unwrap();
    let out = touchdown(&[
        "detect",
        "--config",
        cfg.to_str().unwrap(),
        img.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("bad.toml") && err.contains("ratoi"), "{err}");

    let out = touchdown(&["detect", "--detector", "surf", img.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("surf"));
}

#[test]
fn bench_json_has_the_documented_fields() {
    let out = touchdown(&["bench", "--json", "kf_step"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 1);
    let r = &lines[0];
    assert_eq!(r["name"], "kf_step");
    for key in ["median_ns", "baseline_median_ns", "ratio"] {
        assert!(r[key].as_f64().is_some_and(|v| v > 0.0), "{key} in {r}");
    }
    assert!(r["baseline"].is_string());
    let out = touchdown(&["bench", "no_such_bench"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("kf_step"),
        "the error lists the benchmarks"
    );
}

#[test]
fn the_papers_gazebo_frame_through_the_cli() {
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures");
    let (pad, frame) = (
        fixtures.join("pad_conejo.png"),
        fixtures.join("gazebo_frame_640x478.png"),
    );
    if !pad.is_file() || !frame.is_file() {
        eprintln!("SKIPPED: {} is absent", fixtures.display());
        return;
    }
    let out = touchdown(&[
        "detect",
        "--template",
        pad.to_str().unwrap(),
        "--pad-size-m",
        "0.9",
        frame.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let l = &json_lines(&out)[0];
    let c = l["centre_px"].as_array().unwrap();
    let err = (c[0].as_f64().unwrap() - 242.3).hypot(c[1].as_f64().unwrap() - 133.9);
    assert!(err < 1.0, "{l}");
}
