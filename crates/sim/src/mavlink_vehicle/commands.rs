//! Commands and modes: COMMAND_LONG / COMMAND_INT / SET_MODE as PX4's Commander and
//! Navigator answer them.

use std::net::SocketAddr;

use super::*;

/// What a command handler decided.
pub(super) struct Outcome {
    pub(super) result: CommandResult,
    pub(super) detail: String,
    /// Sent to the requester after the ack (REQUEST_MESSAGE and friends).
    pub(super) reply: Option<Outgoing>,
}

impl Outcome {
    pub(super) fn new(result: CommandResult, detail: impl Into<String>) -> Self {
        Self {
            result,
            detail: detail.into(),
            reply: None,
        }
    }
}

impl VehicleLink {
    /// Keeps track of armed/mode changes the simulator made on its own: a disarm (PX4 keeps
    /// the mode) and leaving OFFBOARD without being asked (the offboard-loss failsafe).
    pub(super) fn observe(&mut self, st: &VehicleState) {
        if let Some((was_armed, was_mode)) = self.observed {
            if was_armed && !st.armed {
                if let Some(m) = Px4CustomMode::of_flight_mode(was_mode) {
                    self.disarmed_mode = m;
                }
                self.failsafe = false;
            }
            if was_armed && st.armed && was_mode == FlightMode::Offboard && st.mode != was_mode {
                self.failsafe = true;
            }
        }
        self.observed = Some((st.armed, st.mode));
    }

    /// After a change we asked for: no failsafe.
    pub(super) fn observe_requested(&mut self, sim: &Simulator) {
        let st = sim.state();
        self.observed = Some((st.armed, st.mode));
        self.failsafe = false;
    }

    pub(super) fn mode_for(&self, st: &VehicleState) -> Px4CustomMode {
        if st.armed {
            Px4CustomMode::of_flight_mode(st.mode).unwrap_or(self.disarmed_mode)
        } else {
            self.disarmed_mode
        }
    }

    pub(super) fn targets_us(&self, system: u8, component: u8) -> bool {
        system == self.config.system_id && (component == self.config.component_id || component == 0)
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn answer(
        &mut self,
        from: SocketAddr,
        sys: u8,
        comp: u8,
        command_id: u16,
        via: &str,
        outcome: Outcome,
        now: u64,
    ) {
        let ack = Outgoing::command_ack(command_id, outcome.result, sys, comp);
        self.send(from, &ack);
        if let Some(reply) = outcome.reply {
            self.send(from, &reply);
        }
        let command = command_name(command_id);
        let what = format!(
            "{via} {command} from {from} (system {sys} component {comp}): {:?}, {}",
            outcome.result, outcome.detail
        );
        tracing::debug!("{what}");
        self.events.push(VehicleLinkEvent {
            t_ns: now,
            what,
            kind: VehicleLinkEventKind::Command {
                addr: from,
                system_id: sys,
                component_id: comp,
                command_id,
                command,
                result: outcome.result,
                detail: outcome.detail,
            },
        });
    }

    pub(super) fn on_command(
        &mut self,
        from: SocketAddr,
        sys: u8,
        comp: u8,
        cmd: &Command,
        sim: &mut Simulator,
    ) {
        // PX4's evaluate_target_ok: capability requests may be broadcast (any component); the
        // rest need our system and our component or MAV_COMP_ID_ALL.
        // (MAV_CMD_REQUEST_PROTOCOL_VERSION, the other one, is deprecated and answered
        // UNSUPPORTED, which clients take as "MAVLink 2 not confirmed, keep going".)
        let broadcast_ok = cmd.command == CMD_REQUEST_AUTOPILOT_CAPABILITIES;
        let ok = if broadcast_ok {
            cmd.target_system == 0 || cmd.target_system == self.config.system_id
        } else {
            self.targets_us(cmd.target_system, cmd.target_component)
        };
        if !ok {
            self.stats.ignored_wrong_target += 1;
            return;
        }
        self.stats.commands_received += 1;
        let outcome = self.execute(cmd, sim);
        if outcome.result == CommandResult::Unsupported {
            self.stats.unsupported_commands += 1;
            self.stats.unsupported += 1;
        } else {
            self.stats.handled += 1;
        }
        let now = sim.time_ns();
        self.answer(from, sys, comp, cmd.command, "command", outcome, now);
    }

    pub(super) fn execute(&mut self, cmd: &Command, sim: &mut Simulator) -> Outcome {
        let p = cmd.params;
        match cmd.command {
            CMD_DO_SET_MODE => {
                let base_mode = float_to_u8(p[0]);
                let mode = Px4CustomMode::new(float_to_u8(p[1]), float_to_u8(p[2]));
                self.request_mode(sim, base_mode, mode)
            }
            CMD_NAV_LAND => self.switch_mode(sim, Px4CustomMode::AUTO_LAND),
            CMD_COMPONENT_ARM_DISARM => self.arm_disarm(sim, p[0], p[1]),
            CMD_NAV_RETURN_TO_LAUNCH => Outcome::new(
                CommandResult::Unsupported,
                "the simulator has no return-to-launch",
            ),
            CMD_REQUEST_MESSAGE => self.request_message(sim, p[0]),
            CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                if p[0].round() == 1.0 {
                    let mut o = Outcome::new(CommandResult::Accepted, "AUTOPILOT_VERSION follows");
                    o.reply = Some(self.autopilot_version());
                    o
                } else {
                    Outcome::new(CommandResult::Accepted, "param1 ≠ 1: nothing requested")
                }
            }
            CMD_SET_MESSAGE_INTERVAL => self.set_message_interval(sim, p[0], p[1]),
            CMD_GET_MESSAGE_INTERVAL => self.get_message_interval(sim, p[0]),
            other => Outcome::new(
                CommandResult::Unsupported,
                format!("command {other} is not implemented by the simulated vehicle"),
            ),
        }
    }

