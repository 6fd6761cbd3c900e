//! The pilot's part before the daemon engages: wait until the autopilot is ready to arm, set
//! its parameters, arm, take off to the scenario's start height, fly to its start offset and
//! heading, and hold there (PX4 Hold; ArduPilot a GUIDED hover: LOITER would follow the
//! simulated RC's throttle stick, which sits at its minimum, and sink).

use flight::sync::lock;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use mavlink_link::Autopilot;
use mavlink_link::mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavParamType, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
    PositionTargetTypemask, SET_POSITION_TARGET_GLOBAL_INT_DATA,
};
use mavlink_link::modes::{ardupilot, px4};

use super::client::{Client, ParamValue};
use super::truth::{LocalTangentPlane, Pose};

const RESULT_ACCEPTED: u8 = 0;
/// MAV_DO_REPOSITION_FLAGS_CHANGE_MODE: PX4 switches to Hold at the new position.
const REPOSITION_CHANGE_MODE: f32 = 1.0;
/// SET_POSITION_TARGET type_mask: use the position and the yaw; ignore velocity,
/// acceleration and yaw rate.
const POSITION_AND_YAW_MASK: u16 = 8 | 16 | 32 | 64 | 128 | 256 | 2048;

/// What the pilot is doing, for the progress line.
pub type Status = Arc<Mutex<String>>;

/// Where the pilot left the vehicle for the daemon.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct StartReport {
    pub pose: Pose,
    /// When it began to hold there (CLOCK_MONOTONIC ns).
    pub holding_since_ns: u64,
}

/// The pilot of one autopilot.
pub(crate) struct Pilot {
    pub autopilot: Autopilot,
    pub fcu: Arc<Client>,
    pub plane: LocalTangentPlane,
    /// The newest true pose, kept up to date by the camera loop.
    pub pose: Arc<Mutex<Option<Pose>>>,
    pub status: Status,
    pub ready_timeout: Duration,
    /// Parameters to set before arming (NAME, value).
    pub params: Vec<(String, f64)>,
}

impl std::fmt::Debug for Pilot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pilot")
            .field("autopilot", &self.autopilot)
            .finish_non_exhaustive()
    }
}

fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI
}

impl Pilot {
    fn say(&self, what: impl Into<String>) {
        let what = what.into();
        tracing::info!("pilot: {what}");
        *lock(&self.status) = what;
    }

    fn pose(&self) -> Option<Pose> {
        *lock(&self.pose)
    }

    fn armed(&self) -> bool {
        self.fcu.inbox().heartbeat.is_some_and(|(_, h)| h.armed())
    }

    fn mode(&self) -> Option<u32> {
        self.fcu.inbox().heartbeat.map(|(_, h)| h.custom_mode)
    }

    /// The refusals the autopilot gave since STATUSTEXT `from`, newest last, joined.
    fn refusal_since(&self, from: usize) -> Option<String> {
        let texts = self.fcu.texts_since(from);
        let worst: Vec<String> = texts
            .iter()
            .filter(|t| t.severity <= 4)
            .map(|t| t.text.clone())
            .collect();
        (!worst.is_empty()).then(|| worst.join("; "))
    }

