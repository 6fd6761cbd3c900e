//! A direct transcription of the paper's Kalman equations (3–15), kept as the test oracle and
//! as the baseline for the `kf_step` benchmark.
//!
//! It mirrors the original system's Eigen `MatrixXd` code on purpose: heap-allocated
//! [`DMatrix`]/[`DVector`], an explicit inverse of the innovation covariance and the simple
//! covariance update `P = (I − K H) P`. No gating, no angle wrapping, no symmetrisation:
//!
//! ```text
//! x = A x
//! P = A P Aᵀ + Q
//! K = P Hᵀ (H P Hᵀ + R)⁻¹
//! x = x + K (z − H x)
//! P = (I − K H) P
//! ```
//!
//! Use [`crate::KalmanFilter`] / [`crate::PadTracker`] for real work.

use nalgebra::{DMatrix, DVector};

use crate::error::KalmanError;
use crate::tracker::{MEAS_DIM, PAPER_P0_DIAG, PAPER_Q_DIAG, PAPER_R_DIAG, STATE_DIM};

/// The paper's 10-state constant-velocity filter, written the way the original code was.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceKalman {
    x: DVector<f64>,
    p: DMatrix<f64>,
    a: DMatrix<f64>,
    h: DMatrix<f64>,
    q: DMatrix<f64>,
    r: DMatrix<f64>,
}

impl ReferenceKalman {
    /// The paper's model and noise values with a fixed frame interval `dt_s`; state zero,
    /// covariance `P0`.
    pub fn paper(dt_s: f64) -> Self {
        let mut a = DMatrix::<f64>::identity(STATE_DIM, STATE_DIM);
        let mut h = DMatrix::<f64>::zeros(MEAS_DIM, STATE_DIM);
        for i in 0..MEAS_DIM {
            a[(i, i + MEAS_DIM)] = dt_s;
            h[(i, i)] = 1.0;
        }
        Self {
            x: DVector::zeros(STATE_DIM),
            p: DMatrix::from_diagonal(&DVector::from_column_slice(&PAPER_P0_DIAG)),
            a,
            h,
            q: DMatrix::from_diagonal(&DVector::from_column_slice(&PAPER_Q_DIAG)),
            r: DMatrix::from_diagonal(&DVector::from_column_slice(&PAPER_R_DIAG)),
        }
    }

    /// Starts from a measurement: position-like states from `z`, rates zero, `P = P0`
    /// (what [`crate::PadTracker`] does on its first observation).
    pub fn initialise(&mut self, z: &[f64; 5]) {
        self.x = DVector::zeros(STATE_DIM);
        self.x.rows_mut(0, MEAS_DIM).copy_from_slice(z);
        self.p = DMatrix::from_diagonal(&DVector::from_column_slice(&PAPER_P0_DIAG));
    }

    /// `x = A x`, `P = A P Aᵀ + Q`.
    pub fn predict(&mut self) {
        self.x = &self.a * &self.x;
        self.p = &self.a * &self.p * self.a.transpose() + &self.q;
    }

    /// `K = P Hᵀ (H P Hᵀ + R)⁻¹`, `x = x + K (z − H x)`, `P = (I − K H) P`.
    ///
    /// Fails with [`KalmanError::Singular`] (state unchanged) if `H P Hᵀ + R` has no inverse.
    pub fn update(&mut self, z: &[f64; 5]) -> Result<(), KalmanError> {
        let z = DVector::from_column_slice(z);
        let s = &self.h * &self.p * self.h.transpose() + &self.r;
        let s_inv = s.try_inverse().ok_or(KalmanError::Singular)?;
        let k = &self.p * self.h.transpose() * s_inv;
        self.x = &self.x + &k * (z - &self.h * &self.x);
        let i = DMatrix::<f64>::identity(STATE_DIM, STATE_DIM);
        self.p = (i - &k * &self.h) * &self.p;
        Ok(())
    }

    /// State `[xc, yc, w, h, θ, ẋc, ẏc, ẇ, ḣ, θ̇]`.
    pub fn state(&self) -> &DVector<f64> {
        &self.x
    }

    /// State covariance `P` (10 × 10).
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.p
    }
}
