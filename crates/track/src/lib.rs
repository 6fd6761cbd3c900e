//! Landing-pad tracking for touchdown.
//!
//! - [`KalmanFilter`]: a small const-generic linear Kalman filter on stack matrices (Joseph-form
//!   update, Cholesky solves, no heap allocation, errors instead of panics).
//! - [`ConstantVelocityKalman`]: the same filter specialised to `A = [[I, Δt·I], [0, I]]`,
//!   `H = [I 0]`, computed by blocks (the paper's model at a fraction of the cost).
//! - [`PadTracker`]: the paper's 10-state constant-velocity model of the pad's image
//!   `[xc, yc, w, h, θ]` with gating, coasting, θ symmetry wrapping and Δt from timestamps.
//! - [`reference`](mod@reference): the paper's equations transcribed literally, as test oracle and benchmark
//!   baseline.

pub mod constant_velocity;
pub mod error;
pub mod kalman;
pub mod reference;
pub mod tracker;

pub use constant_velocity::ConstantVelocityKalman;
pub use error::{KalmanError, TrackError};
pub use kalman::{Gated, KalmanFilter, UpdateInfo};
pub use reference::ReferenceKalman;
pub use tracker::{
    CHI2_5DOF_999, MEAS_DIM, PAPER_P0_DIAG, PAPER_Q_DIAG, PAPER_R_DIAG, PadFilter, PadTracker,
    Preset, RESPONSIVE_P0_DIAG, RESPONSIVE_Q_DIAG, RESPONSIVE_R_DIAG, STATE_DIM, TrackerConfig,
    TrackerStats, wrap_angle_deg,
};
