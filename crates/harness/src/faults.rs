//! Fault injection into lockstep landings (`touchdown faults`): what goes wrong in the air,
//! injected into the real pipeline and the real MAVLink receive path, with a record of what
//! was injected and what the daemon did about it.
//!
//! The vehicle's telemetry reaches the pipeline as MAVLink frames through
//! [`mavlink_link::Receiver`], the daemon's own receive path (liveness, impostor filtering,
//! mode confirmation), on the simulation clock: lost heartbeats, telemetry dropouts and
//! spoofed frames meet exactly the code that meets them in flight. Camera faults change the
//! rendered pixels (occlusion, a look-alike pad) or the frames' delivery (drops, latency).

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use detect::scene::SplitMix64;
use mavlink_link::mavlink::dialects::common::{
    ATTITUDE_DATA, DISTANCE_SENSOR_DATA, EXTENDED_SYS_STATE_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, MavAutopilot, MavDistanceSensor, MavLandedState, MavMessage,
    MavModeFlag, MavSensorOrientation, MavState, MavType,
};
use mavlink_link::{Encoder, LinkConfig, Receiver};
use msgs::{LandedState, Telemetry};
use serde::{Deserialize, Serialize};
use sim::{FlightMode, Simulator};

use crate::episode::{Delivery, Disturbance};
use crate::pool::{Outcome, PoolOptions};

/// What can go wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// No camera frames for the burst (the daemon ticks on).
    FrameDrop,
    /// Frames arrive late by 100–400 ms for the burst.
    LatencySpike,
    /// A second, identical pad elsewhere in the image for the burst.
    LookAlike,
    /// 15–35 % of the pad covered (a leg, a foot, a shadow) for the burst.
    Occlusion,
    /// No telemetry at all for the burst.
    TelemetryDropout,
    /// One HEARTBEAT lost.
    LostHeartbeat,
    /// Frames with the autopilot's ids from another address: "on the ground", POSCTL,
    /// disarmed, for the burst.
    Spoof,
    /// The pilot switches to Hold.
    PilotTakeover,
    /// Gusts of 2–4 m/s (σ) for the whole landing, with a 2–4 m/s mean wind.
    Gust,
}

impl FaultKind {
    pub const ALL: [FaultKind; 9] = [
        FaultKind::FrameDrop,
        FaultKind::LatencySpike,
        FaultKind::LookAlike,
        FaultKind::Occlusion,
        FaultKind::TelemetryDropout,
        FaultKind::LostHeartbeat,
        FaultKind::Spoof,
        FaultKind::PilotTakeover,
        FaultKind::Gust,
    ];

    pub fn name(self) -> &'static str {
        match self {
            FaultKind::FrameDrop => "frame drop",
            FaultKind::LatencySpike => "latency spike",
            FaultKind::LookAlike => "look-alike pad",
            FaultKind::Occlusion => "occlusion",
            FaultKind::TelemetryDropout => "telemetry dropout",
            FaultKind::LostHeartbeat => "lost heartbeat",
            FaultKind::Spoof => "spoofed messages",
            FaultKind::PilotTakeover => "pilot takeover",
            FaultKind::Gust => "gusts",
        }
    }
}

/// One injected fault.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fault {
    pub kind: FaultKind,
    /// Simulated time it starts, s.
    pub start_s: f64,
    /// How long it lasts, s (0 for an instant: a lost heartbeat, a takeover).
    pub duration_s: f64,
    /// Its size: the latency (s), the covered fraction of the pad, the gust σ (m/s).
    pub magnitude: f64,
}

impl Fault {
    fn active(&self, t_s: f64) -> bool {
        t_s >= self.start_s && t_s < self.start_s + self.duration_s
    }

