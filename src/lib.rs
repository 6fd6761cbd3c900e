//! The `touchdown` binary's library half: configuration and the subcommands, so that the
//! integration tests can reach them.

#[cfg(feature = "sim")]
pub mod autopilot_sitl;
pub mod bench;
pub mod bench_board;
#[cfg(feature = "sim")]
pub mod bench_log;
pub mod calibrate_cmd;
pub mod camera_cmd;
pub mod camera_v4l2;
pub mod config;
pub mod daemon;
pub mod detect_cmd;
#[cfg(feature = "sim")]
pub mod episode;
#[cfg(feature = "sim")]
pub mod faults;
#[cfg(feature = "sim")]
pub mod hard_cmd;
#[cfg(feature = "sim")]
pub mod hard_set;
pub mod pad_cmd;
pub mod pipeline;
pub mod replay;
pub mod runlog;
#[cfg(feature = "sim")]
pub mod scenario;
pub mod signing_cmd;
#[cfg(feature = "sim")]
pub mod sim_cmd;
#[cfg(feature = "sim")]
pub mod sitl;
