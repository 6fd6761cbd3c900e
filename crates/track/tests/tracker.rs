//! Behaviour of the pad tracker: convergence, coasting, gating, θ wrap, timestamps, config.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{FRAME_10HZ_NS, Rng, gated_tracker, moving_pad, ns_to_s, obs, paper_tracker};
use msgs::{TrackState, TrackStatus};
use serde::Deserialize;
use serde::de::value::{Error as DeError, MapDeserializer};
use track::{PadTracker, TrackError, TrackerConfig, wrap_angle_deg};

fn trace(s: &TrackState) -> f64 {
    s.covariance_diag.iter().sum()
}

/// Steps `tracker` over a moving pad for `frames` frames `interval_ns` apart, from `t0_ns`.
fn track_moving(
    tracker: &mut PadTracker,
    target: &mut common::CvTarget,
    t0_ns: u64,
    interval_ns: u64,
    frames: u64,
) -> (u64, TrackState) {
    let mut last = None;
    let mut t_ns = t0_ns;
    for k in 0..frames {
        t_ns = t0_ns + k * interval_ns;
        let z = target.measure(ns_to_s(t_ns));
        last = Some(tracker.step(t_ns, Some(&obs(t_ns, z))));
    }
    (t_ns, last.unwrap())
}

#[test]
fn first_observation_initialises() {
    let mut tracker = paper_tracker();
    let miss = tracker.step(0, None);
    assert_eq!(miss.status, TrackStatus::Uninitialised);
    assert!(tracker.filter().is_none());
    let z = [100.0, 50.0, 40.0, 41.0, 12.0];
    let s = tracker.step(FRAME_10HZ_NS, Some(&obs(FRAME_10HZ_NS, z)));
    assert_eq!(s.status, TrackStatus::Locked);
    assert_eq!(s.centre_px, [100.0, 50.0]);
    assert_eq!((s.width_px, s.height_px, s.theta_deg), (40.0, 41.0, 12.0));
    assert_eq!(s.velocity, [0.0; 5]);
    assert_eq!(s.covariance_diag, track::PAPER_P0_DIAG);
    assert_eq!(s.since_detection_ns, 0);
    assert_eq!(tracker.stats().initialisations, 1);
}

#[test]
fn converges_on_constant_velocity_target() {
    let mut tracker = paper_tracker();
    let mut target = moving_pad(1);
    let (t_ns, s) = track_moving(&mut tracker, &mut target, 0, FRAME_10HZ_NS, 200);
    let truth = target.truth(ns_to_s(t_ns));
    assert_eq!(s.status, TrackStatus::Locked);
    assert!((s.velocity[0] - 12.0).abs() < 0.1, "vx {}", s.velocity[0]);
    assert!((s.velocity[1] + 7.0).abs() < 0.1, "vy {}", s.velocity[1]);
    assert!((s.centre_px[0] - truth[0]).abs() < 0.05);
    assert!((s.centre_px[1] - truth[1]).abs() < 0.05);
    assert!((s.width_px - truth[2]).abs() < 0.2);
    assert!((s.theta_deg - truth[4]).abs() < 0.2);
    let stats = tracker.stats();
    assert_eq!((stats.accepted, stats.initialisations), (200, 1));
}

#[test]
fn dt_comes_from_timestamps() {
    // At 20 Hz and at 10 Hz the filter must learn the same px/s velocity and predict
    // velocity × real Δt, not × a fixed 0.1 s.
    for interval_ns in [50_000_000u64, FRAME_10HZ_NS, 73_000_000] {
        let mut tracker = paper_tracker();
        let mut target = moving_pad(2);
        let (t_ns, s) = track_moving(&mut tracker, &mut target, 5_000, interval_ns, 400);
        assert!(
            (s.velocity[0] - 12.0).abs() < 0.1,
            "{interval_ns}: {:?}",
            s.velocity
        );
        assert!(
            (s.velocity[1] + 7.0).abs() < 0.1,
            "{interval_ns}: {:?}",
            s.velocity
        );
        let next_ns = t_ns + interval_ns;
        let predicted = tracker.step(next_ns, None);
        let dt_s = interval_ns as f64 / 1e9;
        let expected_x = s.centre_px[0] + s.velocity[0] * dt_s;
        assert!((predicted.centre_px[0] - expected_x).abs() < 1e-9);
        let truth = target.truth(ns_to_s(next_ns));
        assert!((predicted.centre_px[0] - truth[0]).abs() < 0.05);
        assert!((predicted.centre_px[1] - truth[1]).abs() < 0.05);
    }
}

