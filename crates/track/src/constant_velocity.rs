//! The constant-velocity Kalman filter with its structure built in.
//!
//! State `x = [p, v]` (`M` position-like components, then their rates, `N = 2M`), transition
//! `A = [[I, Δt·I], [0, I]]`, measurement `H = [I 0]`: the paper's pad model. The same filter
//! as [`KalmanFilter`](crate::KalmanFilter) with those matrices, to rounding, but the products
//! with `A` and `H` are never formed: with `P = [[Ppp, Ppv], [Pvp, Pvv]]`,
//!
//! ```text
//! predict:  p = p + Δt v
//!           Ppp = Ppp + Δt (Ppv + Pvp + Δt Pvv) + Qpp,   Ppv = Ppv + Δt Pvv + Qpv,   Pvv = Pvv + Qvv
//! update:   S = Ppp + R = L Lᵀ (Cholesky),  U = L⁻¹ [Ppp Ppv]  (M × N),  w = L⁻¹ (z − p)
//!           x = x + Uᵀ w,   P = P − Uᵀ U,   NIS = |w|²
//! ```
//!
//! The update is `P − K S Kᵀ` with `K = Uᵀ L⁻¹`: exact for the optimal gain, and `Uᵀ U` is
//! symmetric by construction, so P stays exactly symmetric with no averaging pass. About
//! 8 M³ + 15 M² flops per predict + update (≈ 1,400 for M = 5, two thirds of them in
//! `P − Uᵀ U`), against ≈ 4,000 for the generic filter's products with the Joseph form. As
//! in the generic filter, an `Err` always leaves the filter unchanged.

use nalgebra::{ArrayStorage, SMatrix, SVector};

use crate::error::KalmanError;
use crate::kalman::{Gated, UpdateInfo, symmetrised};

/// Constant-velocity Kalman filter for `M` measured components and `N = 2M` states.
///
/// `N` is a separate parameter only because stable Rust cannot write `2 * M` in a type; any
/// other `N` fails to compile.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstantVelocityKalman<const N: usize, const M: usize> {
    x: SVector<f64, N>,
    p: SMatrix<f64, N, N>,
    dt_s: f64,
    q: SMatrix<f64, N, N>,
    r: SMatrix<f64, M, M>,
}

/// What the gate sees, and what the correction reuses.
struct Innovation<const N: usize, const M: usize> {
    y: SVector<f64, M>,
    /// Rows of `U = L⁻¹ [Ppp Ppv]`, each contiguous so the updates below vectorise.
    u: [[f64; N]; M],
    /// `w = L⁻¹ y`.
    w: [f64; M],
    nis: f64,
}

/// Whether every entry of a column-major array (`SMatrix::data.0`) is finite, as
/// `Σ v·0 == 0`: `0·∞` and `0·NaN` are NaN, and NaN survives any sum. One multiply-add per
/// entry, in a lane per row so it vectorises down the columns; a branch-free `is_finite` per
/// entry costs about twice as much, and this runs over P twice per step.
#[inline(always)]
fn all_finite<const R: usize, const C: usize>(columns: &[[f64; R]; C]) -> bool {
    let mut acc = [0.0f64; R];
    for column in columns {
        for (a, v) in acc.iter_mut().zip(column) {
            *a += v * 0.0;
        }
    }
    acc.iter().sum::<f64>() == 0.0
}

#[inline(always)]
fn check_finite<const R: usize, const C: usize>(
    columns: &[[f64; R]; C],
    what: &'static str,
) -> Result<(), KalmanError> {
    if all_finite(columns) {
        Ok(())
    } else {
        Err(KalmanError::NonFinite { what })
    }
}

impl<const N: usize, const M: usize> ConstantVelocityKalman<N, M> {
    const STATE_IS_TWICE_MEASUREMENT: () = assert!(N == 2 * M, "N must be 2 * M");

    /// Builds the filter from its initial state `x0`, covariance `p0`, frame interval `dt_s`
    /// and noise covariances (`q` added once per [`Self::predict`]).
    ///
    /// `p0`, `q` and `r` are symmetrised; only finiteness is checked, as in
    /// [`KalmanFilter::new`](crate::KalmanFilter::new).
    pub fn new(
        x0: SVector<f64, N>,
        p0: SMatrix<f64, N, N>,
        dt_s: f64,
        q: SMatrix<f64, N, N>,
        r: SMatrix<f64, M, M>,
    ) -> Result<Self, KalmanError> {
        let () = Self::STATE_IS_TWICE_MEASUREMENT;
        check_finite(&x0.data.0, "initial state")?;
        check_finite(&p0.data.0, "initial covariance")?;
        check_finite(&[[dt_s]], "frame interval")?;
        check_finite(&q.data.0, "process noise")?;
        check_finite(&r.data.0, "measurement noise")?;
        Ok(Self {
            x: x0,
            p: symmetrised(&p0),
            dt_s,
            q: symmetrised(&q),
            r: symmetrised(&r),
        })
    }