    /// For a person: "frame drop at 4.2 s for 1.3 s".
    pub fn describe(&self) -> String {
        let mut s = format!("{} at {:.1} s", self.kind.name(), self.start_s);
        if self.duration_s > 0.0 {
            s.push_str(&format!(" for {:.1} s", self.duration_s));
        }
        match self.kind {
            FaultKind::LatencySpike => s.push_str(&format!(" ({:.0} ms)", self.magnitude * 1e3)),
            FaultKind::Occlusion => s.push_str(&format!(" ({:.0} %)", self.magnitude * 100.0)),
            FaultKind::Gust => s.push_str(&format!(" (σ {:.1} m/s)", self.magnitude)),
            _ => {}
        }
        s
    }
}

/// The faults of an episode: one of each kind in turn (`seed` mod 9), a second one at random
/// for a third of the seeds, each at a random time within the landing (1–9 s) and burst
/// length (0.2–2 s).
pub(crate) fn plan_for(seed: u64) -> Vec<Fault> {
    let mut draw = SplitMix64::new(seed ^ 0xFA17_FA17_FA17_FA17);
    let mut kinds = vec![FaultKind::ALL[(seed % FaultKind::ALL.len() as u64) as usize]];
    if draw.unit() < 1.0 / 3.0 {
        let other = FaultKind::ALL[(draw.next_u64() % FaultKind::ALL.len() as u64) as usize];
        if !kinds.contains(&other) {
            kinds.push(other);
        }
    }
    kinds
        .into_iter()
        .map(|kind| {
            let start_s = draw.range(1.0, 9.0);
            let burst_s = draw.range(0.2, 2.0);
            let (duration_s, magnitude) = match kind {
                FaultKind::LostHeartbeat | FaultKind::PilotTakeover => (0.0, 0.0),
                FaultKind::LatencySpike => (burst_s, draw.range(0.1, 0.4)),
                FaultKind::Occlusion => (burst_s, draw.range(0.15, 0.35)),
                FaultKind::Gust => (f64::INFINITY, draw.range(2.0, 4.0)),
                _ => (burst_s, 0.0),
            };
            Fault {
                kind,
                start_s: if kind == FaultKind::Gust {
                    0.0
                } else {
                    start_s
                },
                duration_s,
                magnitude,
            }
        })
        .collect()
}

/// The injector of one episode.
pub struct Injector {
    faults: Vec<Fault>,
    rx: Receiver,
    autopilot: Encoder,
    spoofer: Encoder,
    /// The simulation clock's origin as an Instant for the receiver (which measures ages
    /// only: nothing reads the wall clock).
    origin: Instant,
    next_heartbeat_ns: u64,
    heartbeats: u64,
    lost_heartbeat_done: bool,
    takeover_done: bool,
    /// The pipeline streams setpoints (the link was told to engage offboard).
    engaged: bool,
    /// Rendered frames waiting (late delivery): capture time and pixels.
    late: VecDeque<(u64, Vec<u8>)>,
    last_delivered_ns: Option<u64>,
    /// What was injected, when (s, text): for the episode's record.
    pub record: Vec<(f64, String)>,
    announced: Vec<bool>,
}

impl std::fmt::Debug for Injector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Injector")
            .field("faults", &self.faults)
            .finish_non_exhaustive()
    }
}

const AUTOPILOT_ADDR: ([u8; 4], u16) = ([10, 0, 0, 1], 14580);
const SPOOFER_ADDR: ([u8; 4], u16) = ([10, 0, 0, 66], 40000);
const HEARTBEAT_PERIOD_NS: u64 = 1_000_000_000;

impl Injector {
    pub fn new(faults: Vec<Fault>, link: &LinkConfig) -> Self {
        let mut link = link.clone();
        link.target_system = 1;
        link.target_component = 1;
        let announced = vec![false; faults.len()];
        Self {
            faults,
            rx: Receiver::new(&link, None),
            autopilot: Encoder::new(1, 1, None, 0),
            spoofer: Encoder::new(1, 1, None, 0),
            origin: Instant::now(),
            next_heartbeat_ns: 0,
            heartbeats: 0,
            lost_heartbeat_done: false,
            takeover_done: false,
            engaged: false,
            late: VecDeque::new(),
            last_delivered_ns: None,
            record: Vec::new(),
            announced,
        }
    }