#[test]
fn irregular_frame_intervals_still_converge() {
    let mut tracker = paper_tracker();
    let mut target = moving_pad(3);
    let mut rng = Rng::new(99);
    let mut t_ns = 0u64;
    let mut last = None;
    for _ in 0..300 {
        t_ns += 40_000_000 + (rng.uniform() * 120_000_000.0) as u64;
        let z = target.measure(ns_to_s(t_ns));
        last = Some(tracker.step(t_ns, Some(&obs(t_ns, z))));
    }
    let s = last.unwrap();
    assert!((s.velocity[0] - 12.0).abs() < 0.1, "{:?}", s.velocity);
    assert!((s.velocity[1] + 7.0).abs() < 0.1, "{:?}", s.velocity);
}

#[test]
fn coasting_grows_covariance_then_goes_lost() {
    let mut tracker = paper_tracker();
    let mut target = moving_pad(4);
    let (t_last_ns, locked) = track_moving(&mut tracker, &mut target, 0, FRAME_10HZ_NS, 30);
    let mut prev = locked;
    for k in 1..=15u64 {
        let t_ns = t_last_ns + k * FRAME_10HZ_NS;
        let s = tracker.step(t_ns, None);
        for i in 0..10 {
            assert!(
                s.covariance_diag[i] > prev.covariance_diag[i],
                "frame {k}: P[{i}] did not grow"
            );
        }
        assert!(trace(&s) > trace(&prev));
        assert_eq!(s.since_detection_ns, k * FRAME_10HZ_NS);
        assert_eq!(s.nis, None);
        // coast_time_s = 1.0: Lost once strictly more than 1 s has passed.
        let expected = if k <= 10 {
            TrackStatus::Coasting
        } else {
            TrackStatus::Lost
        };
        assert_eq!(s.status, expected, "frame {k}");
        prev = s;
    }
    assert_eq!(tracker.stats().missed, 15);

    // A detection after Lost starts a fresh track there, gate or no gate.
    let t_ns = t_last_ns + 16 * FRAME_10HZ_NS;
    let z = [10.0, 20.0, 30.0, 30.0, -5.0];
    let s = tracker.step(t_ns, Some(&obs(t_ns, z)));
    assert_eq!(s.status, TrackStatus::Locked);
    assert_eq!(s.centre_px, [10.0, 20.0]);
    assert_eq!(s.velocity, [0.0; 5]);
    assert_eq!(tracker.stats().initialisations, 2);
}

#[test]
fn coast_time_is_configurable() {
    let mut tracker = PadTracker::new(TrackerConfig {
        coast_time_s: 0.25,
        ..TrackerConfig::default()
    })
    .unwrap();
    tracker.step(0, Some(&obs(0, [1.0, 1.0, 10.0, 10.0, 0.0])));
    assert_eq!(
        tracker.step(250_000_000, None).status,
        TrackStatus::Coasting
    );
    assert_eq!(tracker.step(250_000_001, None).status, TrackStatus::Lost);
}

/// A stationary pad locked for a while with the gate on.
fn locked_stationary(seed: u64) -> (PadTracker, Rng, u64) {
    let mut tracker = gated_tracker();
    let mut rng = Rng::new(seed);
    let mut t_ns = 0;
    for k in 0..30u64 {
        t_ns = k * FRAME_10HZ_NS;
        let z = stationary_measurement(&mut rng, [320.0, 240.0]);
        let s = tracker.step(t_ns, Some(&obs(t_ns, z)));
        assert_eq!(s.status, TrackStatus::Locked, "frame {k} nis {:?}", s.nis);
    }
    (tracker, rng, t_ns)
}

