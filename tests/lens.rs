//! Lens distortion through the pipeline, and `touchdown calibrate`:
//!
//! - frames rendered through configs/wide-angle.toml's lens (k1 = −0.3) give the pad where the
//!   ideal pinhole would have seen it, everywhere in the image, corners included;
//! - `touchdown calibrate` recovers a known lens from chessboards rendered through it;
//! - on real photographs nobody here took (OpenCV's left01–14.jpg) it agrees with the
//!   published calibration.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::{Path, PathBuf};

use common::{median, root};
use config::Config;
use detect::{Detector, Frame, PadTemplate};
use msgs::{CameraModel, PixelFormat};
use render::{GrayImage, RenderConfig, Renderer, View, body_to_ned_from_euler};
use tools::calibrate::{BoardKind, BoardSize, CalibrateOptions, calibrate_files};

fn wide_angle() -> CameraModel {
    common::config("configs/wide-angle.toml").camera
}

/// A level camera 3 m up; the pad placed so that its centre appears at `image_px` in the
/// camera's own (distorted) image.
fn view_with_pad_at(camera: &CameraModel, image_px: [f64; 2], pad_yaw_rad: f64) -> View {
    let height_m = 3.0;
    let ideal = camera.undistort_px(image_px).unwrap();
    let ray = camera.ray_of_ideal_px(ideal);
    // Level, heading north: camera x = body right = east, camera y = −body forward = south.
    let (north, east) = (-ray[1] * height_m, ray[0] * height_m);
    View {
        pad_centre_ned_m: [north, east],
        pad_yaw_rad,
        ..View::level([0.0, 0.0, -height_m], 0.0)
    }
}

#[test]
fn a_distorted_frame_gives_the_pad_in_the_ideal_image_everywhere() {
    let camera = wide_angle();
    assert!(camera.is_distorted() && camera.distortion[0] <= -0.29);
    let side_px = 1024;
    let pad = GrayImage {
        width_px: side_px,
        height_px: side_px,
        pixels: detect::pad::render_default_pad(side_px),
    };
    let mut renderer = Renderer::new(camera, &pad, 0.9, RenderConfig::default()).unwrap();
    let template = PadTemplate::generated(512, 0.9).unwrap();
    let config = Config::default();
    let mut with_lens = Detector::new(&template, config.detector.clone())
        .unwrap()
        .with_lens(&camera)
        .unwrap();
    let mut pinhole = Detector::new(&template, config.detector.clone()).unwrap();
    // A 7 × 5 grid over the image; the outer ring is as close to the edges and corners as a
    // ~60 px pad (the lens shrinks it there) fits, some of it turned partly out of the frame.
    let (mut all, mut corners, mut ignored_lens) = (Vec::new(), Vec::new(), Vec::new());
    for (j, y) in [62.0, 150.0, 240.0, 330.0, 418.0].into_iter().enumerate() {
        for (i, x) in [62.0, 145.0, 230.0, 320.0, 410.0, 495.0, 578.0]
            .into_iter()
            .enumerate()
        {
            let view = view_with_pad_at(&camera, [x, y], 0.37 * (i + 7 * j) as f64);
            let (image, truth) = renderer.render_image(&view, (i + 7 * j) as u64).unwrap();
            let frame = Frame::packed(
                &image.pixels,
                image.width_px,
                image.height_px,
                PixelFormat::Gray8,
            )
            .unwrap();
            let found = with_lens.detect(&frame, 0).unwrap().outcome;
            let obs = found.unwrap_or_else(|m| panic!("({x}, {y}): missed, {m:?}"));
            let error = (obs.centre_px[0] - truth.centre_px[0])
                .hypot(obs.centre_px[1] - truth.centre_px[1]);
            all.push(error);
            let corner = (i == 0 || i == 6) && (j == 0 || j == 4);
            if corner {
                corners.push(error);
            }
            if let Ok(raw) = pinhole.detect(&frame, 0).unwrap().outcome
                && corner
            {
                ignored_lens.push(
                    (raw.centre_px[0] - truth.centre_px[0])
                        .hypot(raw.centre_px[1] - truth.centre_px[1]),
                );
            }
        }
    }
    let (m_all, m_corners) = (median(all.clone()), median(corners.clone()));
    eprintln!(
        "centre error through the lens: median {m_all:.3} px over {} places, {m_corners:.3} px \
         in the corners, worst {:.3} px",
        all.len(),
        all.iter().copied().fold(0.0, f64::max)
    );
    assert!(m_all <= 0.5, "median {m_all:.3} px");
    assert!(
        m_corners <= 0.5,
        "corner median {m_corners:.3} px: {corners:?}"
    );
    // Ignoring the lens puts the pad tens of pixels off in the corners (when found at all).
    if !ignored_lens.is_empty() {
        let m = median(ignored_lens.clone());
        eprintln!("without undistortion, the corner pads are off by a median {m:.1} px");
        assert!(m > 10.0, "{ignored_lens:?}");
    }
}