    /// The faults planned.
    pub fn faults(&self) -> &[Fault] {
        &self.faults
    }

    fn active(&self, kind: FaultKind, t_s: f64) -> Option<Fault> {
        self.faults
            .iter()
            .find(|f| f.kind == kind && f.active(t_s))
            .copied()
    }

    fn announce(&mut self, t_s: f64) {
        for (i, f) in self.faults.iter().enumerate() {
            if !self.announced[i] && t_s >= f.start_s {
                self.announced[i] = true;
                self.record.push((t_s, f.describe()));
            }
        }
    }

    fn now(&self, t_ns: u64) -> Instant {
        self.origin + Duration::from_nanos(t_ns)
    }

    /// The receive path's counters (impostors ignored, unconfirmed claims, ...).
    pub fn stats(&self) -> mavlink_link::ReceiveStats {
        *self.rx.stats()
    }
}

impl Disturbance for Injector {
    /// The wind of an episode with a gust fault.
    fn wind(&self, mut wind: sim::WindConfig) -> sim::WindConfig {
        if let Some(g) = self.faults.iter().find(|f| f.kind == FaultKind::Gust) {
            wind.gust_sigma_mps = wind.gust_sigma_mps.max(g.magnitude);
            if wind.mean_ned_mps == [0.0; 3] {
                wind.mean_ned_mps = [g.magnitude, 0.0, 0.0];
            }
        }
        wind
    }

    /// The camera's part: changes the rendered frame in `pixels` (w × h, gray) and decides
    /// what the pipeline gets: a late frame is copied back into `pixels`.
    fn frame(
        &mut self,
        t_ns: u64,
        pixels: &mut [u8],
        width: usize,
        height: usize,
        truth: &render::GroundTruth,
    ) -> Delivery {
        let t_s = t_ns as f64 * 1e-9;
        self.announce(t_s);
        if let Some(f) = self.active(FaultKind::Occlusion, t_s) {
            occlude(pixels, width, height, truth, f.magnitude);
        }
        if self.active(FaultKind::LookAlike, t_s).is_some() {
            look_alike(pixels, width, height, truth);
        }
        if self.active(FaultKind::FrameDrop, t_s).is_some() {
            self.late.clear();
            return Delivery::Nothing;
        }
        match self.active(FaultKind::LatencySpike, t_s) {
            Some(f) => {
                self.late.push_back((t_ns, pixels.to_vec()));
                let due = t_ns.saturating_sub((f.magnitude * 1e9) as u64);
                // The newest frame that is due and newer than the last delivered one.
                let mut pick = None;
                while let Some((t, _)) = self.late.front() {
                    if *t > due {
                        break;
                    }
                    pick = self.late.pop_front();
                }
                match pick {
                    Some((t, p)) if self.last_delivered_ns.is_none_or(|last| t > last) => {
                        self.last_delivered_ns = Some(t);
                        pixels.copy_from_slice(&p);
                        Delivery::Frame { t_ns: t }
                    }
                    _ => Delivery::Nothing,
                }
            }
            None => {
                // The backlog of a spike is stale: the daemon takes the newest frame.
                self.late.clear();
                self.last_delivered_ns = Some(t_ns);
                Delivery::Frame { t_ns }
            }
        }
    }