fn stationary_measurement(rng: &mut Rng, centre: [f64; 2]) -> [f64; 5] {
    let n: [f64; 5] = std::array::from_fn(|i| common::PAPER_R_STD[i] * rng.gauss());
    [
        centre[0] + n[0],
        centre[1] + n[1],
        60.0 + n[2],
        60.0 + n[3],
        -20.0 + n[4],
    ]
}

#[test]
fn gate_rejects_outlier_without_moving_state() {
    let (mut tracker, _, t_ns) = locked_stationary(5);
    let mut twin = tracker.clone();
    let t_ns = t_ns + FRAME_10HZ_NS;
    let outlier = [520.0, 240.0, 60.0, 60.0, -20.0];
    let gated = tracker.step(t_ns, Some(&obs(t_ns, outlier)));
    let missed = twin.step(t_ns, None);
    assert_eq!(gated.status, TrackStatus::Coasting);
    assert!(gated.nis.unwrap() > track::CHI2_5DOF_999);
    // Exactly a miss: predicted, not corrected.
    assert_eq!(TrackState { nis: None, ..gated }, missed);
    assert!((gated.centre_px[0] - 320.0).abs() < 0.1);
    assert_eq!(tracker.stats().gated_out, 1);

    // Good detections in between reset the rejection count: isolated outliers never re-init.
    let mut rng = Rng::new(6);
    let mut t_ns = t_ns;
    for k in 0..40 {
        t_ns += FRAME_10HZ_NS;
        let z = if k % 2 == 0 {
            outlier
        } else {
            stationary_measurement(&mut rng, [320.0, 240.0])
        };
        tracker.step(t_ns, Some(&obs(t_ns, z)));
    }
    assert_eq!(tracker.stats().initialisations, 1);
    assert_eq!(tracker.stats().gated_out, 21);
}

#[test]
fn gate_gives_up_after_max_rejections_and_reinitialises() {
    let (mut tracker, mut rng, mut t_ns) = locked_stationary(7);
    let max = tracker.config().max_gate_rejections;
    assert_eq!(max, 5);
    // The pad really is at a new place now (e.g. the detector was wrong before).
    for k in 0..max {
        t_ns += FRAME_10HZ_NS;
        let z = stationary_measurement(&mut rng, [520.0, 240.0]);
        let s = tracker.step(t_ns, Some(&obs(t_ns, z)));
        assert_eq!(s.status, TrackStatus::Coasting, "rejection {k}");
        assert!((s.centre_px[0] - 320.0).abs() < 1.0);
    }
    t_ns += FRAME_10HZ_NS;
    let z = stationary_measurement(&mut rng, [520.0, 240.0]);
    let s = tracker.step(t_ns, Some(&obs(t_ns, z)));
    assert_eq!(s.status, TrackStatus::Locked);
    assert_eq!(s.centre_px, [z[0], z[1]]);
    assert_eq!(tracker.stats().initialisations, 2);
    assert_eq!(tracker.stats().gated_out, u64::from(max));
    // And the new track then accepts the pad normally.
    for _ in 0..10 {
        t_ns += FRAME_10HZ_NS;
        let z = stationary_measurement(&mut rng, [520.0, 240.0]);
        let s = tracker.step(t_ns, Some(&obs(t_ns, z)));
        assert_eq!(s.status, TrackStatus::Locked, "nis {:?}", s.nis);
    }
}

#[test]
fn zero_max_rejections_reinitialises_on_first_outlier() {
    let mut tracker = PadTracker::new(TrackerConfig {
        gate_nis: track::CHI2_5DOF_999,
        max_gate_rejections: 0,
        ..TrackerConfig::default()
    })
    .unwrap();
    tracker.step(0, Some(&obs(0, [0.0, 0.0, 10.0, 10.0, 0.0])));
    let z = [300.0, 0.0, 10.0, 10.0, 0.0];
    let s = tracker.step(FRAME_10HZ_NS, Some(&obs(FRAME_10HZ_NS, z)));
    assert_eq!(s.status, TrackStatus::Locked);
    assert_eq!(s.centre_px, [300.0, 0.0]);
}

