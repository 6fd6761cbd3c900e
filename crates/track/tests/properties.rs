//! Property tests: the filter and tracker stay numerically sane for any input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::obs;
use msgs::TrackState;
use nalgebra::{Cholesky, SMatrix, SVector};
use proptest::prelude::*;
use track::{CHI2_5DOF_999, KalmanFilter, PadTracker, TrackerConfig, wrap_angle_deg};

/// One frame: time step (may be ≤ 0) and maybe a detection `[xc, yc, w, h, θ]`.
type Frame = (i64, Option<[f64; 5]>);

fn finite_measurement() -> impl Strategy<Value = [f64; 5]> {
    (
        -2_000.0..4_000.0f64,
        -2_000.0..4_000.0f64,
        0.5..1_500.0f64,
        0.5..1_500.0f64,
        -720.0..720.0f64,
    )
        .prop_map(|(x, y, w, h, t)| [x, y, w, h, t])
}

/// Frames at realistic rates, plus repeats, reversals and multi-second gaps.
fn frame() -> impl Strategy<Value = Frame> {
    let dt_ns = prop_oneof![
        8 => 1_000_000i64..200_000_000,
        1 => Just(0i64),
        1 => -300_000_000i64..0,
        1 => 200_000_000i64..30_000_000_000,
    ];
    (dt_ns, proptest::option::weighted(0.7, finite_measurement()))
}

/// Any f64 bit pattern's worth of trouble: NaN, infinities, huge and tiny values.
fn wild_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => -1e4..1e4f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => proptest::num::f64::ANY,
    ]
}

fn config(gate: bool) -> TrackerConfig {
    TrackerConfig {
        gate_nis: if gate { CHI2_5DOF_999 } else { 0.0 },
        ..TrackerConfig::default()
    }
}

fn all_finite(s: &TrackState) -> bool {
    s.centre_px.iter().all(|v| v.is_finite())
        && s.width_px.is_finite()
        && s.height_px.is_finite()
        && s.theta_deg.is_finite()
        && s.velocity.iter().all(|v| v.is_finite())
        && s.covariance_diag.iter().all(|v| v.is_finite())
        && s.nis.is_none_or(f64::is_finite)
}

fn advance(t_ns: u64, dt_ns: i64) -> u64 {
    t_ns.saturating_add_signed(dt_ns)
}