    /// The flight controller's part at `t_ns`: the pilot's switch, then the vehicle's
    /// telemetry through the MAVLink receive path (with the link faults). Returns the
    /// telemetry the daemon would see now.
    fn telemetry(&mut self, t_ns: u64, vehicle: &mut Simulator) -> Telemetry {
        let t_s = t_ns as f64 * 1e-9;
        self.announce(t_s);
        if !self.takeover_done
            && self
                .faults
                .iter()
                .any(|f| f.kind == FaultKind::PilotTakeover && t_s >= f.start_s)
        {
            self.takeover_done = true;
            let _ = vehicle.request_mode(FlightMode::Hold);
        }
        let now = self.now(t_ns);
        let dropout = self.active(FaultKind::TelemetryDropout, t_s).is_some();
        if !dropout {
            let tel = vehicle.telemetry();
            let mode = vehicle.state().mode;
            let mut frames = Vec::new();
            if t_ns >= self.next_heartbeat_ns {
                self.next_heartbeat_ns = t_ns + HEARTBEAT_PERIOD_NS;
                self.heartbeats += 1;
                let lose = !self.lost_heartbeat_done
                    && self
                        .faults
                        .iter()
                        .any(|f| f.kind == FaultKind::LostHeartbeat && t_s >= f.start_s);
                if lose {
                    self.lost_heartbeat_done = true;
                } else {
                    frames.push(self.autopilot.encode(&heartbeat(px4_mode(mode), tel.armed)));
                }
            }
            for m in telemetry_messages(&tel, t_ns) {
                frames.push(self.autopilot.encode(&m));
            }
            let from = SocketAddr::from(AUTOPILOT_ADDR);
            for f in frames {
                self.rx.handle_datagram_from(&f, from, now);
            }
        }
        if self.active(FaultKind::Spoof, t_s).is_some() {
            let from = SocketAddr::from(SPOOFER_ADDR);
            for m in [
                MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                    landed_state: MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                    ..Default::default()
                }),
                heartbeat(3 << 16, false),
            ] {
                let f = self.spoofer.encode(&m);
                self.rx.handle_datagram_from(&f, from, now);
            }
        }
        self.rx.check_timeouts(now);
        // The daemon's link stops its stream on a loss or takeover; the pipeline sees it in
        // the telemetry (link_ok, offboard), as in flight.
        let _ = self.rx.take_yield();
        let _ = self.rx.take_cancel_requests();
        for e in self.rx.drain_events() {
            use mavlink_link::LinkEvent as E;
            let text = match e {
                E::Lost { silent_s } => format!("link lost (silent for {silent_s:.1} s)"),
                E::Regained => "link regained".into(),
                E::Takeover { mode } => format!("takeover ({mode})"),
                E::Impostor { count: 1, .. } => "impostor frames ignored (first one)".into(),
                E::UnconfirmedModeClaim { claim } => format!("unconfirmed claim ignored: {claim}"),
                _ => continue,
            };
            self.record.push((t_s, format!("daemon: {text}")));
        }
        self.rx.snapshot(t_ns, now)
    }

    /// What the pipeline commanded this step, told to the receive path as the daemon's link
    /// tells it (streaming setpoints, asked for offboard or for a mode): what makes a mode
    /// change a takeover.
    fn commanded(&mut self, command: &msgs::Command) {
        match command {
            msgs::Command::Velocity(_) => {
                if !self.engaged {
                    self.engaged = true;
                    self.rx.engage(px4_mode(FlightMode::Offboard));
                }
                self.rx.set_streaming(true);
            }
            msgs::Command::Land => {
                self.rx.set_streaming(false);
                self.rx.expect_mode(px4_mode(FlightMode::Land));
            }
            msgs::Command::Hold | msgs::Command::ReturnToLaunch => {
                self.rx.set_streaming(false);
                self.rx.expect_mode(px4_mode(FlightMode::Hold));
            }
            msgs::Command::None => {}
        }
    }
}

/// PX4's custom mode for the simulated vehicle's mode.
fn px4_mode(mode: FlightMode) -> u32 {
    // Disarmed: PX4 keeps reporting the mode it was in (here the hold it starts in).
    sim::Px4CustomMode::of_flight_mode(mode)
        .unwrap_or(sim::Px4CustomMode::AUTO_LOITER)
        .to_custom_mode()
}

fn heartbeat(custom_mode: u32, armed: bool) -> MavMessage {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status: if armed {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        },
        mavlink_version: 3,
    })
}

