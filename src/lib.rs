//! The `touchdown` binary's library half: configuration and the subcommands, so that the
//! integration tests can reach them.

pub mod bench;
pub mod config;
pub mod detect_cmd;
pub mod episode;
pub mod pad_cmd;
pub mod pipeline;
pub mod scenario;
pub mod sim_cmd;
