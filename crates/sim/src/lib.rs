//! Quadrotor simulator: the vehicle and PX4 as a companion computer sees them, in lockstep.
//!
//! - **Physics**: one rapier3d rigid body with the F450's mass and inertia (set explicitly,
//!   the collider is massless), a box collider for the airframe and landing gear, and a ground
//!   half-space at z = 0. Rapier runs directly in NED (gravity +z), the body frame is FRD.
//!   Forces: four rotors (thrust along body −z at the rotor positions, so differential thrust
//!   rolls and pitches; yaw reaction moments), first-order motor lag, rotor drag and body drag
//!   on the air-relative velocity, wind (mean + Dryden gusts). Touchdown is physical: contact,
//!   friction, no restitution.
//! - **PX4**: the multicopter cascade with PX4's default parameters (position P → velocity
//!   PID → acceleration → thrust vector and tilt limit → attitude P → rate PID → control
//!   allocation → motor speeds), the modes Offboard (PX4's trajectory setpoints: position,
//!   velocity, acceleration, yaw, yaw rate per axis, or attitude / body-rate setpoints with a
//!   thrust: [`OffboardTarget`]), Hold (AUTO.LOITER, with a reposition target or not), Takeoff
//!   (AUTO.TAKEOFF), Land (AUTO.LAND) and ReturnToLaunch (AUTO.RTL), the offboard stream rules
//!   and failsafe, arming with the estimator's alignment time, the takeoff ramp, the land
//!   detector and auto-disarm.
//! - **Lockstep**: time advances only in [`Simulator::step`], at the physics rate (250 Hz by
//!   default), with PX4's controllers running every physics step. Same config, seed and
//!   inputs give bit-identical states.
//!
//! Frames: world NED (x north, y east, z down, ground at z = 0, flight at z < 0); body FRD
//! (x forward, y right, z down). Positive roll is right side down, positive pitch nose up,
//! positive yaw clockwise seen from above.
//!
//! # How PX4 is emulated, and where it differs
//!
//! - The controllers read the true state (no EKF, no sensor noise) and all run every physics
//!   step (PX4 runs rates at ≥ 400 Hz and position at 50–250 Hz).
//! - The rate controller's normalised torques go through PX4's allocation for the quad X
//!   geometry (pseudo-inverse, PX4's normalisation, sequential desaturation with airmode off
//!   and yaw last), so a normalised roll command of 1 is the largest roll torque the rotors
//!   can make. Rotor thrust fractions become speed commands `ω = ω_max · √frac`.
//! - MPC_THR_HOVER is mass · g / max thrust (no hover-thrust estimator).
//! - Offboard velocity setpoints are rotated into NED by the yaw at reception (as PX4's
//!   mavlink receiver does). A velocity + yaw-rate setpoint leaves the yaw setpoint NaN, which
//!   PX4 replaces by the current yaw: the yaw rate is the feed-forward alone, no heading hold.
//!   No trajectory smoothing: PX4 feeds offboard setpoints straight to the controller.
//! - Hold holds the position and heading at entry (PX4's Loiter first brakes, then holds where
//!   it stopped). Land holds x/y at entry and descends at MPC_LAND_SPEED below MPC_LAND_ALT2
//!   (between ALT2 and ALT1 interpolated up to MPC_Z_VEL_MAX_DN), without PX4's jerk-limited
//!   trajectory.
//! - Land detector (PX4's `MulticopterLandDetector` stages, each held LNDMC_TRIG_TIME / 3):
//!   ground contact = close to the ground (rangefinder height < 1 m; skipped without a
//!   rangefinder) and no horizontal (< LNDMC_XY_VEL_MAX) or vertical (< min(0.45 ·
//!   MPC_LAND_SPEED, LNDMC_Z_VEL_MAX)) motion and either low thrust (below MPC_THR_MIN + 30 %
//!   of the way to hover) or a commanded descent ≥ 0.9 · MPC_LAND_SPEED; maybe landed = ground
//!   contact with thrust below MPC_THR_MIN + 10 % of the way to hover and body rates below
//!   LNDMC_ROT_MAX; landed = maybe landed. On ground contact thrust is cut (PX4 ≤ 1.11's
//!   `limit_thrust_during_landing`). In AUTO.LAND this detects a landing about 1.2 s after
//!   touchdown. Descending in Offboard slower than 0.63 m/s, detection waits for the
//!   velocity integrator to wind the thrust down (≈ 4 s at 0.5 m/s, ≈ 7 s at 0.3 m/s), as
//!   on a real PX4: finish with Land.
//! - Auto-disarm: COM_DISARM_LAND after landing, COM_DISARM_PRFLT when armed on the ground and
//!   never took off. Takeoff as PX4's `TakeoffHandling`: COM_SPOOLUP_TIME after arming, then,
//!   once a setpoint asks to climb (vz < −0.3 m/s, a position 0.2 m above, an upward
//!   acceleration, or AUTO.TAKEOFF), the climb-rate limit ramps over MPC_TKO_RAMP_T from
//!   −g / MPC_Z_VEL_P_ACC (no thrust) to the mode's climb rate, with MPC_TILTMAX_LND and no
//!   minimum thrust until the ramp ends. AUTO.TAKEOFF climbs at MPC_TKO_SPEED, accelerating
//!   at MPC_TKO_SPEED / MPC_TKO_RAMP_T, and hands over to AUTO.LOITER NAV_MC_ALT_RAD below its
//!   height. DO_REPOSITION and RTL's return fly at MPC_XY_CRUISE, braking at MPC_ACC_HOR,
//!   without PX4's jerk-limited trajectories. Arming is refused for `preflight_align_s`
//!   (5 s) after boot, PX4 SITL's estimator alignment.
//! - Offboard loss switches to the failsafe as soon as the last setpoint is older than
//!   COM_OF_LOSS_T (no COM_FAIL_ACT_T hold delay). Offboard is accepted when a setpoint is at
//!   most `offboard_stream_max_age_s` (0.5 s) old, standing in for PX4's "stream above 2 Hz".
//! - [`Simulator::disarm`] works in the air (the vehicle falls), like a kill switch.

mod config;
mod error;
mod math;
pub mod mavlink_vehicle;
mod mixer;
pub mod offboard;
mod px4;
mod rng;
mod wind;

pub use config::{OffboardLossAction, Px4Params, SimConfig, VehicleParams, WindConfig};
pub use error::SimError;
pub use math::quat_to_matrix;
pub use mavlink_vehicle::{
    CommandResult, Px4CustomMode, Severity, VehicleLink, VehicleLinkConfig, VehicleLinkError,
    VehicleLinkEvent, VehicleLinkEventKind, VehicleLinkStats, VehiclePeer,
};
pub use offboard::{AttitudeTarget, OffboardTarget, TrajectoryTarget};
pub use rng::SplitMix64;
pub use wind::{DrydenGust, MIN_TURBULENCE_AIRSPEED_MPS, WindModel};

use msgs::{LandedState, Telemetry, VelocityCommand};
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, MassProperties, PhysicsWorld, Pose, RigidBodyBuilder,
    RigidBodyHandle, RigidBodyType, Rotation, SharedShape, Vector,
};
use serde::{Deserialize, Serialize};

use crate::math::{Quat, V3, add, cross, norm, scale, sub};
use crate::mixer::{Mixer, MotorLag, ROTOR_LAYOUT};
use crate::px4::{
    ControlLimits, Estimate, LandDetector, LandInputs, PositionControl, RateControl,
    TakeoffHandling, TakeoffState, TrajectorySetpoint, attitude_control,
};

