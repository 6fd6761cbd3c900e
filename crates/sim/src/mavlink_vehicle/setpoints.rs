//! Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT and
//! SET_ATTITUDE_TARGET, read as PX4's `mavlink_receiver.cpp` reads them.

use super::*;
use crate::offboard::{AttitudeTarget, OffboardTarget, TrajectoryTarget};

// POSITION_TARGET_TYPEMASK bits (a set bit means "ignore").
pub(super) const MASK_X: u16 = 1;
pub(super) const MASK_Y: u16 = 2;
pub(super) const MASK_Z: u16 = 4;
pub(super) const MASK_VX: u16 = 8;
pub(super) const MASK_VY: u16 = 16;
pub(super) const MASK_VZ: u16 = 32;
pub(super) const MASK_AX: u16 = 64;
pub(super) const MASK_AY: u16 = 128;
pub(super) const MASK_AZ: u16 = 256;
pub(super) const MASK_FORCE: u16 = 512;
pub(super) const MASK_YAW: u16 = 1024;
pub(super) const MASK_YAW_RATE: u16 = 2048;

pub(super) const FRAME_LOCAL_NED: u8 = mav::MavFrame::MAV_FRAME_LOCAL_NED as u8;
// MAV_FRAME_BODY_NED is deprecated in favour of BODY_FRD, but it is what PX4 and its clients
// use for body velocity setpoints.
pub(super) const FRAME_BODY_NED: u8 = 8;

// The *_INT global frames (deprecated names in the crate, still what PX4 and its clients
// send in SET_POSITION_TARGET_GLOBAL_INT).
pub(super) const FRAME_GLOBAL_INT: u8 = 5;
pub(super) const FRAME_GLOBAL_RELATIVE_ALT_INT: u8 = 6;
pub(super) const FRAME_GLOBAL_TERRAIN_ALT_INT: u8 = 11;

// ATTITUDE_TARGET_TYPEMASK bits (a set bit means "ignore", except THRUST_BODY_SET).
pub(super) const ATT_MASK_ROLL_RATE: u8 = 1;
pub(super) const ATT_MASK_PITCH_RATE: u8 = 2;
pub(super) const ATT_MASK_YAW_RATE: u8 = 4;
pub(super) const ATT_THRUST_BODY_SET: u8 = 32;
pub(super) const ATT_MASK_THROTTLE: u8 = 64;
pub(super) const ATT_MASK_ATTITUDE: u8 = 128;

/// Why a setpoint message was not taken, and whether PX4 says so on STATUSTEXT (CRITICAL,
/// with its exact text: PX4 sends it for every such message).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct SetpointRefusal {
    pub(super) reason: String,
    pub(super) statustext: Option<String>,
}

impl SetpointRefusal {
    fn px4(text: String) -> Self {
        Self {
            reason: text.trim_end_matches('\t').to_string(),
            statustext: Some(text),
        }
    }

    fn quiet(reason: impl Into<String>) -> Self {
        Self {
            reason: reason.into(),
            statustext: None,
        }
    }
}

/// A value or PX4's NaN for an ignored field.
fn used(mask: u16, bit: u16, v: f64) -> Option<f64> {
    (mask & bit == 0).then_some(v)
}

/// Each of three fields its bit (x, y, z order) leaves in.
fn used3(mask: u16, bits: [u16; 3], v: [f64; 3]) -> [Option<f64>; 3] {
    std::array::from_fn(|i| used(mask, bits[i], v[i]))
}

/// What both SET_POSITION_TARGET readers do last: refuse a force setpoint (PX4's text) and a
/// message that uses nothing (`nothing` says how PX4 answers that), add yaw and yaw rate.
fn trajectory(
    sp: &PositionTarget,
    message: &str,
    [pos, vel, acc]: [[Option<f64>; 3]; 3],
    nothing: SetpointRefusal,
) -> Result<TrajectoryTarget, SetpointRefusal> {
    let m = sp.type_mask;
    if acc.iter().any(Option::is_some) && m & MASK_FORCE != 0 {
        return Err(SetpointRefusal::px4(format!(
            "{message} force not supported\t"
        )));
    }
    if [pos, vel, acc]
        .iter()
        .all(|v| v.iter().all(Option::is_none))
    {
        return Err(nothing);
    }
    Ok(TrajectoryTarget {
        position_ned_m: pos,
        velocity_ned_mps: vel,
        acceleration_ned_mps2: acc,
        yaw_rad: used(m, MASK_YAW, sp.yaw),
        yaw_rate_radps: used(m, MASK_YAW_RATE, sp.yaw_rate),
    })
}