#[test]
fn gate_off_by_default_lets_a_moving_pad_converge() {
    // Documents why the default gate is off: with the paper values and the gate on, a moving
    // pad's innovations exceed the χ² gate long before the velocity has converged.
    let mut target = moving_pad(8);
    let mut gated = gated_tracker();
    track_moving(&mut gated, &mut target.clone(), 0, FRAME_10HZ_NS, 100);
    assert!(gated.stats().gated_out > 50);
    let mut ungated = paper_tracker();
    let (_, s) = track_moving(&mut ungated, &mut target, 0, FRAME_10HZ_NS, 100);
    assert_eq!(ungated.stats().gated_out, 0);
    assert!((s.velocity[0] - 12.0).abs() < 0.5);
}

#[test]
fn theta_crossing_the_wrap_does_not_swing_through_zero() {
    let mut tracker = paper_tracker();
    let mut rng = Rng::new(9);
    // True angle rises 40° → 60°, which the symmetry folds to 40…44.9, −45…−30.
    for k in 0..=100u64 {
        let t_ns = k * FRAME_10HZ_NS;
        let truth = 40.0 + 0.2 * k as f64;
        let z = [100.0, 100.0, 50.0, 50.0, truth + 0.1 * rng.gauss()];
        let s = tracker.step(t_ns, Some(&obs(t_ns, z)));
        assert!(
            (-45.0..45.0).contains(&s.theta_deg),
            "frame {k}: {}",
            s.theta_deg
        );
        let err = wrap_angle_deg(s.theta_deg - truth, 90.0);
        assert!(
            err.abs() < 1.0,
            "frame {k}: θ {} vs truth {truth}",
            s.theta_deg
        );
        assert!(
            s.theta_deg.abs() > 29.0,
            "frame {k}: swung to {}",
            s.theta_deg
        );
        assert!(s.velocity[4] > -0.5, "frame {k}: θ̇ {}", s.velocity[4]);
    }
}

#[test]
fn theta_jitter_at_the_wrap_stays_at_the_wrap() {
    let mut tracker = paper_tracker();
    for (k, theta) in [44.0, -44.0, 44.5, -44.8, 44.9, -44.6, 44.2, -44.1]
        .into_iter()
        .cycle()
        .take(40)
        .enumerate()
    {
        let t_ns = k as u64 * FRAME_10HZ_NS;
        let s = tracker.step(t_ns, Some(&obs(t_ns, [0.0, 0.0, 9.0, 9.0, theta])));
        assert!(s.theta_deg.abs() > 40.0, "frame {k}: {}", s.theta_deg);
        assert!(s.velocity[4].abs() < 5.0, "frame {k}: θ̇ {}", s.velocity[4]);
    }
}

#[test]
fn measurement_theta_is_wrapped_by_symmetry() {
    let mut tracker = paper_tracker();
    let s = tracker.step(0, Some(&obs(0, [0.0, 0.0, 9.0, 9.0, 100.0])));
    assert!((s.theta_deg - 10.0).abs() < 1e-12);
    let mut tri = PadTracker::new(TrackerConfig {
        theta_symmetry_deg: 120.0,
        ..TrackerConfig::default()
    })
    .unwrap();
    let s = tri.step(0, Some(&obs(0, [0.0, 0.0, 9.0, 9.0, 70.0])));
    assert!((s.theta_deg + 50.0).abs() < 1e-12);
}

#[test]
fn wrap_angle_examples() {
    assert_eq!(wrap_angle_deg(44.0, 90.0), 44.0);
    assert_eq!(wrap_angle_deg(45.0, 90.0), -45.0);
    assert_eq!(wrap_angle_deg(-45.0, 90.0), -45.0);
    assert_eq!(wrap_angle_deg(-46.0, 90.0), 44.0);
    assert_eq!(wrap_angle_deg(135.0, 90.0), -45.0);
    assert_eq!(wrap_angle_deg(-1e-20 - 45.0, 90.0), -45.0);
    assert_eq!(wrap_angle_deg(-88.0, 90.0), 2.0);
    assert_eq!(wrap_angle_deg(190.0, 360.0), -170.0);
    assert!(wrap_angle_deg(f64::NAN, 90.0).is_nan());
    assert_eq!(wrap_angle_deg(500.0, 0.0), 500.0);
}

