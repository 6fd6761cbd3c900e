//! Detection on synthetic scenes with known ground truth (see `detect::scene`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use detect::scene::{PadPose, SceneSpec, render};
use detect::{Detector, DetectorConfig, DetectorKind, Miss, PadTemplate, RoiHint};

fn sift() -> Detector {
    let template = PadTemplate::generated(512, 0.9).unwrap();
    Detector::new(&template, DetectorConfig::default()).unwrap()
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// A frame big enough to hold the pad at any rotation and tilt.
fn frame_for(size_px: f64) -> (u32, u32) {
    let side = (size_px * 1.75).max(480.0);
    ((side * 4.0 / 3.0) as u32, side as u32)
}

#[test]
fn sift_centre_within_one_pixel_across_rotation_size_and_tilt() {
    let mut det = sift();
    let mut worst = (0.0, String::new());
    let mut min_correlation = f64::INFINITY;
    let mut seed = 10;
    for size in [40.0, 60.0, 100.0, 200.0, 400.0] {
        for yaw in (0..360).step_by(30) {
            for (tilt, axis) in [(0.0, 0.0), (15.0, 30.0), (30.0, 110.0)] {
                seed += 1;
                let (w, h) = frame_for(size);
                let mut pose = PadPose::centred(w, h, size);
                // Off centre, so the test does not lean on symmetry of the frame.
                pose.centre_px[0] +=
                    0.13 * w as f64 * ((seed % 3) as f64 - 1.0) * (1.0 - size / 500.0);
                pose.yaw_deg = yaw as f64 + 7.0;
                pose.tilt_deg = tilt;
                pose.tilt_axis_deg = axis;
                let mut spec = SceneSpec::new(w, h, Some(pose));
                spec.seed = seed;
                let scene = render(&spec, None).unwrap();
                let got = det.detect(&scene.frame().unwrap(), 0).unwrap();
                let case = format!("size {size} yaw {yaw} tilt {tilt}");
                let obs = got
                    .outcome
                    .unwrap_or_else(|m| panic!("{case}: missed: {m}"));
                let err = dist(obs.centre_px, scene.centre_px.unwrap());
                assert!(err < 1.0, "{case}: centre off by {err:.2} px");
                // Corner identity: each corner lands nearest its own true corner, whatever the yaw.
                let truth = scene.corners_px.unwrap();
                for (k, corner) in obs.corners_px.iter().enumerate() {
                    let nearest = (0..4)
                        .min_by(|&a, &b| {
                            dist(*corner, truth[a]).total_cmp(&dist(*corner, truth[b]))
                        })
                        .unwrap();
                    assert_eq!(
                        nearest, k,
                        "{case}: corner {k} is nearest true corner {nearest}"
                    );
                }
                min_correlation = min_correlation.min(got.correlation.unwrap());
                if err > worst.0 {
                    worst = (err, case);
                }
            }
        }
    }
    eprintln!(
        "worst centre error {:.3} px at {}; lowest correlation {min_correlation:.2}",
        worst.0, worst.1
    );
}

#[test]
fn theta_follows_yaw_wrapped_to_plus_minus_45() {
    let mut det = sift();
    for yaw in [
        -170.0, -100.0, -44.0, -10.0, 0.0, 30.0, 44.0, 46.0, 95.0, 179.0,
    ] {
        let mut pose = PadPose::centred(640, 480, 150.0);
        pose.yaw_deg = yaw;
        let scene = render(&SceneSpec::new(640, 480, Some(pose)), None).unwrap();
        let obs = det
            .detect(&scene.frame().unwrap(), 0)
            .unwrap()
            .outcome
            .unwrap();
        let expect = detect::geometry::wrap_angle_deg(yaw, 90.0);
        let diff = detect::geometry::wrap_angle_deg(obs.theta_deg - expect, 90.0).abs();
        assert!(
            diff < 0.5,
            "yaw {yaw}: θ {} expected {expect}",
            obs.theta_deg
        );
        assert!((-45.0..45.0).contains(&obs.theta_deg));
    }
}

fn assert_miss(det: &mut Detector, spec: &SceneSpec, what: &str) -> Miss {
    let scene = render(spec, None).unwrap();
    let got = det.detect(&scene.frame().unwrap(), 0).unwrap();
    match got.outcome {
        Ok(obs) => panic!("{what}: reported a pad at {:?}", obs.centre_px),
        Err(miss) => {
            assert!(!miss.to_string().is_empty());
            miss
        }
    }
}

#[test]
fn mirrored_pad_is_rejected() {
    let mut det = sift();
    for yaw in [0.0, 37.0, 120.0] {
        let mut pose = PadPose::centred(640, 480, 180.0);
        pose.yaw_deg = yaw;
        let mut spec = SceneSpec::new(640, 480, Some(pose));
        spec.mirrored = true;
        let miss = assert_miss(&mut det, &spec, "mirrored pad");
        eprintln!("mirrored at {yaw}°: {miss}");
    }
}

#[test]
fn blank_frame_has_no_features() {
    let mut det = sift();
    let mut spec = SceneSpec::new(640, 480, None);
    spec.noise_sigma = 0.0;
    let blank = vec![128u8; 640 * 480];
    let frame = detect::Frame::packed(&blank, 640, 480, msgs::PixelFormat::Gray8).unwrap();
    let got = det.detect(&frame, 0).unwrap();
    assert!(
        matches!(got.outcome, Err(Miss::NoFeatures { .. })),
        "{:?}",
        got.outcome
    );
    // Grass without a pad: features, but not the pad.
    let miss = assert_miss(&mut det, &spec, "grass only");
    assert_ne!(miss.code(), "no_features");
}

#[test]
fn random_noise_frames_never_give_a_pad() {
    let mut det = sift();
    for seed in 0..6 {
        let mut spec = SceneSpec::new(640, 480, None);
        spec.pure_noise = true;
        spec.seed = seed;
        spec.blur_sigma_px = [0.0, 1.0, 2.0][seed as usize % 3];
        assert_miss(&mut det, &spec, &format!("noise seed {seed}"));
    }
}

#[test]
fn a_pad_partly_out_of_frame_is_found_and_half_out_a_miss() {
    // By default a pad with corners outside the frame is accepted (its centre extrapolated
    // from the visible part, which the homography does well): a vehicle a little off the pad
    // in the last metre, or blown aside, keeps its view. With `allow_partial = false` it is a
    // miss with a reason, and half out it fails the appearance check either way.
    let mut det = sift();
    let template = PadTemplate::generated(512, 0.9).unwrap();
    let mut whole_only = DetectorConfig::default();
    whole_only.sanity.allow_partial = false;
    let mut strict = Detector::new(&template, whole_only).unwrap();
    // A fifth of the pad out of the frame (its side is 200 px), on three edges.
    for (cx, cy) in [(580.0, 240.0), (60.0, 200.0), (320.0, 420.0)] {
        let mut pose = PadPose::centred(640, 480, 200.0);
        pose.centre_px = [cx, cy];
        pose.yaw_deg = 20.0;
        let spec = SceneSpec::new(640, 480, Some(pose));
        let scene = render(&spec, None).unwrap();
        let got = det.detect(&scene.frame().unwrap(), 0).unwrap().outcome;
        let obs = got.unwrap_or_else(|m| panic!("a fifth out at ({cx}, {cy}): missed: {m}"));
        let e = dist(obs.centre_px, [cx, cy]);
        eprintln!("a fifth out at ({cx}, {cy}): found {e:.2} px from the truth");
        assert!(e < 3.0, "a fifth out at ({cx}, {cy}): {e:.2} px off");
        let miss = assert_miss(&mut strict, &spec, "partly out, whole pads only");
        eprintln!("  whole pads only: {miss}");
    }
    for (cx, cy) in [(640.0, 240.0), (0.0, 200.0), (320.0, 470.0)] {
        let mut pose = PadPose::centred(640, 480, 200.0);
        pose.centre_px = [cx, cy];
        pose.yaw_deg = 20.0;
        // Half out: found where it is, or a miss with its reason; never a pad elsewhere.
        let scene = render(&SceneSpec::new(640, 480, Some(pose)), None).unwrap();
        match det.detect(&scene.frame().unwrap(), 0).unwrap().outcome {
            Ok(obs) => {
                let e = dist(obs.centre_px, [cx, cy]);
                eprintln!("half out at ({cx}, {cy}): found {e:.2} px from the truth");
                assert!(e < 3.0, "half out at ({cx}, {cy}): {e:.2} px off");
            }
            Err(miss) => {
                eprintln!("half out at ({cx}, {cy}): {miss}");
                assert!(!miss.to_string().is_empty());
            }
        }
    }
}

#[test]
fn every_detector_finds_a_large_pad() {
    let template = PadTemplate::generated(512, 0.9).unwrap();
    let mut pose = PadPose::centred(640, 480, 220.0);
    pose.yaw_deg = 25.0;
    pose.tilt_deg = 10.0;
    let scene = render(&SceneSpec::new(640, 480, Some(pose)), None).unwrap();
    for kind in DetectorKind::ALL {
        let config = DetectorConfig {
            kind,
            ..DetectorConfig::default()
        };
        let mut det = Detector::new(&template, config).unwrap();
        let obs = det
            .detect(&scene.frame().unwrap(), 0)
            .unwrap()
            .outcome
            .unwrap_or_else(|m| panic!("{kind:?}: {m}"));
        let err = dist(obs.centre_px, scene.centre_px.unwrap());
        assert!(err < 3.0, "{kind:?}: centre off by {err:.2} px");
    }
}

#[test]
fn roi_search_matches_full_frame_and_falls_back() {
    let mut det = sift();
    let mut pose = PadPose::centred(640, 480, 90.0);
    pose.centre_px = [250.0, 140.0];
    pose.yaw_deg = -37.0;
    let scene = render(&SceneSpec::new(640, 480, Some(pose)), None).unwrap();
    let frame = scene.frame().unwrap();
    let full = det.detect(&frame, 0).unwrap();
    let full_obs = full.outcome.unwrap();
    let hint = RoiHint {
        centre_px: [full_obs.centre_px[0] + 8.0, full_obs.centre_px[1] - 5.0],
        size_px: 90.0,
    };
    let roi = det.detect_with_hint(&frame, 0, Some(hint)).unwrap();
    assert!(roi.used_roi && !roi.fell_back);
    assert!(roi.region.width < 640 && roi.region.height < 480);
    let roi_obs = roi.outcome.unwrap();
    assert!(
        dist(roi_obs.centre_px, full_obs.centre_px) < 1.0,
        "ROI moved the centre"
    );
    // A hint far from the pad misses in the window and finds it in the full frame.
    let wrong = RoiHint {
        centre_px: [560.0, 400.0],
        size_px: 90.0,
    };
    let fb = det.detect_with_hint(&frame, 0, Some(wrong)).unwrap();
    assert!(fb.used_roi && fb.fell_back);
    assert!(dist(fb.outcome.unwrap().centre_px, full_obs.centre_px) < 1e-6);
}

#[test]
fn colour_frames_with_stride_give_the_gray_result() {
    let mut det = sift();
    let mut pose = PadPose::centred(640, 480, 120.0);
    pose.yaw_deg = 12.0;
    let scene = render(&SceneSpec::new(640, 480, Some(pose)), None).unwrap();
    let gray = det
        .detect(&scene.frame().unwrap(), 5)
        .unwrap()
        .outcome
        .unwrap();
    let stride = 640 * 3 + 64;
    let mut rgb = vec![0u8; stride * 480];
    for y in 0..480 {
        for x in 0..640 {
            let v = scene.pixels[y * 640 + x];
            rgb[y * stride + x * 3..y * stride + x * 3 + 3].copy_from_slice(&[v, v, v]);
        }
    }
    for format in [msgs::PixelFormat::Rgb8, msgs::PixelFormat::Bgr8] {
        let frame = detect::Frame::new(&rgb, 640, 480, stride, format).unwrap();
        let obs = det.detect(&frame, 5).unwrap().outcome.unwrap();
        assert_eq!(obs, gray, "{format:?}");
    }
    // Short buffers and strides are errors, not crashes.
    assert!(detect::Frame::new(&rgb[..1000], 640, 480, stride, msgs::PixelFormat::Rgb8).is_err());
    assert!(detect::Frame::new(&rgb, 640, 480, 100, msgs::PixelFormat::Rgb8).is_err());
    assert!(detect::Frame::new(&rgb, 0, 480, stride, msgs::PixelFormat::Rgb8).is_err());
}

#[test]
fn same_frame_same_answer() {
    let mut det = sift();
    let mut pose = PadPose::centred(640, 480, 100.0);
    pose.yaw_deg = 33.0;
    let scene = render(&SceneSpec::new(640, 480, Some(pose)), None).unwrap();
    let a = det.detect(&scene.frame().unwrap(), 1).unwrap();
    let b = det.detect(&scene.frame().unwrap(), 1).unwrap();
    assert_eq!(a, b);
}

#[test]
fn a_large_pad_is_found_in_a_reduced_window_to_a_pixel() {
    let mut det = sift();
    for (size, centre, seed) in [
        (150.0, [331.0, 241.0], 41),
        (230.0, [305.3, 250.7], 42),
        (300.0, [318.0, 236.0], 43),
    ] {
        let mut pose = PadPose::centred(640, 480, size);
        pose.centre_px = centre;
        pose.yaw_deg = 17.0;
        let mut spec = SceneSpec::new(640, 480, Some(pose));
        spec.seed = seed;
        let scene = render(&spec, None).unwrap();
        // An odd-sized window: the reduction does not divide it evenly.
        let hint = RoiHint {
            centre_px: [centre[0] + 3.3, centre[1] - 2.1],
            size_px: size + 1.7,
        };
        let d = det
            .detect_with_hint(&scene.frame().unwrap(), 0, Some(hint))
            .unwrap();
        assert!(
            d.used_roi && !d.fell_back && d.scale > 1,
            "size {size}: {d:?}"
        );
        let obs = d.outcome.unwrap();
        let err = dist(obs.centre_px, scene.centre_px.unwrap());
        assert!(
            err < 1.0,
            "size {size} at scale {}: centre off by {err:.2} px",
            d.scale
        );
    }
}

#[test]
fn absurd_strides_are_errors_not_overflows() {
    let data = [0u8; 16];
    assert!(detect::Frame::new(&data, 4, 4, usize::MAX / 2, msgs::PixelFormat::Gray8).is_err());
}

/// A search taken in tiles (a third of SIFT's peak memory on a 640×480 frame) finds the pads
/// the whole-frame search finds, as accurately: pads on the tiles' seams, small and large.
#[test]
fn tiled_search_finds_what_the_whole_frame_finds() {
    let template = PadTemplate::generated(512, 0.9).unwrap();
    let mut whole_config = DetectorConfig::default();
    whole_config.sift.tile_px = 0;
    let mut whole = Detector::new(&template, whole_config).unwrap();
    let mut tiled = sift();
    assert_eq!(
        tiled.config().sift.tile_px,
        320,
        "the default tiles a 640×480 frame 2×2"
    );
    let cases = [
        ([320.0, 240.0], 32.0, 10.0),  // small, on the crossing of both seams
        ([320.0, 120.0], 60.0, 55.0),  // on the vertical seam
        ([150.0, 240.0], 90.0, 20.0),  // on the horizontal seam
        ([200.0, 150.0], 45.0, 0.0),   // inside one tile
        ([330.0, 250.0], 260.0, 33.0), // larger than a tile
    ];
    for (i, (centre_px, size_px, yaw_deg)) in cases.into_iter().enumerate() {
        let pose = PadPose {
            centre_px,
            size_px,
            yaw_deg,
            tilt_deg: 15.0,
            tilt_axis_deg: 30.0,
        };
        let mut spec = SceneSpec::new(640, 480, Some(pose));
        spec.seed = 40 + i as u64;
        let scene = render(&spec, None).unwrap();
        let truth = scene.centre_px.unwrap();
        let w = whole.detect(&scene.frame().unwrap(), 0).unwrap();
        let t = tiled.detect(&scene.frame().unwrap(), 0).unwrap();
        let case = format!("{size_px} px at {centre_px:?}");
        let (wo, to) = (w.outcome.unwrap(), t.outcome.expect(&case));
        let (we, te) = (dist(wo.centre_px, truth), dist(to.centre_px, truth));
        assert!(
            te < 0.6 && te < we + 0.1,
            "{case}: tiled {te:.3} px, whole {we:.3} px"
        );
        // Nearly the same keypoints: only the coarsest scales and the seams differ.
        let ratio = t.keypoints as f64 / w.keypoints as f64;
        assert!(
            (0.9..1.1).contains(&ratio),
            "{case}: {} vs {} keypoints",
            t.keypoints,
            w.keypoints
        );
    }
    // A pad-less frame stays pad-less.
    let empty = render(&SceneSpec::new(640, 480, None), None).unwrap();
    assert!(
        tiled
            .detect(&empty.frame().unwrap(), 0)
            .unwrap()
            .outcome
            .is_err()
    );
}

#[test]
fn tile_sizes_that_are_mostly_margin_are_refused() {
    for (tile_px, ok) in [
        (0, true),
        (64, true),
        (320, true),
        (10, false),
        (u32::MAX, false),
    ] {
        let mut config = DetectorConfig::default();
        config.sift.tile_px = tile_px;
        let result = config.validate();
        assert_eq!(result.is_ok(), ok, "tile_px {tile_px}: {result:?}");
        if let Err(e) = result {
            assert!(e.to_string().contains("tile_px"), "{e}");
        }
    }
}
