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

/// PX4's STATUSTEXT for every arming refusal a client can cause here.
const ARMING_DENIED: &str = "Arming denied: Resolve system health failures first\t";

impl VehicleLink {
    /// Keeps track of armed/mode changes the simulator made on its own: a disarm (PX4 keeps
    /// the mode) and leaving OFFBOARD without being asked (the offboard-loss failsafe).
    /// Also says on STATUSTEXT what PX4 says then: takeoff and landing detected, disarmed by
    /// landing or by auto preflight disarming, failsafe activated.
    pub(super) fn observe(&mut self, st: &VehicleState) {
        let now = st.t_ns;
        if let Some((was_armed, was_mode)) = self.observed {
            if was_armed && !st.armed {
                if let Some(m) = Px4CustomMode::of_flight_mode(was_mode) {
                    self.disarmed_mode = m;
                }
                self.failsafe = false;
                let text = if self.taken_off {
                    "Disarmed by landing\t"
                } else {
                    "Disarmed by auto preflight disarming\t"
                };
                self.statustext(Severity::Info, text, now);
            }
            if was_armed && st.armed && was_mode == FlightMode::Offboard && st.mode != was_mode {
                self.failsafe = true;
                self.statustext(Severity::Critical, "Failsafe activated\t", now);
            }
        }
        if st.armed {
            if self.observed_landed == Some(true) && !st.landed {
                self.taken_off = true;
                self.statustext(Severity::Info, "Takeoff detected\t", now);
            } else if self.observed_landed == Some(false) && st.landed {
                self.statustext(Severity::Info, "Landing detected\t", now);
            }
        }
        self.observed_landed = Some(st.landed);
        self.observed = Some((st.armed, st.mode));
    }

    /// After a change we asked for: no failsafe.
    pub(super) fn observe_requested(&mut self, sim: &Simulator) {
        let st = sim.state();
        self.observed = Some((st.armed, st.mode));
        self.failsafe = false;
    }

