//! The ArUco marker nested in the pad (configs/marker.toml):
//!
//! - the printed pad carries the dictionary's marker, and a frame of the print alone gives the
//!   pad's own corners;
//! - rendered close up, where the pad no longer fits in the frame and the feature detector
//!   misses it, the marker still gives the pad's centre within half a pixel, through a
//!   distorting lens too;
//! - a marker of another id is ignored;
//! - the pipeline fuses the marker with the detector: the track stays locked below the height
//!   at which the pad fills the view.
#![cfg(feature = "marker")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{median, root};
use config::Config;
use detect::{Detector, Frame, MarkerDetector, MarkerMiss, MarkerPattern, MarkerSpec, PadTemplate};
use msgs::{CameraModel, PixelFormat, TrackStatus};
use render::{GrayImage, RenderConfig, Renderer, View};

fn marker_config() -> Config {
    common::config("configs/marker.toml")
}

fn pad_with(spec: &MarkerSpec, side_px: u32) -> GrayImage {
    GrayImage {
        width_px: side_px,
        height_px: side_px,
        pixels: detect::pad::render_pad(side_px, Some(&MarkerPattern::new(spec).unwrap())),
    }
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[test]
fn the_printed_pad_carries_its_marker_and_gives_its_own_corners() {
    let config = marker_config();
    let spec = config.pad.marker.expect("configs/marker.toml has a marker");
    let pattern = MarkerPattern::new(&spec).unwrap();
    assert_eq!(pattern.cells(), 6, "a 4x4 marker and its border");
    // The border is black, the quiet zone around it white.
    let n = 1024usize;
    let pad = pad_with(&spec, n as u32);
    let at = |u: f64, v: f64| pad.pixels[(v * n as f64) as usize * n + (u * n as f64) as usize];
    let cell = spec.side_frac / 6.0;
    let edge = 0.5 - spec.side_frac / 2.0;
    assert!(
        at(edge + cell / 2.0, 0.5) < 40,
        "the marker's border is black"
    );
    assert!(at(edge - cell / 2.0, 0.5) > 200, "its quiet zone is white");
    // The plain pad differs only there.
    let plain = detect::pad::render_default_pad(n as u32);
    let differ = pad
        .pixels
        .iter()
        .zip(&plain)
        .filter(|(a, b)| a.abs_diff(**b) > 30)
        .count();
    let marker_area = (spec.side_frac * n as f64).powi(2) as usize;
    assert!(
        differ > marker_area / 4 && differ < marker_area * 2,
        "{differ}"
    );

    // A camera looking square at the print sees the pad's corners where the image's are.
    let camera = CameraModel {
        width_px: n as u32,
        height_px: n as u32,
        ..CameraModel::default()
    };
    let mut detector = MarkerDetector::new(&spec, &camera, [1024.0, 1024.0], 90.0).unwrap();
    let frame = Frame::packed(&pad.pixels, n as u32, n as u32, PixelFormat::Gray8).unwrap();
    let found = detector.detect(&frame, 7).unwrap();
    let sighting = found.outcome.unwrap();
    assert!(found.other_ids.is_empty());
    let image_corners = detect::geometry::template_corners(n as f64, n as f64);
    for (got, want) in sighting.observation.corners_px.iter().zip(image_corners) {
        assert!(distance(*got, want) < 1.5, "{got:?} for {want:?}");
    }
    assert!(distance(sighting.observation.centre_px, [511.5, 511.5]) < 0.3);
    assert_eq!(sighting.observation.t_ns, 7);
}

/// Close-up views over the pad's centre, at heights where the pad is larger than the frame.
fn close_views() -> Vec<View> {
    let mut views = Vec::new();
    for (i, height_m) in [0.12, 0.18, 0.25, 0.32].into_iter().enumerate() {
        for k in 0..3 {
            let offset = 0.01 * (k as f64 - 1.0);
            views.push(View {
                pad_centre_ned_m: [offset, -0.6 * offset],
                pad_yaw_rad: 0.4 * (i + k) as f64 - 0.6,
                ..View::level([0.0, 0.0, -height_m], 0.0)
            });
        }
    }
    views
}

fn close_up_errors(camera: CameraModel, spec: &MarkerSpec) -> (Vec<f64>, usize) {
    let pad = pad_with(spec, 1024);
    let mut renderer = Renderer::new(camera, &pad, 0.9, RenderConfig::default()).unwrap();
    let template =
        PadTemplate::generated_with_marker(1024, 0.9, Some(&MarkerPattern::new(spec).unwrap()))
            .unwrap();
    let config = marker_config();
    let mut features = Detector::new(&template, config.detector.clone())
        .unwrap()
        .with_lens(&camera)
        .unwrap();
    let mut marker = MarkerDetector::new(spec, &camera, [1024.0, 1024.0], 90.0).unwrap();
    let (mut errors, mut features_found) = (Vec::new(), 0);
    for (seed, view) in close_views().iter().enumerate() {
        let (image, truth) = renderer.render_image(view, seed as u64).unwrap();
        assert!(
            !truth.in_view,
            "the pad is larger than the frame at {view:?}"
        );
        let frame = Frame::packed(
            &image.pixels,
            image.width_px,
            image.height_px,
            PixelFormat::Gray8,
        )
        .unwrap();
        if features.detect(&frame, 0).unwrap().outcome.is_ok() {
            features_found += 1;
        }
        let sighting = marker
            .detect(&frame, 0)
            .unwrap()
            .outcome
            .unwrap_or_else(|m| panic!("{view:?}: {m}"));
        errors.push(distance(sighting.observation.centre_px, truth.centre_px));
        let theta_error =
            msgs::wrap_angle_deg(sighting.observation.theta_deg - truth.theta_deg, 90.0);
        assert!(
            theta_error.abs() < 1.0,
            "θ {theta_error:.2}° off at {view:?}"
        );
    }
    (errors, features_found)
}

#[test]
fn close_up_the_marker_gives_the_pad_centre_where_the_pad_detector_cannot() {
    let config = marker_config();
    let spec = config.pad.marker.unwrap();
    let (errors, features_found) = close_up_errors(config.camera, &spec);
    let worst = errors.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "close up (0.12–0.32 m): marker centre error median {:.3} px, worst {worst:.3} px over \
         {} views; the feature detector found the pad in {features_found}",
        median(errors.clone()),
        errors.len()
    );
    assert!(median(errors.clone()) <= 0.5, "{errors:?}");
    assert!(worst <= 1.5, "{errors:?}");
    assert!(
        features_found * 2 < errors.len(),
        "the close-ups should be beyond the feature detector ({features_found} found)"
    );
}

