//! Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT and
//! SET_ATTITUDE_TARGET, read as PX4's `mavlink_receiver.cpp` reads them.

use super::*;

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

impl VehicleLink {
    pub(super) fn on_setpoint(
        &mut self,
        from: SocketAddr,
        sp: &PositionTarget,
        sim: &mut Simulator,
    ) {
        // PX4 accepts setpoints for its system or broadcast, its component or broadcast.
        let sys_ok = sp.target_system == self.config.system_id || sp.target_system == 0;
        let comp_ok = sp.target_component == self.config.component_id || sp.target_component == 0;
        if !(sys_ok && comp_ok) {
            self.stats.ignored_wrong_target += 1;
            return;
        }
        match velocity_setpoint(sp, sim.state().yaw_rad) {
            Ok(cmd) => {
                sim.set_velocity_setpoint(&cmd);
                self.last_setpoint_ns = Some(sim.time_ns());
                self.last_setpoint_rejection = None;
                self.stats.setpoints_applied += 1;
                self.stats.handled += 1;
            }
            Err(reason) => {
                self.stats.unsupported_setpoints += 1;
                self.stats.unsupported += 1;
                if self.last_setpoint_rejection.as_deref() != Some(reason.as_str()) {
                    self.last_setpoint_rejection = Some(reason.clone());
                    tracing::warn!(%from, frame = sp.frame, type_mask = sp.type_mask, "setpoint ignored: {reason}");
                    self.events.push(VehicleLinkEvent {
                        t_ns: sim.time_ns(),
                        what: format!(
                            "SET_POSITION_TARGET_LOCAL_NED from {from} ignored (frame {}, type_mask 0x{:04x}): {reason}",
                            sp.frame, sp.type_mask
                        ),
                        kind: VehicleLinkEventKind::SetpointRejected {
                            addr: from,
                            frame: sp.frame,
                            type_mask: sp.type_mask,
                            reason,
                        },
                    });
                }
            }
        }
    }
}

/// The velocity setpoint the simulator can follow, or why not. See the module docs.
pub(super) fn velocity_setpoint(
    sp: &PositionTarget,
    yaw_rad: f64,
) -> Result<VelocityCommand, String> {
    let m = sp.type_mask;
    let vel_ignored = m & (MASK_VX | MASK_VY | MASK_VZ) != 0;
    match sp.frame {
        FRAME_BODY_NED => {
            if vel_ignored {
                return Err(format!(
                    "velocity not used (type_mask 0x{m:04x}): only velocity + yaw-rate setpoints are simulated"
                ));
            }
        }
        FRAME_LOCAL_NED => {
            if m & (MASK_X | MASK_Y | MASK_Z) != (MASK_X | MASK_Y | MASK_Z) {
                return Err(format!(
                    "position setpoint (type_mask 0x{m:04x}): only velocity + yaw-rate setpoints are simulated"
                ));
            }
            if vel_ignored {
                return Err(format!(
                    "velocity axis not used (type_mask 0x{m:04x}): vx, vy and vz are all needed"
                ));
            }
        }
        other => {
            return Err(format!(
                "coordinate frame {other} unsupported (MAV_FRAME_LOCAL_NED = 1 and MAV_FRAME_BODY_NED = 8 are)"
            ));
        }
    }
    let acc_axes = [MASK_AX, MASK_AY, MASK_AZ];
    let acc_used = acc_axes.iter().any(|bit| m & bit == 0);
    if acc_used {
        if m & MASK_FORCE != 0 {
            return Err("force setpoints are unsupported".to_string());
        }
        let nonzero = acc_axes
            .iter()
            .zip(sp.acc)
            .any(|(bit, a)| m & bit == 0 && a != 0.0);
        if nonzero {
            return Err(format!(
                "acceleration feed-forward {:?} unsupported (only zero, or ignore it)",
                sp.acc
            ));
        }
    }
    if m & MASK_YAW == 0 {
        return Err(format!(
            "yaw angle setpoint ({} rad) unsupported: ignore yaw (type_mask bit 10) and use yaw_rate",
            sp.yaw
        ));
    }
    let yaw_rate = if m & MASK_YAW_RATE == 0 {
        f64::from(sp.yaw_rate)
    } else {
        0.0
    };
    let [vx, vy, vz] = sp.vel.map(f64::from);
    if ![vx, vy, vz, yaw_rate].iter().all(|v| v.is_finite()) {
        return Err("non-finite velocity or yaw rate".to_string());
    }
    let (vx_b, vy_b) = if sp.frame == FRAME_LOCAL_NED {
        // NED → the yaw-rotated frame the simulator takes (it rotates back by the same yaw).
        let (s, c) = yaw_rad.sin_cos();
        (c * vx + s * vy, -s * vx + c * vy)
    } else {
        (vx, vy)
    };
    Ok(VelocityCommand {
        vx_mps: vx_b,
        vy_mps: vy_b,
        vz_mps: vz,
        yaw_rate_radps: yaw_rate,
    })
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

    #[test]
    fn setpoint_rules() {
        // MAVSDK's / MAVROS's velocity + yaw rate mask.
        let body = velocity_setpoint(&target(FRAME_BODY_NED, 1479), 0.7).unwrap();
        assert_eq!(
            (body.vx_mps, body.vy_mps, body.vz_mps, body.yaw_rate_radps),
            (1.0, 2.0, 0.5, 0.25)
        );
        // Yaw rate ignored → 0.
        let r = velocity_setpoint(&target(FRAME_BODY_NED, 1479 | MASK_YAW_RATE), 0.0).unwrap();
        assert_eq!(r.yaw_rate_radps, 0.0);
        // LOCAL_NED: rotated into the yaw frame.
        let yaw: f64 = 0.7;
        let l = velocity_setpoint(&target(FRAME_LOCAL_NED, 1479), yaw).unwrap();
        let (s, c) = yaw.sin_cos();
        let north = c * l.vx_mps - s * l.vy_mps;
        let east = s * l.vx_mps + c * l.vy_mps;
        assert!((north - 1.0).abs() < 1e-12 && (east - 2.0).abs() < 1e-12);
        // Position in LOCAL_NED, yaw angle, non-zero acceleration, force, frame: refused.
        assert!(velocity_setpoint(&target(FRAME_LOCAL_NED, 1479 & !MASK_Z), 0.0).is_err());
        assert!(velocity_setpoint(&target(FRAME_BODY_NED, 1479 & !MASK_YAW), 0.0).is_err());
        let mut a = target(FRAME_BODY_NED, 1479 & !MASK_AX);
        assert!(
            velocity_setpoint(&a, 0.0).is_ok(),
            "zero acceleration is fine"
        );
        a.acc[0] = 0.5;
        assert!(velocity_setpoint(&a, 0.0).is_err());
        assert!(
            velocity_setpoint(&target(FRAME_BODY_NED, (1479 & !MASK_AX) | MASK_FORCE), 0.0)
                .is_err()
        );
        assert!(velocity_setpoint(&target(9, 1479), 0.0).is_err());
        assert!(velocity_setpoint(&target(FRAME_BODY_NED, 1479 | MASK_VZ), 0.0).is_err());
        // Body frame ignores the position fields whatever the mask says (as PX4).
        assert!(velocity_setpoint(&target(FRAME_BODY_NED, 1479 & !MASK_Z), 0.0).is_ok());
        let mut nan = target(FRAME_BODY_NED, 1479);
        nan.vel[1] = f32::NAN;
        assert!(velocity_setpoint(&nan, 0.0).is_err());
    }
}