/// PX4's flight modes as far as a companion computer uses them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlightMode {
    /// Motors off.
    Disarmed,
    /// OFFBOARD: follows the companion's setpoints ([`OffboardTarget`]).
    Offboard,
    /// AUTO.LOITER: holds the position and heading it had when the mode was entered, or flies
    /// to a DO_REPOSITION target and holds there.
    Hold,
    /// AUTO.LAND: holds x/y, descends at MPC_LAND_SPEED, disarms after landing.
    Land,
    /// AUTO.TAKEOFF: climbs at MPC_TKO_SPEED above the point of takeoff, then AUTO.LOITER.
    Takeoff,
    /// AUTO.RTL: climbs to the return height, flies home, descends and lands there.
    ReturnToLaunch,
    /// POSCTL without sticks (no RC, as on a companion-computer vehicle): PX4's manual
    /// position task finds no valid stick input, holds x/y and heading and descends at
    /// MPC_LAND_SPEED. PX4 main's offboard-loss failsafe (COM_OBL_RC_ACT = 0).
    Position,
}

/// Where AUTO.RTL is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RtlPhase {
    /// Climbing to the return height above where RTL began.
    Climb,
    /// Flying home at the return height.
    Return,
    /// Landing at home (as AUTO.LAND; with RTL_LAND_DELAY = 0 a multicopter lands straight
    /// from the return height).
    Land,
}

/// Ground truth of the vehicle at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VehicleState {
    /// Simulation time, ns.
    pub t_ns: u64,
    /// Centre of mass (the body origin), NED, m.
    pub position_ned_m: [f64; 3],
    /// Velocity, NED, m/s.
    pub velocity_ned_mps: [f64; 3],
    /// Body (FRD) → NED rotation, row major: `v_ned = R · v_body`.
    pub body_to_ned: [[f64; 3]; 3],
    /// ZYX Euler angles, rad.
    pub roll_rad: f64,
    /// ZYX Euler angles, rad.
    pub pitch_rad: f64,
    /// ZYX Euler angles, rad, in [−π, π].
    pub yaw_rad: f64,
    /// Body rates (p, q, r), FRD, rad/s.
    pub angular_rate_body_radps: [f64; 3],
    /// Rotor speeds in PX4's quad X order (front-right, rear-left, front-left, rear-right),
    /// rad/s.
    pub motor_speed_radps: [f64; 4],
    /// The flight mode.
    pub mode: FlightMode,
    /// Motors armed.
    pub armed: bool,
    /// The land detector's verdict (while disarmed: resting on the ground).
    pub landed: bool,
    /// The landing gear touches the ground (physical contact, within 1 cm).
    pub on_ground_contact: bool,
}

/// Why the vehicle disarmed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DisarmReason {
    /// [`Simulator::disarm`] or a request for [`FlightMode::Disarmed`].
    Command,
    /// COM_DISARM_LAND after the land detector reported landed.
    AutoLanded,
    /// COM_DISARM_PRFLT: armed on the ground and never took off.
    AutoPreflight,
}

/// What happened, for programs (the [`SimEvent::what`] text is for people).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SimEventKind {
    /// The flight mode changed.
    ModeChanged {
        /// The old mode.
        from: FlightMode,
        /// The new mode.
        to: FlightMode,
    },
    /// No offboard setpoint for COM_OF_LOSS_T: the failsafe took over.
    OffboardLoss {
        /// The age of the last setpoint when the loss was declared, s.
        setpoint_age_s: f64,
        /// What PX4 switched to.
        action: OffboardLossAction,
    },
    /// The land detector reported landed.
    LandDetected,
    /// AUTO.RTL moved on to `phase`.
    RtlPhase {
        /// The new phase.
        phase: RtlPhase,
    },
    /// The vehicle left the ground (the land detector's landed state cleared).
    Takeoff,
    /// The motors were armed.
    Armed,
    /// The motors were disarmed.
    Disarmed {
        /// Why.
        reason: DisarmReason,
    },
}

/// Something the simulated flight controller did: mode changes, failsafes, land detection,
/// arming and disarming.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimEvent {
    /// When, ns.
    pub t_ns: u64,
    /// In words.
    pub what: String,
    /// The same, for programs.
    pub kind: SimEventKind,
}

/// The offboard setpoint as PX4 stores it: in NED, with its time of reception.
#[derive(Debug, Clone, Copy, PartialEq)]
struct OffboardSetpoint {
    received_ns: u64,
    target: OffboardTarget,
}

/// A target of the AUTO modes: where to go and at what speeds.
#[derive(Debug, Clone, Copy, PartialEq)]
struct AutoTarget {
    pos: V3,
    yaw: f64,
    speed_xy_mps: f64,
}

/// The simulated vehicle with its PX4. See the crate docs.
pub struct Simulator {
    config: SimConfig,
    period_ns: u64,
    dt_s: f64,
    hover_thrust: f64,
    mixer: Mixer,
    lag: MotorLag,
    world: PhysicsWorld,
    body: RigidBodyHandle,
    frame_collider: ColliderHandle,
    ground_collider: ColliderHandle,
    ground_body: RigidBodyHandle,
    t_ns: u64,
    /// Requested time not yet simulated (less than one physics period), ns.
    pending_ns: u64,
    motor_speed: [f64; 4],
    direct_motor_cmd: Option<[f64; 4]>,
    mode: FlightMode,
    armed: bool,
    armed_at_ns: u64,
    taken_off: bool,
    landed_at_ns: Option<u64>,
    setpoint: Option<OffboardSetpoint>,
    rejected_setpoints: u64,
    hold_pos: V3,
    hold_yaw: f64,
    /// A DO_REPOSITION target Hold flies to (at MPC_XY_CRUISE) before holding.
    hold_goto: Option<AutoTarget>,
    land_xy: [f64; 2],
    /// Where the vehicle was armed (PX4's home), NED m.
    home: V3,
    takeoff_z: f64,
    /// AUTO.TAKEOFF's climb rate now (accelerating from 0), m/s.
    takeoff_climb_mps: f64,
    rtl: RtlPhase,
    rtl_z: f64,
    tko: TakeoffHandling,
    pos_ctrl: PositionControl,
    rate_ctrl: RateControl,
    land: LandDetector,
    wind: WindModel,
    thrust_sp: f64,
    events: Vec<SimEvent>,
}

impl std::fmt::Debug for Simulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The rapier world has no Debug; the state says what matters.
        f.debug_struct("Simulator")
            .field("t_ns", &self.t_ns)
            .field("mode", &self.mode)
            .field("armed", &self.armed)
            .field("state", &self.state())
            .finish_non_exhaustive()
    }
}

/// Where the vehicle starts.
struct Start {
    position: V3,
    yaw: f64,
    armed: bool,
    motor_speed: f64,
    landed: bool,
}

impl Simulator {
    /// Airborne at `position_ned_m` (the body origin; its landing gear must be above the
    /// ground) with heading `yaw_rad`, level and at rest, armed, in Hold at that position,
    /// motors at hover speed.
    pub fn new_hovering(
        config: SimConfig,
        position_ned_m: [f64; 3],
        yaw_rad: f64,
        seed: u64,
    ) -> Result<Self, SimError> {
        check_pose(&config, position_ned_m, yaw_rad)?;
        let hover = config.vehicle.hover_rotor_speed_radps();
        Self::build(
            config,
            Start {
                position: position_ned_m,
                yaw: yaw_rad,
                armed: true,
                motor_speed: hover,
                landed: false,
            },
            seed,
        )
    }

