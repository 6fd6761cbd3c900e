//! The generic filter: textbook values, error paths, no change on error.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use nalgebra::{Matrix1, Matrix1x2, Matrix2, SMatrix, Vector1, Vector2};
use track::{KalmanError, KalmanFilter};

/// 1-D position/velocity filter with a position measurement.
fn cv_filter(p0: Matrix2<f64>, r: f64) -> KalmanFilter<2, 1> {
    KalmanFilter::new(
        Vector2::new(1.0, 2.0),
        p0,
        Matrix2::new(1.0, 0.5, 0.0, 1.0),
        Matrix1x2::new(1.0, 0.0),
        Matrix2::identity() * 0.01,
        Matrix1::new(r),
    )
    .unwrap()
}

#[test]
fn scalar_update_matches_textbook() {
    let mut kf = KalmanFilter::<1, 1>::new(
        Vector1::new(0.0),
        Matrix1::new(4.0),
        Matrix1::new(1.0),
        Matrix1::new(1.0),
        Matrix1::new(0.0),
        Matrix1::new(1.0),
    )
    .unwrap();
    // S = 5, K = 0.8, x = 0.8·2, P = (1 − 0.8)² 4 + 0.8² 1 = 0.8, NIS = 2²/5.
    let info = kf.update(&Vector1::new(2.0)).unwrap();
    assert!((info.innovation[0] - 2.0).abs() < 1e-15);
    assert!((info.nis - 0.8).abs() < 1e-15);
    assert!((kf.state()[0] - 1.6).abs() < 1e-15);
    assert!((kf.covariance()[(0, 0)] - 0.8).abs() < 1e-15);
}

#[test]
fn predict_applies_transition_and_process_noise() {
    let mut kf = cv_filter(Matrix2::new(1.0, 0.0, 0.0, 2.0), 1.0);
    kf.predict().unwrap();
    assert_eq!(*kf.state(), Vector2::new(2.0, 2.0));
    // A P Aᵀ + Q = [[1 + 0.25·2, 0.5·2], [0.5·2, 2]] + 0.01 I.
    let expected = Matrix2::new(1.51, 1.0, 1.0, 2.01);
    assert!((kf.covariance() - expected).abs().max() < 1e-15);
}

#[test]
fn nis_matches_update_and_changes_nothing() {
    let mut kf = cv_filter(Matrix2::new(3.0, 0.5, 0.5, 1.0), 0.5);
    let before = kf.clone();
    let z = Vector1::new(4.0);
    let nis = kf.nis(&z).unwrap();
    assert_eq!(kf, before);
    // S = 3.5, y = 3.
    assert!((nis - 9.0 / 3.5).abs() < 1e-14);
    let info = kf.update(&z).unwrap();
    assert_eq!(info.nis, nis);
    assert_ne!(kf, before);
}

#[test]
fn update_two_dimensional_matches_simple_form() {
    // Optimal gain: Joseph and (I − K H) P agree up to rounding.
    let mut kf = cv_filter(Matrix2::new(3.0, 0.5, 0.5, 1.0), 0.5);
    let p = *kf.covariance();
    let h = Matrix1x2::new(1.0, 0.0);
    let s = (h * p * h.transpose())[(0, 0)] + 0.5;
    let k = p * h.transpose() / s;
    let p_simple = (Matrix2::identity() - k * h) * p;
    let x_simple = kf.state() + k * (4.0 - (h * kf.state())[(0, 0)]);
    kf.update(&Vector1::new(4.0)).unwrap();
    assert!((kf.covariance() - p_simple).abs().max() < 1e-14);
    assert!((kf.state() - x_simple).abs().max() < 1e-14);
    assert_eq!(*kf.covariance(), kf.covariance().transpose());
}

#[test]
fn non_positive_definite_innovation_covariance_is_an_error() {
    for (p0, r) in [
        (Matrix2::zeros(), -1.0),
        (Matrix2::zeros(), 0.0),
        (Matrix2::new(1.0, 0.0, 0.0, 1.0), -2.0),
    ] {
        let mut kf = cv_filter(p0, r);
        let before = kf.clone();
        let z = Vector1::new(3.0);
        assert_eq!(kf.nis(&z), Err(KalmanError::NotPositiveDefinite));
        assert_eq!(kf.update(&z), Err(KalmanError::NotPositiveDefinite));
        assert_eq!(kf, before, "state must be unchanged after an error");
    }
}