    /// State estimate `x = [p, v]`.
    pub fn state(&self) -> &SVector<f64, N> {
        &self.x
    }

    /// State covariance `P`.
    pub fn covariance(&self) -> &SMatrix<f64, N, N> {
        &self.p
    }

    /// Frame interval `Δt` of [`Self::predict`], in seconds.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Process noise covariance `Q`.
    pub fn process_noise(&self) -> &SMatrix<f64, N, N> {
        &self.q
    }

    /// Measurement noise covariance `R`.
    pub fn measurement_noise(&self) -> &SMatrix<f64, M, M> {
        &self.r
    }

    /// The transition matrix `A = [[I, Δt·I], [0, I]]` this filter applies (never used inside).
    pub fn transition(&self) -> SMatrix<f64, N, N> {
        let mut a = SMatrix::identity();
        for i in 0..M {
            a[(i, i + M)] = self.dt_s;
        }
        a
    }

    /// The measurement matrix `H = [I 0]` (never used inside).
    pub fn measurement_matrix(&self) -> SMatrix<f64, M, N> {
        SMatrix::identity()
    }

    /// Replaces state and covariance, e.g. to (re-)initialise from a measurement.
    pub fn set_state(
        &mut self,
        x: SVector<f64, N>,
        p: SMatrix<f64, N, N>,
    ) -> Result<(), KalmanError> {
        check_finite(&x.data.0, "state")?;
        check_finite(&p.data.0, "covariance")?;
        self.x = x;
        self.p = symmetrised(&p);
        Ok(())
    }

    /// Sets the frame interval of the next predictions, in seconds.
    pub fn set_dt_s(&mut self, dt_s: f64) -> Result<(), KalmanError> {
        check_finite(&[[dt_s]], "frame interval")?;
        self.dt_s = dt_s;
        Ok(())
    }

    /// Time update `x = A x`, `P = A P Aᵀ + Q`, by blocks.
    ///
    /// Fails with [`KalmanError::NonFinite`] (and changes nothing) if the result overflows.
    // Indices, not iterators: they spell out which block each entry comes from.
    #[allow(clippy::needless_range_loop)]
    pub fn predict(&mut self) -> Result<(), KalmanError> {
        let dt_s = self.dt_s;
        let mut x = self.x;
        for i in 0..M {
            x[i] += dt_s * self.x[i + M];
        }
        // Column-major arrays, `p[c][r] = P[r, c]`; P is exactly symmetric, so a row of P
        // can be read as the matching column.
        let (p, q) = (&self.p.data.0, &self.q.data.0);
        let mut out = [[0.0; N]; N];
        for j in 0..M {
            let (out_col, p_col, q_col) = (&mut out[M + j], &p[M + j], &q[M + j]);
            for r in 0..M {
                // Ppv' = Ppv + Δt Pvv + Qpv
                out_col[r] = p_col[r] + dt_s * p_col[M + r] + q_col[r];
            }
            for r in M..N {
                // Pvv' = Pvv + Qvv
                out_col[r] = p_col[r] + q_col[r];
            }
        }
        for j in 0..M {
            for r in 0..M {
                // Ppp' = Ppp + Δt (Ppv + Pvp + Δt Pvv) + Qpp. `Ppv[r, j] + Pvp[r, j]` reads
                // the same two numbers for (r, j) and (j, r), so the block comes out exactly
                // symmetric.
                let cross = p[M + j][r] + p[j][M + r];
                out[j][r] = p[j][r] + dt_s * (cross + dt_s * p[M + j][M + r]) + q[j][r];
            }
            for r in M..N {
                // Pvp' = Ppv'ᵀ
                out[j][r] = out[r][j];
            }
        }
        check_finite(&x.data.0, "state after predict")?;
        check_finite(&out, "covariance after predict")?;
        self.x = x;
        self.p = SMatrix::from_data(ArrayStorage(out));
        Ok(())
    }