#[test]
fn a_frame_of_another_size_than_the_calibration_is_refused() {
    let camera = wide_angle();
    let template = PadTemplate::generated(512, 0.9).unwrap();
    let mut detector = Detector::new(&template, Default::default())
        .unwrap()
        .with_lens(&camera)
        .unwrap();
    let pixels = vec![128u8; 320 * 240];
    let frame = Frame::packed(&pixels, 320, 240, PixelFormat::Gray8).unwrap();
    let err = detector.detect(&frame, 0).unwrap_err().to_string();
    assert!(err.contains("320x240") && err.contains("640x480"), "{err}");
}

#[test]
fn a_config_whose_lens_folds_inside_the_image_is_refused() {
    let text = "[camera]\nfx_px = 300.0\nfy_px = 300.0\ndistortion = [-0.6, 0.0, 0.0, 0.0, 0.0]\n";
    let err = format!("{:#}", Config::from_toml(text, "fold.toml").unwrap_err());
    assert!(
        err.contains("camera.distortion") && err.contains("not invertible"),
        "{err}"
    );
    let half = "[camera]\nfx_px = 300.0\n";
    let err = format!("{:#}", Config::from_toml(half, "half.toml").unwrap_err());
    assert!(
        err.contains("camera.fx_px") && err.contains("fy_px"),
        "{err}"
    );
}

/// A chessboard of 10 × 7 squares (9 × 6 inner corners) in a white margin, as a square pad
/// texture; returns it and the side of one square as a fraction of the texture.
fn chessboard_texture(side_px: u32) -> (GrayImage, f64) {
    let square_px = side_px / 12;
    let (w, h) = (10 * square_px, 7 * square_px);
    let (x0, y0) = ((side_px - w) / 2, (side_px - h) / 2);
    let mut pixels = vec![235u8; (side_px * side_px) as usize];
    for y in y0..y0 + h {
        for x in x0..x0 + w {
            if ((x - x0) / square_px + (y - y0) / square_px).is_multiple_of(2) {
                pixels[(y * side_px + x) as usize] = 25;
            }
        }
    }
    let image = GrayImage {
        width_px: side_px,
        height_px: side_px,
        pixels,
    };
    (image, square_px as f64 / side_px as f64)
}

/// Writes `n` views of the chessboard through `camera` into `dir` as PNGs: tilted up to
/// about 35°, at 0.8–1.5 m, all over the image.
fn render_chessboards(camera: CameraModel, dir: &Path, n: usize) -> f64 {
    let (texture, square_fraction) = chessboard_texture(1200);
    render_boards(camera, &texture, square_fraction, dir, n)
}

