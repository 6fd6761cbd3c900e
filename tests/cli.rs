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
fn bench_board_checks_both_sizes_on_one_core() {
    let out = touchdown(&["bench", "--board", "--frames", "3", "--json"]);
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 1, "{}", stderr(&out));
    let report = &lines[0];
    assert_eq!(report["opencv_threads"], 1, "{report}");
    let results = report["results"].as_array().unwrap();
    let sizes: Vec<(u64, u64)> = results
        .iter()
        .map(|r| {
            (
                r["width_px"].as_u64().unwrap(),
                r["height_px"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(sizes, [(320, 240), (640, 480)]);
    for r in results {
        assert_eq!(r["frames"], 12, "{r}");
        // The near half of the descent is found at either size.
        assert!(r["found"].as_u64().unwrap() >= 6, "{r}");
        for key in [
            "median_ms",
            "p95_ms",
            "frames_per_s",
            "headroom",
            "peak_rss_mb",
            "baseline_median_ms",
        ] {
            assert!(r[key].as_f64().is_some_and(|v| v > 0.0), "{key} in {r}");
        }
        // The exit status is the verdict.
        assert_eq!(
            out.status.success(),
            results.iter().all(|r| r["keeps_up"] == true)
        );
    }
    let out = touchdown(&["bench", "--board", "kf_step"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--board"), "{}", stderr(&out));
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

/// Issue 15: one image OpenCV cannot take stopped the batch without naming it.
#[test]
fn a_batch_names_each_bad_image_and_carries_on() {
    let dir = tempfile::tempdir().unwrap();
    let pose = PadPose {
        centre_px: [320.0, 240.0],
        size_px: 150.0,
        yaw_deg: 10.0,
        tilt_deg: 0.0,
        tilt_axis_deg: 0.0,
    };
    let (a, _) = write_scene(dir.path(), "a.png", Some(pose));
    let (b, _) = write_scene(dir.path(), "b.png", Some(pose));
    // Wider than the detector takes (cheap to write: one row).
    let huge = dir.path().join("huge.png");
    let wide = opencv::core::Mat::new_rows_cols_with_default(
        1,
        16385,
        opencv::core::CV_8UC1,
        opencv::core::Scalar::all(128.0),
    )
    .unwrap();
    opencv::imgcodecs::imwrite_def(huge.to_str().unwrap(), &wide).unwrap();
    let garbage = dir.path().join("garbage.jpg");
    std::fs::write(&garbage, b"not a jpeg").unwrap();
    // Saving b's annotated copy fails: a folder is in the way.
    let save = dir.path().join("annotated");
    std::fs::create_dir_all(save.join("b.detect.png")).unwrap();
    let out = touchdown(&[
        "detect",
        "--save",
        save.to_str().unwrap(),
        a.to_str().unwrap(),
        huge.to_str().unwrap(),
        garbage.to_str().unwrap(),
        b.to_str().unwrap(),
    ]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    // The good images' results, in order.
    let lines = json_lines(&out);
    let images: Vec<&str> = lines.iter().map(|l| l["image"].as_str().unwrap()).collect();
    assert_eq!(images, [a.to_str().unwrap(), b.to_str().unwrap()], "{err}");
    assert!(lines.iter().all(|l| l["found"] == true), "{lines:?}");
    // Each failure named, with its reason.
    assert!(
        err.contains(huge.to_str().unwrap()) && err.contains("16385 × 1 px"),
        "{err}"
    );
    assert!(err.contains(garbage.to_str().unwrap()), "{err}");
    assert!(
        err.contains(&format!("image {}: saving", b.display())),
        "{err}"
    );
    assert!(err.contains("3 of 4 images failed"), "{err}");
    assert!(save.join("a.detect.png").is_file());
}

/// Issue 15: `--timeout nan` meant no timeout and a negative one exited at once.
#[test]
fn durations_that_are_not_positive_and_finite_are_refused() {
    for args in [
        vec!["daemon", "--timeout"],
        vec!["sim", "--sitl", "--timeout"],
        vec!["sim", "--sitl", "--autopilot", "px4", "--ready-timeout"],
        vec!["sim", "--sitl", "--speed"],
        vec!["camera", "--rate-hz"],
    ] {
        for bad in ["nan", "-1", "-0.5", "inf", "0", "soon"] {
            let mut full = args.clone();
            full.push(bad);
            let out = touchdown(&full);
            let err = stderr(&out);
            assert_eq!(out.status.code(), Some(2), "{full:?}: {err}");
            assert!(
                err.contains(&format!("`{bad}`")) && err.contains("positive"),
                "{full:?}: {err}"
            );
        }
    }
    for bad in ["nan", "-1", "inf"] {
        let out = touchdown(&["sim", "--sitl", "--camera-stop-s", bad]);
        assert_eq!(out.status.code(), Some(2));
        assert!(stderr(&out).contains("0 or more"), "{}", stderr(&out));
    }
}

#[test]
fn the_help_names_settings_that_exist_and_says_what_is_there() {
    let out = touchdown(&["daemon", "--help"]);
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(help.contains("link.allow_arming"), "{help}");
    assert!(!help.contains("daemon.arm "), "{help}");
    let out = touchdown(&["--help"]);
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(!help.contains("comes next"), "{help}");
    assert!(help.contains("daemon"), "{help}");
}

#[test]
fn pad_reports_the_size_it_wrote_margin_included() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pad.png");
    let out = touchdown(&[
        "pad",
        "--out",
        path.to_str().unwrap(),
        "--pixels",
        "200",
        "--margin-px",
        "30",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let image = opencv::imgcodecs::imread_def(path.to_str().unwrap()).unwrap();
    use opencv::prelude::MatTraitConst;
    assert_eq!((image.cols(), image.rows()), (260, 260));
    let err = stderr(&out);
    assert!(
        err.contains("260 × 260 px") && err.contains("30 px"),
        "{err}"
    );
    let out = touchdown(&[
        "pad",
        "--out",
        path.to_str().unwrap(),
        "--margin-px",
        "4000000000",
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--margin-px"), "{}", stderr(&out));
}

#[test]
fn calibrate_refuses_what_it_cannot_use_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let none = touchdown(&["calibrate", "--board", "9x6", "--square-m", "0.025"]);
    assert_eq!(none.status.code(), Some(2));
    assert!(
        stderr(&none).contains("give images of the chessboard"),
        "{}",
        stderr(&none)
    );
    let pattern = format!("{}/*.jpg", dir.path().display());
    let empty = touchdown(&[
        "calibrate",
        "--board",
        "9x6",
        "--square-m",
        "0.025",
        &pattern,
    ]);
    assert_eq!(empty.status.code(), Some(2));
    assert!(
        stderr(&empty).contains("matches no files"),
        "{}",
        stderr(&empty)
    );
    let square = touchdown(&[
        "calibrate",
        "--board",
        "7x7",
        "--square-m",
        "0.025",
        &pattern,
    ]);
    assert_eq!(square.status.code(), Some(2));
    assert!(stderr(&square).contains("ambiguous"), "{}", stderr(&square));
    // Grass with no board: the file named with its reason.
    let (path, _) = write_scene(dir.path(), "grass.png", None);
    let grass = touchdown(&[
        "calibrate",
        "--board",
        "9x6",
        "--square-m",
        "0.025",
        path.to_str().unwrap(),
    ]);
    assert_eq!(grass.status.code(), Some(2));
    assert!(
        stderr(&grass).contains("grass.png: no 9x6 chessboard found"),
        "{}",
        stderr(&grass)
    );
    // ChArUco: the same grass has none of the board's markers; a marker as large as a
    // square, and a dictionary that does not exist, are refused by name.
    #[cfg(feature = "marker")]
    calibrate_charuco_refusals(&path);
}

#[cfg(feature = "marker")]
fn calibrate_charuco_refusals(path: &std::path::Path) {
    let charuco = |dictionary: &str, marker_m: &str| {
        touchdown(&[
            "calibrate",
            "--charuco",
            dictionary,
            "--marker-m",
            marker_m,
            "--board",
            "7x5",
            "--square-m",
            "0.04",
            path.to_str().unwrap(),
        ])
    };
    let none = charuco("4x4_50", "0.028");
    assert_eq!(none.status.code(), Some(2));
    assert!(
        stderr(&none).contains("grass.png: no 7x5 ChArUco board found (no 4x4_50 markers)"),
        "{}",
        stderr(&none)
    );
    let too_big = charuco("4x4_50", "0.04");
    assert_eq!(too_big.status.code(), Some(2));
    assert!(
        stderr(&too_big).contains("--marker-m 0.04"),
        "{}",
        stderr(&too_big)
    );
    let unknown = charuco("4x4_51", "0.028");
    assert_eq!(unknown.status.code(), Some(2));
    assert!(
        stderr(&unknown).contains("unknown marker dictionary")
            && stderr(&unknown).contains("apriltag_36h11"),
        "{}",
        stderr(&unknown)
    );
}

#[test]
fn hard_set_json_has_every_condition() {
    let out = touchdown(&["hard-set", "--seeds", "1", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let names: Vec<&str> = report["conditions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["condition"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "easy",
            "distortion",
            "motion_blur",
            "occlusion",
            "tilt",
            "lighting",
            "small_pad",
            "jpeg",
            "no_pad",
            "look_alike"
        ]
    );
    assert_eq!(report["false_positives"].as_u64(), Some(0));
}

#[cfg(feature = "marker")]
#[test]
fn pad_with_a_marker_config_prints_the_marker_the_detector_reads() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pad.png");
    let config = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/marker.toml");
    let out = touchdown(&[
        "pad",
        "--config",
        config.to_str().unwrap(),
        "--out",
        path.to_str().unwrap(),
        "--pixels",
        "1024",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("marker 0 of 4x4_50") && err.contains("9.0 cm"),
        "{err}"
    );
    // The file, read back, holds the pad's marker where the config says: the marker's
    // sighting places the pad's corners at the image's.
    let image =
        opencv::imgcodecs::imread(path.to_str().unwrap(), opencv::imgcodecs::IMREAD_GRAYSCALE)
            .unwrap();
    use opencv::prelude::MatTraitConstManual;
    let pixels = image.data_bytes().unwrap().to_vec();
    let frame = detect::Frame::packed(&pixels, 1024, 1024, msgs::PixelFormat::Gray8).unwrap();
    let spec = detect::MarkerSpec::default();
    let camera = msgs::CameraModel {
        width_px: 1024,
        height_px: 1024,
        ..Default::default()
    };
    let mut marker = detect::MarkerDetector::new(&spec, &camera, [1024.0, 1024.0], 90.0).unwrap();
    let sighting = marker.detect(&frame, 0).unwrap().outcome.unwrap();
    let [tl, _, br, _] = sighting.observation.corners_px;
    assert!(tl[0].abs() < 2.0 && tl[1].abs() < 2.0, "{tl:?}");
    assert!(
        (br[0] - 1023.0).abs() < 2.0 && (br[1] - 1023.0).abs() < 2.0,
        "{br:?}"
    );
}
