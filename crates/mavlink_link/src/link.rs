//! The link: a transport, a receive thread feeding the [`Receiver`], and a send thread for
//! the heartbeat, the setpoint stream and commands with acknowledgement and retry.

use std::collections::{HashMap, HashSet, VecDeque};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mavlink::Message;
#[allow(deprecated)] // SET_MODE_DATA: see Shared::send_all.
use mavlink::dialects::common::{
    COMMAND_LONG_DATA, HEARTBEAT_DATA, LANDING_TARGET_DATA, MavAutopilot, MavFrame, MavMessage,
    MavModeFlag, MavState, MavType, PositionTargetTypemask, SET_MODE_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use msgs::VelocityCommand;
use serde::{Deserialize, Serialize};

use crate::codec::{Encoder, LandingTargetFull};
use crate::config::{Autopilot, LinkConfig, OutputMode};
use crate::error::{CommandError, LinkError};
use crate::events::{LinkEvent, RequestId};
use crate::lock;
use crate::modes::{self, CommandPlan, MODE_FLAG_CUSTOM_MODE_ENABLED, Request};
use crate::receiver::{Ack, ReceiveStats, Receiver, duration_s};
use crate::telemetry::TelemetryCache;
use crate::transport::{Received, Transport};

/// SET_POSITION_TARGET_LOCAL_NED type_mask: ignore position (1|2|4), acceleration
/// (64|128|256) and yaw (1024); use vx, vy, vz and yaw rate.
pub const VELOCITY_TYPE_MASK: u16 = 0b0000_0101_1100_0111;

/// Longest a sender thread sleeps, so that link loss is noticed promptly.
const MAX_IDLE: Duration = Duration::from_millis(50);
/// How often a command answered MAV_RESULT_IN_PROGRESS may extend its wait.
const MAX_IN_PROGRESS: u32 = 20;

/// One LANDING_TARGET: where the pad is seen from the camera.
///
/// Angles follow MAVLink's LANDING_TARGET: `angle_x` is the target's angle from the optical
/// axis along the image x axis (right), `angle_y` along the image y axis (down), as
/// ArduPilot's AC_PrecLand_Companion and PX4's landing target estimator read them (the
/// camera looking down, image up = vehicle forward). Sent in MAV_FRAME_BODY_FRD with
/// `position_valid` = 0, so only angles, distance and size are used.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LandingTarget {
    /// The camera frame's capture time, µs (the pipeline's clock).
    pub time_usec: u64,
    pub angle_x_rad: f32,
    pub angle_y_rad: f32,
    /// Distance from the camera to the target, m.
    pub distance_m: f32,
    /// Angular size of the target along x and y, rad.
    pub size_x_rad: f32,
    pub size_y_rad: f32,
    /// The target's position in the FCU's local NED frame, m, when the vehicle's local
    /// position and attitude are known (sent to PX4 in MAV_FRAME_LOCAL_NED).
    #[serde(default)]
    pub position_ned_m: Option<[f32; 3]>,
}

/// SET_POSITION_TARGET_LOCAL_NED type_mask for a position target with velocity feed-forward
/// and yaw rate: ignore acceleration (64|128|256) and yaw (1024).
pub const POSITION_TYPE_MASK: u16 = 0b0000_0101_1100_0000;

/// A position target in the FCU's local NED frame, with velocity feed-forward and a yaw rate.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PositionTarget {
    pub position_ned_m: [f64; 3],
    pub velocity_ned_mps: [f64; 3],
    pub yaw_rate_radps: f64,
}

/// What the setpoint stream repeats.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Setpoint {
    Velocity(VelocityCommand),
    Position(PositionTarget),
}

/// Counters of what the link sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SendStats {
    pub heartbeats: u64,
    /// SET_POSITION_TARGET_LOCAL_NED frames.
    pub setpoints: u64,
    pub set_modes: u64,
    pub command_longs: u64,
    pub landing_targets: u64,
    /// Bytes sent.
    pub bytes: u64,
    /// Frames the transport failed to send.
    pub send_errors: u64,
    /// Frames not sent because no peer was heard yet (`udpin`).
    pub no_peer: u64,
    /// Velocity commands with non-finite values, replaced by zero velocity.
    pub invalid_setpoints: u64,
    /// Calls that do not belong to the configured output mode (`set_velocity` in
    /// landing-target mode, `send_landing_target` in velocity mode), ignored.
    pub wrong_output_mode: u64,
}

/// Counters of both directions.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkStats {
    pub rx: ReceiveStats,
    pub tx: SendStats,
    /// Errors reading from the transport.
    pub receive_errors: u64,
}