#[test]
fn through_a_distorting_lens_the_marker_is_in_the_ideal_image() {
    let config = marker_config();
    let spec = config.pad.marker.unwrap();
    let lens = common::config("configs/wide-angle.toml").camera;
    assert!(lens.is_distorted());
    let (errors, _) = close_up_errors(lens, &spec);
    eprintln!(
        "close up through the k1 = −0.3 lens: median {:.3} px",
        median(errors.clone())
    );
    assert!(median(errors.clone()) <= 0.5, "{errors:?}");
}

#[test]
fn a_marker_of_another_id_is_ignored() {
    let config = marker_config();
    let ours = config.pad.marker.unwrap();
    let theirs = MarkerSpec { id: 3, ..ours };
    let pad = pad_with(&theirs, 1024);
    let mut renderer = Renderer::new(config.camera, &pad, 0.9, RenderConfig::default()).unwrap();
    let mut marker = MarkerDetector::new(&ours, &config.camera, [1024.0, 1024.0], 90.0).unwrap();
    let view = View::level([0.0, 0.0, -0.25], 0.0);
    let (image, _) = renderer.render_image(&view, 1).unwrap();
    let frame = Frame::packed(
        &image.pixels,
        image.width_px,
        image.height_px,
        PixelFormat::Gray8,
    )
    .unwrap();
    let found = marker.detect(&frame, 0).unwrap();
    assert_eq!(found.outcome, Err(MarkerMiss::OtherIds { ids: vec![3] }));
    assert_eq!(found.other_ids, vec![3]);
    // And the detector for id 3 does find it there: the marker was in view and readable.
    let mut right = MarkerDetector::new(&theirs, &config.camera, [1024.0, 1024.0], 90.0).unwrap();
    assert!(right.detect(&frame, 0).unwrap().outcome.is_ok());
}

