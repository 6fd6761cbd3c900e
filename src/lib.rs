//! The `touchdown` binary's library half: configuration and the subcommands, so that the
//! integration tests can reach them.

pub mod bench;
pub mod config;
pub mod detect_cmd;
#[cfg(feature = "sim")]
pub mod episode;
pub mod pad_cmd;
pub mod pipeline;
#[cfg(feature = "sim")]
pub mod scenario;
#[cfg(feature = "sim")]
pub mod sim_cmd;