#[test]
fn timestamp_going_backwards_or_repeating_means_no_time_passed() {
    let mut tracker = paper_tracker();
    let mut target = moving_pad(10);
    let (t_ns, s) = track_moving(&mut tracker, &mut target, 0, FRAME_10HZ_NS, 100);

    // Repeated and earlier timestamps without detection: nothing moves.
    for t_bad in [t_ns, t_ns - 30_000_000, 0] {
        let again = tracker.step(t_bad, None);
        assert_eq!(again.t_ns, t_bad);
        assert_eq!(again.centre_px, s.centre_px);
        assert_eq!(again.covariance_diag, s.covariance_diag);
        assert_eq!(again.since_detection_ns, 0);
        assert_eq!(again.status, TrackStatus::Coasting);
    }
    assert_eq!(tracker.stats().non_advancing_frames, 3);

    // A detection at a repeated time corrects without predicting: P only shrinks.
    let z = target.measure(ns_to_s(t_ns));
    let corrected = tracker.step(t_ns, Some(&obs(t_ns, z)));
    assert_eq!(corrected.status, TrackStatus::Locked);
    for i in 0..10 {
        assert!(corrected.covariance_diag[i] <= s.covariance_diag[i]);
    }

    // The next forward frame predicts from the latest time seen, not from the earlier one.
    let next = tracker.step(t_ns + FRAME_10HZ_NS, None);
    let expected = corrected.centre_px[0] + corrected.velocity[0] * 0.1;
    assert!((next.centre_px[0] - expected).abs() < 1e-9);
    assert_eq!(next.since_detection_ns, FRAME_10HZ_NS);
}

#[test]
fn huge_gap_is_finite_and_lost() {
    let mut tracker = paper_tracker();
    let mut target = moving_pad(12);
    let (t_ns, s) = track_moving(&mut tracker, &mut target, 0, FRAME_10HZ_NS, 50);
    let later = t_ns + 3_600 * 1_000_000_000;
    let gap = tracker.step(later, None);
    assert_eq!(gap.status, TrackStatus::Lost);
    assert!(gap.covariance_diag[0] > s.covariance_diag[0]);
    assert!(gap.centre_px.iter().all(|v| v.is_finite()));
    let end = tracker.step(u64::MAX, None);
    assert_eq!(end.status, TrackStatus::Lost);
    assert!(end.covariance_diag.iter().all(|v| v.is_finite()));
    assert!(end.centre_px.iter().all(|v| v.is_finite()));
    let z = [5.0, 6.0, 7.0, 8.0, 9.0];
    let back = tracker.step(u64::MAX, Some(&obs(u64::MAX, z)));
    assert_eq!(back.status, TrackStatus::Locked);
    assert_eq!(back.centre_px, [5.0, 6.0]);
}

#[test]
fn non_finite_or_degenerate_observation_is_treated_as_a_miss() {
    let mut tracker = paper_tracker();
    let mut target = moving_pad(13);
    let (t_ns, _) = track_moving(&mut tracker, &mut target, 0, FRAME_10HZ_NS, 20);
    let bad_values = [
        [f64::NAN, 1.0, 10.0, 10.0, 0.0],
        [1.0, f64::INFINITY, 10.0, 10.0, 0.0],
        [1.0, 1.0, 10.0, f64::NEG_INFINITY, 0.0],
        [1.0, 1.0, 10.0, 10.0, f64::NAN],
        [1.0, 1.0, 0.0, 10.0, 0.0],
        [1.0, 1.0, 10.0, -3.0, 0.0],
    ];
    let mut t_ns = t_ns;
    for z in bad_values {
        t_ns += FRAME_10HZ_NS;
        let mut twin = tracker.clone();
        let s = tracker.step(t_ns, Some(&obs(t_ns, z)));
        assert_eq!(s, twin.step(t_ns, None), "{z:?}");
        assert_eq!(s.status, TrackStatus::Coasting);
    }
    let stats = tracker.stats();
    assert_eq!(stats.invalid, bad_values.len() as u64);
    assert_eq!(
        stats.frames,
        stats.accepted + stats.gated_out + stats.missed + stats.invalid
    );

    // Before initialisation too.
    let mut fresh = paper_tracker();
    let s = fresh.step(0, Some(&obs(0, bad_values[0])));
    assert_eq!(s.status, TrackStatus::Uninitialised);
    assert!(s.covariance_diag.iter().all(|v| v.is_finite()));
}