    /// Sets the mode `custom_mode` with MAV_CMD_DO_SET_MODE and waits until the heartbeat
    /// shows it.
    fn set_mode(&self, main_or_number: f32, sub: f32, wanted: u32, name: &str) -> Result<()> {
        let from = self.fcu.next_text_index();
        let result = self.fcu.command_long(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, main_or_number, sub, 0.0, 0.0, 0.0, 0.0],
            Duration::from_secs(1),
            3,
        )?;
        if result != RESULT_ACCEPTED {
            bail!(
                "{} refused the mode {name}: {}{}",
                self.autopilot,
                mavlink_link::result_name(result),
                self.refusal_since(from)
                    .map(|t| format!(" (\"{t}\")"))
                    .unwrap_or_default()
            );
        }
        let same = |m: u32| mavlink_link::modes::same_mode(self.autopilot, m, wanted);
        if !self.fcu.wait_for(Duration::from_secs(3), |i| {
            i.heartbeat.is_some_and(|(_, h)| same(h.custom_mode))
        }) {
            bail!(
                "{} accepted the mode {name} but its heartbeat does not show it",
                self.autopilot
            );
        }
        Ok(())
    }

    /// Reads parameter `name` (None when the autopilot does not answer: no such parameter).
    pub fn read_param(&self, name: &str) -> Option<f64> {
        self.read_param_raw(name).map(|p| p.value(self.autopilot))
    }

    fn read_param_raw(&self, name: &str) -> Option<ParamValue> {
        self.fcu.inbox().params.remove(name);
        for _ in 0..3 {
            self.fcu
                .send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: 1,
                    target_component: 1,
                    param_id: name.into(),
                }));
            let mut value = None;
            if self.fcu.wait_for(Duration::from_millis(700), |i| {
                value = i.params.get(name).copied();
                value.is_some()
            }) {
                return value;
            }
        }
        None
    }

    /// Sets every configured parameter that differs; returns the names changed.
    fn set_params(&self) -> Result<Vec<String>> {
        let mut changed = Vec::new();
        for (name, value) in &self.params {
            let Some(now) = self.read_param_raw(name) else {
                bail!(
                    "{} has no parameter {name} (it did not answer PARAM_REQUEST_READ)",
                    self.autopilot
                );
            };
            let value = *value;
            let was = now.value(self.autopilot);
            if was == value {
                continue;
            }
            self.say(format!("setting {name} = {value} (was {was})"));
            self.fcu.inbox().params.remove(name);
            // Typed as the autopilot reported it; PX4's integers bit-cast, ArduPilot's not.
            self.fcu.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: now.encode(self.autopilot, value),
                target_system: 1,
                target_component: 1,
                param_id: name.as_str().into(),
                param_type: param_type(now.param_type),
            }));
            let mut echoed = None;
            self.fcu.wait_for(Duration::from_secs(2), |i| {
                echoed = i.params.get(name).map(|p| p.value(self.autopilot));
                echoed.is_some()
            });
            match echoed {
                // A REAL32 echo may differ in the last bits of the f32.
                Some(v) if (v - value).abs() <= 1e-6 * value.abs().max(1.0) => {
                    changed.push(name.clone())
                }
                Some(v) => bail!("{} kept {name} = {v} (asked for {value})", self.autopilot),
                None => bail!("{} did not confirm {name} = {value}", self.autopilot),
            }
        }
        Ok(changed)
    }

    /// Reboots the autopilot (ArduPilot applies PLND_* and many others only then) and waits
    /// for its heartbeat again.
    fn reboot(&self) -> Result<()> {
        self.say(format!(
            "rebooting {} to apply the parameters",
            self.autopilot
        ));
        let result = self.fcu.command_long(
            MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            Duration::from_secs(1),
            3,
        )?;
        if result != RESULT_ACCEPTED {
            bail!(
                "{} refused to reboot: {}",
                self.autopilot,
                mavlink_link::result_name(result)
            );
        }
        let asked = Instant::now();
        // The connection drops and comes back, or (UDP) heartbeats pause.
        let back = self.fcu.wait_for(Duration::from_secs(60), |i| {
            i.connected
                && i.heartbeat
                    .is_some_and(|(at, _)| at > asked + Duration::from_secs(2))
        });
        if !back {
            bail!(
                "{} did not come back within 60 s of the reboot",
                self.autopilot
            );
        }
        Ok(())
    }

    /// Asks for `message_id` every `interval_us` (ArduPilot streams nothing until asked).
    pub fn request_stream(&self, message_id: u32, interval_us: f32) -> Result<u8> {
        self.fcu.command_long(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [message_id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
            Duration::from_secs(1),
            3,
        )
    }

    /// The ArduPilot streams the pilot and the camera need on its link.
    pub fn request_ardupilot_streams(&self) -> Result<()> {
        // SIM_STATE at 50 Hz (the camera's ground truth), the landed state, home, and where
        // it believes it is.
        for (id, interval) in [
            (108, 20_000.0),
            (245, 200_000.0),
            (242, 1_000_000.0),
            (33, 100_000.0),
        ] {
            let result = self.request_stream(id, interval)?;
            if id == 108 && result != RESULT_ACCEPTED {
                bail!(
                    "ArduPilot refused to stream SIM_STATE ({}): only ArduPilot SITL has a ground truth to render from",
                    mavlink_link::result_name(result)
                );
            }
        }
        Ok(())
    }

    /// The mode to arm and take off in: ArduPilot GUIDED (it takes off only in GUIDED or
    /// AUTO); PX4 AUTO.LOITER (PX4 keeps the mode it disarmed in, and after a landing through
    /// offboard that is OFFBOARD again, in which it refuses to arm without a setpoint stream:
    /// "Resolve system health failures first"). Set whenever it is not the mode shown: an
    /// ArduPilot that just rebooted takes its RC switch's mode.
    fn ensure_arming_mode(&self) -> Result<()> {
        let (main_or_number, sub, wanted, name) = match self.autopilot {
            Autopilot::ArduPilot => (ardupilot::GUIDED as f32, 0.0, ardupilot::GUIDED, "GUIDED"),
            Autopilot::Px4 => (
                f32::from(px4::MAIN_AUTO),
                f32::from(px4::AUTO_LOITER),
                px4::custom_mode(px4::MAIN_AUTO, px4::AUTO_LOITER),
                "AUTO.LOITER",
            ),
        };
        let current = self.mode();
        if current.is_some_and(|m| mavlink_link::modes::same_mode(self.autopilot, m, wanted)) {
            return Ok(());
        }
        self.set_mode(main_or_number, sub, wanted, name)
    }

    fn arm(&self) -> Result<()> {
        let started = Instant::now();
        loop {
            if let Err(e) = self.ensure_arming_mode() {
                // Some autopilots refuse mode changes until their estimator is ready: that is
                // a refusal to arm like any other, and retried.
                tracing::info!("pilot: {e:#}");
            }
            let from = self.fcu.next_text_index();
            let result = self.fcu.command_long(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                Duration::from_millis(1500),
                1,
            );
            if let Ok(RESULT_ACCEPTED) = result
                && self.fcu.wait_for(Duration::from_secs(3), |i| {
                    i.heartbeat.is_some_and(|(_, h)| h.armed())
                })
            {
                return Ok(());
            }
            // The refusal's reason comes as STATUSTEXT just after the ACK.
            std::thread::sleep(Duration::from_millis(300));
            let last_refusal = match (self.refusal_since(from), result) {
                (Some(text), _) => text,
                (None, Ok(r)) => mavlink_link::result_name(r),
                (None, Err(e)) => format!("{e:#}"),
            };
            let waited = started.elapsed();
            if waited >= self.ready_timeout {
                bail!(
                    "{} did not become ready to arm within {:.0} s; its last refusal: \"{last_refusal}\"",
                    self.autopilot,
                    self.ready_timeout.as_secs_f64()
                );
            }
            self.say(format!(
                "waiting for {} to be ready to arm ({:.0} s): \"{last_refusal}\"",
                self.autopilot,
                waited.as_secs_f64()
            ));
            std::thread::sleep(Duration::from_millis(2000));
        }
    }

    /// Waits until `done` holds for the true pose; `done` may leave a note on what it still
    /// waits for, which a timeout reports.
    fn wait_pose(
        &self,
        timeout: Duration,
        what: &str,
        mut done: impl FnMut(&Pose, &mut String) -> bool,
    ) -> Result<Pose> {
        let started = Instant::now();
        let mut note = String::new();
        loop {
            if let Some(p) = self.pose()
                && done(&p, &mut note)
            {
                return Ok(p);
            }
            if !self.armed() {
                bail!("{} disarmed while {what}", self.autopilot);
            }
            if started.elapsed() >= timeout {
                let at = self
                    .pose()
                    .map(|p| {
                        format!(
                            " (at {:.2} m north, {:.2} m east, {:.2} m up)",
                            p.position_ned_m[0],
                            p.position_ned_m[1],
                            p.height_m()
                        )
                    })
                    .unwrap_or_default();
                let note = if note.is_empty() {
                    note
                } else {
                    format!("; {note}")
                };
                bail!(
                    "{} did not finish {what} within {:.0} s{at}{note}",
                    self.autopilot,
                    timeout.as_secs_f64()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn take_off(&self, height_m: f64) -> Result<()> {
        self.say(format!("taking off to {height_m:.1} m"));
        let from = self.fcu.next_text_index();
        // PX4 would take an altitude above sea level by its own (drifting) estimate: NaN takes
        // off to its MIS_TAKEOFF_ALT, and the flight to the start sets the height. ArduPilot
        // takes the height above home.
        let altitude = match self.autopilot {
            Autopilot::Px4 => f32::NAN,
            Autopilot::ArduPilot => height_m as f32,
        };
        let result = self.fcu.command_long(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [f32::NAN, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, altitude],
            Duration::from_secs(1),
            3,
        )?;
        if result != RESULT_ACCEPTED {
            bail!(
                "{} refused to take off: {}{}",
                self.autopilot,
                mavlink_link::result_name(result),
                self.refusal_since(from)
                    .map(|t| format!(" (\"{t}\")"))
                    .unwrap_or_default()
            );
        }
        let done_height = match self.autopilot {
            Autopilot::Px4 => 1.5_f64.min(height_m),
            Autopilot::ArduPilot => height_m - 0.3_f64.min(0.15 * height_m),
        };
        let takeoff_mode = px4::custom_mode(px4::MAIN_AUTO, px4::AUTO_TAKEOFF);
        self.wait_pose(Duration::from_secs(60), "the take-off", |p, note| {
            // PX4 switches to Hold when its take-off is done.
            let climbing = self.autopilot == Autopilot::Px4
                && self.mode().is_some_and(|m| {
                    mavlink_link::modes::same_mode(Autopilot::Px4, m, takeoff_mode)
                });
            *note = format!("{:.2} m up", p.height_m());
            p.height_m() >= done_height && !climbing
        })?;
        Ok(())
    }

    /// Where the autopilot must be told to go so that the vehicle ends up at `target_ned_m`
    /// (true): the target shifted by its estimate's error now, as latitude, longitude (degE7)
    /// and altitude above sea level and above home by that estimate.
    fn target_for_estimate(
        &self,
        target_ned_m: [f64; 3],
    ) -> Result<(i32, i32, f64, f64, [f64; 3])> {
        let Some(est) = self.fcu.inbox().estimate else {
            bail!(
                "{} sends no GLOBAL_POSITION_INT: its own position is unknown",
                self.autopilot
            );
        };
        let Some(truth) = self.pose() else {
            bail!("no ground truth");
        };
        let est_ned = self.plane.to_ned(est.position);
        let offset: [f64; 3] = std::array::from_fn(|i| est_ned[i] - truth.position_ned_m[i]);
        let target_est: [f64; 3] = std::array::from_fn(|i| target_ned_m[i] + offset[i]);
        let g = self.plane.to_geodetic(target_est);
        let lat_e7 = (g.lat_deg * 1e7).round() as i32;
        let lon_e7 = (g.lon_deg * 1e7).round() as i32;
        let above_home = est.relative_alt_m + (-target_ned_m[2] - truth.height_m());
        Ok((lat_e7, lon_e7, g.alt_m, above_home, target_est))
    }

    fn fly_to(&self, target_ned_m: [f64; 3], yaw_rad: f64) -> Result<Pose> {
        let height = -target_ned_m[2];
        self.say(format!(
            "flying to the start: {:.2} m north, {:.2} m east, {height:.2} m up, heading {:.1}°",
            target_ned_m[0],
            target_ned_m[1],
            yaw_rad.to_degrees()
        ));
        // Estimates wander (PX4 SIH's by metres in height over a few minutes on a busy
        // machine): the target is given in the autopilot's own frame, as it is now.
        let (lat_e7, lon_e7, amsl_m, above_home_m, target_est) =
            self.target_for_estimate(target_ned_m)?;
        match self.autopilot {
            Autopilot::Px4 => {
                // PX4 takes DO_REPOSITION's altitude above sea level only (a relative frame is
                // read as AMSL too, and lands the vehicle), and its yaw in radians (the spec
                // says degrees).
                let result = self.fcu.command_int(
                    MavCmd::MAV_CMD_DO_REPOSITION,
                    MavFrame::MAV_FRAME_GLOBAL,
                    [-1.0, REPOSITION_CHANGE_MODE, 0.0, yaw_rad as f32],
                    lat_e7,
                    lon_e7,
                    amsl_m as f32,
                    Duration::from_secs(1),
                )?;
                if result != RESULT_ACCEPTED {
                    bail!(
                        "PX4 refused to reposition: {}",
                        mavlink_link::result_name(result)
                    );
                }
            }
            Autopilot::ArduPilot => {
                self.fcu.send(&MavMessage::SET_POSITION_TARGET_GLOBAL_INT(
                    SET_POSITION_TARGET_GLOBAL_INT_DATA {
                        time_boot_ms: 0,
                        lat_int: lat_e7,
                        lon_int: lon_e7,
                        alt: above_home_m as f32,
                        vx: 0.0,
                        vy: 0.0,
                        vz: 0.0,
                        afx: 0.0,
                        afy: 0.0,
                        afz: 0.0,
                        yaw: yaw_rad as f32,
                        yaw_rate: 0.0,
                        type_mask: PositionTargetTypemask::from_bits_retain(POSITION_AND_YAW_MASK),
                        target_system: 1,
                        target_component: 1,
                        coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    },
                ));
            }
        }
        // Settled: the autopilot believes it is there and still, for a second.
        let mut steady_since: Option<Instant> = None;
        let fcu = &self.fcu;
        let plane = self.plane;
        self.wait_pose(Duration::from_secs(45), "the flight to the start", |p, note| {
            let Some(est) = fcu.inbox().estimate else {
                *note = "no GLOBAL_POSITION_INT: the autopilot's own estimate is unknown".into();
                return false;
            };
            let e = plane.to_ned(est.position);
            let d = (e[0] - target_est[0]).hypot(e[1] - target_est[1]);
            // The height as it was commanded: PX4 above sea level, ArduPilot above home.
            let dh = match self.autopilot {
                Autopilot::Px4 => (est.position.alt_m - amsl_m).abs(),
                Autopilot::ArduPilot => (est.relative_alt_m - above_home_m).abs(),
            };
            let dyaw = est
                .heading_rad
                .map_or(0.0, |h| wrap_pi(h - yaw_rad).abs());
            // Still as far as the autopilot knows (on a starved machine the truth wobbles).
            let v = est.velocity_ned_mps;
            let speed = v[0].hypot(v[1]);
            let turn = p.angular_rate_body_radps[2].abs();
            *note = format!(
                "by its own estimate {d:.2} m and {:.1}° from the target, {dh:.2} m off its height, moving at {speed:.2} m/s",
                dyaw.to_degrees()
            );
            let still = speed < 0.3 && v[2].abs() < 0.2 && turn < 0.1;
            if d < 0.4 && dh < 0.3 && dyaw < 5f64.to_radians() && still {
                steady_since.get_or_insert_with(Instant::now).elapsed()
                    >= Duration::from_millis(1000)
            } else {
                steady_since = None;
                false
            }
        })
    }

    /// Everything up to the hold at the start pose.
    pub fn fly_to_start(&self, start_ned_m: [f64; 3], start_yaw_rad: f64) -> Result<StartReport> {
        if !self.params.is_empty() {
            let changed = self.set_params()?;
            if !changed.is_empty() && self.autopilot == Autopilot::ArduPilot {
                self.reboot()?;
                self.request_ardupilot_streams()?;
            }
        }
        self.say(format!("arming {}", self.autopilot));
        self.arm().context("arming")?;
        self.ensure_arming_mode()?;
        self.take_off(-start_ned_m[2])?;
        let pose = self.fly_to(start_ned_m, start_yaw_rad)?;
        if self.autopilot == Autopilot::Px4
            && self
                .mode()
                .is_some_and(|m| px4::split(m) != (px4::MAIN_AUTO, px4::AUTO_LOITER))
        {
            self.set_mode(
                f32::from(px4::MAIN_AUTO),
                f32::from(px4::AUTO_LOITER),
                px4::custom_mode(px4::MAIN_AUTO, px4::AUTO_LOITER),
                "AUTO.LOITER",
            )?;
        }
        self.say("holding at the start: waiting for the daemon");
        Ok(StartReport {
            pose,
            holding_since_ns: bus::monotonic_ns(),
        })
    }

    /// Lands where the vehicle is (the run ended with it in the air): one request, no wait.
    /// Disarms a vehicle that rests on the ground but was not disarmed by its autopilot (PX4's
    /// land detector can flip back to "in air" on SIH's soft ground). Forced: the autopilot
    /// may still believe it flies; the ground truth says it does not.
    pub fn disarm_on_ground(&self) -> Result<u8> {
        self.fcu.command_long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            Duration::from_millis(700),
            2,
        )
    }

    pub fn land_now(&self) -> Result<u8> {
        match self.autopilot {
            Autopilot::Px4 => self.fcu.command_long(
                MavCmd::MAV_CMD_NAV_LAND,
                [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
                Duration::from_millis(700),
                2,
            ),
            Autopilot::ArduPilot => self.fcu.command_long(
                MavCmd::MAV_CMD_DO_SET_MODE,
                [1.0, ardupilot::LAND as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
                Duration::from_millis(700),
                2,
            ),
        }
    }
}

/// MAV_PARAM_TYPE from its number (REAL32 for anything unknown).
fn param_type(n: u8) -> MavParamType {
    match n {
        1 => MavParamType::MAV_PARAM_TYPE_UINT8,
        2 => MavParamType::MAV_PARAM_TYPE_INT8,
        3 => MavParamType::MAV_PARAM_TYPE_UINT16,
        4 => MavParamType::MAV_PARAM_TYPE_INT16,
        5 => MavParamType::MAV_PARAM_TYPE_UINT32,
        6 => MavParamType::MAV_PARAM_TYPE_INT32,
        _ => MavParamType::MAV_PARAM_TYPE_REAL32,
    }
}
