//! Error types of the track crate.

/// Why a Kalman filter operation was refused. The filter is unchanged whenever one is returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum KalmanError {
    /// The innovation covariance `S = H P Hᵀ + R` has no Cholesky factor.
    #[error("innovation covariance S = H P Hᵀ + R is not positive definite")]
    NotPositiveDefinite,
    /// The innovation covariance could not be inverted (only the [`crate::reference`] filter,
    /// which inverts explicitly, reports this).
    #[error("innovation covariance S = H P Hᵀ + R is singular")]
    Singular,
    /// An input, or a result that would have been stored, contains NaN or an infinity.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which quantity was non-finite (e.g. "measurement", "state after update").
        what: &'static str,
    },
}

/// Why a [`crate::PadTracker`] could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackError {
    /// A config value is out of range; `field` names it as written in the config file.
    #[error("invalid tracker config: {field} = {value}: {reason}")]
    InvalidConfig {
        /// Config field, with an index for array entries (e.g. `r_diag[2]`).
        field: String,
        /// The offending value.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// The filter rejected the matrices built from the config.
    #[error("tracker filter setup failed: {0}")]
    Kalman(#[from] KalmanError),
}