    /// MAV_CMD_DO_SET_MODE / SET_MODE, read as PX4's Commander does.
    pub(super) fn request_mode(
        &mut self,
        sim: &mut Simulator,
        base_mode: u8,
        mode: Px4CustomMode,
    ) -> Outcome {
        if base_mode & MODE_FLAG_CUSTOM_MODE_ENABLED == 0 {
            // Base-mode-only requests, mapped as PX4 maps them; none is a mode the simulator
            // flies.
            let wanted = if base_mode & MODE_FLAG_AUTO_ENABLED != 0 {
                Px4CustomMode::AUTO_MISSION
            } else if base_mode & MODE_FLAG_MANUAL_INPUT_ENABLED != 0 {
                if base_mode & MODE_FLAG_GUIDED_ENABLED != 0 {
                    Px4CustomMode::POSCTL
                } else if base_mode & MODE_FLAG_STABILIZE_ENABLED != 0 {
                    Px4CustomMode::STABILIZED
                } else {
                    Px4CustomMode::MANUAL
                }
            } else {
                return Outcome::new(
                    CommandResult::Accepted,
                    format!(
                        "base_mode 0x{base_mode:02x} names no mode and PX4 does not arm by mode: nothing changed"
                    ),
                );
            };
            return self.switch_mode(sim, wanted);
        }
        // PX4: AUTO without a sub mode is AUTO.MISSION.
        let mode = if mode.main_mode == main_mode::AUTO && mode.sub_mode == 0 {
            Px4CustomMode::AUTO_MISSION
        } else if mode.main_mode != main_mode::AUTO {
            Px4CustomMode::new(mode.main_mode, 0)
        } else {
            mode
        };
        self.switch_mode(sim, mode)
    }