/// Writes `n` views of `texture` (a board whose squares are `square_fraction` of its side)
/// through `camera` into `dir`, as [`render_chessboards`]; returns the side of a square, m.
fn render_boards(
    camera: CameraModel,
    texture: &GrayImage,
    square_fraction: f64,
    dir: &Path,
    n: usize,
) -> f64 {
    let board_side_m = 0.6;
    let config = RenderConfig {
        noise_sigma: 1.0,
        ..RenderConfig::default()
    };
    let mut renderer = Renderer::new(camera, texture, board_side_m, config).unwrap();
    // A small deterministic generator: the same views every run.
    let mut state = 0x9e37_79b9_7f4a_7c15_u64;
    let mut uniform = |lo: f64, hi: f64| {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        lo + (hi - lo) * ((state >> 11) as f64 / (1u64 << 53) as f64)
    };
    let mut written = 0;
    let mut k = 0u64;
    while written < n && k < 40 * n as u64 {
        k += 1;
        let height_m = uniform(0.7, 1.3);
        let (roll, pitch, yaw) = (uniform(-0.6, 0.6), uniform(-0.6, 0.6), uniform(-3.1, 3.1));
        let view = View {
            camera_position_ned_m: [uniform(-0.5, 0.5), uniform(-0.5, 0.5), -height_m],
            body_to_ned: body_to_ned_from_euler(roll, pitch, yaw),
            ..View::level([0.0, 0.0, -height_m], 0.0)
        };
        let (image, _) = renderer.render_image(&view, k).unwrap();
        let path = dir.join(format!("view{k:03}.png"));
        let mat = opencv::core::Mat::new_rows_cols_with_data(
            image.height_px as i32,
            image.width_px as i32,
            &image.pixels,
        )
        .unwrap();
        assert!(opencv::imgcodecs::imwrite_def(&path, &mat).unwrap());
        written += 1;
    }
    square_fraction * board_side_m
}

/// OpenCV's 9 × 6 chessboard with squares of `square_m`.
fn chessboard_9x6(square_m: f64) -> CalibrateOptions {
    CalibrateOptions {
        board: BoardSize {
            columns: 9,
            rows: 6,
        },
        square_m,
        max_edge_px: 4.0,
        kind: BoardKind::Chessboard,
    }
}

/// The files in `dir`, in name order.
fn files_in(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
}

#[test]
fn calibrate_recovers_the_lens_it_rendered_through() {
    let truth = wide_angle();
    let dir = tempfile::tempdir().unwrap();
    let square_m = render_chessboards(truth, dir.path(), 40);
    let files = files_in(dir.path());
    let options = chessboard_9x6(square_m);
    let cal = calibrate_files(&files, &options).unwrap();
    let mut report = Vec::new();
    cal.write_report(&mut report).unwrap();
    eprintln!("{}", String::from_utf8_lossy(&report));
    eprintln!(
        "fx {:.2} fy {:.2} cx {:.2} cy {:.2} k {:?} rms {:.3} px ({} used)",
        cal.fx, cal.fy, cal.cx, cal.cy, cal.distortion, cal.rms_px, cal.views_used
    );
    assert!(cal.views_used >= 10, "{} views used", cal.views_used);
    let [fx, fy] = [truth.focal_x_px(), truth.focal_y_px()];
    let [cx, cy] = truth.principal_point_px();
    assert!((cal.fx / fx - 1.0).abs() < 0.01, "fx {} vs {fx}", cal.fx);
    assert!((cal.fy / fy - 1.0).abs() < 0.01, "fy {} vs {fy}", cal.fy);
    assert!((cal.cx - cx).abs() < 3.0, "cx {} vs {cx}", cal.cx);
    assert!((cal.cy - cy).abs() < 3.0, "cy {} vs {cy}", cal.cy);
    assert!(cal.rms_px <= 0.5, "rms {}", cal.rms_px);
    // The lens itself: the same distortion where it matters, at the image's corners.
    let found = cal.camera_model(&truth);
    for corner in [[0.0, 0.0], [639.0, 0.0], [639.0, 479.0], [0.0, 479.0]] {
        let a = truth.undistort_px(corner).unwrap();
        let b = found.undistort_px(corner).unwrap();
        let off = (a[0] - b[0]).hypot(a[1] - b[1]);
        assert!(off < 3.0, "corner {corner:?}: ideal pixel {off:.2} px off");
    }
}