struct State {
    rx: Receiver,
    setpoint: Option<Setpoint>,
    /// A new setpoint to send at once.
    setpoint_changed: bool,
    requests: VecDeque<(RequestId, Request)>,
    next_id: u64,
    waiters: HashSet<RequestId>,
    completed: HashMap<RequestId, Result<(), CommandError>>,
    /// Something the sender must look at.
    dirty: bool,
    closed: bool,
    receive_errors: u64,
}

struct Tx {
    encoder: Encoder,
    stats: SendStats,
}

struct Shared {
    config: LinkConfig,
    transport: Transport,
    state: Mutex<State>,
    /// Wakes the sender.
    wake: Condvar,
    /// Wakes `request_blocking` callers.
    done: Condvar,
    tx: Mutex<Tx>,
    stop: AtomicBool,
    start: Instant,
    warned_output_mode: AtomicBool,
}

/// A MAVLink 2 link to one flight controller.
///
/// Two threads run behind it: the receiver (updates the telemetry cache, counts, detects link
/// loss and takeover) and the sender (heartbeat, setpoint stream, commands). Every method is
/// non-blocking except [`Link::request_blocking`] and [`Link::close`].
pub struct Link {
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("url", &self.shared.config.url)
            .field("transport", &self.shared.transport)
            .finish_non_exhaustive()
    }
}

impl Shared {
    fn state(&self) -> MutexGuard<'_, State> {
        lock(&self.state)
    }

    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }

    fn nudge(&self, state: &mut State) {
        state.dirty = true;
        self.wake.notify_all();
    }

    /// Encodes and sends each message in order, under the send lock (signing timestamps
    /// must not be overtaken).
    // SET_MODE is deprecated in the spec but is what PX4 (and MAVROS, QGroundControl) use.
    #[allow(deprecated)]
    fn send_all(&self, messages: &[MavMessage]) {
        if messages.is_empty() {
            return;
        }
        let mut tx = lock(&self.tx);
        for message in messages {
            let frame = tx.encoder.encode(message);
            match self.transport.send(&frame) {
                Ok(true) => {
                    tx.stats.bytes += frame.len() as u64;
                    match message {
                        MavMessage::HEARTBEAT(_) => tx.stats.heartbeats += 1,
                        MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => tx.stats.setpoints += 1,
                        MavMessage::SET_MODE(_) => tx.stats.set_modes += 1,
                        MavMessage::COMMAND_LONG(_) => tx.stats.command_longs += 1,
                        MavMessage::LANDING_TARGET(_) => tx.stats.landing_targets += 1,
                        _ => {}
                    }
                }
                Ok(false) => tx.stats.no_peer += 1,
                Err(e) => {
                    tx.stats.send_errors += 1;
                    tracing::debug!(error = %e, message = message.message_name(), "send failed");
                }
            }
        }
    }

    fn heartbeat(&self) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn time_boot_ms(&self) -> u32 {
        // Wraps after 49 days, as the field does on every autopilot.
        (self.start.elapsed().as_millis() & u128::from(u32::MAX)) as u32
    }

    // MAV_FRAME_BODY_NED is deprecated in the spec, yet it is the frame in which PX4 (≥ 1.12)
    // and ArduPilot take body velocities rotated by yaw only.
    #[allow(deprecated)]
    fn setpoint(&self, setpoint: &Setpoint) -> MavMessage {
        let (position, velocity, yaw_rate, mask, frame) = match setpoint {
            Setpoint::Velocity(v) => (
                [0.0; 3],
                [v.vx_mps, v.vy_mps, v.vz_mps],
                v.yaw_rate_radps,
                VELOCITY_TYPE_MASK,
                MavFrame::MAV_FRAME_BODY_NED,
            ),
            Setpoint::Position(p) => (
                p.position_ned_m,
                p.velocity_ned_mps,
                p.yaw_rate_radps,
                POSITION_TYPE_MASK,
                MavFrame::MAV_FRAME_LOCAL_NED,
            ),
        };
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: self.time_boot_ms(),
            x: position[0] as f32,
            y: position[1] as f32,
            z: position[2] as f32,
            vx: velocity[0] as f32,
            vy: velocity[1] as f32,
            vz: velocity[2] as f32,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate: yaw_rate as f32,
            type_mask: PositionTargetTypemask::from_bits_retain(mask),
            target_system: self.config.target_system,
            target_component: self.config.target_component,
            coordinate_frame: frame,
        })
    }

    #[allow(deprecated)] // SET_MODE, see send_all.
    fn attempt(&self, plan: &CommandPlan, confirmation: u8) -> Vec<MavMessage> {
        let mut out = Vec::with_capacity(2);
        if let Some(custom_mode) = plan.set_mode {
            out.push(MavMessage::SET_MODE(SET_MODE_DATA {
                custom_mode,
                target_system: self.config.target_system,
                base_mode: MavModeFlag::from_bits_retain(MODE_FLAG_CUSTOM_MODE_ENABLED),
            }));
        }
        let p = plan.params;
        out.push(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command: plan.command,
            target_system: self.config.target_system,
            target_component: self.config.target_component,
            confirmation,
        }));
        out
    }

    fn finish(
        &self,
        state: &mut State,
        id: RequestId,
        request: Request,
        result: Result<(), CommandError>,
    ) {
        match &result {
            Ok(()) => tracing::info!(?request, "command accepted"),
            Err(e) => tracing::warn!(?request, error = %e, "command failed"),
        }
        if state.waiters.remove(&id) {
            state.completed.insert(id, result.clone());
        }
        state.rx.push_event(LinkEvent::CommandResult {
            id,
            request,
            result,
        });
        self.done.notify_all();
    }
}

