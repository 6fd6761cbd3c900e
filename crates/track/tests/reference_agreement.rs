//! The optimised filter against the literal transcription of the paper's equations.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{FRAME_10HZ_NS, moving_pad, obs};
use nalgebra::{DMatrix, SMatrix, SVector};
use track::{PadFilter, PadTracker, ReferenceKalman, TrackerConfig};

fn max_abs_diff_state(a: &SVector<f64, 10>, b: &nalgebra::DVector<f64>) -> f64 {
    (0..10).map(|i| (a[i] - b[i]).abs()).fold(0.0, f64::max)
}

fn max_rel_diff_cov(a: &SMatrix<f64, 10, 10>, b: &DMatrix<f64>) -> f64 {
    let scale = b.abs().max();
    let mut worst = 0.0f64;
    for r in 0..10 {
        for c in 0..10 {
            worst = worst.max((a[(r, c)] - b[(r, c)]).abs() / scale);
        }
    }
    worst
}

fn state_and_cov(filter: &PadFilter) -> (SVector<f64, 10>, SMatrix<f64, 10, 10>) {
    (*filter.state(), *filter.covariance())
}

#[test]
fn tracker_matches_reference_at_fixed_dt() {
    // Gate off and θ far from ±45°: then the tracker is exactly the paper's filter.
    let mut tracker = PadTracker::new(TrackerConfig {
        gate_nis: 0.0,
        ..TrackerConfig::default()
    })
    .unwrap();
    let mut reference = ReferenceKalman::paper(0.1);
    let mut target = moving_pad(7);
    // θ goes from 10° to 30°: never reaches the ±45° wrap.
    target.rate_per_s = [12.0, -7.0, 1.5, -0.8, 1.0];
    target.noise_std = [0.3, 0.3, 0.5, 0.5, 0.4];

    let mut worst_x = 0.0f64;
    let mut worst_p = 0.0f64;
    for k in 0..200u64 {
        let t_ns = k * FRAME_10HZ_NS;
        let z = target.measure(k as f64 * 0.1);
        tracker.step(t_ns, Some(&obs(t_ns, z)));
        if k == 0 {
            reference.initialise(&z);
        } else {
            reference.predict();
            reference.update(&z).unwrap();
        }
        let (x, p) = state_and_cov(tracker.filter().unwrap());
        worst_x = worst_x.max(max_abs_diff_state(&x, reference.state()));
        worst_p = worst_p.max(max_rel_diff_cov(&p, reference.covariance()));
    }
    assert!(worst_x < 1e-9, "state differs by {worst_x:e}");
    assert!(
        worst_p < 1e-9,
        "covariance differs by {worst_p:e} (relative)"
    );
}

#[test]
fn coasting_matches_reference_predictions() {
    let mut tracker = PadTracker::new(TrackerConfig::default()).unwrap();
    let mut reference = ReferenceKalman::paper(0.1);
    let mut target = moving_pad(11);
    for k in 0..60u64 {
        let t_ns = k * FRAME_10HZ_NS;
        // Every third frame missed: predict-only steps must agree too.
        let detected = k % 3 != 2;
        let z = target.measure(k as f64 * 0.1);
        tracker.step(t_ns, detected.then(|| obs(t_ns, z)).as_ref());
        if k == 0 {
            reference.initialise(&z);
        } else {
            reference.predict();
            if detected {
                reference.update(&z).unwrap();
            }
        }
        let (x, p) = state_and_cov(tracker.filter().unwrap());
        assert!(
            max_abs_diff_state(&x, reference.state()) < 1e-9,
            "frame {k}"
        );
        assert!(
            max_rel_diff_cov(&p, reference.covariance()) < 1e-9,
            "frame {k}"
        );
    }
}

#[test]
fn reference_initialise_and_predict_follow_the_equations() {
    let mut reference = ReferenceKalman::paper(0.1);
    reference.initialise(&[1.0, 2.0, 3.0, 4.0, 5.0]);
    assert_eq!(reference.state().as_slice()[..5], [1.0, 2.0, 3.0, 4.0, 5.0]);
    assert_eq!(reference.covariance()[(4, 4)], 5.625);
    reference.predict();
    // P_xx = P0_xx + Δt² P0_vv + Q, P_xv = Δt P0_vv.
    assert!((reference.covariance()[(0, 0)] - (2.0 + 0.01 * 1e-3 + 1e-4)).abs() < 1e-15);
    assert!((reference.covariance()[(0, 5)] - 0.1 * 1e-3).abs() < 1e-15);
}