/// The streams the daemon reads, from the simulated estimator's telemetry.
fn telemetry_messages(tel: &Telemetry, t_ns: u64) -> Vec<MavMessage> {
    let t_ms = (t_ns / 1_000_000) as u32;
    let landed = match tel.landed {
        LandedState::OnGround => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
        LandedState::Landing => MavLandedState::MAV_LANDED_STATE_LANDING,
        LandedState::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
        LandedState::InAir => MavLandedState::MAV_LANDED_STATE_IN_AIR,
        LandedState::Unknown => MavLandedState::MAV_LANDED_STATE_UNDEFINED,
    };
    let mut out = vec![
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: t_ms,
            roll: tel.roll_rad as f32,
            pitch: tel.pitch_rad as f32,
            yaw: tel.yaw_rad as f32,
            ..Default::default()
        }),
        MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            landed_state: landed,
            ..Default::default()
        }),
    ];
    if let Some(p) = tel.position_ned_m {
        // The body velocity back to NED: the receiver rotates it again with the attitude.
        let v = tel.velocity_body_mps.unwrap_or([0.0; 3]);
        let v_ned = body_to_ned(v, tel.roll_rad, tel.pitch_rad, tel.yaw_rad);
        out.push(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: t_ms,
            x: p[0] as f32,
            y: p[1] as f32,
            z: p[2] as f32,
            vx: v_ned[0] as f32,
            vy: v_ned[1] as f32,
            vz: v_ned[2] as f32,
        }));
    }
    if let Some(h) = tel.height_m {
        out.push(MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
            time_boot_ms: t_ms,
            min_distance: 10,
            max_distance: 4000,
            current_distance: (h * 100.0).clamp(0.0, 65_535.0) as u16,
            mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
            orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
            ..Default::default()
        }));
    }
    out
}

/// ZYX Euler: body (FRD) → NED.
fn body_to_ned(v: [f64; 3], roll: f64, pitch: f64, yaw: f64) -> [f64; 3] {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let r = [
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ];
    [0, 1, 2].map(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2])
}

/// The pad's bounding box in the image, clipped (None when it is not in the image).
fn pad_box(
    truth: &render::GroundTruth,
    width: usize,
    height: usize,
) -> Option<(usize, usize, usize, usize)> {
    let xs = truth.corners_px.map(|c| c[0]);
    let ys = truth.corners_px.map(|c| c[1]);
    let fold = |v: [f64; 4], f: fn(f64, f64) -> f64, init| v.into_iter().fold(init, f);
    let (x0, x1) = (
        fold(xs, f64::min, f64::INFINITY),
        fold(xs, f64::max, f64::NEG_INFINITY),
    );
    let (y0, y1) = (
        fold(ys, f64::min, f64::INFINITY),
        fold(ys, f64::max, f64::NEG_INFINITY),
    );
    if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
        return None;
    }
    let clip = |v: f64, n: usize| v.clamp(0.0, n as f64) as usize;
    let b = (
        clip(x0, width),
        clip(y0, height),
        clip(x1, width),
        clip(y1, height),
    );
    (b.2 > b.0 + 1 && b.3 > b.1 + 1).then_some(b)
}

/// Covers `fraction` of the pad's box with a dark band from one side (a landing leg or the
/// vehicle's shadow across it).
fn occlude(
    pixels: &mut [u8],
    width: usize,
    height: usize,
    truth: &render::GroundTruth,
    fraction: f64,
) {
    let Some((x0, y0, x1, y1)) = pad_box(truth, width, height) else {
        return;
    };
    let band = ((x1 - x0) as f64 * fraction).round() as usize;
    for y in y0..y1 {
        for x in x0..(x0 + band).min(x1) {
            pixels[y * width + x] = 40;
        }
    }
}