struct InFlight {
    id: RequestId,
    request: Request,
    plan: CommandPlan,
    /// 0 for the first send.
    attempt: u32,
    in_progress: u32,
    /// Final (not IN_PROGRESS) acknowledgements of this command seen so far.
    acks_seen: u32,
    first_sent: Instant,
    deadline: Instant,
}

/// Acknowledgements still expected for frames of a finished command. PX4 acknowledges
/// SET_MODE as MAV_CMD_DO_SET_MODE, so a mode change draws two ACKs, and a retried command
/// may be answered once per attempt. ACKs carry no sequence number: without this, a late ACK
/// would be taken for the answer to the next command with the same id.
#[derive(Debug, Default)]
struct StaleAcks(Vec<(u16, Instant)>);

impl StaleAcks {
    fn expect(&mut self, command: u16, count: u32, until: Instant) {
        for _ in 0..count {
            self.0.push((command, until));
        }
    }

    /// Whether `ack` is one of those; it is then used up.
    fn absorb(&mut self, ack: &Ack) -> bool {
        self.0.retain(|(_, until)| *until >= ack.received);
        match self.0.iter().position(|(c, _)| *c == ack.command) {
            Some(i) => {
                self.0.swap_remove(i);
                true
            }
            None => false,
        }
    }
}

/// A telemetry stream the pipeline needs: MAVLink message id, the interval to ask for, its
/// name, and what goes missing without it.
struct WantedStream {
    message_id: u32,
    interval_us: i32,
    name: &'static str,
    consequence: &'static str,
}

const WANTED_STREAMS: [WantedStream; 5] = [
    WantedStream {
        message_id: 30,
        interval_us: 20_000,
        name: "ATTITUDE",
        consequence: "the pad's image position is not levelled for roll and pitch",
    },
    WantedStream {
        message_id: 32,
        interval_us: 33_333,
        name: "LOCAL_POSITION_NED",
        consequence: "no FCU position or velocity: heights come from the rangefinder and the pad's size alone, and descents nothing confirms stay slow",
    },
    WantedStream {
        message_id: 245,
        interval_us: 200_000,
        name: "EXTENDED_SYS_STATE",
        consequence: "no landed state: touchdown is known only from a rangefinder or disarming",
    },
    WantedStream {
        message_id: 1,
        interval_us: 500_000,
        name: "SYS_STATUS",
        consequence: "no battery and sensor health in the log",
    },
    WantedStream {
        message_id: 132,
        interval_us: 100_000,
        name: "DISTANCE_SENSOR",
        consequence: "no rangefinder: heights come from the pad's size and the FCU's local position",
    },
];

/// After the flight controller's first heartbeat (and after each link loss), asks for every
/// stream it does not send by itself (ArduPilot sends nothing but HEARTBEAT on a new link),
/// then reports what still does not come.
#[derive(Debug, Default)]
struct StreamWatch {
    /// When the current connection began.
    since: Option<Instant>,
    requested: bool,
    reported: bool,
}

/// Grace period for a stream to show up by itself before it is asked for.
const STREAM_GRACE: Duration = Duration::from_millis(1500);
/// After that, how long it may take once asked for before it is reported missing.
const STREAM_REPORT_AFTER: Duration = Duration::from_millis(5000);

