//! `touchdown camera` publishes what it captures on iceoryx2: here from a video file (no camera
//! on this machine), read back by a subscriber in this process.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;
use std::time::{Duration, Instant};

use msgs::PixelFormat;
use opencv::core::{Mat, Scalar, Size};
use opencv::prelude::*;
use opencv::{imgproc, videoio};

fn write_video(path: &std::path::Path, frames: i32) {
    let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut writer = videoio::VideoWriter::new_with_backend(
        path.to_str().unwrap(),
        videoio::CAP_OPENCV_MJPEG,
        fourcc,
        10.0,
        Size::new(320, 240),
        true,
    )
    .unwrap();
    assert!(writer.is_opened().unwrap());
    for i in 0..frames {
        let mut frame =
            Mat::new_rows_cols_with_default(240, 320, opencv::core::CV_8UC3, Scalar::all(40.0))
                .unwrap();
        // A bright square that moves: each frame differs.
        let r = opencv::core::Rect::new(20 + 10 * i, 60, 80, 80);
        imgproc::rectangle(&mut frame, r, Scalar::all(230.0), -1, imgproc::LINE_8, 0).unwrap();
        writer.write(&frame).unwrap();
    }
    writer.release().unwrap();
}

#[test]
fn a_video_file_is_published_frame_by_frame() {
    let dir = tempfile::tempdir().unwrap();
    let video = dir.path().join("pad.avi");
    write_video(&video, 8);
    let prefix = format!("tdcam{}", std::process::id());
    let bus = bus::Bus::open_namespaced("camera-test", &prefix).unwrap();
    let mut frames = bus.frame_subscriber(bus::CAMERA).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_touchdown"))
        .args([
            "camera",
            "--device",
            video.to_str().unwrap(),
            "--width",
            "160",
            "--height",
            "120",
            "--rate-hz",
            "20",
            "--bus-prefix",
            &prefix,
            "--json",
        ])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut got = Vec::new();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(20) {
        if let Some(f) = frames.receive_timeout(Duration::from_millis(100)).unwrap() {
            // Resized to the requested size, gray, stamped on the monotonic clock.
            assert_eq!((f.width_px(), f.height_px()), (160, 120));
            assert_eq!(f.format(), PixelFormat::Gray8);
            assert!(f.t_ns() > 0);
            let bright = f.pixels().iter().filter(|&&p| p > 128).count();
            got.push((f.sequence(), f.t_ns(), bright));
        }
        if child.try_wait().unwrap().is_some() && got.len() >= 8 {
            break;
        }
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(summary["frames"], 8, "{summary}");
    assert_eq!(summary["native_size_px"], serde_json::json!([320, 240]));
    assert!(got.len() >= 6, "received {} of 8 frames", got.len());
    for w in got.windows(2) {
        assert!(w[1].0 > w[0].0 && w[1].1 > w[0].1, "{got:?}");
    }
    // The square (80×80 of 320×240, so 40×40 at half size) is in every frame.
    assert!(got.iter().all(|g| (1400..=1800).contains(&g.2)), "{got:?}");
}

#[test]
fn a_missing_camera_is_a_clear_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_touchdown"))
        .args([
            "camera",
            "--device",
            "/nonexistent/video.avi",
            "--frames",
            "1",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/video.avi"), "{err}");
}

#[test]
fn a_device_that_is_missing_or_not_a_camera_is_a_clear_error() {
    for (device, expected) in [
        ("/dev/video-touchdown-missing", "cannot open the camera"),
        ("/dev/null", "is not a V4L2 device"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_touchdown"))
            .args(["camera", "--device", device, "--frames", "1"])
            .output()
            .unwrap();
        assert!(!out.status.success(), "{device}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(device) && err.contains(expected),
            "{device}: {err}"
        );
    }
}