const VEL_BITS: [u16; 3] = [MASK_VX, MASK_VY, MASK_VZ];
const ACC_BITS: [u16; 3] = [MASK_AX, MASK_AY, MASK_AZ];

/// SET_POSITION_TARGET_LOCAL_NED as PX4's `handle_message_set_position_target_local_ned`:
/// MAV_FRAME_LOCAL_NED takes each field its bit leaves in; MAV_FRAME_BODY_NED ignores the
/// position, takes the velocity only whole (rotated by the yaw alone) and the acceleration
/// only whole (rotated by the full attitude). Every other frame (LOCAL_OFFSET_NED,
/// BODY_OFFSET_NED, ...) is refused, as is a force setpoint and a message that uses nothing.
pub(super) fn local_target(
    sp: &PositionTarget,
    body_to_ned: &[[f64; 3]; 3],
    yaw_rad: f64,
) -> Result<TrajectoryTarget, SetpointRefusal> {
    let m = sp.type_mask;
    let (pos, vel, acc) = match sp.frame {
        FRAME_LOCAL_NED => (
            used3(m, [MASK_X, MASK_Y, MASK_Z], sp.pos),
            used3(m, VEL_BITS, sp.vel),
            used3(m, ACC_BITS, sp.acc),
        ),
        FRAME_BODY_NED => {
            let vel = if m & (MASK_VX | MASK_VY | MASK_VZ) == 0 {
                let [vx, vy, vz] = sp.vel;
                let (s, c) = yaw_rad.sin_cos();
                [Some(c * vx - s * vy), Some(s * vx + c * vy), Some(vz)]
            } else {
                [None; 3]
            };
            let acc = if m & (MASK_AX | MASK_AY | MASK_AZ) == 0 {
                let a = sp.acc;
                let r = body_to_ned;
                std::array::from_fn(|i| Some(r[i][0] * a[0] + r[i][1] * a[1] + r[i][2] * a[2]))
            } else {
                [None; 3]
            };
            ([None; 3], vel, acc)
        }
        other => {
            return Err(SetpointRefusal::px4(format!(
                "SET_POSITION_TARGET_LOCAL_NED coordinate frame {other} unsupported\t"
            )));
        }
    };
    let name = "SET_POSITION_TARGET_LOCAL_NED";
    let nothing = SetpointRefusal::px4(format!("{name} invalid\t"));
    trajectory(sp, name, [pos, vel, acc], nothing)
}

/// SET_POSITION_TARGET_GLOBAL_INT as PX4's `handle_message_set_position_target_global_int`:
/// the position only whole (none of bits 1, 2, 4 set), projected around home; the altitude
/// AMSL (MAV_FRAME_GLOBAL_INT), above home (GLOBAL_RELATIVE_ALT_INT) or above the ground
/// (GLOBAL_TERRAIN_ALT_INT: the simulator's ground is flat at the origin's height); velocity and
/// acceleration NED as given.
pub(super) fn global_target(
    sp: &PositionTarget,
    home: (f64, f64, f64),
    home_down_m: f64,
) -> Result<TrajectoryTarget, SetpointRefusal> {
    let m = sp.type_mask;
    let pos = if m & (MASK_X | MASK_Y | MASK_Z) == 0 {
        let [lat, lon, alt] = sp.pos;
        let down = match sp.frame {
            FRAME_GLOBAL_INT => home.2 - alt,
            // Above home: where the vehicle was armed (PX4's home.alt).
            FRAME_GLOBAL_RELATIVE_ALT_INT => home_down_m - alt,
            FRAME_GLOBAL_TERRAIN_ALT_INT => -alt,
            other => {
                return Err(SetpointRefusal::px4(format!(
                    "SET_POSITION_TARGET_GLOBAL_INT invalid coordinate frame {other}\t"
                )));
            }
        };
        let (n, e) = streams::global_to_local(home.0, home.1, lat, lon);
        [Some(n), Some(e), Some(down)]
    } else {
        [None; 3]
    };
    let vel = used3(m, VEL_BITS, sp.vel);
    let acc = used3(m, ACC_BITS, sp.acc);
    // PX4 says nothing and publishes nothing for a message that uses nothing.
    let nothing = SetpointRefusal::quiet("no position, velocity or acceleration used");
    trajectory(
        sp,
        "SET_POSITION_TARGET_GLOBAL_INT",
        [pos, vel, acc],
        nothing,
    )
}