impl StreamWatch {
    fn last_received(state: &State, message_id: u32) -> Option<Instant> {
        let c = state.rx.telemetry();
        match message_id {
            30 => c.attitude.map(|t| t.received),
            32 => c.local_position.map(|t| t.received),
            245 => c.extended_sys_state.map(|t| t.received),
            1 => c.sys_status.map(|t| t.received),
            132 => c.distance_sensor.map(|t| t.received),
            _ => None,
        }
    }

    fn missing<'a>(
        state: &'a State,
        since: Instant,
    ) -> impl Iterator<Item = &'static WantedStream> + 'a {
        WANTED_STREAMS
            .iter()
            .filter(move |w| Self::last_received(state, w.message_id).is_none_or(|t| t < since))
    }

    fn step(&mut self, state: &mut State, now: Instant) {
        if state.rx.is_lost() || !state.rx.connected() || state.rx.refused().is_some() {
            // A flight controller that comes back (a reboot) starts its streams afresh.
            *self = Self::default();
            return;
        }
        let since = *self.since.get_or_insert(now);
        if !self.requested && now >= since + STREAM_GRACE {
            self.requested = true;
            let asked: Vec<&'static WantedStream> = Self::missing(state, since).collect();
            if !asked.is_empty() {
                for w in &asked {
                    let id = RequestId(state.next_id);
                    state.next_id += 1;
                    state.requests.push_back((
                        id,
                        Request::MessageInterval {
                            message_id: w.message_id,
                            interval_us: w.interval_us,
                        },
                    ));
                }
                state.rx.push_event(LinkEvent::TelemetryRequested {
                    messages: asked.iter().map(|w| w.name.to_string()).collect(),
                });
            }
        }
        if self.requested && !self.reported && now >= since + STREAM_GRACE + STREAM_REPORT_AFTER {
            self.reported = true;
            let missing: Vec<&'static WantedStream> = Self::missing(state, since).collect();
            for w in missing {
                state.rx.push_event(LinkEvent::TelemetryMissing {
                    message: w.name.to_string(),
                    consequence: w.consequence.to_string(),
                });
            }
        }
    }

    /// When [`StreamWatch::step`] has something to do next.
    fn next_check(&self) -> Option<Instant> {
        let since = self.since?;
        if !self.requested {
            Some(since + STREAM_GRACE)
        } else if !self.reported {
            Some(since + STREAM_GRACE + STREAM_REPORT_AFTER)
        } else {
            None
        }
    }
}

fn sender_loop(shared: &Shared) {
    let config = &shared.config;
    // The rates and timeouts were validated in `connect`.
    let heartbeat_period = duration_s(1.0 / config.heartbeat_rate_hz);
    let setpoint_period = duration_s(1.0 / config.setpoint_rate_hz);
    let command_timeout = duration_s(config.command_timeout_s);
    let mut next_heartbeat = Instant::now();
    let mut next_setpoint = Instant::now();
    let mut in_flight: Option<InFlight> = None;
    let mut stale = StaleAcks::default();
    let mut out: Vec<MavMessage> = Vec::new();
    let mut watch = StreamWatch::default();
    let mut state = shared.state();
    while !shared.stopping() {
        let now = Instant::now();
        state.rx.check_timeouts(now);
        if state.rx.take_yield() || state.rx.refused().is_some() {
            state.setpoint = None;
        }
        watch.step(&mut state, now);
        if now >= next_heartbeat {
            out.push(shared.heartbeat());
            next_heartbeat += heartbeat_period;
            if next_heartbeat <= now {
                next_heartbeat = now + heartbeat_period;
            }
        }
        if let Some(v) = state.setpoint
            && (state.setpoint_changed || now >= next_setpoint)
        {
            out.push(shared.setpoint(&v));
            // A new command goes out at once and the schedule restarts from it, so that no
            // gap is ever longer than the period; a late wake-up also restarts it.
            next_setpoint = if state.setpoint_changed || now >= next_setpoint + setpoint_period {
                now + setpoint_period
            } else {
                next_setpoint + setpoint_period
            };
            state.setpoint_changed = false;
        }
        step_commands(
            shared,
            &mut state,
            &mut in_flight,
            &mut stale,
            now,
            command_timeout,
            &mut out,
        );

        let mut deadline = next_heartbeat.min(now + MAX_IDLE);
        if state.setpoint.is_some() {
            deadline = deadline.min(next_setpoint);
        }
        if let Some(f) = &in_flight {
            deadline = deadline.min(f.deadline);
        }
        if let Some(loss) = state.rx.loss_deadline() {
            deadline = deadline.min(loss + Duration::from_millis(1));
        }
        if let Some(next) = watch.next_check() {
            deadline = deadline.min(next);
        }
        if !out.is_empty() {
            drop(state);
            shared.send_all(&out);
            out.clear();
            state = shared.state();
        }
        while !state.dirty && !shared.stopping() {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            state = match shared.wake.wait_timeout(state, deadline - now) {
                Ok((guard, _)) => guard,
                Err(poisoned) => poisoned.into_inner().0,
            };
        }
        state.dirty = false;
    }
    // Nothing more will be sent: fail whatever is still waiting.
    if let Some(f) = in_flight.take() {
        shared.finish(&mut state, f.id, f.request, Err(CommandError::Closed));
    }
    while let Some((id, request)) = state.requests.pop_front() {
        shared.finish(&mut state, id, request, Err(CommandError::Closed));
    }
    state.closed = true;
    shared.done.notify_all();
}

