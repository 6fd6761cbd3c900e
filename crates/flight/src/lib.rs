//! What every runner of the pipeline shares: the daemon on a vehicle, the lockstep simulator,
//! the SITL harnesses and replay. One pass of detect → track → control per frame
//! ([`pipeline`]), the run's MCAP log ([`runlog`]) and its replay ([`replay`]), one set of
//! statistics ([`stats`]), the stop token a run watches ([`stop`]) and a lock that survives a
//! panicked holder ([`sync`]).

pub mod pipeline;
pub mod replay;
pub mod runlog;
pub mod stats;
pub mod stop;
pub mod sync;

pub use pipeline::{FrameInput, FrameResult, Pipeline};
pub use runlog::RunLog;
pub use stop::StopToken;