#[test]
fn reset_forgets_everything() {
    let mut tracker = paper_tracker();
    let mut target = moving_pad(14);
    track_moving(&mut tracker, &mut target, 0, FRAME_10HZ_NS, 20);
    tracker.reset();
    assert!(tracker.filter().is_none());
    assert_eq!(*tracker.stats(), track::TrackerStats::default());
    assert_eq!(tracker.step(0, None).status, TrackStatus::Uninitialised);
    let z = [1.0, 2.0, 3.0, 4.0, 5.0];
    let s = tracker.step(10, Some(&obs(10, z)));
    assert_eq!(s.status, TrackStatus::Locked);
    assert_eq!(s.covariance_diag, track::PAPER_P0_DIAG);
}

fn config_error(config: TrackerConfig) -> String {
    match PadTracker::new(config) {
        Err(e @ TrackError::InvalidConfig { .. }) => e.to_string(),
        other => panic!("expected InvalidConfig, got {other:?}"),
    }
}

#[test]
fn invalid_config_names_the_field() {
    let d = TrackerConfig::default;
    let mut r = track::PAPER_R_DIAG;
    r[2] = 0.0;
    assert!(
        config_error(TrackerConfig {
            r_diag: Some(r),
            ..d()
        })
        .contains("r_diag[2]")
    );
    let mut q = track::PAPER_Q_DIAG;
    q[7] = f64::NAN;
    assert!(
        config_error(TrackerConfig {
            q_diag: Some(q),
            ..d()
        })
        .contains("q_diag[7]")
    );
    let mut p0 = track::PAPER_P0_DIAG;
    p0[0] = -1.0;
    assert!(
        config_error(TrackerConfig {
            p0_diag: Some(p0),
            ..d()
        })
        .contains("p0_diag[0]")
    );
    let cases = [
        (
            TrackerConfig {
                coast_time_s: -1.0,
                ..d()
            },
            "coast_time_s",
        ),
        (
            TrackerConfig {
                coast_time_s: f64::INFINITY,
                ..d()
            },
            "coast_time_s",
        ),
        (
            TrackerConfig {
                gate_nis: f64::NAN,
                ..d()
            },
            "gate_nis",
        ),
        (
            TrackerConfig {
                gate_nis: -3.0,
                ..d()
            },
            "gate_nis",
        ),
        (
            TrackerConfig {
                theta_symmetry_deg: 0.0,
                ..d()
            },
            "theta_symmetry_deg",
        ),
        (
            TrackerConfig {
                theta_symmetry_deg: 720.0,
                ..d()
            },
            "theta_symmetry_deg",
        ),
    ];
    for (config, field) in cases {
        assert!(config_error(config).contains(field), "{field}");
    }
    assert!(PadTracker::new(d()).is_ok());
}

#[test]
fn explicit_diagonals_override_the_preset() {
    let r = [1.0, 1.0, 2.0, 2.0, 3.0];
    let config = TrackerConfig {
        r_diag: Some(r),
        ..TrackerConfig::default()
    };
    let (p0, q, r_eff) = config.diagonals();
    assert_eq!(
        (p0, q, r_eff),
        (track::PAPER_P0_DIAG, track::PAPER_Q_DIAG, r)
    );
    let tracker = PadTracker::new(config).unwrap();
    let _ = tracker;
}