#[test]
fn non_finite_measurement_is_an_error() {
    let mut kf = cv_filter(Matrix2::identity(), 1.0);
    let before = kf.clone();
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let z = Vector1::new(bad);
        assert!(matches!(kf.nis(&z), Err(KalmanError::NonFinite { .. })));
        assert_eq!(
            kf.update(&z),
            Err(KalmanError::NonFinite {
                what: "measurement"
            })
        );
        assert_eq!(kf, before);
    }
}

#[test]
fn overflowing_predict_and_update_are_errors_and_change_nothing() {
    let mut kf = KalmanFilter::<2, 1>::new(
        Vector2::new(1e300, 1e300),
        Matrix2::identity() * 1e300,
        Matrix2::new(1.0, 1e10, 0.0, 1.0),
        Matrix1x2::new(1.0, 0.0),
        Matrix2::identity(),
        Matrix1::new(1.0),
    )
    .unwrap();
    let before = kf.clone();
    assert!(matches!(kf.predict(), Err(KalmanError::NonFinite { .. })));
    assert_eq!(kf, before);

    let mut kf = cv_filter(Matrix2::identity(), 1.0);
    kf.set_state(Vector2::new(-1e308, 0.0), Matrix2::identity())
        .unwrap();
    let before = kf.clone();
    // y = 1e308 − (−1e308) overflows.
    assert!(matches!(
        kf.update(&Vector1::new(1e308)),
        Err(KalmanError::NonFinite { what: "innovation" })
    ));
    assert_eq!(kf, before);
    // y is finite but yᵀ S⁻¹ y is not.
    assert!(matches!(
        kf.update(&Vector1::new(1e200)),
        Err(KalmanError::NonFinite { what: "NIS" })
    ));
    assert_eq!(kf, before);
}

#[test]
fn non_finite_matrices_are_rejected() {
    let mut kf = cv_filter(Matrix2::identity(), 1.0);
    let before = kf.clone();
    let mut a = Matrix2::identity();
    a[(0, 1)] = f64::NAN;
    assert!(matches!(
        kf.set_transition(a),
        Err(KalmanError::NonFinite { .. })
    ));
    assert!(matches!(
        kf.set_state(Vector2::new(f64::INFINITY, 0.0), Matrix2::identity()),
        Err(KalmanError::NonFinite { .. })
    ));
    assert_eq!(kf, before);
    let built = KalmanFilter::<2, 1>::new(
        Vector2::zeros(),
        Matrix2::identity(),
        Matrix2::identity(),
        Matrix1x2::new(1.0, 0.0),
        Matrix2::identity(),
        Matrix1::new(f64::NAN),
    );
    assert!(matches!(built, Err(KalmanError::NonFinite { .. })));
}

#[test]
fn covariance_is_exactly_symmetric_after_each_step() {
    let mut kf = KalmanFilter::<3, 2>::new(
        SMatrix::<f64, 3, 1>::new(0.3, -1.0, 2.0),
        SMatrix::<f64, 3, 3>::new(2.0, 0.3, 0.1, 0.3, 1.5, -0.2, 0.1, -0.2, 0.7),
        SMatrix::<f64, 3, 3>::new(1.0, 0.1, 0.0, 0.0, 1.0, 0.1, 0.05, 0.0, 0.9),
        SMatrix::<f64, 2, 3>::new(1.0, 0.2, 0.0, 0.0, 1.0, -0.3),
        SMatrix::<f64, 3, 3>::identity() * 1e-3,
        SMatrix::<f64, 2, 2>::new(0.1, 0.01, 0.01, 0.2),
    )
    .unwrap();
    for i in 0..50 {
        kf.predict().unwrap();
        let p = *kf.covariance();
        assert_eq!(p, p.transpose());
        let z = SMatrix::<f64, 2, 1>::new((i as f64).sin(), (i as f64 * 0.3).cos());
        kf.update(&z).unwrap();
        let p = *kf.covariance();
        assert_eq!(p, p.transpose());
        assert!(nalgebra::Cholesky::new(p).is_some());
    }
}