    /// Disarmed, resting on its landing gear on the ground at `north_east_m`, heading
    /// `yaw_rad`.
    pub fn new_on_ground(
        config: SimConfig,
        north_east_m: [f64; 2],
        yaw_rad: f64,
        seed: u64,
    ) -> Result<Self, SimError> {
        config.validate()?;
        let z = -config.vehicle.gear_depth_m();
        check_pose(
            &config,
            [north_east_m[0], north_east_m[1], z - 1.0],
            yaw_rad,
        )?;
        Self::build(
            config,
            Start {
                position: [north_east_m[0], north_east_m[1], z],
                yaw: yaw_rad,
                armed: false,
                motor_speed: 0.0,
                landed: true,
            },
            seed,
        )
    }

    /// Disarmed and at rest in the air at `position_ned_m`, motors stopped: it falls from the
    /// first step (drop and free-fall experiments).
    pub fn new_dropped(
        config: SimConfig,
        position_ned_m: [f64; 3],
        yaw_rad: f64,
        seed: u64,
    ) -> Result<Self, SimError> {
        check_pose(&config, position_ned_m, yaw_rad)?;
        Self::build(
            config,
            Start {
                position: position_ned_m,
                yaw: yaw_rad,
                armed: false,
                motor_speed: 0.0,
                landed: false,
            },
            seed,
        )
    }

    fn build(config: SimConfig, start: Start, seed: u64) -> Result<Self, SimError> {
        config.validate()?;
        let v = &config.vehicle;
        let period_ns = (1e9 / config.physics_rate_hz).round() as u64;
        let dt_s = period_ns as f64 * 1e-9;

        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, v.gravity_mps2 as f32);
        world.integration_parameters.dt = dt_s as f32;
        // The ground: a half-space whose outward normal points up (−z in NED), surface z = 0.
        let ground_body = world.insert_body(RigidBodyBuilder::fixed());
        let ground_collider = world.insert_collider(
            ColliderBuilder::new(SharedShape::halfspace(Vector::new(0.0, 0.0, -1.0)))
                .friction(v.friction as f32)
                .restitution(0.0),
            Some(ground_body),
        );
        let q = Quat::from_yaw(start.yaw);
        let pose = Pose::from_parts(to_vec(start.position), to_rot(q));
        let body = world.insert_body(
            RigidBodyBuilder::dynamic()
                .pose(pose)
                // Mass and inertia are the airframe's; the collider below adds nothing.
                .additional_mass_properties(MassProperties::new(
                    Vector::ZERO,
                    v.mass_kg as f32,
                    to_vec(v.inertia_kgm2),
                ))
                .can_sleep(false),
        );
        let [hx, hy, hz] = v.frame_half_extents_m;
        let frame_collider = world.insert_collider(
            ColliderBuilder::cuboid(hx as f32, hy as f32, hz as f32)
                .translation(Vector::new(0.0, 0.0, v.frame_centre_below_com_m as f32))
                .density(0.0)
                .friction(v.friction as f32)
                .restitution(0.0),
            Some(body),
        );