#[test]
fn calibrate_names_the_files_it_cannot_use() {
    let dir = tempfile::tempdir().unwrap();
    let blank = opencv::core::Mat::new_rows_cols_with_default(
        480,
        640,
        opencv::core::CV_8UC1,
        opencv::core::Scalar::all(128.0),
    )
    .unwrap();
    let small = opencv::core::Mat::new_rows_cols_with_default(
        240,
        320,
        opencv::core::CV_8UC1,
        opencv::core::Scalar::all(128.0),
    )
    .unwrap();
    let (a, b, c) = (
        dir.path().join("a.png"),
        dir.path().join("b.png"),
        dir.path().join("c.png"),
    );
    assert!(opencv::imgcodecs::imwrite_def(&a, &blank).unwrap());
    assert!(opencv::imgcodecs::imwrite_def(&b, &blank).unwrap());
    assert!(opencv::imgcodecs::imwrite_def(&c, &small).unwrap());
    let options = chessboard_9x6(0.025);
    // No board anywhere: each file named with its reason.
    let err = format!(
        "{:#}",
        calibrate_files(&[a.clone(), b.clone()], &options).unwrap_err()
    );
    assert!(
        err.contains("a.png: no 9x6 chessboard found") && err.contains("b.png"),
        "{err}"
    );
    // Sizes that differ: both files and both sizes named.
    let err = format!("{:#}", calibrate_files(&[a, c], &options).unwrap_err());
    assert!(
        err.contains("c.png is 320x240") && err.contains("a.png is 640x480"),
        "{err}"
    );
}

/// OpenCV's own sample photographs of a 9 × 6 board (left01–left14.jpg, shipped in Debian's
/// opencv-doc; scripts/setup unpacks them into .cache/opencv-samples).
fn opencv_samples() -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("TOUCHDOWN_OPENCV_SAMPLES").map(PathBuf::from),
        Some(root().join(".cache/opencv-samples")),
        Some(PathBuf::from("/usr/share/doc/opencv-doc/examples/data")),
    ];
    candidates
        .into_iter()
        .flatten()
        .find(|d| d.join("left01.jpg").is_file())
}

#[test]
fn calibrate_agrees_with_the_published_result_on_real_photographs() {
    let Some(dir) = opencv_samples() else {
        eprintln!(
            "skipped: OpenCV's sample photographs left01–14.jpg are not here (scripts/setup \
             unpacks them into .cache/opencv-samples; or set TOUCHDOWN_OPENCV_SAMPLES)"
        );
        return;
    };
    // Through the command line, as a user runs it, with quoted patterns.
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_touchdown"))
        .args([
            "calibrate",
            "--board",
            "9x6",
            "--square-m",
            "0.025",
            "--json",
        ])
        .arg(format!("{}/left0*.jpg", dir.display()))
        .arg(format!("{}/left1*.jpg", dir.display()))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    eprintln!("{stdout}");
    let last = stdout.lines().last().unwrap();
    let json: serde_json::Value = serde_json::from_str(last).unwrap();
    let get = |k: &str| json[k].as_f64().unwrap();
    // The OpenCV-Python tutorial's calibration of these photographs
    // (docs.opencv.org, "Camera Calibration"): fx 534.07, fy 534.12, cx 341.53, cy 232.95.
    let (fx, fy, cx, cy) = (
        534.070_883_64,
        534.119_145_95,
        341.534_075_54,
        232.945_652_59,
    );
    assert!((get("fx") / fx - 1.0).abs() < 0.01, "fx {}", get("fx"));
    assert!((get("fy") / fy - 1.0).abs() < 0.01, "fy {}", get("fy"));
    assert!((get("cx") - cx).abs() < 3.0, "cx {}", get("cx"));
    assert!((get("cy") - cy).abs() < 3.0, "cy {}", get("cy"));
    assert!(get("rms_px") <= 0.5, "rms {}", get("rms_px"));
    assert_eq!(json["views_used"].as_u64(), Some(13));
    assert_eq!(json["distortion"].as_array().map(Vec::len), Some(5));
    // k1 is the barrel term every calibration of this lens agrees on: about −0.29.
    let k1 = json["distortion"][0].as_f64().unwrap();
    assert!((-0.33..-0.25).contains(&k1), "k1 {k1}");
    // The [camera] section printed above the JSON loads as a config, lens and all.
    let section: String = stdout
        .lines()
        .skip_while(|l| !l.starts_with("[camera]"))
        .take_while(|l| !l.starts_with('{'))
        .map(|l| format!("{l}\n"))
        .collect();
    let config = Config::from_toml(&section, "calibrated.toml").unwrap();
    assert_eq!(
        config.camera.fx_px,
        Some(get("fx")).map(|v| (v * 1e4).round() / 1e4)
    );
}

