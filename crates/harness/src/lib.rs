//! The lockstep harness: one landing in one process, deterministic for a seed
//! ([`episode`], scored by [`scoring`], its world sampled from the `[scenario]`), campaigns of
//! many on one worker pool ([`campaign`], [`pool`], the picture in [`picture`]) and the
//! fault-injection campaign ([`faults`], a [`episode::Disturbance`] of the loop).

pub mod campaign;
pub mod episode;
pub mod faults;
pub mod picture;
pub mod pool;
pub mod scoring;

pub use episode::{Disturbance, INTERRUPTED_REASON};
pub use scoring::Summary;