fn step_commands(
    shared: &Shared,
    state: &mut State,
    in_flight: &mut Option<InFlight>,
    stale: &mut StaleAcks,
    now: Instant,
    timeout: Duration,
    out: &mut Vec<MavMessage>,
) {
    let config = &shared.config;
    if state.rx.take_cancel_requests() {
        // The pilot took over: what we queued before must not override them.
        let mode = state
            .rx
            .telemetry()
            .heartbeat
            .map(|h| state.rx.mode_name(h.value.custom_mode))
            .unwrap_or_default();
        while let Some((id, request)) = state.requests.pop_front() {
            let error = CommandError::TakenOver { mode: mode.clone() };
            shared.finish(state, id, request, Err(error));
        }
    }
    if in_flight.is_none() {
        // Acknowledgements of nothing we wait for.
        for ack in state.rx.drain_acks() {
            stale.absorb(&ack);
        }
        // A heartbeat that would end the landing waits for the next to confirm it; so do
        // the commands.
        if state.rx.claim_pending() {
            return;
        }
        while let Some((id, request)) = state.requests.pop_front() {
            if matches!(request, Request::Arm | Request::Disarm) && !config.allow_arming {
                shared.finish(state, id, request, Err(CommandError::NotAllowed));
                continue;
            }
            if let Some(reason) = state.rx.refused() {
                let reason = reason.to_string();
                shared.finish(state, id, request, Err(CommandError::Refused { reason }));
                continue;
            }
            let autopilot = match state.rx.autopilot() {
                Some(a) if state.rx.link_ok(now) => a,
                _ => {
                    shared.finish(state, id, request, Err(CommandError::NoLink));
                    continue;
                }
            };
            let plan = CommandPlan::for_request(autopilot, request);
            match (request, plan.target_mode) {
                (Request::Offboard | Request::Guided, Some(mode)) => state.rx.engage(mode),
                (_, Some(mode)) => state.rx.expect_mode(mode),
                _ => {}
            }
            tracing::info!(?request, "sending command");
            out.extend(shared.attempt(&plan, 0));
            *in_flight = Some(InFlight {
                id,
                request,
                plan,
                attempt: 0,
                in_progress: 0,
                acks_seen: 0,
                first_sent: now,
                deadline: now + timeout,
            });
            break;
        }
        return;
    }
    let Some(f) = in_flight.as_mut() else {
        return;
    };
    let mut result: Option<Result<(), CommandError>> = None;
    // Every ACK is looked at (and counted) even after the first decides the result.
    for ack in state.rx.drain_acks() {
        if ack.command != f.plan.command as u16 || ack.received < f.first_sent {
            continue;
        }
        if stale.absorb(&ack) {
            tracing::debug!(
                command = ack.command,
                "late ACK of an earlier command ignored"
            );
            continue;
        }
        if ack.result == 5 {
            if f.in_progress < MAX_IN_PROGRESS && result.is_none() {
                f.in_progress += 1;
                f.deadline = now + timeout;
            }
            continue;
        }
        f.acks_seen += 1;
        if result.is_none() {
            result = Some(match ack.result {
                0 => Ok(()),
                other => Err(CommandError::Rejected { result: other }),
            });
        }
    }
    if result.is_none()
        && let (Some(target), Some(hb), Some(autopilot)) = (
            f.plan.target_mode,
            state.rx.telemetry().heartbeat,
            state.rx.autopilot(),
        )
        && hb.received >= f.first_sent
        && modes::same_mode(autopilot, target, hb.value.custom_mode)
    {
        result = Some(Ok(()));
    }
    if result.is_none() && now >= f.deadline {
        if f.attempt < config.command_retries {
            f.attempt += 1;
            f.deadline = now + timeout;
            tracing::debug!(request = ?f.request, attempt = f.attempt, "no ack, retrying");
            let confirmation = u8::try_from(f.attempt).unwrap_or(u8::MAX);
            out.extend(shared.attempt(&f.plan, confirmation));
        } else {
            result = Some(Err(CommandError::Timeout {
                attempts: f.attempt + 1,
            }));
        }
    }
    if let Some(result) = result {
        let (id, request) = (f.id, f.request);
        if !matches!(result, Err(CommandError::Timeout { .. })) {
            // The FCU answers: every acknowledged frame we sent will draw one ACK.
            let per_attempt = 1 + u32::from(f.plan.set_mode.is_some());
            let sent = (f.attempt + 1) * per_attempt;
            stale.expect(
                f.plan.command as u16,
                sent.saturating_sub(f.acks_seen),
                now + timeout,
            );
        }
        *in_flight = None;
        shared.finish(state, id, request, result);
        // The next request can start right away.
        state.dirty = true;
    }
}