    pub(super) fn switch_mode(&mut self, sim: &mut Simulator, mode: Px4CustomMode) -> Outcome {
        let Some(flight_mode) = mode.flight_mode() else {
            let detail = match mode.name() {
                Some(name) => format!(
                    "{name} is not simulated (the simulator flies OFFBOARD, AUTO.LOITER and AUTO.LAND)"
                ),
                None => format!("{} is no PX4 mode", mode.describe()),
            };
            return Outcome::new(CommandResult::Denied, detail);
        };
        let name = mode.describe();
        if !sim.state().armed {
            return match flight_mode {
                FlightMode::Hold => {
                    self.disarmed_mode = mode;
                    Outcome::new(
                        CommandResult::Accepted,
                        format!("{name} selected (disarmed: entered when armed)"),
                    )
                }
                FlightMode::Offboard => {
                    let max_age_s = sim.config().px4.offboard_stream_max_age_s;
                    let fresh = self.last_setpoint_ns.is_some_and(|t| {
                        sim.time_ns().saturating_sub(t) <= (max_age_s * 1e9) as u64
                    });
                    if fresh {
                        self.disarmed_mode = mode;
                        Outcome::new(
                            CommandResult::Accepted,
                            format!("{name} selected (disarmed: entered when armed)"),
                        )
                    } else {
                        Outcome::new(
                            CommandResult::TemporarilyRejected,
                            format!(
                                "{name} refused: no velocity setpoint within the last {max_age_s} s"
                            ),
                        )
                    }
                }
                _ => Outcome::new(
                    CommandResult::TemporarilyRejected,
                    format!("{name} refused: the vehicle is disarmed"),
                ),
            };
        }
        match sim.request_mode(flight_mode) {
            Ok(()) => {
                self.observe_requested(sim);
                Outcome::new(CommandResult::Accepted, format!("mode {name}"))
            }
            Err(e) => Outcome::new(
                CommandResult::TemporarilyRejected,
                format!("{name} refused: {e}"),
            ),
        }
    }

    pub(super) fn arm_disarm(&mut self, sim: &mut Simulator, param1: f32, param2: f32) -> Outcome {
        if !param1.is_finite() || (param1.round() != 0.0 && param1.round() != 1.0) {
            // PX4 logs "Unsupported ARM_DISARM param" and leaves the result UNSUPPORTED.
            return Outcome::new(
                CommandResult::Unsupported,
                format!("param1 = {param1}: 1 arms, 0 disarms"),
            );
        }
        let forced = param2.is_finite() && (param2.round() as i64) == ARM_DISARM_FORCE_MAGIC;
        let st = sim.state();
        if param1.round() == 1.0 {
            if st.armed {
                return Outcome::new(CommandResult::Accepted, "already armed");
            }
            return match sim.arm() {
                Ok(()) => {
                    let mut detail = String::from("armed");
                    if self.disarmed_mode == Px4CustomMode::OFFBOARD {
                        match sim.request_mode(FlightMode::Offboard) {
                            Ok(()) => detail.push_str(" into OFFBOARD"),
                            Err(e) => detail.push_str(&format!(
                                " into AUTO.LOITER (OFFBOARD was selected, but {e})"
                            )),
                        }
                    } else {
                        detail.push_str(" into AUTO.LOITER");
                    }
                    self.observe_requested(sim);
                    Outcome::new(CommandResult::Accepted, detail)
                }
                Err(e) => Outcome::new(CommandResult::TemporarilyRejected, e.to_string()),
            };
        }
        if !st.armed {
            return Outcome::new(CommandResult::Accepted, "already disarmed");
        }
        if !st.landed && !forced {
            return Outcome::new(
                CommandResult::TemporarilyRejected,
                "disarming refused: not landed (param2 = 21196 forces it)",
            );
        }
        if let Some(m) = Px4CustomMode::of_flight_mode(st.mode) {
            self.disarmed_mode = m;
        }
        sim.disarm();
        self.observe_requested(sim);
        Outcome::new(
            CommandResult::Accepted,
            if forced && !st.landed {
                "disarmed in the air (forced): the vehicle falls"
            } else {
                "disarmed"
            },
        )
    }
}

/// A float command parameter as PX4 reads an 8-bit field (NaN and out of range: 0).
pub(super) fn float_to_u8(v: f32) -> u8 {
    if v.is_finite() && (0.0..=255.0).contains(&v) {
        v as u8
    } else {
        0
    }
}

pub(super) fn float_to_msg_id(v: f32) -> Option<u32> {
    let r = v.round();
    (v.is_finite() && (0.0..=16_777_215.0).contains(&r)).then_some(r as u32)
}