        let gear_depth_m = v.gear_depth_m();
        let wind = WindModel::new(&config.wind, seed);
        let hover_thrust = v.hover_thrust_fraction();
        let mixer = Mixer::new(v);
        let lag = MotorLag::new(v, dt_s);
        let mut sim = Self {
            config,
            period_ns,
            dt_s,
            hover_thrust,
            mixer,
            lag,
            world,
            body,
            frame_collider,
            ground_collider,
            ground_body,
            t_ns: 0,
            pending_ns: 0,
            motor_speed: [start.motor_speed; 4],
            direct_motor_cmd: None,
            mode: if start.armed {
                FlightMode::Hold
            } else {
                FlightMode::Disarmed
            },
            armed: start.armed,
            armed_at_ns: 0,
            taken_off: start.armed && !start.landed,
            landed_at_ns: None,
            setpoint: None,
            rejected_setpoints: 0,
            hold_pos: start.position,
            hold_yaw: start.yaw,
            hold_goto: None,
            land_xy: [start.position[0], start.position[1]],
            home: if start.landed || !start.armed {
                start.position
            } else {
                [start.position[0], start.position[1], -gear_depth_m]
            },
            takeoff_z: start.position[2],
            takeoff_climb_mps: 0.0,
            rtl: RtlPhase::Climb,
            rtl_z: start.position[2],
            tko: TakeoffHandling::new(start.armed && !start.landed),
            pos_ctrl: PositionControl::new(),
            rate_ctrl: RateControl::new(),
            land: LandDetector::new(start.landed),
            wind,
            thrust_sp: if start.armed { hover_thrust } else { 0.0 },
            events: Vec::new(),
        };
        // Fill the narrow phase so that contact queries are right before the first step.
        sim.world.detect_collisions(&(), &());
        Ok(sim)
    }

    /// The config this simulator runs with.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The physics (and controller) period, ns.
    pub fn physics_period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Simulation time: completed physics steps × period, ns.
    pub fn time_ns(&self) -> u64 {
        self.t_ns
    }

    /// Receives a velocity setpoint (SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED):
    /// `vx`, `vy` are rotated into NED by the current yaw only, on reception, as PX4 ≥ 1.12
    /// does; `vz` is the NED down velocity; the yaw rate is used as given. Records the time:
    /// this is the offboard stream. A setpoint with a non-finite value is ignored and
    /// counted ([`Simulator::rejected_setpoints`]).
    pub fn set_velocity_setpoint(&mut self, sp: &VelocityCommand) {
        let all_finite = [sp.vx_mps, sp.vy_mps, sp.vz_mps, sp.yaw_rate_radps]
            .iter()
            .all(|v| v.is_finite());
        if !all_finite {
            self.rejected_setpoints += 1;
            return;
        }
        let yaw = self.estimate().q.to_euler().2;
        let (s, c) = yaw.sin_cos();
        let vel_ned = [
            c * sp.vx_mps - s * sp.vy_mps,
            s * sp.vx_mps + c * sp.vy_mps,
            sp.vz_mps,
        ];
        self.setpoint = Some(OffboardSetpoint {
            received_ns: self.t_ns,
            target: OffboardTarget::Trajectory(TrajectoryTarget::velocity(
                vel_ned,
                sp.yaw_rate_radps,
            )),
        });
    }

    /// Receives an offboard setpoint of any kind, already in NED (the MAVLink receiver does
    /// the frames): this is the offboard stream. One that fails [`OffboardTarget::check`]
    /// is refused with the reason, counted, and does not feed the stream.
    pub fn set_offboard_target(&mut self, target: &OffboardTarget) -> Result<(), SimError> {
        if let Err(reason) = target.check() {
            self.rejected_setpoints += 1;
            return Err(SimError::InvalidSetpoint { reason });
        }
        self.setpoint = Some(OffboardSetpoint {
            received_ns: self.t_ns,
            target: *target,
        });
        Ok(())
    }

    /// The last offboard setpoint and its age, s.
    pub fn offboard_target(&self) -> Option<(OffboardTarget, f64)> {
        self.setpoint
            .map(|sp| (sp.target, (self.t_ns - sp.received_ns) as f64 * 1e-9))
    }

    /// Where the vehicle was last armed (PX4's home; before any arming, where it started on
    /// the ground, or the ground below its start), NED m.
    pub fn home_ned_m(&self) -> [f64; 3] {
        self.home
    }

    /// Arming is possible now: false until `px4.preflight_align_s` after boot (PX4's
    /// estimator aligning), with the time left, s.
    pub fn preflight_wait_s(&self) -> Option<f64> {
        let ready_ns = (self.config.px4.preflight_align_s * 1e9) as u64;
        (self.t_ns < ready_ns).then(|| (ready_ns - self.t_ns) as f64 * 1e-9)
    }

    /// MAV_CMD_NAV_TAKEOFF: AUTO.TAKEOFF to `height_above_home_m` (MIS_TAKEOFF_ALT when
    /// `None`) above home, then AUTO.LOITER there. Needs the vehicle armed (the MAVLink
    /// endpoint remembers a takeoff asked for while disarmed, as PX4 does). In the air it
    /// climbs (or descends) to that height from where it is.
    pub fn takeoff(&mut self, height_above_home_m: Option<f64>) -> Result<(), SimError> {
        if !self.armed {
            return Err(SimError::NotArmed {
                requested: FlightMode::Takeoff,
            });
        }
        let h = height_above_home_m.unwrap_or(self.config.px4.mis_takeoff_alt_m);
        if !h.is_finite() || h <= 0.0 {
            return Err(SimError::InvalidSetpoint {
                reason: format!("takeoff height {h} m above home must be positive"),
            });
        }
        // Already higher: PX4 holds the current height ("Already higher than takeoff
        // altitude").
        self.takeoff_z = (self.home[2] - h).min(self.estimate().pos[2]);
        // Re-entering refreshes the target.
        if self.mode == FlightMode::Takeoff {
            return Ok(());
        }
        self.enter_mode(FlightMode::Takeoff, "takeoff command");
        Ok(())
    }

    /// MAV_CMD_DO_REPOSITION: AUTO.LOITER at `position_ned_m` (an absent axis keeps the
    /// current one), flying there at `ground_speed_mps` (MPC_XY_CRUISE when `None`), with
    /// heading `yaw_rad` (the current one when `None`). Armed and in the air only.
    pub fn reposition(
        &mut self,
        position_ned_m: [Option<f64>; 3],
        yaw_rad: Option<f64>,
        ground_speed_mps: Option<f64>,
    ) -> Result<(), SimError> {
        if !self.armed {
            return Err(SimError::NotArmed {
                requested: FlightMode::Hold,
            });
        }
        let est = self.estimate();
        let pos: V3 = std::array::from_fn(|i| position_ned_m[i].unwrap_or(est.pos[i]));
        if pos.iter().any(|v| !v.is_finite()) || yaw_rad.is_some_and(|y| !y.is_finite()) {
            return Err(SimError::InvalidSetpoint {
                reason: format!("reposition target {pos:?}, yaw {yaw_rad:?} is not finite"),
            });
        }
        let speed = ground_speed_mps
            .filter(|v| v.is_finite() && *v > 0.0)
            .unwrap_or(self.config.px4.mpc_xy_cruise_mps)
            .min(self.config.px4.mpc_xy_vel_max_mps);
        self.enter_mode(FlightMode::Hold, "reposition");
        self.hold_goto = Some(AutoTarget {
            pos,
            yaw: yaw_rad.unwrap_or_else(|| est.q.to_euler().2),
            speed_xy_mps: speed,
        });
        self.hold_pos = pos;
        if let Some(y) = yaw_rad {
            self.hold_yaw = y;
        }
        Ok(())
    }

    /// AUTO.RTL's phase (meaningful while in [`FlightMode::ReturnToLaunch`]).
    pub fn rtl_phase(&self) -> RtlPhase {
        self.rtl
    }

    /// How many setpoints were ignored for non-finite values.
    pub fn rejected_setpoints(&self) -> u64 {
        self.rejected_setpoints
    }

    /// Asks for a mode. Offboard is refused unless a setpoint arrived within the last
    /// `offboard_stream_max_age_s` (0.5 s); Hold and Land are accepted any time while armed;
    /// any mode but Disarmed is refused while disarmed; Disarmed disarms.
    pub fn request_mode(&mut self, mode: FlightMode) -> Result<(), SimError> {
        if mode == FlightMode::Disarmed {
            self.disarm();
            return Ok(());
        }
        if !self.armed {
            return Err(SimError::NotArmed { requested: mode });
        }
        if mode == FlightMode::Offboard {
            let max_age_s = self.config.px4.offboard_stream_max_age_s;
            let max_age_ns = (max_age_s * 1e9) as u64;
            match self.setpoint {
                Some(sp) if self.t_ns - sp.received_ns <= max_age_ns => {}
                other => {
                    let age = match other {
                        Some(sp) => {
                            format!("{:.3} s ago", (self.t_ns - sp.received_ns) as f64 * 1e-9)
                        }
                        None => "never".to_string(),
                    };
                    return Err(SimError::OffboardRefused { max_age_s, age });
                }
            }
        }
        if mode == FlightMode::Takeoff {
            return self.takeoff(None);
        }
        self.enter_mode(mode, "requested");
        Ok(())
    }

    /// Arms. Only on the ground and at rest (PX4 refuses to arm in the air), and not before
    /// the estimator has aligned ([`Simulator::preflight_wait_s`]); a vehicle that is
    /// already armed stays armed. Arming sets home and enters Hold, which stays on the ground
    /// until a setpoint asks to climb.
    pub fn arm(&mut self) -> Result<(), SimError> {
        if self.armed {
            return Ok(());
        }
        if let Some(wait_s) = self.preflight_wait_s() {
            return Err(SimError::ArmRefused {
                reason: format!(
                    "Resolve system health failures first (estimator aligning, ready in {wait_s:.1} s)"
                ),
            });
        }
        let est = self.estimate();
        if !self.ground_contact(&est) {
            return Err(SimError::ArmRefused {
                reason: format!(
                    "not on the ground (body origin {:.2} m above it)",
                    -est.pos[2]
                ),
            });
        }
        let speed = norm(est.vel);
        if speed > 0.5 {
            return Err(SimError::ArmRefused {
                reason: format!("moving at {speed:.2} m/s"),
            });
        }
        self.armed = true;
        self.armed_at_ns = self.t_ns;
        self.home = est.pos;
        self.takeoff_z = est.pos[2];
        self.taken_off = false;
        self.landed_at_ns = None;
        self.land.set(true, self.t_ns);
        self.pos_ctrl.reset_integral();
        self.rate_ctrl.reset_integral();
        self.push_event(SimEventKind::Armed, "armed".to_string());
        self.enter_mode(FlightMode::Hold, "armed");
        Ok(())
    }

    /// Disarms at once, wherever the vehicle is (in the air it falls).
    pub fn disarm(&mut self) {
        self.disarm_with(DisarmReason::Command);
    }

    /// Test hook: commands the four rotor speeds directly (rad/s, clamped to 0..=max),
    /// bypassing PX4 entirely, armed or not; the motor lag still applies. `None` gives control
    /// back to PX4.
    pub fn set_motor_commands_direct(&mut self, speeds_radps: Option<[f64; 4]>) {
        let max = self.config.vehicle.max_rotor_speed_radps;
        self.direct_motor_cmd = speeds_radps.map(|s| {
            s.map(|w| {
                if w.is_finite() {
                    w.clamp(0.0, max)
                } else {
                    0.0
                }
            })
        });
    }

    /// Advances the simulation by `dt_s` in physics steps; a remainder shorter than one
    /// physics period is carried to the next call. A non-positive or non-finite `dt_s` does
    /// nothing.
    pub fn step(&mut self, dt_s: f64) {
        if !dt_s.is_finite() || dt_s <= 0.0 {
            return;
        }
        let add_ns = (dt_s * 1e9).round() as u64;
        self.pending_ns = self.pending_ns.saturating_add(add_ns);
        while self.pending_ns >= self.period_ns {
            self.pending_ns -= self.period_ns;
            self.physics_step();
        }
    }

    /// Moves the ground as one rigid deck (a rover's, a truck bed's, a ship's): its point
    /// `point_ne_m` (north, east) moves at `velocity_ne_mps` and the deck turns at
    /// `yaw_rate_radps` about it. A vehicle standing on it is carried along by friction, as on
    /// a moving pad; the surface stays at z = 0. Kept until the next call; all zero (or
    /// anything non-finite) is a ground at rest again.
    pub fn set_ground_motion(
        &mut self,
        point_ne_m: [f64; 2],
        velocity_ne_mps: [f64; 2],
        yaw_rate_radps: f64,
    ) {
        let finite = point_ne_m
            .iter()
            .chain(&velocity_ne_mps)
            .chain(std::iter::once(&yaw_rate_radps))
            .all(|v| v.is_finite());
        let moving = finite && (velocity_ne_mps.iter().any(|v| *v != 0.0) || yaw_rate_radps != 0.0);
        let rb = &mut self.world.bodies[self.ground_body];
        if !moving {
            if rb.body_type() != RigidBodyType::Fixed {
                rb.set_body_type(RigidBodyType::Fixed, true);
            }
            return;
        }
        if rb.body_type() != RigidBodyType::KinematicVelocityBased {
            rb.set_body_type(RigidBodyType::KinematicVelocityBased, true);
        }
        // Rapier turns a body about its centre of mass: the linear velocity there is the
        // point's plus ω × (com − point).
        let com = rb.center_of_mass();
        let r = [
            f64::from(com.x) - point_ne_m[0],
            f64::from(com.y) - point_ne_m[1],
        ];
        let w = yaw_rate_radps;
        let v = [velocity_ne_mps[0] - w * r[1], velocity_ne_mps[1] + w * r[0]];
        rb.set_linvel(Vector::new(v[0] as f32, v[1] as f32, 0.0), true);
        rb.set_angvel(Vector::new(0.0, 0.0, w as f32), true);
    }

    /// Ground truth now.
    pub fn state(&self) -> VehicleState {
        let est = self.estimate();
        let (roll, pitch, yaw) = est.q.to_euler();
        VehicleState {
            t_ns: self.t_ns,
            position_ned_m: est.pos,
            velocity_ned_mps: est.vel,
            body_to_ned: est.q.to_matrix(),
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rad: yaw,
            angular_rate_body_radps: est.rates,
            motor_speed_radps: self.motor_speed,
            mode: self.mode,
            armed: self.armed,
            landed: self.is_landed(&est),
            on_ground_contact: self.ground_contact(&est),
        }
    }

    /// What PX4 would report: link always up, `offboard` when in Offboard, the landed state
    /// (OnGround from the land detector or, disarmed, from ground contact; Landing while
    /// landing in Land mode; InAir otherwise), `height_m` = height of the body origin (the
    /// centre of mass) above the ground when the rangefinder is configured (≈ 0.1 m standing
    /// on the gear), and the attitude.
    pub fn telemetry(&self) -> Telemetry {
        let est = self.estimate();
        let (roll, pitch, yaw) = est.q.to_euler();
        // PX4 reports TAKEOFF / LANDING only in AUTO modes flying a takeoff or land item.
        let landing = self.mode == FlightMode::Land
            || (self.mode == FlightMode::ReturnToLaunch && self.rtl == RtlPhase::Land);
        let landed = if self.is_landed(&est) {
            LandedState::OnGround
        } else if self.armed && landing {
            LandedState::Landing
        } else if self.armed && self.mode == FlightMode::Takeoff {
            LandedState::Takeoff
        } else {
            LandedState::InAir
        };
        Telemetry {
            t_ns: self.t_ns,
            link_ok: true,
            armed: self.armed,
            offboard: self.mode == FlightMode::Offboard,
            landed,
            height_m: self.config.rangefinder.then_some(-est.pos[2]),
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rad: yaw,
            velocity_body_mps: Some(est.q.inv_rotate(est.vel)),
            position_ned_m: Some(est.pos),
            fcu_landing: landing,
        }
    }

    /// The events since the last call, oldest first.
    pub fn drain_events(&mut self) -> Vec<SimEvent> {
        std::mem::take(&mut self.events)
    }

    /// The wind at the vehicle in the last step (mean + gust), NED m/s.
    pub fn wind_ned_mps(&self) -> [f64; 3] {
        self.wind.current_ned_mps()
    }

    /// PX4's collective thrust setpoint of the last step, fraction of the maximum.
    pub fn thrust_setpoint(&self) -> f64 {
        self.thrust_sp
    }

    // ---------------------------------------------------------------------------------------

    fn estimate(&self) -> Estimate {
        let rb = &self.world.bodies[self.body];
        let t = rb.translation();
        let r = rb.rotation();
        let q = Quat {
            w: f64::from(r.w),
            x: f64::from(r.x),
            y: f64::from(r.y),
            z: f64::from(r.z),
        }
        .normalized();
        let v = rb.linvel();
        let w = rb.angvel();
        let w_world = [f64::from(w.x), f64::from(w.y), f64::from(w.z)];
        Estimate {
            pos: [f64::from(t.x), f64::from(t.y), f64::from(t.z)],
            vel: [f64::from(v.x), f64::from(v.y), f64::from(v.z)],
            q,
            rates: q.inv_rotate(w_world),
        }
    }

    /// The landing gear touches the ground: rapier has a contact between the frame and the
    /// ground, and the lowest corner of the box is within 1 cm of the surface.
    fn ground_contact(&self, est: &Estimate) -> bool {
        let touching = self
            .world
            .narrow_phase
            .contact_pair(self.frame_collider, self.ground_collider)
            .is_some_and(|p| p.has_any_active_contact());
        if !touching {
            return false;
        }
        let v = &self.config.vehicle;
        let [hx, hy, hz] = v.frame_half_extents_m;
        let mut lowest = f64::NEG_INFINITY;
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                for sz in [-1.0, 1.0] {
                    let c = [sx * hx, sy * hy, v.frame_centre_below_com_m + sz * hz];
                    lowest = lowest.max(est.pos[2] + est.q.rotate(c)[2]);
                }
            }
        }
        lowest > -0.01
    }

    fn is_landed(&self, est: &Estimate) -> bool {
        if self.armed {
            self.land.landed
        } else {
            self.ground_contact(est)
        }
    }

    fn push_event(&mut self, kind: SimEventKind, what: String) {
        self.events.push(SimEvent {
            t_ns: self.t_ns,
            what,
            kind,
        });
    }

    fn enter_mode(&mut self, mode: FlightMode, why: &str) {
        if mode == self.mode {
            return;
        }
        let est = self.estimate();
        let yaw = est.q.to_euler().2;
        self.hold_goto = None;
        match mode {
            FlightMode::Hold => {
                self.hold_pos = est.pos;
                self.hold_yaw = yaw;
            }
            FlightMode::Land | FlightMode::Position => {
                self.land_xy = [est.pos[0], est.pos[1]];
                self.hold_yaw = yaw;
            }
            FlightMode::Takeoff => {
                self.takeoff_climb_mps = 0.0;
                // PX4 takes off straight up from where it is, keeping the heading.
                self.hold_pos = [est.pos[0], est.pos[1], self.takeoff_z];
                self.hold_yaw = yaw;
            }
            FlightMode::ReturnToLaunch => {
                self.rtl = RtlPhase::Climb;
                self.rtl_z = self.rtl_return_z(&est);
                self.hold_pos = [est.pos[0], est.pos[1], self.rtl_z];
                self.hold_yaw = yaw;
            }
            FlightMode::Offboard | FlightMode::Disarmed => {}
        }
        let from = self.mode;
        self.mode = mode;
        self.push_event(
            SimEventKind::ModeChanged { from, to: mode },
            format!("mode {from:?} → {mode:?} ({why})"),
        );
    }

    /// PX4's RTL return height (`computeReturnAltitude`, multicopter, cone on), as NED z:
    /// within NAV_ACC_RAD of home 2 · distance, within RTL_MIN_DIST (10 m) the cone's
    /// distance / tan(RTL_CONE_ANG) capped at RTL_RETURN_ALT, else RTL_RETURN_ALT; then at
    /// least 2 · NAV_ACC_RAD above home, never below the current height, never above
    /// RTL_RETURN_ALT.
    fn rtl_return_z(&self, est: &Estimate) -> f64 {
        const RTL_MIN_DIST_M: f64 = 10.0;
        let p = &self.config.px4;
        let nav_acc_rad_m = p.nav_acc_rad_m;
        let dist = (est.pos[0] - self.home[0]).hypot(est.pos[1] - self.home[1]);
        let height_now = self.home[2] - est.pos[2];
        let mut h = if dist <= nav_acc_rad_m {
            2.0 * dist
        } else if dist <= RTL_MIN_DIST_M && p.rtl_cone_ang_deg > 0.0 {
            let cone = dist / p.rtl_cone_ang_deg.clamp(1.0, 89.0).to_radians().tan();
            cone.min(p.rtl_return_alt_m)
        } else {
            p.rtl_return_alt_m
        };
        h = h.max(2.0 * nav_acc_rad_m);
        h = h.max(height_now).min(p.rtl_return_alt_m.max(height_now));
        self.home[2] - h
    }

    fn disarm_with(&mut self, reason: DisarmReason) {
        if !self.armed {
            return;
        }
        self.armed = false;
        self.thrust_sp = 0.0;
        self.pos_ctrl.reset_integral();
        self.rate_ctrl.reset_integral();
        let why = match reason {
            DisarmReason::Command => "disarmed (command)".to_string(),
            DisarmReason::AutoLanded => format!(
                "disarmed: landed for COM_DISARM_LAND = {} s",
                self.config.px4.com_disarm_land_s
            ),
            DisarmReason::AutoPreflight => format!(
                "disarmed: no takeoff within COM_DISARM_PRFLT = {} s",
                self.config.px4.com_disarm_prflt_s
            ),
        };
        self.push_event(SimEventKind::Disarmed { reason }, why);
        let from = self.mode;
        self.mode = FlightMode::Disarmed;
        if from != FlightMode::Disarmed {
            self.push_event(
                SimEventKind::ModeChanged {
                    from,
                    to: FlightMode::Disarmed,
                },
                format!("mode {from:?} → Disarmed"),
            );
        }
    }

    /// PX4's commander and navigator: the offboard loss failsafe, the AUTO modes' progress
    /// (takeoff done, RTL phases) and auto-disarm.
    fn commander(&mut self) {
        if !self.armed {
            return;
        }
        let p = self.config.px4;
        if self.mode == FlightMode::Offboard {
            let age_ns = self
                .setpoint
                .map_or(u64::MAX, |sp| self.t_ns - sp.received_ns);
            if age_ns > (p.com_of_loss_t_s * 1e9) as u64 {
                let action = self.config.offboard_loss;
                let age_s = age_ns as f64 * 1e-9;
                self.push_event(
                    SimEventKind::OffboardLoss {
                        setpoint_age_s: age_s,
                        action,
                    },
                    format!(
                        "offboard loss: no setpoint for {age_s:.3} s (COM_OF_LOSS_T = {} s), failsafe {action:?}",
                        p.com_of_loss_t_s
                    ),
                );
                let mode = match action {
                    OffboardLossAction::Hold => FlightMode::Hold,
                    OffboardLossAction::Position => FlightMode::Position,
                    OffboardLossAction::Land => FlightMode::Land,
                };
                self.enter_mode(mode, "offboard loss failsafe");
            }
        }
        let est = self.estimate();
        match self.mode {
            // The navigator's takeoff item is reached within NAV_MC_ALT_RAD of its height;
            // then AUTO.LOITER holds at the takeoff point.
            FlightMode::Takeoff
                if !self.land.landed
                    && (est.pos[2] - self.takeoff_z).abs() <= p.nav_mc_alt_rad_m =>
            {
                let target = [self.hold_pos[0], self.hold_pos[1], self.takeoff_z];
                let yaw = self.hold_yaw;
                self.enter_mode(FlightMode::Hold, "takeoff done");
                self.hold_pos = target;
                self.hold_yaw = yaw;
            }
            FlightMode::ReturnToLaunch => self.rtl_progress(&est),
            _ => {}
        }
        if self.taken_off {
            if let Some(at) = self.landed_at_ns
                && p.com_disarm_land_s > 0.0
                && self.t_ns - at >= (p.com_disarm_land_s * 1e9) as u64
            {
                self.disarm_with(DisarmReason::AutoLanded);
            }
        } else if p.com_disarm_prflt_s > 0.0
            && self.t_ns - self.armed_at_ns >= (p.com_disarm_prflt_s * 1e9) as u64
        {
            self.disarm_with(DisarmReason::AutoPreflight);
        }
    }

    /// AUTO.RTL (PX4's RtlDirect with RTL_LAND_DELAY = 0): climb → return → land, each leg
    /// done within 0.5 m (vertical) or 1 m and stopped (horizontal).
    fn rtl_progress(&mut self, est: &Estimate) {
        let next = match self.rtl {
            RtlPhase::Climb => (est.pos[2] - self.rtl_z).abs() <= 0.5,
            RtlPhase::Return => {
                (est.pos[0] - self.home[0]).hypot(est.pos[1] - self.home[1]) <= 1.0
                    && norm(est.vel) < 0.5
            }
            RtlPhase::Land => false,
        };
        if !next {
            return;
        }
        let (phase, what) = match self.rtl {
            RtlPhase::Climb => (RtlPhase::Return, "RTL: return at the return height"),
            RtlPhase::Return | RtlPhase::Land => (RtlPhase::Land, "RTL: land at destination"),
        };
        self.rtl = phase;
        if phase == RtlPhase::Land {
            self.land_xy = [self.home[0], self.home[1]];
        }
        self.push_event(
            SimEventKind::RtlPhase { phase },
            format!("{what} ({phase:?})"),
        );
    }

    /// A setpoint that flies to `target` as PX4's AUTO flight tasks do, without their jerk
    /// limit: horizontal speed `speed_xy` reduced to √(2 · MPC_ACC_HOR · d) near the target,
    /// then a position hold; vertical by the position controller within `speed_up` /
    /// `speed_dn`.
    fn goto_setpoint(
        &self,
        est: &Estimate,
        target: V3,
        speed_xy: f64,
        yaw: f64,
    ) -> TrajectorySetpoint {
        let p = &self.config.px4;
        let d = [target[0] - est.pos[0], target[1] - est.pos[1]];
        let dist = d[0].hypot(d[1]);
        let (pos_xy, vel_xy) = if dist > 1.0 {
            let speed = speed_xy.min((2.0 * p.mpc_acc_hor_mps2 * (dist - 0.5)).sqrt());
            (
                [None, None],
                [Some(d[0] / dist * speed), Some(d[1] / dist * speed)],
            )
        } else {
            ([Some(target[0]), Some(target[1])], [None, None])
        };
        TrajectorySetpoint {
            pos: [pos_xy[0], pos_xy[1], Some(target[2])],
            vel: [vel_xy[0], vel_xy[1], None],
            acc: [None; 3],
            yaw,
            yawspeed: 0.0,
        }
    }

    /// The descent of AUTO.LAND at `height`: MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1,
    /// MPC_LAND_SPEED below MPC_LAND_ALT2, interpolated in between.
    fn land_speed(&self, height: f64) -> f64 {
        let p = &self.config.px4;
        if height >= p.mpc_land_alt1_m {
            p.mpc_z_vel_max_dn_mps
        } else if height <= p.mpc_land_alt2_m {
            p.mpc_land_speed_mps
        } else {
            let f =
                (height - p.mpc_land_alt2_m) / (p.mpc_land_alt1_m - p.mpc_land_alt2_m).max(1e-9);
            p.mpc_land_speed_mps + f * (p.mpc_z_vel_max_dn_mps - p.mpc_land_speed_mps)
        }
    }

    /// AUTO.LAND's (and RTL's landing): hold x/y where the landing began, descend at the
    /// land speed for the height above home.
    fn land_setpoint(&self, est: &Estimate) -> TrajectorySetpoint {
        TrajectorySetpoint {
            pos: [Some(self.land_xy[0]), Some(self.land_xy[1]), None],
            vel: [None, None, Some(self.land_speed(self.home[2] - est.pos[2]))],
            acc: [None; 3],
            yaw: self.hold_yaw,
            yawspeed: 0.0,
        }
    }

    /// The trajectory setpoint of the current mode, with the climb rate the mode allows
    /// (before the takeoff ramp); in OFFBOARD with an attitude setpoint, that (`Err`).
    fn mode_setpoint(
        &mut self,
        est: &Estimate,
    ) -> Result<(TrajectorySetpoint, f64), AttitudeTarget> {
        let p = self.config.px4;
        let yaw_now = est.q.to_euler().2;
        let hold = |pos: V3, yaw: f64| TrajectorySetpoint {
            pos: pos.map(Some),
            vel: [None; 3],
            acc: [None; 3],
            yaw,
            yawspeed: 0.0,
        };
        let sp = match self.mode {
            FlightMode::Offboard => match self.setpoint.map(|sp| sp.target) {
                Some(OffboardTarget::Attitude(a)) => return Err(a),
                Some(OffboardTarget::Trajectory(t)) => TrajectorySetpoint {
                    pos: t.position_ned_m,
                    vel: t.velocity_ned_mps,
                    acc: t.acceleration_ned_mps2,
                    // A NaN yaw setpoint is replaced by the current yaw in PositionControl
                    // ("better way to disable yaw control"): with a yaw rate the heading
                    // follows the rate feed-forward alone, and nothing holds the heading.
                    yaw: t.yaw_rad.unwrap_or(yaw_now),
                    yawspeed: t.yaw_rate_radps.unwrap_or(0.0),
                },
                None => TrajectorySetpoint::velocity([0.0; 3], yaw_now, 0.0),
            },
            FlightMode::Position => TrajectorySetpoint {
                pos: [Some(self.land_xy[0]), Some(self.land_xy[1]), None],
                vel: [None, None, Some(p.mpc_land_speed_mps)],
                acc: [None; 3],
                yaw: self.hold_yaw,
                yawspeed: 0.0,
            },
            FlightMode::Land => self.land_setpoint(est),
            FlightMode::Takeoff => {
                // FlightTaskAuto's takeoff: the climb accelerates at MPC_TKO_SPEED /
                // MPC_TKO_RAMP_T up to MPC_TKO_SPEED and brakes as smoothly before the target.
                let acc = p.mpc_tko_speed_mps / p.mpc_tko_ramp_t_s.max(0.1);
                let remaining = (est.pos[2] - self.takeoff_z).max(0.0);
                if self.tko.state >= TakeoffState::Rampup {
                    self.takeoff_climb_mps = (self.takeoff_climb_mps + acc * self.dt_s)
                        .min(p.mpc_tko_speed_mps)
                        .min((2.0 * acc * remaining).sqrt());
                } else {
                    self.takeoff_climb_mps = 0.0;
                }
                let sp = TrajectorySetpoint {
                    pos: [Some(self.hold_pos[0]), Some(self.hold_pos[1]), None],
                    vel: [None, None, Some(-self.takeoff_climb_mps)],
                    acc: [None; 3],
                    yaw: self.hold_yaw,
                    yawspeed: 0.0,
                };
                return Ok((sp, p.mpc_tko_speed_mps));
            }
            FlightMode::ReturnToLaunch => match self.rtl {
                RtlPhase::Climb => {
                    let target = [self.hold_pos[0], self.hold_pos[1], self.rtl_z];
                    return Ok((hold(target, self.hold_yaw), p.mpc_z_v_auto_up_mps));
                }
                RtlPhase::Return => {
                    let target = [self.home[0], self.home[1], self.rtl_z];
                    self.goto_setpoint(est, target, p.mpc_xy_cruise_mps, self.hold_yaw)
                }
                RtlPhase::Land => self.land_setpoint(est),
            },
            FlightMode::Hold | FlightMode::Disarmed => match self.hold_goto {
                Some(g) => {
                    let d = (g.pos[0] - est.pos[0]).hypot(g.pos[1] - est.pos[1]);
                    if d <= 1.0 {
                        // Arrived: an ordinary hold at the target.
                        self.hold_goto = None;
                        hold(g.pos, g.yaw)
                    } else {
                        self.goto_setpoint(est, g.pos, g.speed_xy_mps, g.yaw)
                    }
                }
                None => hold(self.hold_pos, self.hold_yaw),
            },
        };
        let speed_up = if self.mode == FlightMode::Offboard {
            p.mpc_z_vel_max_up_mps
        } else {
            p.mpc_z_v_auto_up_mps
        };
        Ok((sp, speed_up))
    }

    /// PX4's cascade for one step; returns the rotor speed commands.
    fn run_px4(&mut self, est: &Estimate) -> [f64; 4] {
        let p = self.config.px4;
        let g = self.config.vehicle.gravity_mps2;
        let dt = self.dt_s;
        let yaw = est.q.to_euler().2;
        let traj = self.mode_setpoint(est);

        // PX4's takeoff: a landed vehicle wants to take off when its setpoint is above it or
        // climbs (MulticopterPositionControl); attitude offboard flies without the ramp.
        let want_takeoff = self.land.landed
            && (self.mode == FlightMode::Takeoff && self.takeoff_z < est.pos[2] - 0.2
                || match &traj {
                    Ok((sp, _)) => match sp.pos[2] {
                        Some(z) => z < est.pos[2] - 0.2,
                        None => {
                            sp.vel[2].is_some_and(|v| v < -0.3)
                                || sp.acc[2].is_some_and(|a| a < 0.0)
                        }
                    },
                    Err(_) => false,
                });
        let spooled_up = self.t_ns - self.armed_at_ns >= (p.com_spoolup_time_s * 1e9) as u64;
        let attitude_offboard = traj.is_err();
        self.tko.update(
            self.armed,
            spooled_up,
            self.land.landed,
            want_takeoff || attitude_offboard,
        );

        let (q_sp, thrust, vz_sp, rate_sp_direct, yawspeed) = match traj {
            Err(a) => {
                // OFFBOARD attitude / rates: PX4's position controller is off.
                let thrust = a.thrust.clamp(0.0, p.mpc_thr_max);
                match a.attitude {
                    Some(q) => {
                        let q = Quat {
                            w: q[0],
                            x: q[1],
                            y: q[2],
                            z: q[3],
                        }
                        .normalized();
                        (q, thrust, None, None, a.body_rates_radps[2].unwrap_or(0.0))
                    }
                    None => {
                        let rates = a.body_rates_radps.map(|r| r.unwrap_or(0.0));
                        (Quat::from_yaw(yaw), thrust, None, Some(rates), 0.0)
                    }
                }
            }
            Ok((sp, desired_up)) => {
                let speed_up = self.tko.ramp(&p, g, dt, desired_up);
                if self.tko.state < TakeoffState::Rampup {
                    // Not taking off: no thrust, no integrator wind-up (PX4's empty setpoint
                    // with a large downward acceleration).
                    self.pos_ctrl.reset_integral();
                    self.rate_ctrl.reset_integral();
                    (Quat::from_yaw(yaw), 0.0, Some(0.0), None, 0.0)
                } else {
                    let flying = self.tko.state == TakeoffState::Flight;
                    let lim = ControlLimits {
                        speed_up_mps: speed_up.min(p.mpc_z_vel_max_up_mps),
                        speed_xy_mps: p.mpc_xy_vel_max_mps,
                        tilt_max_rad: if flying {
                            p.mpc_tiltmax_air_deg.to_radians()
                        } else {
                            p.mpc_tiltmax_lnd_deg.to_radians()
                        },
                        thr_min: if flying { p.mpc_thr_min } else { 0.0 },
                    };
                    let out = self
                        .pos_ctrl
                        .update(&p, self.hover_thrust, g, est, &sp, &lim, dt);
                    if flying && self.land.ground_contact {
                        // PX4's flying_but_ground_contact: cut thrust, keep the heading, and
                        // let no integrator wind up, so that the land detector can confirm
                        // the landing.
                        self.pos_ctrl.reset_integral();
                        (Quat::from_yaw(yaw), 0.0, Some(out.vel_sp[2]), None, 0.0)
                    } else {
                        (out.q, out.thrust, Some(out.vel_sp[2]), None, sp.yawspeed)
                    }
                }
            }
        };
        let rate_sp = rate_sp_direct.unwrap_or_else(|| attitude_control(&p, est.q, q_sp, yawspeed));
        let torque = self
            .rate_ctrl
            .update(&p, est.rates, rate_sp, dt, self.land.landed);
        let alloc = self.mixer.allocate(torque, thrust);
        self.rate_ctrl
            .set_saturation(alloc.saturated_positive, alloc.saturated_negative);
        self.thrust_sp = thrust;

        let was_landed = self.land.landed;
        let height = self.config.rangefinder.then_some(-est.pos[2]);
        self.land.update(
            &p,
            &LandInputs {
                vel: est.vel,
                rates: est.rates,
                thrust,
                vz_sp: vz_sp.filter(|v| v.is_finite()),
                height_m: height,
                hover: self.hover_thrust,
            },
            self.t_ns,
        );
        if self.land.landed && !was_landed {
            self.landed_at_ns = Some(self.t_ns);
            self.push_event(SimEventKind::LandDetected, "land detected".to_string());
        } else if !self.land.landed && was_landed {
            self.landed_at_ns = None;
            self.taken_off = true;
            self.push_event(SimEventKind::Takeoff, "takeoff detected".to_string());
        } else if !self.land.landed {
            self.landed_at_ns = None;
        }

        let max = self.config.vehicle.max_rotor_speed_radps;
        // T = frac · T_max = k ω²  ⇒  ω = ω_max · √frac.
        alloc.rotor_thrust_frac.map(|u| max * u.max(0.0).sqrt())
    }

    fn physics_step(&mut self) {
        let est = self.estimate();
        self.commander();
        let p = self.config.px4;
        self.pos_ctrl
            .update_velocity_derivative(&p, est.vel, self.dt_s);
        self.rate_ctrl
            .update_angular_accel(&p, est.rates, self.dt_s);

        let cmd = if let Some(direct) = self.direct_motor_cmd {
            direct
        } else if self.armed {
            self.run_px4(&est)
        } else {
            [0.0; 4]
        };
        for (w, c) in self.motor_speed.iter_mut().zip(cmd) {
            *w = self.lag.step(*w, c);
        }
        let wind = self.wind.step(self.dt_s, est.vel);
        self.apply_forces(&est, wind);
        self.world.step();
        self.t_ns += self.period_ns;
    }

    /// Rotor thrust and moments, rotor drag, body drag; rapier takes world-frame force and
    /// torque at the centre of mass.
    fn apply_forces(&mut self, est: &Estimate, wind: V3) {
        let v = &self.config.vehicle;
        let (lx, ly, km) = (v.rotor_arm_x_m, v.rotor_arm_y_m, v.yaw_moment_coefficient_m);
        let v_air = sub(est.vel, wind);
        let v_air_body = est.q.inv_rotate(v_air);
        let mut force_body = [0.0; 3];
        let mut torque_body = [0.0; 3];
        for (i, &(sx, sy, spin)) in ROTOR_LAYOUT.iter().enumerate() {
            let w = self.motor_speed[i];
            let thrust = v.thrust_coefficient_n_per_radps2 * w * w;
            let f = [0.0, 0.0, -thrust];
            let r = [sx * lx, sy * ly, 0.0];
            force_body = add(force_body, f);
            torque_body = add(torque_body, cross(r, f));
            // Reaction moment: a CCW rotor pushes the airframe clockwise (+yaw in FRD).
            torque_body[2] += spin * km * thrust;
            // Rotor drag (in the rotor plane), applied at the centre of mass.
            let k = v.rotor_drag_coefficient * w.abs();
            force_body[0] -= k * v_air_body[0];
            force_body[1] -= k * v_air_body[1];
        }
        let body_drag = scale(
            v_air,
            -0.5 * v.air_density_kgpm3 * v.body_drag_area_m2 * norm(v_air),
        );
        let linear_drag = scale(v_air, -v.linear_drag_n_per_mps);
        for (t, w) in torque_body.iter_mut().zip(est.rates) {
            *t -= v.angular_drag_nm_per_radps * w;
        }
        let force = add(add(est.q.rotate(force_body), body_drag), linear_drag);
        let torque = est.q.rotate(torque_body);
        let rb = &mut self.world.bodies[self.body];
        rb.reset_forces(true);
        rb.reset_torques(true);
        rb.add_force(to_vec(force), true);
        rb.add_torque(to_vec(torque), true);
    }
}

