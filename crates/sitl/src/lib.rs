//! The daemon flown from another process, as on a vehicle: `touchdown sim --sitl`. Either the
//! built-in vehicle as its own process ([`builtin`]: MAVLink where PX4 SITL speaks it, camera
//! frames on the bus) or a real autopilot's SITL ([`autopilot`]: PX4 or ArduPilot flies its own
//! physics; touchdown renders the camera from its ground truth and plays the pilot). Both
//! score the landing as the lockstep harness does.

pub mod autopilot;
pub mod builtin;