/// Copies the pad's patch beside it (a look-alike: another pad, a poster), where it fits.
fn look_alike(pixels: &mut [u8], width: usize, height: usize, truth: &render::GroundTruth) {
    let Some((x0, y0, x1, y1)) = pad_box(truth, width, height) else {
        return;
    };
    let (w, h) = (x1 - x0, y1 - y0);
    // To the side with more room, a quarter of the pad's width away.
    let gap = w / 4;
    let to_x = if x0 > width - x1 {
        x0.checked_sub(w + gap)
    } else {
        Some(x1 + gap).filter(|x| x + w <= width)
    };
    let Some(tx) = to_x else {
        return;
    };
    for dy in 0..h {
        let (src, dst) = ((y0 + dy) * width + x0, (y0 + dy) * width + tx);
        pixels.copy_within(src..src + w, dst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_are_deterministic_and_cover_every_kind() {
        assert_eq!(plan_for(7), plan_for(7));
        let mut seen = std::collections::BTreeSet::new();
        for seed in 0..90 {
            let plan = plan_for(seed);
            assert!(!plan.is_empty() && plan.len() <= 2);
            for f in &plan {
                seen.insert(f.kind);
                assert!(f.start_s >= 0.0 && f.start_s < 9.0);
                if f.kind != FaultKind::Gust {
                    assert!(f.duration_s <= 2.0, "{f:?}");
                }
            }
        }
        assert_eq!(seen.len(), FaultKind::ALL.len());
    }

    #[test]
    fn body_to_ned_undoes_the_receivers_rotation() {
        let v = body_to_ned([1.0, 0.0, 0.0], 0.0, 0.0, std::f64::consts::FRAC_PI_2);
        assert!((v[0]).abs() < 1e-12 && (v[1] - 1.0).abs() < 1e-12, "{v:?}");
    }
}

/// One episode of the fault campaign: what was injected, what the daemon did, and the checks.
#[derive(Debug, Clone, Serialize)]
pub struct FaultEpisode {
    pub seed: u64,
    pub faults: Vec<Fault>,
    pub landed: bool,
    pub reason: String,
    pub error_m: f64,
    /// Landed with its centre within half the pad's side of the pad's centre.
    pub on_pad: bool,
    /// What was injected and what the link made of it, in order (s, text).
    pub record: Vec<(f64, String)>,
    /// The daemon's phase changes (s, phase, reason).
    pub phases: Vec<(f64, msgs::Phase, String)>,
    /// Frames with the autopilot's ids from elsewhere that the receive path ignored.
    pub impostors_ignored: u64,
    /// The episode's log read back complete with its summary.
    pub log_ok: bool,
    /// The run failed (an error) or panicked: never expected.
    pub failure: Option<String>,
}

/// The campaign's table.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FaultReport {
    pub episodes: usize,
    /// Per fault kind: episodes with it, landed on the pad, landed off it, aborted, yielded,
    /// timed out.
    pub by_kind: std::collections::BTreeMap<FaultKind, KindRow>,
    /// Aborts and yields by their cause (numbers taken out).
    pub ends_by_cause: std::collections::BTreeMap<String, usize>,
    pub errors: usize,
    pub panics: usize,
    /// Touchdowns off the pad with no abort or yield reason logged: must be 0.
    pub off_pad_without_reason: usize,
    pub lost_logs: usize,
    pub impostors_ignored: u64,
    pub wall_s: f64,
    /// Seeds that broke a rule (error, panic, off the pad without a reason, lost log).
    pub broken_seeds: Vec<u64>,
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct KindRow {
    pub episodes: usize,
    pub landed_on_pad: usize,
    pub landed_off_pad: usize,
    pub aborted: usize,
    pub yielded: usize,
    pub timed_out: usize,
}

/// Runs one fault episode: the landing with its faults, logged to `log_dir` and read back.
pub fn run_episode(
    loaded: &config::LoadedConfig,
    seed: u64,
    log_dir: &std::path::Path,
    stop: &flight::StopToken,
) -> FaultEpisode {
    let config = &loaded.config;
    let faults = plan_for(seed);
    let mut injector = Injector::new(faults.clone(), &config.link);
    let episode = config.scenario.sample(seed);
    let log_path = log_dir.join(format!("faults-seed{seed}.mcap"));
    let mut failure = None;
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut log = flight::RunLog::create(&log_path, config, "faults", Some(seed), None)?;
        let summary = crate::episode::run_disturbed(
            config,
            &loaded.base_dir(),
            &episode,
            Some(&mut log),
            stop,
            &mut injector,
        )?;
        log.finish(&summary)?;
        anyhow::Ok(summary)
    }));
    let summary = match result {
        Ok(Ok(s)) => Some(s),
        Ok(Err(e)) => {
            failure = Some(format!("error: {e:#}"));
            None
        }
        Err(_) => {
            failure = Some("panic".into());
            None
        }
    };
    let log_ok = flight::replay::info(&log_path)
        .is_ok_and(|info| info.complete && info.metadata.contains_key(record::METADATA_SUMMARY));
    let _ = std::fs::remove_file(&log_path);
    let half_side = config.pad.side_m / 2.0;
    match summary {
        Some(s) => FaultEpisode {
            seed,
            faults,
            landed: s.landed,
            on_pad: s.landed && s.error_m <= half_side,
            reason: s.reason,
            error_m: s.error_m,
            record: injector.record.clone(),
            phases: s.phases,
            impostors_ignored: injector.stats().impostor,
            log_ok,
            failure,
        },
        None => FaultEpisode {
            seed,
            faults,
            landed: false,
            on_pad: false,
            reason: failure.clone().unwrap_or_default(),
            error_m: f64::NAN,
            record: injector.record.clone(),
            phases: Vec::new(),
            impostors_ignored: injector.stats().impostor,
            log_ok,
            failure,
        },
    }
}

