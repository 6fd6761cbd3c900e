//! The block-structured constant-velocity filter against the generic one with the same model.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::{Rng, moving_pad};
use nalgebra::{SMatrix, SVector};
use track::{
    CHI2_5DOF_999, ConstantVelocityKalman, Gated, KalmanError, KalmanFilter, PAPER_P0_DIAG,
    PAPER_Q_DIAG, PAPER_R_DIAG, RESPONSIVE_P0_DIAG, RESPONSIVE_Q_DIAG, RESPONSIVE_R_DIAG,
};

/// Required agreement, relative to the largest entry of the compared quantity.
const REL_TOL: f64 = 1e-9;

fn max_rel_diff<const R: usize, const C: usize>(
    ours: &SMatrix<f64, R, C>,
    generic: &SMatrix<f64, R, C>,
) -> f64 {
    let scale = generic.abs().max().max(f64::MIN_POSITIVE);
    (ours - generic).abs().max() / scale
}

fn assert_same<const N: usize, const M: usize>(
    cv: &ConstantVelocityKalman<N, M>,
    generic: &KalmanFilter<N, M>,
    step: usize,
) {
    let dx = max_rel_diff(cv.state(), generic.state());
    let dp = max_rel_diff(cv.covariance(), generic.covariance());
    assert!(
        dx < REL_TOL,
        "step {step}: state differs by {dx:e} (relative)"
    );
    assert!(
        dp < REL_TOL,
        "step {step}: covariance differs by {dp:e} (relative)"
    );
    let p = cv.covariance();
    assert_eq!(*p, p.transpose(), "step {step}: P not exactly symmetric");
}

fn assert_close_nis(ours: f64, generic: f64, step: usize) {
    let d = (ours - generic).abs() / generic.abs().max(1e-300);
    assert!(d < REL_TOL, "step {step}: NIS {ours} vs {generic}");
}

/// Both filters from the same inputs; the generic one gets `A` and `H` from the structured one.
fn pair<const N: usize, const M: usize>(
    x0: SVector<f64, N>,
    p0: SMatrix<f64, N, N>,
    dt_s: f64,
    q: SMatrix<f64, N, N>,
    r: SMatrix<f64, M, M>,
) -> (ConstantVelocityKalman<N, M>, KalmanFilter<N, M>) {
    let cv = ConstantVelocityKalman::new(x0, p0, dt_s, q, r).unwrap();
    let generic =
        KalmanFilter::new(x0, p0, cv.transition(), cv.measurement_matrix(), q, r).unwrap();
    (cv, generic)
}

/// Runs both filters through the same frames: Δt varying, every fourth frame coasted
/// (predict only), every eleventh measurement an outlier for the χ² gate.
fn run_pad_sequence(p0_diag: [f64; 10], q_diag: [f64; 10], r_diag: [f64; 5]) -> (usize, usize) {
    let mut target = moving_pad(3);
    let z0 = target.measure(0.0);
    let x0 = SVector::<f64, 10>::from_fn(|i, _| if i < 5 { z0[i] } else { 0.0 });
    let (mut cv, mut generic) = pair(
        x0,
        SMatrix::from_diagonal(&SVector::from(p0_diag)),
        0.1,
        SMatrix::from_diagonal(&SVector::from(q_diag)),
        SMatrix::from_diagonal(&SVector::from(r_diag)),
    );
    let (mut applied, mut rejected) = (0, 0);
    let mut t_s = 0.0;
    for step in 1..400 {
        let dt_s = [0.1, 0.05, 0.2, 1.0 / 30.0][step % 4];
        t_s += dt_s;
        cv.set_dt_s(dt_s).unwrap();
        generic.set_transition(cv.transition()).unwrap();
        cv.predict().unwrap();
        generic.predict().unwrap();
        assert_same(&cv, &generic, step);
        if step % 4 == 3 {
            continue;
        }
        let mut z = target.measure(t_s);
        if step % 11 == 0 {
            z[0] += 40.0;
        }
        let z = SVector::from(z);
        assert_close_nis(cv.nis(&z).unwrap(), generic.nis(&z).unwrap(), step);
        let gate = |nis: f64| nis <= CHI2_5DOF_999;
        match (
            cv.update_gated(&z, gate).unwrap(),
            generic.update_gated(&z, gate).unwrap(),
        ) {
            (Gated::Applied(a), Gated::Applied(b)) => {
                assert_close_nis(a.nis, b.nis, step);
                assert!(max_rel_diff(&a.innovation, &b.innovation) < REL_TOL);
                applied += 1;
            }
            (Gated::Rejected { nis: a }, Gated::Rejected { nis: b }) => {
                assert_close_nis(a, b, step);
                rejected += 1;
            }
            (a, b) => panic!("step {step}: gate decisions differ: {a:?} vs {b:?}"),
        }
        assert_same(&cv, &generic, step);
    }
    (applied, rejected)
}

