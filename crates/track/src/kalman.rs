//! A small linear Kalman filter on stack-allocated nalgebra matrices.
//!
//! `N` is the state dimension, `M` the measurement dimension. Everything lives in `SMatrix` /
//! `SVector`, so [`KalmanFilter::predict`] and [`KalmanFilter::update`] never touch the heap.
//! Every operation computes its result first and only stores it once it is known to be finite,
//! so an `Err` always leaves the filter exactly as it was.

use nalgebra::{Cholesky, SMatrix, SVector};

use crate::error::KalmanError;

/// What an accepted measurement did to the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateInfo<const M: usize> {
    /// Innovation `y = z − H x⁻` (measurement minus predicted measurement).
    pub innovation: SVector<f64, M>,
    /// Normalised innovation squared `yᵀ S⁻¹ y`; χ²-distributed with `M` dof when the model fits.
    pub nis: f64,
}

/// Linear Kalman filter `x' = A x + w`, `z = H x + v`, `w ~ N(0, Q)`, `v ~ N(0, R)`.
#[derive(Debug, Clone, PartialEq)]
pub struct KalmanFilter<const N: usize, const M: usize> {
    x: SVector<f64, N>,
    p: SMatrix<f64, N, N>,
    a: SMatrix<f64, N, N>,
    h: SMatrix<f64, M, N>,
    q: SMatrix<f64, N, N>,
    r: SMatrix<f64, M, M>,
}

/// Innovation and the Cholesky factor of its covariance, shared by `nis` and `update`.
struct Innovation<const M: usize> {
    y: SVector<f64, M>,
    s_chol: Cholesky<f64, nalgebra::Const<M>>,
    nis: f64,
}

fn check_finite<const R: usize, const C: usize>(
    m: &SMatrix<f64, R, C>,
    what: &'static str,
) -> Result<(), KalmanError> {
    if m.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(KalmanError::NonFinite { what })
    }
}

fn symmetrised<const N: usize>(m: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    (m + m.transpose()) * 0.5
}

impl<const N: usize, const M: usize> KalmanFilter<N, M> {
    /// Builds a filter from its initial state `x0`, covariance `p0` and model matrices.
    ///
    /// `p0`, `q` and `r` are symmetrised. Only finiteness is checked here; a covariance that is not positive semi-definite shows
    /// up later as [`KalmanError::NotPositiveDefinite`] from [`Self::update`].
    pub fn new(
        x0: SVector<f64, N>,
        p0: SMatrix<f64, N, N>,
        a: SMatrix<f64, N, N>,
        h: SMatrix<f64, M, N>,
        q: SMatrix<f64, N, N>,
        r: SMatrix<f64, M, M>,
    ) -> Result<Self, KalmanError> {
        check_finite(&x0, "initial state")?;
        check_finite(&p0, "initial covariance")?;
        check_finite(&a, "transition matrix")?;
        check_finite(&h, "measurement matrix")?;
        check_finite(&q, "process noise")?;
        check_finite(&r, "measurement noise")?;
        Ok(Self {
            x: x0,
            p: symmetrised(&p0),
            a,
            h,
            q: symmetrised(&q),
            r: symmetrised(&r),
        })
    }

    /// State estimate `x`.
    pub fn state(&self) -> &SVector<f64, N> {
        &self.x
    }

    /// State covariance `P`.
    pub fn covariance(&self) -> &SMatrix<f64, N, N> {
        &self.p
    }

    /// Transition matrix `A`.
    pub fn transition(&self) -> &SMatrix<f64, N, N> {
        &self.a
    }

    /// Measurement matrix `H`.
    pub fn measurement_matrix(&self) -> &SMatrix<f64, M, N> {
        &self.h
    }

    /// Process noise covariance `Q` (added once per [`Self::predict`]).
    pub fn process_noise(&self) -> &SMatrix<f64, N, N> {
        &self.q
    }

    /// Measurement noise covariance `R`.
    pub fn measurement_noise(&self) -> &SMatrix<f64, M, M> {
        &self.r
    }

    /// Replaces state and covariance, e.g. to (re-)initialise from a measurement.
    pub fn set_state(
        &mut self,
        x: SVector<f64, N>,
        p: SMatrix<f64, N, N>,
    ) -> Result<(), KalmanError> {
        check_finite(&x, "state")?;
        check_finite(&p, "covariance")?;
        self.x = x;
        self.p = symmetrised(&p);
        Ok(())
    }

    /// Replaces the transition matrix `A` (e.g. when the frame interval changes).
    pub fn set_transition(&mut self, a: SMatrix<f64, N, N>) -> Result<(), KalmanError> {
        check_finite(&a, "transition matrix")?;
        self.a = a;
        Ok(())
    }

    /// Time update: `x = A x`, `P = A P Aᵀ + Q`.
    ///
    /// Fails with [`KalmanError::NonFinite`] (and changes nothing) if the result overflows.
    pub fn predict(&mut self) -> Result<(), KalmanError> {
        let x = self.a * self.x;
        let p = symmetrised(&(self.a * self.p * self.a.transpose() + self.q));
        check_finite(&x, "state after predict")?;
        check_finite(&p, "covariance after predict")?;
        self.x = x;
        self.p = p;
        Ok(())
    }

    fn innovation(&self, z: &SVector<f64, M>) -> Result<Innovation<M>, KalmanError> {
        check_finite(z, "measurement")?;
        let y = z - self.h * self.x;
        check_finite(&y, "innovation")?;
        let s = symmetrised(&(self.h * self.p * self.h.transpose() + self.r));
        check_finite(&s, "innovation covariance")?;
        let s_chol = Cholesky::new(s).ok_or(KalmanError::NotPositiveDefinite)?;
        // yᵀ S⁻¹ y = |L⁻¹ y|², one triangular solve instead of an inverse.
        let nis = s_chol
            .l_dirty()
            .solve_lower_triangular(&y)
            .map(|w| w.norm_squared())
            .ok_or(KalmanError::NotPositiveDefinite)?;
        if !nis.is_finite() {
            return Err(KalmanError::NonFinite { what: "NIS" });
        }
        Ok(Innovation { y, s_chol, nis })
    }

    /// Normalised innovation squared `yᵀ S⁻¹ y` that `z` would have, without applying it.
    ///
    /// Lets a caller gate a measurement before correcting with it.
    pub fn nis(&self, z: &SVector<f64, M>) -> Result<f64, KalmanError> {
        self.innovation(z).map(|inn| inn.nis)
    }

    /// Measurement update with the Joseph-form covariance
    /// `P = (I − K H) P (I − K H)ᵀ + K R Kᵀ`, which stays symmetric positive semi-definite under
    /// rounding, unlike `P = (I − K H) P`.
    pub fn update(&mut self, z: &SVector<f64, M>) -> Result<UpdateInfo<M>, KalmanError> {
        let Innovation { y, s_chol, nis } = self.innovation(z)?;
        // K = P Hᵀ S⁻¹, so Kᵀ = S⁻¹ H P (S and P symmetric): a Cholesky solve, no inverse.
        let k: SMatrix<f64, N, M> = s_chol.solve(&(self.h * self.p)).transpose();
        let x = self.x + k * y;
        let i_kh = SMatrix::<f64, N, N>::identity() - k * self.h;
        let p = symmetrised(&(i_kh * self.p * i_kh.transpose() + k * self.r * k.transpose()));
        check_finite(&x, "state after update")?;
        check_finite(&p, "covariance after update")?;
        self.x = x;
        self.p = p;
        Ok(UpdateInfo { innovation: y, nis })
    }
}