fn check_pose(config: &SimConfig, position_ned_m: [f64; 3], yaw_rad: f64) -> Result<(), SimError> {
    config.validate()?;
    let names = [
        "position_ned_m[0]",
        "position_ned_m[1]",
        "position_ned_m[2]",
    ];
    for (name, value) in names.into_iter().zip(position_ned_m) {
        if !value.is_finite() {
            return Err(SimError::InvalidPose {
                field: name,
                value,
                reason: "must be finite",
            });
        }
    }
    if !yaw_rad.is_finite() {
        return Err(SimError::InvalidPose {
            field: "yaw_rad",
            value: yaw_rad,
            reason: "must be finite",
        });
    }
    if position_ned_m[2] + config.vehicle.gear_depth_m() > 0.0 {
        return Err(SimError::InvalidPose {
            field: "position_ned_m[2]",
            value: position_ned_m[2],
            reason: "puts the landing gear below the ground (z is down: flight is z < 0)",
        });
    }
    Ok(())
}

fn to_vec(v: V3) -> Vector {
    Vector::new(v[0] as f32, v[1] as f32, v[2] as f32)
}

fn to_rot(q: Quat) -> Rotation {
    Rotation::from_xyzw(q.x as f32, q.y as f32, q.z as f32, q.w as f32).normalize()
}