/// `--device` reads a camera through OpenCV's videoio, which opens a video file the same way:
/// the rendered chessboards as a Motion-JPEG AVI stand in for a camera here (there is none).
#[cfg(feature = "video-file")]
#[test]
fn calibrate_device_collects_views_from_a_video_stream() {
    use opencv::core::Size;
    use opencv::prelude::{VideoWriterTrait, VideoWriterTraitConst};
    use opencv::videoio;
    let truth = wide_angle();
    let dir = tempfile::tempdir().unwrap();
    let square_m = render_chessboards(truth, dir.path(), 80);
    let files = files_in(dir.path());
    let video = dir.path().join("camera.avi");
    let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut writer = videoio::VideoWriter::new_with_backend(
        video.to_str().unwrap(),
        videoio::CAP_OPENCV_MJPEG,
        fourcc,
        10.0,
        Size::new(640, 480),
        true,
    )
    .unwrap();
    assert!(writer.is_opened().unwrap());
    // Colour frames, as a camera gives (OpenCV 4.6's own MJPEG encoder fails on gray ones).
    for f in &files {
        let image = opencv::imgcodecs::imread(f.to_str().unwrap(), opencv::imgcodecs::IMREAD_COLOR)
            .unwrap();
        writer.write(&image).unwrap();
    }
    writer.release().unwrap();
    let options = chessboard_9x6(square_m);
    let saved = dir.path().join("views");
    let mut progress = Vec::new();
    let cal = tools::calibrate::calibrate_device(
        video.to_str().unwrap(),
        20,
        Some(&saved),
        &options,
        &mut progress,
    )
    .unwrap();
    let progress = String::from_utf8_lossy(&progress);
    eprintln!(
        "from the stream: fx {:.2} fy {:.2} cx {:.2} cy {:.2} rms {:.3} px ({} used)",
        cal.fx, cal.fy, cal.cx, cal.cy, cal.rms_px, cal.views_used
    );
    assert!(progress.contains("accepted 20/20 views"), "{progress}");
    assert!(cal.views_used >= 15, "{}", cal.views_used);
    assert!(
        (cal.fx / truth.focal_x_px() - 1.0).abs() < 0.01,
        "fx {}",
        cal.fx
    );
    assert!(cal.rms_px <= 0.5, "rms {}", cal.rms_px);
    // The accepted views were saved as the user asked.
    let pngs = std::fs::read_dir(&saved).unwrap().count();
    assert!(pngs >= 20, "{pngs} views saved");
    // A stream that ends before enough views: the error names the camera and the count.
    let err = tools::calibrate::calibrate_device(
        video.to_str().unwrap(),
        200,
        None,
        &options,
        &mut Vec::new(),
    )
    .unwrap_err();
    let message = format!("{err:#}");
    assert!(
        message.contains("camera.avi") && message.contains("of 200 views"),
        "{message}"
    );
}

