//! The paper's own Gazebo frame, against the ground truth in ../shared/fixtures/README.md.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use detect::{Detector, DetectorConfig, DetectorKind, Frame, PadTemplate};
use opencv::imgcodecs;
use opencv::prelude::*;

fn fixtures() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures");
    if dir.join("gazebo_frame_640x478.png").is_file() && dir.join("pad_conejo.png").is_file() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED: {} is absent (it sits beside the project, not in it)",
            dir.display()
        );
        None
    }
}

const TRUE_CENTRE: [f64; 2] = [242.3, 133.9];
const TRUE_THETA_DEG: f64 = -37.2;

fn detect_fixture(kind: DetectorKind) -> Option<detect::Detection> {
    let dir = fixtures()?;
    let template = PadTemplate::from_file(dir.join("pad_conejo.png"), 0.9).unwrap();
    let config = DetectorConfig {
        kind,
        ..DetectorConfig::default()
    };
    let mut det = Detector::new(&template, config).unwrap();
    let path = dir.join("gazebo_frame_640x478.png");
    let img = imgcodecs::imread(path.to_str().unwrap(), imgcodecs::IMREAD_COLOR).unwrap();
    assert_eq!((img.cols(), img.rows()), (640, 478));
    let bytes = img.data_bytes().unwrap();
    let frame = Frame::packed(bytes, 640, 478, msgs::PixelFormat::Bgr8).unwrap();
    Some(det.detect(&frame, 0).unwrap())
}

#[test]
fn sift_finds_the_gazebo_pad_within_a_pixel() {
    let Some(d) = detect_fixture(DetectorKind::Sift) else {
        return;
    };
    let obs = d.outcome.unwrap_or_else(|m| panic!("missed: {m}"));
    let err = (obs.centre_px[0] - TRUE_CENTRE[0]).hypot(obs.centre_px[1] - TRUE_CENTRE[1]);
    eprintln!(
        "centre {:?} (error {err:.2} px), θ {:.2}°, {} inliers, side {:.1} px",
        obs.centre_px, obs.theta_deg, obs.inliers, obs.width_px
    );
    assert!(err < 1.0, "centre off by {err:.2} px");
    let dtheta = detect::geometry::wrap_angle_deg(obs.theta_deg - TRUE_THETA_DEG, 90.0);
    assert!(
        dtheta.abs() < 1.0,
        "θ {} vs {TRUE_THETA_DEG}",
        obs.theta_deg
    );
    assert!((obs.width_px - 82.6).abs() < 2.0 && (obs.height_px - 82.6).abs() < 2.0);
}

#[test]
fn the_other_detectors_do_not_report_a_wrong_pad() {
    // ORB, BRISK and AKAZE are weaker on this small, low-texture view; each either finds the
    // pad near the truth or reports a miss with a reason, never a pad elsewhere.
    for kind in [DetectorKind::Orb, DetectorKind::Brisk, DetectorKind::Akaze] {
        let Some(d) = detect_fixture(kind) else {
            return;
        };
        match d.outcome {
            Ok(obs) => {
                let err =
                    (obs.centre_px[0] - TRUE_CENTRE[0]).hypot(obs.centre_px[1] - TRUE_CENTRE[1]);
                eprintln!("{kind:?}: centre error {err:.2} px");
                assert!(err < 5.0, "{kind:?}: a pad {err:.1} px from the truth");
            }
            Err(miss) => eprintln!("{kind:?}: miss ({miss})"),
        }
    }
}

/// The pure-Rust PNG reader the flight build uses gives exactly the pixels OpenCV's imread
/// gives, for both fixtures (RGBA PNGs).
#[test]
fn png_reader_matches_opencv_imread_bit_for_bit() {
    let Some(dir) = fixtures() else { return };
    for name in ["pad_conejo.png", "gazebo_frame_640x478.png"] {
        let path = dir.join(name);
        let ours = detect::image_file::read(&path, 8192).unwrap();
        let theirs =
            imgcodecs::imread(path.to_str().unwrap(), imgcodecs::IMREAD_UNCHANGED).unwrap();
        assert_eq!(
            (ours.cols(), ours.rows(), ours.typ()),
            (theirs.cols(), theirs.rows(), theirs.typ()),
            "{name}"
        );
        assert!(
            ours.data_bytes().unwrap() == theirs.data_bytes().unwrap(),
            "{name}: pixels differ"
        );
    }
}