fn receiver_loop(shared: &Shared) {
    let mut buf = vec![0u8; 65_536];
    let stream = shared.transport.is_stream();
    while !shared.stopping() {
        let received = shared.transport.recv(&mut buf);
        let now = Instant::now();
        let mut state = shared.state();
        match received {
            Ok(Received::Bytes(n, from)) => {
                let bytes = &buf[..n];
                let handled = match from {
                    Some(from) if !stream => state.rx.handle_datagram_from(bytes, from, now),
                    _ if stream => state.rx.handle_stream(bytes, now),
                    _ => state.rx.handle_datagram(bytes, now),
                };
                if handled.from_target_system > 0
                    && let Some(from) = from
                {
                    shared.transport.set_peer(from);
                }
                if handled.accepted > 0 {
                    shared.nudge(&mut state);
                }
            }
            Ok(Received::Timeout) => {}
            Err(e) => {
                state.receive_errors += 1;
                tracing::debug!(error = %e, "receive failed");
                drop(state);
                // Do not spin on a persistent error.
                std::thread::sleep(Duration::from_millis(10));
                continue;
            }
        }
        state.rx.check_timeouts(now);
        if state.rx.take_yield() {
            state.setpoint = None;
            shared.nudge(&mut state);
        }
    }
}

impl Link {
    /// Opens the transport and starts the threads. Checks the config first.
    pub fn connect(config: &LinkConfig) -> Result<Link, LinkError> {
        config.validate()?;
        let endpoint = config.endpoint()?;
        let key = config.signing_key()?;
        let transport = Transport::open(&config.url, &endpoint)?;
        let shared = Arc::new(Shared {
            config: config.clone(),
            transport,
            state: Mutex::new(State {
                rx: Receiver::new(config, key),
                setpoint: None,
                setpoint_changed: false,
                requests: VecDeque::new(),
                next_id: 0,
                waiters: HashSet::new(),
                completed: HashMap::new(),
                dirty: false,
                closed: false,
                receive_errors: 0,
            }),
            wake: Condvar::new(),
            done: Condvar::new(),
            tx: Mutex::new(Tx {
                encoder: Encoder::new(
                    config.system_id,
                    config.component_id,
                    key,
                    config.signing_link_id,
                ),
                stats: SendStats::default(),
            }),
            stop: AtomicBool::new(false),
            start: Instant::now(),
            warned_output_mode: AtomicBool::new(false),
        });
        let mut link = Link {
            shared,
            threads: Vec::new(),
        };
        for (name, body) in [
            ("mavlink-rx", receiver_loop as fn(&Shared)),
            ("mavlink-tx", sender_loop as fn(&Shared)),
        ] {
            let shared = Arc::clone(&link.shared);
            let handle = std::thread::Builder::new()
                .name(name.to_string())
                .spawn(move || body(&shared))
                .map_err(|source| LinkError::Thread {
                    thread: name,
                    source,
                })?;
            link.threads.push(handle);
        }
        tracing::info!(url = %config.url, local = ?link.local_addr(), signing = key.is_some(), "mavlink link open");
        Ok(link)
    }

    /// The configuration the link runs with.
    pub fn config(&self) -> &LinkConfig {
        &self.shared.config
    }

    /// The firmware the flight controller's heartbeat named (None before the first one). A
    /// refused firmware is still reported: it is what was seen.
    pub fn autopilot(&self) -> Option<Autopilot> {
        self.shared.state().rx.autopilot()
    }