/// SET_ATTITUDE_TARGET as PX4's `handle_message_set_attitude_target` (multicopter): the
/// attitude unless bit 128, with the yaw rate as its feed-forward unless bit 4; else the
/// body rates when roll and pitch rates are both used; thrust from `thrust` unless bit 64,
/// or from `thrust_body` z when bit 32 is set; nothing used: ignored (PX4 is silent).
pub(super) fn attitude_target(at: &AttitudeTargetMsg) -> Result<AttitudeTarget, SetpointRefusal> {
    let m = at.type_mask;
    let attitude = m & ATT_MASK_ATTITUDE == 0;
    let rates = m & ATT_MASK_ROLL_RATE == 0 && m & ATT_MASK_PITCH_RATE == 0;
    if !attitude && !rates {
        return Err(SetpointRefusal::quiet(format!(
            "type_mask 0x{m:02x} uses neither the attitude nor the body rates"
        )));
    }
    let thrust = if m & ATT_THRUST_BODY_SET != 0 {
        -f64::from(at.thrust_body[2])
    } else if m & ATT_MASK_THROTTLE == 0 {
        f64::from(at.thrust)
    } else {
        0.0
    };
    let yaw_rate = (m & ATT_MASK_YAW_RATE == 0).then_some(f64::from(at.body_rates[2]));
    Ok(AttitudeTarget {
        attitude: attitude.then(|| at.q.map(f64::from)),
        body_rates_radps: if attitude {
            [None, None, yaw_rate]
        } else {
            [
                Some(f64::from(at.body_rates[0])),
                Some(f64::from(at.body_rates[1])),
                yaw_rate,
            ]
        },
        thrust,
    })
}

impl VehicleLink {
    fn setpoint_for_us(&mut self, target_system: u8, target_component: u8) -> bool {
        // PX4 accepts setpoints for its system or broadcast, its component or broadcast.
        let sys_ok = target_system == self.config.system_id || target_system == 0;
        let comp_ok = target_component == self.config.component_id || target_component == 0;
        if !(sys_ok && comp_ok) {
            self.stats.ignored_wrong_target += 1;
        }
        sys_ok && comp_ok
    }

    pub(super) fn on_setpoint(
        &mut self,
        from: SocketAddr,
        sp: &PositionTarget,
        global: bool,
        sim: &mut Simulator,
    ) {
        if !self.setpoint_for_us(sp.target_system, sp.target_component) {
            return;
        }
        let st = sim.state();
        let target = if global {
            global_target(sp, self.config.home(), sim.home_ned_m()[2])
        } else {
            local_target(sp, &st.body_to_ned, st.yaw_rad)
        };
        let name = if global {
            "SET_POSITION_TARGET_GLOBAL_INT"
        } else {
            "SET_POSITION_TARGET_LOCAL_NED"
        };
        let target = target.map(OffboardTarget::Trajectory);
        self.apply_setpoint(from, name, sp.frame, sp.type_mask, target, sim);
    }

    pub(super) fn on_attitude_target(
        &mut self,
        from: SocketAddr,
        at: &AttitudeTargetMsg,
        sim: &mut Simulator,
    ) {
        if !self.setpoint_for_us(at.target_system, at.target_component) {
            return;
        }
        let target = attitude_target(at).map(OffboardTarget::Attitude);
        let frame = mav::MavFrame::MAV_FRAME_BODY_FRD as u8;
        self.apply_setpoint(
            from,
            "SET_ATTITUDE_TARGET",
            frame,
            u16::from(at.type_mask),
            target,
            sim,
        );
    }