    #[inline(always)]
    fn innovation(&self, z: &SVector<f64, M>) -> Result<Innovation<N, M>, KalmanError> {
        check_finite(&z.data.0, "measurement")?;
        let y = SVector::<f64, M>::from_fn(|i, _| z[i] - self.x[i]);
        check_finite(&y.data.0, "innovation")?;
        let (p, r) = (&self.p.data.0, &self.r.data.0);
        // S = H P Hᵀ + R = Ppp + R.
        let mut s = [[0.0; M]; M];
        for (c, s_col) in s.iter_mut().enumerate() {
            for (row, v) in s_col.iter_mut().enumerate() {
                *v = p[c][row] + r[c][row];
            }
        }
        check_finite(&s, "innovation covariance")?;

        // Cholesky S = L Lᵀ; `l[i][k] = L[i, k]` below the diagonal. The diagonal is only
        // ever divided by, so only its reciprocals are kept.
        let mut l = [[0.0; M]; M];
        let mut inv_pivot = [0.0; M];
        for i in 0..M {
            for k in 0..=i {
                let mut sum = s[k][i];
                for (lim, lkm) in l[i][..k].iter().zip(&l[k][..k]) {
                    sum -= lim * lkm;
                }
                if i == k {
                    if sum.is_nan() || sum <= 0.0 {
                        return Err(KalmanError::NotPositiveDefinite);
                    }
                    inv_pivot[i] = 1.0 / sum.sqrt();
                } else {
                    l[i][k] = sum * inv_pivot[k];
                }
            }
        }

        // Forward substitution for all N + 1 right-hand sides at once: the rows of
        // [Ppp Ppv] = H P are the first M columns of P (symmetry), and y.
        let mut u = [[0.0; N]; M];
        let mut w = [0.0; M];
        for i in 0..M {
            let mut row = p[i];
            let mut wi = y[i];
            for k in 0..i {
                let lik = l[i][k];
                for (v, uk) in row.iter_mut().zip(&u[k]) {
                    *v -= lik * uk;
                }
                wi -= lik * w[k];
            }
            for v in &mut row {
                *v *= inv_pivot[i];
            }
            u[i] = row;
            w[i] = wi * inv_pivot[i];
        }
        // yᵀ S⁻¹ y = |L⁻¹ y|².
        let nis: f64 = w.iter().map(|v| v * v).sum();
        if !nis.is_finite() {
            return Err(KalmanError::NonFinite { what: "NIS" });
        }
        Ok(Innovation { y, u, w, nis })
    }

    /// Normalised innovation squared `yᵀ S⁻¹ y` that `z` would have, without applying it.
    pub fn nis(&self, z: &SVector<f64, M>) -> Result<f64, KalmanError> {
        self.innovation(z).map(|inn| inn.nis)
    }

    /// Measurement update `x = x + K y`, `P = P − K S Kᵀ` (see the module docs).
    ///
    /// Fails with [`KalmanError::NotPositiveDefinite`] if `S = Ppp + R` has no Cholesky
    /// factor, or [`KalmanError::NonFinite`] on non-finite input or overflow; nothing changes
    /// then.
    pub fn update(&mut self, z: &SVector<f64, M>) -> Result<UpdateInfo<M>, KalmanError> {
        let innovation = self.innovation(z)?;
        self.apply(innovation)
    }

    /// Measurement update that a gate may refuse, as
    /// [`KalmanFilter::update_gated`](crate::KalmanFilter::update_gated).
    pub fn update_gated(
        &mut self,
        z: &SVector<f64, M>,
        accept: impl FnOnce(f64) -> bool,
    ) -> Result<Gated<M>, KalmanError> {
        let innovation = self.innovation(z)?;
        let nis = innovation.nis;
        if !accept(nis) {
            return Ok(Gated::Rejected { nis });
        }
        Ok(match self.apply(innovation) {
            Ok(info) => Gated::Applied(info),
            Err(error) => Gated::Failed { nis, error },
        })
    }

    #[inline(always)]
    fn apply(&mut self, innovation: Innovation<N, M>) -> Result<UpdateInfo<M>, KalmanError> {
        let Innovation { y, u, w, nis } = innovation;
        // K y = Uᵀ L⁻¹ y = Uᵀ w.
        let mut x = self.x;
        for (uk, wk) in u.iter().zip(&w) {
            for (xj, ukj) in x.iter_mut().zip(uk) {
                *xj += ukj * wk;
            }
        }
        // K S Kᵀ = Uᵀ U. Entry (r, c) sums the products u[k][r]·u[k][c] in the same order as
        // entry (c, r), so P stays exactly symmetric and Pvp is Ppvᵀ: the position columns are
        // computed whole, the velocity columns only below the diagonal block, and the rest is
        // mirrored (a quarter of the work saved). Sums go to locals so they stay in registers.
        let p = &self.p.data.0;
        let mut out = [[0.0; N]; N];
        for c in 0..M {
            let mut kskt_col = [0.0; N];
            for uk in &u {
                let ukc = uk[c];
                for (v, ukr) in kskt_col.iter_mut().zip(uk) {
                    *v += ukc * ukr;
                }
            }
            for r in 0..N {
                out[c][r] = p[c][r] - kskt_col[r];
            }
        }
        for c in M..N {
            let mut kskt_col = [0.0; M];
            for uk in &u {
                let ukc = uk[c];
                for (v, ukr) in kskt_col.iter_mut().zip(&uk[M..]) {
                    *v += ukc * ukr;
                }
            }
            for r in 0..M {
                out[c][r] = out[r][c];
                out[c][M + r] = p[c][M + r] - kskt_col[r];
            }
        }
        check_finite(&x.data.0, "state after update")?;
        check_finite(&out, "covariance after update")?;
        self.x = x;
        self.p = SMatrix::from_data(ArrayStorage(out));
        Ok(UpdateInfo { innovation: y, nis })
    }
}