#[test]
fn bad_marker_settings_are_refused_with_their_key() {
    let base = std::fs::read_to_string(root().join("configs/marker.toml")).unwrap();
    for (from, to, key) in [
        ("id = 0 ", "id = 50 ", "pad.marker.id"),
        (
            "side_frac = 0.1 ",
            "side_frac = 0.9 ",
            "pad.marker.side_frac",
        ),
        ("\"4x4_50\"", "\"4x4_51\"", "dictionary"),
    ] {
        let text = base.replace(from, to);
        assert_ne!(text, base, "{from}");
        let err = Config::from_toml(&text, "marker.toml").unwrap_err();
        let message = format!("{err:#}");
        assert!(message.contains(key), "{from} → {message}");
    }
}

/// One lockstep landing of `config` at `seed`: its summary, and per frame the height, whether
/// the track was locked and whether the marker was seen.
fn fly(config: &Config, seed: u64) -> (harness::Summary, Vec<(f64, bool, bool)>) {
    let episode = config.scenario.sample(seed);
    let mut frames = Vec::new();
    let summary = harness::episode::run_observed(
        config,
        &root(),
        &episode,
        None,
        &flight::StopToken::new(),
        |s| {
            frames.push((
                s.progress.height_m,
                s.result.track.status == TrackStatus::Locked,
                s.result
                    .marker
                    .as_ref()
                    .is_some_and(|m| m.observation.is_some()),
            ));
            std::ops::ControlFlow::Continue(())
        },
    )
    .unwrap();
    (summary, frames)
}

#[test]
fn a_landing_with_the_marker_keeps_its_lock_below_the_height_where_the_pad_fills_the_view() {
    // The pad fills the paper camera's 480 px height below 205.5 px × 0.9 m / 480 px = 0.39 m.
    let low = |frames: &[(f64, bool, bool)]| {
        frames
            .iter()
            .filter(|(h, locked, _)| *h < 0.3 && *locked)
            .count()
    };
    let (with, frames) = fly(&marker_config(), 3);
    assert!(with.landed, "{}", with.reason);
    let sightings = frames.iter().filter(|f| f.2).count();
    let (without, plain_frames) = fly(&Config::default(), 3);
    assert!(without.landed, "{}", without.reason);
    eprintln!(
        "seed 3: with the marker {sightings} sightings, {} frames locked below 0.3 m, error \
         {:.1} mm; without it {} frames, error {:.1} mm",
        low(&frames),
        with.error_m * 1000.0,
        low(&plain_frames),
        without.error_m * 1000.0
    );
    assert!(sightings > 3, "{sightings}");
    assert!(low(&frames) >= 2, "{frames:?}");
    assert_eq!(
        low(&plain_frames),
        0,
        "without the marker the last 0.3 m are blind"
    );
}

#[test]
fn grass_and_noise_never_give_a_marker() {
    let config = marker_config();
    let spec = config.pad.marker.unwrap();
    let camera = config.camera;
    let mut marker = MarkerDetector::new(&spec, &camera, [1024.0, 1024.0], 90.0).unwrap();
    let mut searched = 0;
    for seed in 0..20u64 {
        for noise in [false, true] {
            let mut scene = detect::scene::SceneSpec::new(640, 480, None);
            scene.seed = seed;
            scene.pure_noise = noise;
            let scene = detect::scene::render(&scene, None).unwrap();
            let frame = scene.frame().unwrap();
            let found = marker.detect(&frame, 0).unwrap();
            assert!(
                found.outcome.is_err(),
                "seed {seed} noise {noise}: {found:?}"
            );
            searched += 1;
        }
    }
    assert_eq!(searched, 40);
}