fn assert_covariance_ok<const N: usize>(p: &SMatrix<f64, N, N>) -> Result<(), TestCaseError> {
    let scale = p.abs().max();
    let asym = (p - p.transpose()).abs().max();
    prop_assert!(
        asym <= 1e-9 * scale,
        "asymmetry {asym:e} at scale {scale:e}"
    );
    prop_assert!(Cholesky::new(*p).is_some(), "P not positive definite: {p}");
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn covariance_stays_symmetric_positive_definite(
        frames in proptest::collection::vec(frame(), 1..120),
        gate in any::<bool>(),
    ) {
        let mut tracker = PadTracker::new(config(gate)).unwrap();
        let mut t_ns = 1_000_000_000u64;
        for (dt_ns, z) in frames {
            t_ns = advance(t_ns, dt_ns);
            let s = tracker.step(t_ns, z.map(|z| obs(t_ns, z)).as_ref());
            prop_assert!(all_finite(&s), "{s:?}");
            prop_assert!((-45.0..45.0).contains(&s.theta_deg));
            if let Some(filter) = tracker.filter() {
                assert_covariance_ok(filter.covariance())?;
                prop_assert!(s.covariance_diag.iter().all(|&v| v > 0.0));
            }
        }
        let st = tracker.stats();
        prop_assert_eq!(st.frames, st.accepted + st.gated_out + st.missed + st.invalid);
    }

    #[test]
    fn never_non_finite_output_for_wild_input(
        frames in proptest::collection::vec(
            (any::<u64>(), proptest::option::of(proptest::array::uniform5(wild_f64()))),
            1..60,
        ),
        gate in any::<bool>(),
    ) {
        let mut tracker = PadTracker::new(config(gate)).unwrap();
        for (t_ns, z) in frames {
            let s = tracker.step(t_ns, z.map(|z| obs(t_ns, z)).as_ref());
            prop_assert!(all_finite(&s), "{s:?}");
        }
    }

    #[test]
    fn wrap_angle_lands_in_range_and_differs_by_whole_periods(
        angle in -1e6..1e6f64,
        sym in 1.0..360.0f64,
    ) {
        let w = wrap_angle_deg(angle, sym);
        prop_assert!(w >= -sym / 2.0 && w < sym / 2.0, "{angle} → {w}");
        let periods = (angle - w) / sym;
        prop_assert!((periods - periods.round()).abs() < 1e-6, "{periods}");
        prop_assert_eq!(wrap_angle_deg(w, sym), w);
    }

    #[test]
    fn kalman_nis_matches_explicit_formula_and_update_keeps_p_valid(
        l in proptest::array::uniform16(-2.0..2.0f64),
        h in proptest::array::uniform8(-2.0..2.0f64),
        r_diag in proptest::array::uniform2(0.01..5.0f64),
        z in proptest::array::uniform2(-100.0..100.0f64),
    ) {
        let l = SMatrix::<f64, 4, 4>::from_row_slice(&l);
        let p0 = l * l.transpose() + SMatrix::<f64, 4, 4>::identity() * 0.1;
        let h = SMatrix::<f64, 2, 4>::from_row_slice(&h);
        let r = SMatrix::<f64, 2, 2>::from_diagonal(&SVector::from(r_diag));
        let mut kf = KalmanFilter::<4, 2>::new(
            SVector::zeros(), p0, SMatrix::identity(), h, SMatrix::identity() * 1e-3, r,
        ).unwrap();
        let z = SVector::from(z);
        let nis = kf.nis(&z).unwrap();
        let s = h * kf.covariance() * h.transpose() + r;
        let y = z - h * kf.state();
        let explicit = (y.transpose() * s.try_inverse().unwrap() * y)[(0, 0)];
        prop_assert!((nis - explicit).abs() <= 1e-8 * explicit.max(1.0), "{nis} vs {explicit}");
        let info = kf.update(&z).unwrap();
        prop_assert_eq!(info.nis, nis);
        assert_covariance_ok(kf.covariance())?;
        kf.predict().unwrap();
        assert_covariance_ok(kf.covariance())?;
    }

    #[test]
    fn kalman_stays_positive_definite_when_ill_conditioned(
        l in proptest::array::uniform16(-1.0..1.0f64),
        log_p_scale in -3.0..8.0f64,
        log_r in -9.0..-3.0f64,
        zs in proptest::collection::vec(proptest::array::uniform2(-1e3..1e3f64), 1..20),
    ) {
        // Huge prior uncertainty against near-exact measurements: where the simple update
        // P = (I − K H) P loses symmetry and definiteness to rounding.
        let l = SMatrix::<f64, 4, 4>::from_row_slice(&l);
        let p0 = (l * l.transpose() + SMatrix::<f64, 4, 4>::identity() * 1e-3)
            * 10f64.powf(log_p_scale);
        let h = SMatrix::<f64, 2, 4>::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let mut a = SMatrix::<f64, 4, 4>::identity();
        a[(0, 2)] = 0.1;
        a[(1, 3)] = 0.1;
        let r = SMatrix::<f64, 2, 2>::identity() * 10f64.powf(log_r);
        let mut kf = KalmanFilter::<4, 2>::new(
            SVector::zeros(), p0, a, h, SMatrix::identity() * 1e-6, r,
        ).unwrap();
        for z in zs {
            kf.predict().unwrap();
            kf.update(&SVector::from(z)).unwrap();
            assert_covariance_ok(kf.covariance())?;
        }
    }
}