    fn apply_setpoint(
        &mut self,
        from: SocketAddr,
        name: &str,
        frame: u8,
        type_mask: u16,
        target: Result<OffboardTarget, SetpointRefusal>,
        sim: &mut Simulator,
    ) {
        let target = target.and_then(|t| {
            sim.set_offboard_target(&t)
                .map(|()| t)
                .map_err(|e| SetpointRefusal::quiet(e.to_string()))
        });
        match target {
            Ok(_) => {
                self.last_setpoint_ns = Some(sim.time_ns());
                self.last_setpoint_rejection = None;
                self.stats.setpoints_applied += 1;
                self.stats.handled += 1;
            }
            Err(refusal) => {
                self.stats.unsupported_setpoints += 1;
                self.stats.unsupported += 1;
                if let Some(text) = &refusal.statustext {
                    self.statustext(Severity::Critical, text, sim.time_ns());
                }
                let reason = refusal.reason;
                if self.last_setpoint_rejection.as_deref() != Some(reason.as_str()) {
                    self.last_setpoint_rejection = Some(reason.clone());
                    tracing::warn!(%from, frame, type_mask, "{name} ignored: {reason}");
                    self.events.push(VehicleLinkEvent {
                        t_ns: sim.time_ns(),
                        what: format!(
                            "{name} from {from} ignored (frame {frame}, type_mask 0x{type_mask:04x}): {reason}"
                        ),
                        kind: VehicleLinkEventKind::SetpointRejected {
                            addr: from,
                            frame,
                            type_mask,
                            reason,
                        },
                    });
                }
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, deprecated)]
mod tests {
    use super::*;

    fn target(frame: u8, mask: u16) -> PositionTarget {
        PositionTarget {
            target_system: 1,
            target_component: 1,
            frame,
            type_mask: mask,
            pos: [9.0; 3],
            vel: [1.0, 2.0, 0.5],
            acc: [0.0; 3],
            yaw: 0.0,
            yaw_rate: 0.25,
        }
    }

    const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    #[test]
    fn local_ned_takes_each_field_its_bit_leaves_in() {
        // MAVSDK's velocity + yaw-angle mask (the 2503) in LOCAL_NED.
        let mut sp = target(FRAME_LOCAL_NED, 2503);
        sp.yaw = -0.21;
        let t = local_target(&sp, &IDENTITY, 1.0).unwrap();
        assert_eq!(t.position_ned_m, [None; 3]);
        assert_eq!(t.velocity_ned_mps, [Some(1.0), Some(2.0), Some(0.5)]);
        assert_eq!(t.acceleration_ned_mps2, [None; 3]);
        assert!((t.yaw_rad.unwrap() + 0.21).abs() < 1e-6);
        assert_eq!(t.yaw_rate_radps, None);
        // A position target with a yaw (mask 2552): no rotation, whatever the yaw now.
        let p = local_target(&target(FRAME_LOCAL_NED, 2552), &IDENTITY, 1.0).unwrap();
        assert_eq!(p.position_ned_m, [Some(9.0); 3]);
        assert_eq!(p.velocity_ned_mps, [None; 3]);
        assert!(p.check().is_ok());
    }

    #[test]
    fn body_ned_rotates_velocity_by_yaw_and_acceleration_by_attitude() {
        let yaw: f64 = 0.7;
        let t = local_target(&target(FRAME_BODY_NED, 1479), &IDENTITY, yaw).unwrap();
        let (s, c) = yaw.sin_cos();
        let v = t.velocity_ned_mps.map(Option::unwrap);
        assert!((v[0] - (c - 2.0 * s)).abs() < 1e-12 && (v[1] - (s + 2.0 * c)).abs() < 1e-12);
        assert_eq!(v[2], 0.5);
        // Position fields are ignored in BODY_NED whatever the mask says.
        let t = local_target(&target(FRAME_BODY_NED, 1479 & !MASK_Z), &IDENTITY, 0.0).unwrap();
        assert_eq!(t.position_ned_m, [None; 3]);
        // One velocity bit set drops the whole velocity: nothing left is "invalid".
        let e = local_target(&target(FRAME_BODY_NED, 1479 | MASK_VZ), &IDENTITY, 0.0).unwrap_err();
        assert_eq!(
            e.statustext.as_deref(),
            Some("SET_POSITION_TARGET_LOCAL_NED invalid\t")
        );
        // Acceleration through the attitude: pitched 90° nose up, body x is NED up.
        let pitched = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]];
        // Position and velocity ignored, acceleration used, no yaw (mask 3135).
        let mut a = target(FRAME_BODY_NED, 3135);
        a.acc = [1.0, 0.0, 0.0];
        let t = local_target(&a, &pitched, 0.0).unwrap();
        assert_eq!(t.acceleration_ned_mps2, [Some(0.0), Some(0.0), Some(-1.0)]);
    }