/// A ChArUco board of 7 × 5 squares with 4x4_50 markers, as OpenCV draws it, centred in a
/// white square texture; returns it and the side of one square as a fraction of the texture.
#[cfg(feature = "marker")]
fn charuco_texture(side_px: u32) -> (GrayImage, f64) {
    use opencv::prelude::*;
    let square_px = side_px / 9;
    let markers = detect::MarkerSearch::new(detect::MarkerDictionary::Aruco4x4_50, false).unwrap();
    let mut board = opencv::aruco::CharucoBoard::create(
        7,
        5,
        square_px as f32,
        square_px as f32 * 0.7,
        markers.dictionary(),
    )
    .unwrap();
    let mut drawn = opencv::core::Mat::default();
    let (w, h) = (7 * square_px, 5 * square_px);
    board
        .draw(
            opencv::core::Size::new(w as i32, h as i32),
            &mut drawn,
            0,
            1,
        )
        .unwrap();
    let (x0, y0) = ((side_px - w) / 2, (side_px - h) / 2);
    let mut pixels = vec![235u8; (side_px * side_px) as usize];
    for y in 0..h {
        let row = drawn.at_row::<u8>(y as i32).unwrap();
        for x in 0..w {
            // Printed: black 25, white 235, as the chessboard.
            pixels[((y0 + y) * side_px + x0 + x) as usize] =
                if row[x as usize] > 127 { 235 } else { 25 };
        }
    }
    let image = GrayImage {
        width_px: side_px,
        height_px: side_px,
        pixels,
    };
    (image, square_px as f64 / side_px as f64)
}

#[cfg(feature = "marker")]
#[test]
fn calibrate_recovers_the_lens_from_a_charuco_board() {
    let truth = wide_angle();
    let dir = tempfile::tempdir().unwrap();
    let (texture, square_fraction) = charuco_texture(1260);
    let square_m = render_boards(truth, &texture, square_fraction, dir.path(), 30);
    let files = files_in(dir.path());
    let options = CalibrateOptions {
        board: BoardSize {
            columns: 7,
            rows: 5,
        },
        square_m,
        max_edge_px: 4.0,
        kind: BoardKind::Charuco {
            dictionary: detect::MarkerDictionary::Aruco4x4_50,
            marker_m: square_m * 0.7,
        },
    };
    let cal = calibrate_files(&files, &options).unwrap();
    eprintln!(
        "ChArUco: fx {:.2} fy {:.2} cx {:.2} cy {:.2} k {:?} rms {:.3} px ({} used, {} rejected), \
         coverage {:.0} %",
        cal.fx,
        cal.fy,
        cal.cx,
        cal.cy,
        cal.distortion,
        cal.rms_px,
        cal.views_used,
        cal.views_rejected,
        cal.coverage * 100.0
    );
    assert!(cal.views_used >= 10, "{} views used", cal.views_used);
    assert!(
        (cal.fx / truth.focal_x_px() - 1.0).abs() < 0.01,
        "fx {}",
        cal.fx
    );
    assert!(
        (cal.fy / truth.focal_y_px() - 1.0).abs() < 0.01,
        "fy {}",
        cal.fy
    );
    let [cx, cy] = truth.principal_point_px();
    assert!(
        (cal.cx - cx).abs() < 3.0 && (cal.cy - cy).abs() < 3.0,
        "{} {}",
        cal.cx,
        cal.cy
    );
    assert!(cal.rms_px <= 0.5, "rms {}", cal.rms_px);
    assert!(
        cal.camera_toml().contains("ChArUco board (4x4_50"),
        "{}",
        cal.camera_toml()
    );
    // A view without the board's markers is rejected with that reason.
    let blank = dir.path().join("blank.png");
    let grey = opencv::core::Mat::new_rows_cols_with_default(
        480,
        640,
        opencv::core::CV_8UC1,
        opencv::core::Scalar::all(128.0),
    )
    .unwrap();
    assert!(opencv::imgcodecs::imwrite_def(blank.to_str().unwrap(), &grey).unwrap());
    let mut with_blank = files.clone();
    with_blank.push(blank);
    let cal = calibrate_files(&with_blank, &options).unwrap();
    assert!(
        cal.rejected
            .iter()
            .any(|r| r.file.ends_with("blank.png") && r.reason.contains("no 4x4_50 markers")),
        "{:?}",
        cal.rejected
    );
}