#[test]
fn matches_generic_filter_with_paper_noise() {
    let (applied, rejected) = run_pad_sequence(PAPER_P0_DIAG, PAPER_Q_DIAG, PAPER_R_DIAG);
    assert!(
        applied > 0 && rejected > 0,
        "{applied} applied, {rejected} rejected"
    );
}

#[test]
fn matches_generic_filter_with_responsive_noise() {
    let (applied, rejected) =
        run_pad_sequence(RESPONSIVE_P0_DIAG, RESPONSIVE_Q_DIAG, RESPONSIVE_R_DIAG);
    assert!(
        applied > 100 && rejected > 0,
        "{applied} applied, {rejected} rejected"
    );
}

/// A random symmetric positive definite matrix `B Bᵀ + εI`.
fn random_spd<const D: usize>(rng: &mut Rng, scale: f64) -> SMatrix<f64, D, D> {
    let b = SMatrix::<f64, D, D>::from_fn(|_, _| rng.gauss());
    (b * b.transpose() + SMatrix::identity() * 0.1) * scale
}

#[test]
fn matches_generic_filter_with_dense_noise_and_other_sizes() {
    fn run<const N: usize, const M: usize>(seed: u64) {
        let mut rng = Rng::new(seed);
        let x0 = SVector::<f64, N>::from_fn(|_, _| 10.0 * rng.gauss());
        let (mut cv, mut generic) = pair::<N, M>(
            x0,
            random_spd(&mut rng, 1.0),
            0.1,
            random_spd(&mut rng, 1e-2),
            random_spd(&mut rng, 0.5),
        );
        for step in 0..200 {
            cv.predict().unwrap();
            generic.predict().unwrap();
            assert_same(&cv, &generic, step);
            if step % 5 != 4 {
                let z = SVector::<f64, M>::from_fn(|i, _| x0[i] + rng.gauss());
                let a = cv.update(&z).unwrap();
                let b = generic.update(&z).unwrap();
                assert_close_nis(a.nis, b.nis, step);
                assert_same(&cv, &generic, step);
            }
        }
    }
    run::<2, 1>(1);
    run::<4, 2>(2);
    run::<6, 3>(3);
    run::<10, 5>(4);
}

#[test]
fn non_positive_definite_innovation_covariance_is_refused() {
    // P0 = I and an indefinite R: S = Ppp + R = [[1, 2], [2, 1]] has eigenvalues 3 and −1.
    let r = SMatrix::<f64, 2, 2>::new(0.0, 2.0, 2.0, 0.0);
    let (mut cv, mut generic) = pair::<4, 2>(
        SVector::zeros(),
        SMatrix::identity(),
        0.1,
        SMatrix::zeros(),
        r,
    );
    let before = cv.clone();
    let z = SVector::<f64, 2>::new(1.0, -1.0);
    let err = cv.update(&z).unwrap_err();
    assert_eq!(err, KalmanError::NotPositiveDefinite);
    assert_eq!(generic.update(&z).unwrap_err(), err);
    assert!(
        err.to_string().contains("not positive definite"),
        "unclear message: {err}"
    );
    assert_eq!(cv.nis(&z).unwrap_err(), err);
    assert_eq!(cv.update_gated(&z, |_| true).unwrap_err(), err);
    assert_eq!(cv, before, "a refused update must change nothing");

    // Negative definite: the very first pivot fails.
    let mut cv = ConstantVelocityKalman::<4, 2>::new(
        SVector::zeros(),
        SMatrix::identity(),
        0.1,
        SMatrix::zeros(),
        SMatrix::identity() * -10.0,
    )
    .unwrap();
    assert_eq!(cv.update(&z).unwrap_err(), KalmanError::NotPositiveDefinite);
}

#[test]
fn non_finite_input_and_overflow_change_nothing() {
    let mut cv = ConstantVelocityKalman::<4, 2>::new(
        nalgebra::Vector4::new(1.0, 2.0, 3.0, 4.0),
        SMatrix::identity() * 1e300,
        1e10,
        SMatrix::zeros(),
        SMatrix::identity(),
    )
    .unwrap();
    let before = cv.clone();
    assert!(matches!(
        cv.update(&nalgebra::Vector2::new(f64::NAN, 0.0)),
        Err(KalmanError::NonFinite {
            what: "measurement"
        })
    ));
    assert!(matches!(
        cv.set_dt_s(f64::INFINITY),
        Err(KalmanError::NonFinite { .. })
    ));
    // Δt² · 1e300 overflows.
    assert!(matches!(
        cv.predict(),
        Err(KalmanError::NonFinite {
            what: "covariance after predict"
        })
    ));
    assert!(matches!(
        cv.set_state(SVector::repeat(f64::NAN), SMatrix::identity()),
        Err(KalmanError::NonFinite { .. })
    ));
    assert_eq!(cv, before);
    assert!(matches!(
        ConstantVelocityKalman::<4, 2>::new(
            SVector::zeros(),
            SMatrix::identity(),
            f64::NAN,
            SMatrix::zeros(),
            SMatrix::identity(),
        ),
        Err(KalmanError::NonFinite {
            what: "frame interval"
        })
    ));
}
