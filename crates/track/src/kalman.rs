//! A small linear Kalman filter on stack-allocated nalgebra matrices.
//!
//! `N` is the state dimension, `M` the measurement dimension. Everything lives in `SMatrix` /
//! `SVector`, so [`KalmanFilter::predict`] and [`KalmanFilter::update`] never touch the heap.
//! Every operation computes its result first and only stores it once it is known to be finite,
//! so an `Err` always leaves the filter exactly as it was.

use nalgebra::{ArrayStorage, Cholesky, SMatrix, SVector};

use crate::error::KalmanError;

/// What an accepted measurement did to the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateInfo<const M: usize> {
    /// Innovation `y = z − H x⁻` (measurement minus predicted measurement).
    pub innovation: SVector<f64, M>,
    /// Normalised innovation squared `yᵀ S⁻¹ y`; χ²-distributed with `M` dof when the model fits.
    pub nis: f64,
}

/// What [`KalmanFilter::update_gated`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Gated<const M: usize> {
    /// The gate accepted and the filter was corrected.
    Applied(UpdateInfo<M>),
    /// The gate refused this NIS; the filter is unchanged.
    Rejected { nis: f64 },
    /// The gate accepted but the correction failed (e.g. overflow); the filter is unchanged.
    Failed { nis: f64, error: KalmanError },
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
struct Innovation<const N: usize, const M: usize> {
    y: SVector<f64, M>,
    /// `H P`, reused by the update.
    hp: SMatrix<f64, M, N>,
    s_chol: Cholesky<f64, nalgebra::Const<M>>,
    nis: f64,
}

fn check_finite<const R: usize, const C: usize>(
    m: &SMatrix<f64, R, C>,
    what: &'static str,
) -> Result<(), KalmanError> {
    // Through the contiguous slice: nalgebra's element iterator costs ~10× more here.
    if m.as_slice().iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(KalmanError::NonFinite { what })
    }
}

pub(crate) fn symmetrised<const N: usize>(m: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    let mut out = *m;
    for i in 0..N {
        for j in 0..i {
            let mean = 0.5 * (m[(i, j)] + m[(j, i)]);
            out[(i, j)] = mean;
            out[(j, i)] = mean;
        }
    }
    out
}

// The products below work on the column-major arrays inside `SMatrix` directly: at these
// sizes nalgebra's generic kernels spend more time on dispatch than on arithmetic, and plain
// loops over fixed-size arrays let the compiler unroll and vectorise.
//
// Tracking models are mostly zeros: A = [[I, Δt·I], [0, I]] has 15 non-zeros of 100 and
// H = [I 0] has 5 of 50. `mul_sparse_rhs_t` skips the zero entries of its second factor: exact
// (the same sums without the terms that are zero), and a dense factor costs only one compare
// per entry extra, so it serves the dense products too.

