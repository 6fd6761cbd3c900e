//! The flight companion at run time: `touchdown daemon` (camera frames from the bus →
//! the pipeline → MAVLink to the flight controller, [`runtime`]), `touchdown camera` (a V4L2
//! camera or a video file onto the bus, [`camera`]) and MAVLink signing ([`signing`]). It
//! knows nothing of the simulator: it cannot tell `touchdown sim --sitl` from a vehicle.

pub mod camera;
pub mod runtime;
pub mod signing;

pub use runtime::{DaemonOptions, DaemonSummary, run};