    /// PX4's `printRejectMode`: "Switching to <mode> is currently not available".
    fn reject_mode_text(&mut self, mode: Px4CustomMode, now: u64) {
        let name = match (mode.main_mode, mode.sub_mode) {
            (main_mode::OFFBOARD, _) => "Offboard",
            (main_mode::POSCTL, _) => "Position",
            (main_mode::AUTO, auto_sub_mode::TAKEOFF) => "Takeoff",
            (main_mode::AUTO, auto_sub_mode::LOITER) => "Hold",
            (main_mode::AUTO, auto_sub_mode::RTL) => "Return",
            (main_mode::AUTO, auto_sub_mode::LAND) => "Land",
            _ => "this mode",
        };
        self.statustext(
            Severity::Critical,
            &format!("Switching to {name} is currently not available\t"),
            now,
        );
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
                let o = self.request_mode(sim, base_mode, mode);
                // PX4 explains a refused DO_SET_MODE only to QGroundControl (component 190).
                if cmd.source_component == MAV_COMP_ID_MISSIONPLANNER {
                    self.text_if_rejected(&o, mode, sim);
                }
                o
            }
            CMD_NAV_LAND => {
                let o = self.switch_mode(sim, Px4CustomMode::AUTO_LAND);
                if o.result == CommandResult::Accepted && sim.state().armed {
                    self.statustext(
                        Severity::Info,
                        "Landing at current position\t",
                        sim.time_ns(),
                    );
                }
                self.text_if_rejected(&o, Px4CustomMode::AUTO_LAND, sim);
                o
            }
            CMD_NAV_TAKEOFF => self.takeoff(sim, p[6]),
            CMD_DO_REPOSITION => self.reposition(sim, cmd),
            CMD_COMPONENT_ARM_DISARM => self.arm_disarm(sim, p[0], p[1]),
            CMD_NAV_RETURN_TO_LAUNCH => {
                let o = self.switch_mode(sim, Px4CustomMode::AUTO_RTL);
                if o.result == CommandResult::Accepted && sim.state().armed {
                    self.statustext(Severity::Info, "Returning to launch\t", sim.time_ns());
                }
                self.text_if_rejected(&o, Px4CustomMode::AUTO_RTL, sim);
                o
            }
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
            // PX4 accepts every mode switch while disarmed (`always_allow`), even OFFBOARD
            // without a setpoint stream; arming then checks the mode can run.
            self.disarmed_mode = mode;
            if flight_mode == FlightMode::Takeoff {
                self.takeoff_height_m = None;
            }
            return Outcome::new(
                CommandResult::Accepted,
                format!("{name} selected (disarmed: entered when armed)"),
            );
        }
        if flight_mode == FlightMode::Takeoff {
            return self.takeoff(sim, f32::NAN);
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
            let now = sim.time_ns();
            if let Some(reason) = self.arming_blocker(sim) {
                self.statustext(Severity::Critical, ARMING_DENIED, now);
                return Outcome::new(CommandResult::TemporarilyRejected, reason);
            }
            return match sim.arm() {
                Ok(()) => {
                    self.taken_off = false;
                    self.statustext(Severity::Info, "Armed by external command\t", now);
                    let selected = self.disarmed_mode;
                    let mut detail = String::from("armed");
                    match selected.flight_mode() {
                        Some(FlightMode::Offboard) => {
                            match sim.request_mode(FlightMode::Offboard) {
                                Ok(()) => detail.push_str(" into OFFBOARD"),
                                Err(e) => detail.push_str(&format!(
                                    " into AUTO.LOITER (OFFBOARD was selected, but {e})"
                                )),
                            }
                        }
                        Some(FlightMode::Takeoff) => {
                            let h = self.takeoff_height_m;
                            if h.is_none() {
                                // The navigator fills in the default when the mode starts.
                                let default_m = sim.config().px4.mis_takeoff_alt_m;
                                self.statustext(
                                    Severity::Info,
                                    &format!("Using default takeoff altitude: {default_m:.1} m\t"),
                                    now,
                                );
                            }
                            match sim.takeoff(h) {
                                Ok(()) => detail.push_str(" into AUTO.TAKEOFF"),
                                Err(e) => detail.push_str(&format!(" into AUTO.LOITER ({e})")),
                            }
                        }
                        Some(FlightMode::Land) => {
                            let _ = sim.request_mode(FlightMode::Land);
                            detail.push_str(" into AUTO.LAND");
                        }
                        _ => detail.push_str(" into AUTO.LOITER"),
                    }
                    self.observe_requested(sim);
                    Outcome::new(CommandResult::Accepted, detail)
                }
                Err(e) => {
                    self.statustext(Severity::Critical, ARMING_DENIED, now);
                    Outcome::new(CommandResult::TemporarilyRejected, e.to_string())
                }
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
        self.statustext(
            Severity::Info,
            "Disarmed by external command\t",
            sim.time_ns(),
        );
        Outcome::new(
            CommandResult::Accepted,
            if forced && !st.landed {
                "disarmed in the air (forced): the vehicle falls"
            } else {
                "disarmed"
            },
        )
    }

    /// Why PX4 would refuse to arm now in the selected mode, if it would: the estimator is
    /// still aligning, OFFBOARD is selected without a setpoint stream, or RTL is selected
    /// (it prevents arming).
    fn arming_blocker(&self, sim: &Simulator) -> Option<String> {
        if let Some(wait_s) = sim.preflight_wait_s() {
            return Some(format!("estimator aligning: ready to arm in {wait_s:.1} s"));
        }
        match self.disarmed_mode.flight_mode() {
            Some(FlightMode::Offboard) if !self.offboard_signal(sim) => Some(
                "OFFBOARD selected without an offboard signal (no setpoint within COM_OF_LOSS_T)"
                    .to_string(),
            ),
            Some(FlightMode::ReturnToLaunch) => Some("AUTO.RTL prevents arming".to_string()),
            _ => None,
        }
    }

    /// A setpoint arrived within COM_OF_LOSS_T (PX4's offboard signal).
    pub(super) fn offboard_signal(&self, sim: &Simulator) -> bool {
        let max_ns = (sim.config().px4.com_of_loss_t_s * 1e9) as u64;
        self.last_setpoint_ns
            .is_some_and(|t| sim.time_ns().saturating_sub(t) <= max_ns)
    }

    fn text_if_rejected(&mut self, o: &Outcome, mode: Px4CustomMode, sim: &Simulator) {
        if o.result == CommandResult::TemporarilyRejected {
            self.reject_mode_text(mode, sim.time_ns());
        }
    }

    /// MAV_CMD_NAV_TAKEOFF as PX4's Commander and Navigator: AUTO.TAKEOFF (accepted while
    /// disarmed too: entered on arming); param7 the altitude AMSL, NaN for MIS_TAKEOFF_ALT
    /// above home ("Using default takeoff altitude"), below the vehicle: it stays ("Already
    /// higher than takeoff altitude").
    fn takeoff(&mut self, sim: &mut Simulator, alt_amsl_m: f32) -> Outcome {
        let now = sim.time_ns();
        let home_amsl = self.config.home_alt_m - sim.home_ned_m()[2];
        let height = alt_amsl_m
            .is_finite()
            .then(|| f64::from(alt_amsl_m) - home_amsl);
        let st = sim.state();
        if !st.armed {
            self.disarmed_mode = Px4CustomMode::AUTO_TAKEOFF;
            self.takeoff_height_m = height;
            return Outcome::new(
                CommandResult::Accepted,
                "AUTO.TAKEOFF selected (disarmed: entered when armed)",
            );
        }
        let h = height.unwrap_or(sim.config().px4.mis_takeoff_alt_m);
        if height.is_none() {
            self.statustext(
                Severity::Info,
                &format!("Using default takeoff altitude: {h:.1} m\t"),
                now,
            );
        }
        let height_now = sim.home_ned_m()[2] - st.position_ned_m[2];
        if h < height_now {
            self.statustext(
                Severity::Critical,
                "Already higher than takeoff altitude\t",
                now,
            );
        }
        match sim.takeoff(Some(h.max(0.1))) {
            Ok(()) => {
                self.observe_requested(sim);
                Outcome::new(
                    CommandResult::Accepted,
                    format!("AUTO.TAKEOFF to {h:.1} m above home"),
                )
            }
            Err(e) => {
                self.reject_mode_text(Px4CustomMode::AUTO_TAKEOFF, now);
                Outcome::new(
                    CommandResult::TemporarilyRejected,
                    format!("AUTO.TAKEOFF refused: {e}"),
                )
            }
        }
    }

    /// MAV_CMD_DO_REPOSITION as PX4: param2 must be exactly MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    /// (else UNSUPPORTED); AUTO.LOITER at param5/param6 (latitude/longitude, NaN: here)
    /// and param7 (altitude AMSL, NaN: this one), heading param4 (rad, NaN: keep), speed
    /// param1 (≤ 0 or NaN: MPC_XY_CRUISE). Disarmed: the mode changes, no target is kept.
    fn reposition(&mut self, sim: &mut Simulator, cmd: &Command) -> Outcome {
        let p = cmd.params;
        let flags = float_to_u8(p[1]);
        if flags != 1 || !p[1].is_finite() {
            return Outcome::new(
                CommandResult::Unsupported,
                format!(
                    "param2 = {}: only MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (1) is supported",
                    p[1]
                ),
            );
        }
        if !sim.state().armed {
            self.disarmed_mode = Px4CustomMode::AUTO_LOITER;
            return Outcome::new(
                CommandResult::Accepted,
                "AUTO.LOITER selected (disarmed: no target kept)",
            );
        }
        let (lat, lon) = if cmd.int_position {
            (
                cmd.x_int.map(|v| f64::from(v) * 1e-7),
                cmd.y_int.map(|v| f64::from(v) * 1e-7),
            )
        } else {
            (
                p[4].is_finite().then_some(f64::from(p[4])),
                p[5].is_finite().then_some(f64::from(p[5])),
            )
        };
        let (home_lat, home_lon, home_alt) = self.config.home();
        let (north, east) = match (lat, lon) {
            (Some(la), Some(lo)) => {
                let (n, e) = streams::global_to_local(home_lat, home_lon, la, lo);
                (Some(n), Some(e))
            }
            _ => (None, None),
        };
        let down = p[6].is_finite().then(|| home_alt - f64::from(p[6]));
        let yaw = p[3].is_finite().then_some(f64::from(p[3]));
        let speed = (p[0].is_finite() && p[0] > 0.0).then_some(f64::from(p[0]));
        match sim.reposition([north, east, down], yaw, speed) {
            Ok(()) => {
                self.observe_requested(sim);
                Outcome::new(
                    CommandResult::Accepted,
                    "AUTO.LOITER at the reposition target",
                )
            }
            Err(e) => {
                self.reject_mode_text(Px4CustomMode::AUTO_LOITER, sim.time_ns());
                Outcome::new(
                    CommandResult::TemporarilyRejected,
                    format!("reposition refused: {e}"),
                )
            }
        }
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