    #[test]
    fn px4_refusals_carry_px4_texts() {
        for frame in [7u8, 9, 12] {
            let e = local_target(&target(frame, 1479), &IDENTITY, 0.0).unwrap_err();
            assert_eq!(
                e.statustext.unwrap(),
                format!("SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported\t")
            );
        }
        let force = target(
            FRAME_LOCAL_NED,
            (2503 & !MASK_AX & !MASK_AY & !MASK_AZ) | MASK_FORCE,
        );
        assert!(
            local_target(&force, &IDENTITY, 0.0)
                .unwrap_err()
                .reason
                .contains("force")
        );
        let nothing = local_target(&target(FRAME_LOCAL_NED, 4095), &IDENTITY, 0.0).unwrap_err();
        assert!(nothing.reason.contains("invalid"));
    }

    #[test]
    fn global_int_projects_around_home() {
        let home = (47.397742, 8.545594, 488.0);
        let mut sp = target(FRAME_GLOBAL_RELATIVE_ALT_INT, 0b1101_1111_1000);
        // 10 m north of home, 5 m up.
        let dlat = (10.0 / 6_371_000.0_f64).to_degrees();
        sp.pos = [home.0 + dlat, home.1, 5.0];
        let t = global_target(&sp, home, 0.0).unwrap();
        let [n, e, d] = t.position_ned_m.map(Option::unwrap);
        assert!(
            (n - 10.0).abs() < 1e-3 && e.abs() < 1e-3 && (d + 5.0).abs() < 1e-9,
            "{n} {e} {d}"
        );
        sp.frame = FRAME_GLOBAL_INT;
        sp.pos[2] = 493.0;
        assert!(
            (global_target(&sp, home, 0.0).unwrap().position_ned_m[2].unwrap() + 5.0).abs() < 1e-6
        );
        sp.frame = FRAME_LOCAL_NED;
        let e = global_target(&sp, home, 0.0).unwrap_err();
        assert!(e.statustext.unwrap().contains("invalid coordinate frame 1"));
    }

    #[test]
    fn attitude_target_rules() {
        let msg = AttitudeTargetMsg {
            target_system: 1,
            target_component: 1,
            type_mask: 0,
            q: [1.0, 0.0, 0.0, 0.0],
            body_rates: [0.1, 0.2, 0.3],
            thrust: 0.6,
            thrust_body: [0.0, 0.0, -0.4],
        };
        let a = attitude_target(&msg).unwrap();
        assert_eq!(a.attitude, Some([1.0, 0.0, 0.0, 0.0]));
        assert!((a.thrust - 0.6).abs() < 1e-6);
        assert_eq!(a.body_rates_radps[0..2], [None, None]);
        let rates = attitude_target(&AttitudeTargetMsg {
            type_mask: ATT_MASK_ATTITUDE | ATT_THRUST_BODY_SET,
            ..msg
        })
        .unwrap();
        assert_eq!(rates.attitude, None);
        assert!((rates.thrust - 0.4).abs() < 1e-6);
        assert!(rates.body_rates_radps.iter().all(Option::is_some));
        let none = AttitudeTargetMsg {
            type_mask: ATT_MASK_ATTITUDE | ATT_MASK_ROLL_RATE,
            ..msg
        };
        assert!(attitude_target(&none).is_err());
    }
}