/// A cause without its numbers: "no camera frame for 3.1 s" → "no camera frame for # s".
fn cause_class(reason: &str) -> String {
    let mut out = String::with_capacity(reason.len());
    let mut in_number = false;
    for c in reason.chars() {
        if c.is_ascii_digit() || (in_number && c == '.') {
            if !in_number {
                out.push('#');
            }
            in_number = true;
        } else {
            in_number = false;
            out.push(c);
        }
    }
    out
}

impl FaultReport {
    pub fn add(&mut self, e: &FaultEpisode) {
        self.episodes += 1;
        self.impostors_ignored += e.impostors_ignored;
        let ended = e.reason.starts_with("aborted") || e.reason.starts_with("yielded");
        for f in &e.faults {
            let row = self.by_kind.entry(f.kind).or_default();
            row.episodes += 1;
            if e.on_pad {
                row.landed_on_pad += 1;
            } else if e.landed {
                row.landed_off_pad += 1;
            } else if e.reason.starts_with("aborted") {
                row.aborted += 1;
            } else if e.reason.starts_with("yielded") {
                row.yielded += 1;
            } else {
                row.timed_out += 1;
            }
        }
        if ended {
            *self
                .ends_by_cause
                .entry(cause_class(&e.reason))
                .or_default() += 1;
        }
        let mut broken = false;
        match e.failure.as_deref() {
            Some("panic") => {
                self.panics += 1;
                broken = true;
            }
            Some(_) => {
                self.errors += 1;
                broken = true;
            }
            None => {}
        }
        if e.landed && !e.on_pad && !ended {
            self.off_pad_without_reason += 1;
            broken = true;
        }
        if !e.log_ok {
            self.lost_logs += 1;
            broken = true;
        }
        if broken {
            self.broken_seeds.push(e.seed);
        }
    }