#[test]
fn config_deserialises_with_defaults_and_rejects_unknown_fields() {
    let de = MapDeserializer::<_, DeError>::new(
        [("coast_time_s", 2.5), ("theta_symmetry_deg", 120.0)].into_iter(),
    );
    let config = TrackerConfig::deserialize(de).unwrap();
    assert_eq!(
        config,
        TrackerConfig {
            coast_time_s: 2.5,
            theta_symmetry_deg: 120.0,
            ..TrackerConfig::default()
        }
    );

    let de = MapDeserializer::<_, DeError>::new([("preset", "paper")].into_iter());
    assert_eq!(
        TrackerConfig::deserialize(de).unwrap(),
        TrackerConfig::default()
    );

    let de = MapDeserializer::<_, DeError>::new([("preset", "tuned-by-hand")].into_iter());
    assert!(TrackerConfig::deserialize(de).is_err());

    let de = MapDeserializer::<_, DeError>::new([("coast_time", 2.5)].into_iter());
    let err = TrackerConfig::deserialize(de).unwrap_err().to_string();
    assert!(err.contains("coast_time"), "{err}");
}

#[test]
fn defaults_are_as_documented() {
    let d = TrackerConfig::default();
    assert_eq!(d.preset, track::Preset::Paper);
    assert_eq!((d.p0_diag, d.q_diag, d.r_diag), (None, None, None));
    assert_eq!(d.coast_time_s, 1.0);
    assert_eq!(d.gate_nis, 0.0);
    assert_eq!(d.max_gate_rejections, 5);
    assert_eq!(d.theta_symmetry_deg, 90.0);
    assert_eq!(
        track::PAPER_P0_DIAG,
        [2.0, 2.0, 5.0, 5.0, 5.625, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3]
    );
    assert_eq!(track::PAPER_Q_DIAG, [1e-4; 10]);
    assert_eq!(track::PAPER_R_DIAG, [1e-4, 1e-4, 1e-2, 1e-2, 1e-2]);
}

#[test]
fn the_responsive_preset_follows_an_accelerating_pad_with_less_lag() {
    use track::{PadTracker, Preset, TrackerConfig};
    // The pad's image velocity ramps up as in a descent: x accelerates at 20 px/s², measured
    // with 0.3 px noise at 10 Hz.
    let run = |preset: Preset| {
        let mut t = PadTracker::new(TrackerConfig {
            preset,
            ..TrackerConfig::default()
        })
        .unwrap();
        let mut rng = common::Rng::new(7);
        let mut sq = 0.0;
        let mut n = 0;
        for k in 0..80u64 {
            let ts = k as f64 * 0.1;
            let x = 320.0 + 10.0 * ts * ts;
            let z = [
                x + 0.3 * rng.gauss(),
                240.0 + 0.3 * rng.gauss(),
                80.0,
                80.0,
                0.0,
            ];
            let s = t.step(k * 100_000_000, Some(&common::obs(k * 100_000_000, z)));
            if k >= 20 {
                sq += (s.centre_px[0] - x).powi(2);
                n += 1;
            }
        }
        (sq / n as f64).sqrt()
    };
    let paper = run(Preset::Paper);
    let responsive = run(Preset::Responsive);
    assert!(
        responsive < 0.5 * paper,
        "responsive {responsive:.2} px vs paper {paper:.2} px"
    );
    assert!(responsive < 1.0, "responsive {responsive:.2} px");
}

/// A tracker with the responsive preset (noise matched to the detector) and its gate.
fn fused_tracker() -> PadTracker {
    PadTracker::new(TrackerConfig {
        preset: track::Preset::Responsive,
        gate_nis: track::CHI2_5DOF_999,
        ..TrackerConfig::default()
    })
    .unwrap()
}

/// The marker's noise for a marker a tenth of the pad's side (what the pipeline gives).
const MARKER_R: [f64; 5] = [0.25, 0.25, 100.0, 100.0, 25.0];

