//! The tools around the flight: `touchdown detect` ([`detect`]: the detector on images, with
//! annotated output), `pad` ([`pad`]: a printable pad), `calibrate` ([`calibrate`]: a camera
//! from chessboard or ChArUco views), `hard-set` ([`hard_set`]: the detector on hard scenes)
//! and `bench` ([`bench`]: each benchmark beside a baseline in the same run).

pub mod bench;
pub mod calibrate;
pub mod detect;
#[cfg(feature = "sim")]
pub mod hard_set;
pub mod pad;