    /// The table for a person.
    pub fn print(&self, out: &mut impl std::io::Write) -> anyhow::Result<()> {
        writeln!(
            out,
            "{} fault episodes in {:.0} s: {} errors, {} panics, {} touchdowns off the pad without a logged reason, {} lost logs; {} impostor frames ignored",
            self.episodes,
            self.wall_s,
            self.errors,
            self.panics,
            self.off_pad_without_reason,
            self.lost_logs,
            self.impostors_ignored
        )?;
        writeln!(
            out,
            "{:<20} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9}",
            "fault", "episodes", "on pad", "off pad", "aborted", "yielded", "timed out"
        )?;
        for (kind, r) in &self.by_kind {
            writeln!(
                out,
                "{:<20} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9}",
                kind.name(),
                r.episodes,
                r.landed_on_pad,
                r.landed_off_pad,
                r.aborted,
                r.yielded,
                r.timed_out
            )?;
        }
        if !self.ends_by_cause.is_empty() {
            writeln!(out, "aborts and yields by cause:")?;
            let mut causes: Vec<_> = self.ends_by_cause.iter().collect();
            causes.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
            for (cause, n) in causes {
                writeln!(out, "  {n:>5}  {cause}")?;
            }
        }
        if !self.broken_seeds.is_empty() {
            writeln!(
                out,
                "broken (rerun one with `touchdown faults --seed N --episodes 1 --json`): {:?}",
                self.broken_seeds
            )?;
        }
        Ok(())
    }
}

/// What `touchdown faults` runs.
#[derive(Debug, Clone)]
pub struct FaultCampaignOptions {
    pub episodes: usize,
    /// Seed of the first episode; episode i uses `seed + i`.
    pub seed: u64,
    pub workers: usize,
    /// Where each episode's log is written and read back.
    pub log_dir: std::path::PathBuf,
    /// Progress lines on stderr.
    pub progress: bool,
}

/// The fault campaign: `episodes` seeds from `seed` on `workers` threads (the harness's
/// pool), each episode logged under `log_dir` and read back, its record written to `jsonl` in
/// seed order as it finishes. A stop ends it after the running episodes.
pub fn campaign(
    loaded: &config::LoadedConfig,
    options: &FaultCampaignOptions,
    mut jsonl: Option<&mut (dyn std::io::Write + Send)>,
    stop: &flight::StopToken,
) -> anyhow::Result<FaultReport> {
    use std::io::Write as _;
    let FaultCampaignOptions {
        episodes,
        seed,
        workers,
        ref log_dir,
        progress,
    } = *options;
    std::fs::create_dir_all(log_dir)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", log_dir.display()))?;
    opencv::core::set_num_threads(1)?;
    let mut report = FaultReport::default();
    let mut done = 0usize;
    let started = std::time::Instant::now();
    let mut write_error: Option<String> = None;
    let job = {
        let (loaded, log_dir, stop) = (loaded.clone(), log_dir.to_path_buf(), stop.clone());
        move |i: usize| run_episode(&loaded, seed.wrapping_add(i as u64), &log_dir, &stop)
    };
    let pool_options = PoolOptions {
        workers,
        jobs: episodes,
        reorder_window: 256,
        abandon_after: None,
    };
    crate::pool::run(
        pool_options,
        stop,
        job,
        |_, outcome| {
            // run_episode catches its own panics: a panic here is outside the episode.
            let Outcome::Done(e) = outcome else {
                write_error.get_or_insert_with(|| "a fault episode's worker panicked".into());
                return;
            };
            if e.reason == crate::episode::INTERRUPTED_REASON {
                return;
            }
            report.add(&e);
            if let Some(w) = jsonl.as_mut() {
                let line = serde_json::to_string(&e).unwrap_or_default();
                if let Err(err) = writeln!(w, "{line}").and_then(|()| w.flush()) {
                    write_error = Some(err.to_string());
                }
            }
            done += 1;
            if progress && (done.is_multiple_of(25) || done == episodes) {
                eprintln!(
                    "faults: {done}/{episodes} episodes, {:.0} s",
                    started.elapsed().as_secs_f64()
                );
            }
        },
        || {},
    )?;
    report.wall_s = started.elapsed().as_secs_f64();
    report.broken_seeds.sort_unstable();
    if let Some(e) = write_error {
        anyhow::bail!("writing the episodes' records: {e}");
    }
    Ok(report)
}