#[test]
fn the_marker_alone_keeps_the_track_locked_and_is_counted() {
    let mut tracker = fused_tracker();
    let z = [320.0, 240.0, 400.0, 400.0, 5.0];
    tracker.step(0, Some(&obs(0, z)));
    // The pad no longer fits in the frame: only the marker is seen, for three seconds (far
    // beyond the one-second coast).
    let mut last = None;
    for k in 1..=30 {
        let t = k * FRAME_10HZ_NS;
        let m = [320.0 + k as f64 * 0.5, 240.0, 420.0, 420.0, 5.0];
        last = Some(tracker.step_fused(t, None, Some((&obs(t, m), MARKER_R))));
        assert_eq!(last.unwrap().status, TrackStatus::Locked, "frame {k}");
    }
    let s = last.unwrap();
    assert!((s.centre_px[0] - 335.0).abs() < 2.0, "{s:?}");
    let stats = *tracker.stats();
    assert_eq!(stats.marker_used, 30);
    assert_eq!(stats.accepted, 31);
    assert_eq!(stats.missed, 0);
    assert_eq!(
        stats.frames,
        stats.accepted + stats.gated_out + stats.missed + stats.invalid
    );
}

#[test]
fn both_measurements_correct_one_estimate_and_the_marker_weighs_less_in_size() {
    // Same start, then one frame where the detector and the marker disagree on the width.
    let start = [320.0, 240.0, 200.0, 200.0, 0.0];
    let run = |marker: Option<[f64; 5]>| {
        let mut tracker = fused_tracker();
        tracker.step(0, Some(&obs(0, start)));
        let t = FRAME_10HZ_NS;
        let pad = [321.0, 240.0, 202.0, 202.0, 0.0];
        let m = marker.map(|m| obs(t, m));
        tracker.step_fused(t, Some(&obs(t, pad)), m.as_ref().map(|m| (m, MARKER_R)))
    };
    let pad_only = run(None);
    let fused = run(Some([322.0, 240.0, 210.0, 210.0, 0.0]));
    // The centre moves towards the marker's as much as a detector's would (equal noise);
    // the width hardly at all (the marker's width is a tenth as sure).
    assert!(
        fused.centre_px[0] > pad_only.centre_px[0] + 0.1,
        "{fused:?} {pad_only:?}"
    );
    let width_pull = fused.width_px - pad_only.width_px;
    assert!(width_pull > 0.0 && width_pull < 0.2, "{width_pull}");
}

#[test]
fn a_wild_marker_sighting_is_gated_out_and_the_pad_still_corrects() {
    let mut tracker = fused_tracker();
    let z = [320.0, 240.0, 200.0, 200.0, 0.0];
    for k in 0..10 {
        let t = k * FRAME_10HZ_NS;
        tracker.step(t, Some(&obs(t, z)));
    }
    let t = 10 * FRAME_10HZ_NS;
    let wild = [500.0, 100.0, 200.0, 200.0, 0.0];
    let s = tracker.step_fused(t, Some(&obs(t, z)), Some((&obs(t, wild), MARKER_R)));
    assert_eq!(s.status, TrackStatus::Locked);
    assert!((s.centre_px[0] - 320.0).abs() < 0.5, "{s:?}");
    assert_eq!(tracker.stats().marker_used, 0);
    // A marker noise that is not positive is not used at all.
    let s = tracker.step_fused(
        t + FRAME_10HZ_NS,
        None,
        Some((&obs(t, z), [0.0, 0.25, 1.0, 1.0, 1.0])),
    );
    assert_eq!(s.status, TrackStatus::Coasting);
    assert_eq!(tracker.stats().invalid, 1);
}

#[test]
fn without_a_marker_step_fused_is_step() {
    let mut a = fused_tracker();
    let mut b = fused_tracker();
    let mut target = moving_pad(5);
    for k in 0..40 {
        let t = k * FRAME_10HZ_NS;
        let z = target.measure(ns_to_s(t));
        let o = (k % 7 != 3).then(|| obs(t, z));
        assert_eq!(a.step(t, o.as_ref()), b.step_fused(t, o.as_ref(), None));
    }
    assert_eq!(a.stats(), b.stats());
}