    /// The local UDP address (None for serial).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.shared.transport.local_addr()
    }

    /// Where UDP frames are sent: the `udpout` address, or the peer `udpin` learnt.
    pub fn peer_addr(&self) -> Option<SocketAddr> {
        self.shared.transport.peer()
    }

    /// A copy of the telemetry cache.
    pub fn telemetry(&self) -> TelemetryCache {
        self.shared.state().rx.telemetry().clone()
    }

    /// The pipeline's telemetry now, stamped `t_ns`.
    pub fn snapshot(&self, t_ns: u64) -> msgs::Telemetry {
        self.shared.state().rx.snapshot(t_ns, Instant::now())
    }

    fn output_mode_is(&self, wanted: OutputMode, call: &str) -> bool {
        if self.shared.config.output == wanted {
            return true;
        }
        lock(&self.shared.tx).stats.wrong_output_mode += 1;
        if !self.shared.warned_output_mode.swap(true, Ordering::Relaxed) {
            tracing::warn!(call, output = ?self.shared.config.output, "call ignored: it belongs to the other output mode");
        }
        false
    }

    /// Streams `command` (SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED, velocities and
    /// yaw rate) from now on: sent at once, then repeated at `setpoint_rate_hz` until the next
    /// call, [`Link::stop_stream`], link loss or a takeover. Non-finite values are replaced
    /// by zero velocity (hover). Ignored in landing-target output mode.
    pub fn set_velocity(&self, command: VelocityCommand) {
        if self.shared.config.output == OutputMode::LandingTarget {
            self.output_mode_is(OutputMode::VelocitySetpoints, "set_velocity");
            return;
        }
        let finite = [
            command.vx_mps,
            command.vy_mps,
            command.vz_mps,
            command.yaw_rate_radps,
        ]
        .iter()
        .all(|v| v.is_finite());
        let command = if finite {
            command
        } else {
            lock(&self.shared.tx).stats.invalid_setpoints += 1;
            tracing::warn!(
                ?command,
                "non-finite velocity command replaced by zero velocity"
            );
            VelocityCommand::default()
        };
        self.stream(Setpoint::Velocity(command));
    }

    /// Streams a position target (SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED with
    /// velocity feed-forward and yaw rate), as [`Link::set_velocity`] streams velocities. Only
    /// in position-setpoint output mode; a target with a non-finite value is replaced by zero
    /// velocity (hover).
    pub fn set_position(&self, target: PositionTarget) {
        if !self.output_mode_is(OutputMode::PositionSetpoints, "set_position") {
            return;
        }
        let finite = target
            .position_ned_m
            .iter()
            .chain(target.velocity_ned_mps.iter())
            .chain(std::iter::once(&target.yaw_rate_radps))
            .all(|v| v.is_finite());
        if finite {
            self.stream(Setpoint::Position(target));
        } else {
            lock(&self.shared.tx).stats.invalid_setpoints += 1;
            tracing::warn!(
                ?target,
                "non-finite position target replaced by zero velocity"
            );
            self.stream(Setpoint::Velocity(VelocityCommand::default()));
        }
    }

    fn stream(&self, setpoint: Setpoint) {
        let mut state = self.shared.state();
        state.setpoint = Some(setpoint);
        state.setpoint_changed = true;
        state.rx.set_streaming(true);
        self.shared.nudge(&mut state);
    }

    /// Stops the setpoint stream at once.
    pub fn stop_stream(&self) {
        let mut state = self.shared.state();
        state.setpoint = None;
        state.rx.set_streaming(false);
        self.shared.nudge(&mut state);
    }

    /// Whether setpoints are being streamed.
    pub fn streaming(&self) -> bool {
        self.shared.state().setpoint.is_some()
    }

    /// Sends one LANDING_TARGET now. Ignored in velocity-setpoint output mode, and while the
    /// flight controller is unknown or refused.
    pub fn send_landing_target(&self, target: &LandingTarget) {
        if !self.output_mode_is(OutputMode::LandingTarget, "send_landing_target") {
            return;
        }
        let autopilot = {
            let state = self.shared.state();
            match (state.rx.autopilot(), state.rx.refused()) {
                (Some(a), None) => a,
                _ => return,
            }
        };
        let position = target
            .position_ned_m
            .filter(|_| autopilot == Autopilot::Px4);
        let data = LandingTargetFull {
            base: LANDING_TARGET_DATA {
                time_usec: target.time_usec,
                angle_x: target.angle_x_rad,
                angle_y: target.angle_y_rad,
                distance: target.distance_m,
                size_x: target.size_x_rad,
                size_y: target.size_y_rad,
                target_num: 0,
                frame: if position.is_some() {
                    MavFrame::MAV_FRAME_LOCAL_NED
                } else {
                    MavFrame::MAV_FRAME_BODY_FRD
                },
            },
            position_m: position.unwrap_or([0.0; 3]),
            q: [1.0, 0.0, 0.0, 0.0],
            // LANDING_TARGET_TYPE_VISION_FIDUCIAL: a known pattern seen by a camera.
            target_type: 2,
            position_valid: position.is_some(),
        };
        let frame = {
            let mut tx = lock(&self.shared.tx);
            let frame = tx.encoder.encode_data(&data);
            match self.shared.transport.send(&frame) {
                Ok(true) => {
                    tx.stats.bytes += frame.len() as u64;
                    tx.stats.landing_targets += 1;
                }
                Ok(false) => tx.stats.no_peer += 1,
                Err(e) => {
                    tx.stats.send_errors += 1;
                    tracing::debug!(error = %e, "LANDING_TARGET send failed");
                }
            }
            frame.len()
        };
        tracing::trace!(bytes = frame, "LANDING_TARGET sent");
    }

    fn enqueue(&self, state: &mut State, request: Request) -> RequestId {
        let id = RequestId(state.next_id);
        state.next_id += 1;
        state.requests.push_back((id, request));
        self.shared.nudge(state);
        id
    }

    /// Queues `request` for the sender thread, which sends it, waits up to
    /// `command_timeout_s` for COMMAND_ACK, sends it again up to `command_retries` times
    /// (incrementing COMMAND_LONG.confirmation) and reports a [`LinkEvent::CommandResult`].
    /// Requests run one at a time, in order. A mode request also succeeds when a heartbeat
    /// shows the requested mode.
    pub fn request(&self, request: Request) -> RequestId {
        let mut state = self.shared.state();
        self.enqueue(&mut state, request)
    }

    /// [`Link::request`] and wait for its result (the result is still reported as an event).
    pub fn request_blocking(&self, request: Request) -> Result<(), CommandError> {
        let mut state = self.shared.state();
        let id = RequestId(state.next_id);
        state.waiters.insert(id);
        let queued = self.enqueue(&mut state, request);
        debug_assert_eq!(id, queued);
        loop {
            if let Some(result) = state.completed.remove(&id) {
                return result;
            }
            if state.closed {
                state.waiters.remove(&id);
                return Err(CommandError::Closed);
            }
            state = match self.shared.done.wait_timeout(state, MAX_IDLE) {
                Ok((guard, _)) => guard,
                Err(poisoned) => poisoned.into_inner().0,
            };
        }
    }

    /// Sends MAV_CMD-less SETUP_SIGNING to the flight controller: from now on it signs with
    /// `secret_key` and wants signed messages (ArduPilot stores the key; PX4 ≥ 1.15 with
    /// MAV_SIGN_CFG too). `initial_timestamp` is the signing clock (10 µs since 2015-01-01).
    /// Sent three times (UDP may drop one); the spec wants it sent over a secure link (USB).
    pub fn setup_signing(&self, secret_key: [u8; 32], initial_timestamp: u64) {
        let message = MavMessage::SETUP_SIGNING(mavlink::dialects::common::SETUP_SIGNING_DATA {
            initial_timestamp,
            target_system: self.shared.config.target_system,
            target_component: self.shared.config.target_component,
            secret_key,
        });
        self.shared
            .send_all(&[message.clone(), message.clone(), message]);
    }

    /// Events since the last call, oldest first.
    pub fn drain_events(&self) -> Vec<LinkEvent> {
        self.shared.state().rx.drain_events()
    }

    /// Counters of both directions.
    pub fn stats(&self) -> LinkStats {
        let (rx, receive_errors) = {
            let state = self.shared.state();
            (*state.rx.stats(), state.receive_errors)
        };
        let tx = lock(&self.shared.tx).stats;
        LinkStats {
            rx,
            tx,
            receive_errors,
        }
    }

    /// Stops the threads and waits for them. Pending requests fail with
    /// [`CommandError::Closed`].
    pub fn close(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        {
            let mut state = self.shared.state();
            self.shared.nudge(&mut state);
        }
        for handle in self.threads.drain(..) {
            if handle.join().is_err() {
                tracing::error!("a mavlink link thread panicked");
            }
        }
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.shutdown();
    }
}