/// `b · aᵀ`, skipping zeros of `a`.
fn mul_sparse_rhs_t<const R: usize, const K: usize, const C: usize>(
    b: &SMatrix<f64, R, K>,
    a: &SMatrix<f64, C, K>,
) -> SMatrix<f64, R, C> {
    let (bd, ad) = (&b.data.0, &a.data.0);
    // One output column at a time, accumulated in registers. (Plain loops: array::from_fn
    // costs more than the arithmetic at this size.)
    let mut out = [[0.0; R]; C];
    for (i, acc) in out.iter_mut().enumerate() {
        for j in 0..K {
            let v = ad[j][i];
            if v != 0.0 {
                for (o, bv) in acc.iter_mut().zip(&bd[j]) {
                    *o += v * bv;
                }
            }
        }
    }
    SMatrix::from_data(ArrayStorage(out))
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
        // A P = (P Aᵀ)ᵀ because P is kept exactly symmetric; column operations are contiguous.
        let ap = mul_sparse_rhs_t(&self.p, &self.a).transpose();
        let p = symmetrised(&(mul_sparse_rhs_t(&ap, &self.a) + self.q));
        check_finite(&x, "state after predict")?;
        check_finite(&p, "covariance after predict")?;
        self.x = x;
        self.p = p;
        Ok(())
    }

    fn innovation(
        &self,
        z: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
    ) -> Result<Innovation<N, M>, KalmanError> {
        check_finite(z, "measurement")?;
        let y = z - self.h * self.x;
        check_finite(&y, "innovation")?;
        let hp = mul_sparse_rhs_t(&self.p, &self.h).transpose();
        let s = symmetrised(&(mul_sparse_rhs_t(&hp, &self.h) + r));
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
        Ok(Innovation { y, hp, s_chol, nis })
    }

    /// Normalised innovation squared `yᵀ S⁻¹ y` that `z` would have, without applying it.
    ///
    /// Lets a caller gate a measurement before correcting with it.
    pub fn nis(&self, z: &SVector<f64, M>) -> Result<f64, KalmanError> {
        self.innovation(z, &self.r).map(|inn| inn.nis)
    }

    /// Measurement update with the Joseph-form covariance
    /// `P = (I − K H) P (I − K H)ᵀ + K R Kᵀ`, which stays symmetric positive semi-definite under
    /// rounding, unlike `P = (I − K H) P`.
    pub fn update(&mut self, z: &SVector<f64, M>) -> Result<UpdateInfo<M>, KalmanError> {
        let innovation = self.innovation(z, &self.r)?;
        let r = self.r;
        self.apply(innovation, &r)
    }

    /// Measurement update that a gate may refuse: the innovation is computed once, `accept`
    /// sees its NIS, and the filter is corrected only if it says yes. An `Err` means the
    /// innovation itself could not be formed; nothing changes in any case but `Applied`.
    pub fn update_gated(
        &mut self,
        z: &SVector<f64, M>,
        accept: impl FnOnce(f64) -> bool,
    ) -> Result<Gated<M>, KalmanError> {
        let r = self.r;
        self.update_gated_with_noise(z, &r, accept)
    }

    /// [`Self::update_gated`] for a measurement with noise `r` of its own (another sensor of
    /// the same quantities), instead of the filter's.
    pub fn update_gated_with_noise(
        &mut self,
        z: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
        accept: impl FnOnce(f64) -> bool,
    ) -> Result<Gated<M>, KalmanError> {
        check_finite(r, "measurement noise")?;
        let r = symmetrised(r);
        let innovation = self.innovation(z, &r)?;
        let nis = innovation.nis;
        if !accept(nis) {
            return Ok(Gated::Rejected { nis });
        }
        Ok(match self.apply(innovation, &r) {
            Ok(info) => Gated::Applied(info),
            Err(error) => Gated::Failed { nis, error },
        })
    }

    fn apply(
        &mut self,
        innovation: Innovation<N, M>,
        r: &SMatrix<f64, M, M>,
    ) -> Result<UpdateInfo<M>, KalmanError> {
        let Innovation { y, hp, s_chol, nis } = innovation;
        // K = P Hᵀ S⁻¹, so Kᵀ = S⁻¹ H P (S and P symmetric): a Cholesky solve, no inverse.
        let k: SMatrix<f64, N, M> = s_chol.solve(&hp).transpose();
        let x = self.x + k * y;
        // Joseph form L P Lᵀ + K R Kᵀ with L = I − K H, associated so that no N × N × N
        // product is needed: L P = P − K (H P); (L P) Lᵀ = L P − (L P) Hᵀ Kᵀ; so
        // P⁺ = L P + (K R − (L P) Hᵀ) Kᵀ. Valid for any K, not only the optimal one.
        let lp = self.p - mul_sparse_rhs_t(&k, &hp.transpose());
        let g = mul_sparse_rhs_t(&k, &r.transpose()) - mul_sparse_rhs_t(&lp, &self.h);
        let p = symmetrised(&(lp + mul_sparse_rhs_t(&g, &k)));
        check_finite(&x, "state after update")?;
        check_finite(&p, "covariance after update")?;
        self.x = x;
        self.p = p;
        Ok(UpdateInfo { innovation: y, nis })
    }
}
