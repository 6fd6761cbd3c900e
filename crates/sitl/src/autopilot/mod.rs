//! `touchdown sim --sitl --autopilot px4|ardupilot`: a real autopilot's SITL flies its own
//! physics; touchdown only plays the camera and the pilot. No vehicle is simulated here.
//!
//! - **Camera.** Each frame is rendered at its capture instant from the autopilot's own ground
//!   truth (PX4 SIH: HIL_STATE_QUATERNION at 25 Hz from UDP 19450 to 19410; ArduPilot SITL:
//!   SIM_STATE, asked for at 50 Hz), interpolated between the two samples around that instant
//!   (the stream is slower than the camera), stamped with it (CLOCK_MONOTONIC, the clock
//!   `touchdown camera` stamps real frames with) and published on the bus exactly as
//!   `touchdown sim --sitl` does: the daemon cannot tell the difference. The pad lies at the
//!   scenario's pose around the take-off point, on a local tangent plane from latitude and
//!   longitude. Ground truth that stops stops the camera (the daemon's failsafes take over).
//! - **Pilot.** Waits until the autopilot is ready to arm (naming its refusals), arms, takes
//!   off to the scenario's start height, flies to its start offset and heading and holds there
//!   (see [`pilot`]). Then the daemon engages.
//! - **Score.** The same summary as `touchdown sim --sitl`, from the ground truth: touchdown
//!   error from the pad centre, heading error, the time from engagement to touchdown, the
//!   tracking figures from what the daemon publishes, and the autopilot's mode changes and
//!   STATUSTEXTs.

pub mod client;
pub mod pilot;
pub mod truth;

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use mavlink_link::Autopilot;
use msgs::{DaemonEvent, PadObservation, Phase, PhaseEvent, PixelFormat, TrackState, Truth};
use render::Renderer;

use config::scenario::Episode;
use config::{AutopilotSitlConfig, Config, LoadedConfig};
use flight::sync::lock;
use flight::{RunLog, StopToken};
use harness::episode;
use harness::scoring::{ScoredPose, Scorer, Summary};

use client::{Client, Heartbeat};
use pilot::{Pilot, StartReport};
use truth::{LocalTangentPlane, Pose, PoseAt, PoseBuffer};

/// Command-line options of `touchdown sim --sitl --autopilot`.
#[derive(Debug, Clone)]
pub struct Options {
    pub autopilot: Autopilot,
    pub seed: u64,
    /// End this long after the hold at the start began, s (default: scenario.timeout_s).
    pub timeout_s: Option<f64>,
    pub progress: bool,
    pub log_path: Option<std::path::PathBuf>,
    pub live_port: Option<u16>,
}

/// Height above the take-off point below which the vehicle touches the ground, m.
const CONTACT_HEIGHT_M: f64 = 0.05;
/// Height it must have reached after the hold for a contact to be a touchdown, m.
const AIRBORNE_HEIGHT_M: f64 = 0.5;
/// A touchdown faster than this is a crash, not a landing, m/s.
const HARD_LANDING_MPS: f64 = 1.5;
/// Landed (ON_GROUND) but still armed this long after contact: a landing all the same, s.
const ARMED_ON_GROUND_S: f64 = 15.0;
/// No heartbeat from the autopilot for this long: it is gone, s.
const AUTOPILOT_SILENT_S: f64 = 3.0;
/// No ground truth for this long: the run ends, s.
const TRUTH_LOST_S: f64 = 10.0;
/// How long the pilot waits for its own landing at the end of a failed run, s.
const LAND_WAIT_S: f64 = 90.0;
/// How long a new run waits for an autopilot found armed (a previous landing settling), s.
const ARMED_AT_START_WAIT_S: f64 = 30.0;

/// One instance per autopilot link on this machine: a second `sim --sitl --autopilot` on the
/// same ports would fight the first for the vehicle.
fn exclusive(url: &str) -> Result<std::fs::File> {
    let name: String = url
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    let path = std::env::temp_dir().join(format!("touchdown-sim-sitl-{name}.lock"));
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("opening the lock file {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => bail!(
            "another `touchdown sim --sitl --autopilot` is already flying the autopilot at {url} (it holds {}): stop it first",
            path.display()
        ),
        Err(std::fs::TryLockError::Error(e)) => {
            Err(e).with_context(|| format!("locking {}", path.display()))
        }
    }
}

fn hint(autopilot: Autopilot) -> &'static str {
    match autopilot {
        Autopilot::Px4 => {
            "start PX4 SITL first (`../shared/px4-sitl/run`, or `make px4_sitl sihsim_quadx` in PX4-Autopilot), or point --fcu at its ground-station link"
        }
        Autopilot::ArduPilot => {
            "start ArduPilot SITL first (`../shared/ardupilot-sitl/run`, or `sim_vehicle.py -v ArduCopter`), or point --fcu at one of its MAVLink ports"
        }
    }
}

/// Flies one landing of a real autopilot's SITL (see the module documentation).
pub fn run(loaded: &LoadedConfig, options: &Options, stop: &StopToken) -> Result<Summary> {
    let ap_config = &loaded.config.sitl.autopilot;
    let link = Link::connect(ap_config, options.autopilot)?;
    let pilot = link.pilot(ap_config);
    link.wait_for_truth(&pilot)?;
    link.wait_disarmed_at_start(stop)?;
    let plane = link.take_off_point(&pilot)?;
    let pilot = Pilot { plane, ..pilot };
    let mut flight = Flight::take_off(loaded, options, stop, link, pilot, plane)?;
    let reason = flight.fly_until_landed()?;
    flight.bar.finish_and_clear();
    let landed = reason == "landed";
    let end_pose = flight.poses.latest().copied();
    flight.leave_vehicle_safe(landed, end_pose);
    flight.note_frames_skipped();
    // The pilot's thread ends with the run (its waits notice the disarm or time out).
    drop(flight.pilot_thread.take());
    Ok(flight.summary(reason, landed, end_pose))
}

/// The autopilot's links, checked and held for the whole run.
struct Link {
    autopilot: Autopilot,
    fcu_url: String,
    /// PX4 SIH's ground-truth link (ArduPilot sends its ground truth on `fcu`).
    truth_link: Option<Client>,
    fcu: Arc<Client>,
    /// This process's claim on the link (see [`exclusive`]), given up after the links close.
    _guard: std::fs::File,
    started: Instant,
    t0_ns: u64,
    connect_timeout: Duration,
}

impl Link {
    /// Opens the autopilot's links and checks by its heartbeat that it is the one asked for.
    fn connect(ap_config: &AutopilotSitlConfig, autopilot: Autopilot) -> Result<Link> {
        ap_config.validate()?;
        let fcu_url = match autopilot {
            Autopilot::Px4 => ap_config.px4_gcs.clone(),
            Autopilot::ArduPilot => ap_config.ardupilot.clone(),
        };
        let _guard = exclusive(&fcu_url)?;
        let fcu = Arc::new(
            Client::open(&fcu_url, true)
                .with_context(|| format!("the {autopilot} SITL link: {}", hint(autopilot)))?,
        );
        let truth_link = match autopilot {
            Autopilot::Px4 => Some(
                Client::open(&ap_config.px4_truth, false)
                    .context("PX4 SIH's ground-truth link (sitl.autopilot.px4_truth)")?,
            ),
            Autopilot::ArduPilot => None,
        };
        let link = Link {
            autopilot,
            fcu_url,
            truth_link,
            fcu,
            _guard,
            started: Instant::now(),
            t0_ns: bus::monotonic_ns(),
            connect_timeout: Duration::from_secs_f64(ap_config.connect_timeout_s),
        };
        link.check_autopilot()?;
        Ok(link)
    }

    /// Waits for the autopilot's heartbeat, and refuses another autopilot than the one asked for.
    fn check_autopilot(&self) -> Result<()> {
        let (autopilot, fcu_url, fcu) = (self.autopilot, &self.fcu_url, &self.fcu);
        let connect_timeout = self.connect_timeout;
        // The autopilot, as its heartbeat says.
        if !fcu.wait_for(connect_timeout, |i| i.heartbeat.is_some()) {
            bail!(
                "no heartbeat from {autopilot} on {fcu_url} within {:.0} s: {}",
                connect_timeout.as_secs_f64(),
                hint(autopilot)
            );
        }
        let seen = fcu.inbox().heartbeat.map_or(0, |(_, h)| h.autopilot);
        if Autopilot::from_heartbeat(seen) != Some(autopilot) {
            let what = Autopilot::from_heartbeat(seen)
                .map_or_else(|| format!("MAV_AUTOPILOT {seen}"), |a| a.to_string());
            bail!(
                "the autopilot on {fcu_url} is {what} (HEARTBEAT autopilot {seen}), not {autopilot}: use --autopilot {}",
                Autopilot::from_heartbeat(seen).map_or("px4|ardupilot", |a| a.config_word())
            );
        }
        Ok(())
    }

    /// Where the ground truth comes from: PX4 SIH's own link, or ArduPilot's MAVLink link.
    fn truth_source(&self) -> &Client {
        self.truth_link.as_ref().unwrap_or(&self.fcu)
    }

    /// The pilot of this autopilot, its take-off point not yet known.
    fn pilot(&self, ap_config: &AutopilotSitlConfig) -> Pilot {
        let status: pilot::Status = Arc::new(Mutex::new(String::new()));
        let latest_pose: Arc<Mutex<Option<Pose>>> = Arc::new(Mutex::new(None));
        let params: Vec<(String, f64)> = ap_config
            .params
            .iter()
            .map(|(k, v)| (k.clone(), *v))
            .collect();
        Pilot {
            autopilot: self.autopilot,
            fcu: Arc::clone(&self.fcu),
            // Set later, once the take-off point is known.
            plane: LocalTangentPlane::new(truth::Geodetic {
                lat_deg: 0.0,
                lon_deg: 0.0,
                alt_m: 0.0,
            }),
            pose: latest_pose,
            status,
            ready_timeout: Duration::from_secs_f64(ap_config.ready_timeout_s),
            params,
        }
    }

    /// Waits for the autopilot's ground truth (ArduPilot's streams asked for first).
    fn wait_for_truth(&self, pilot: &Pilot) -> Result<()> {
        let autopilot = self.autopilot;
        let connect_timeout = self.connect_timeout;
        if autopilot == Autopilot::ArduPilot {
            pilot.request_ardupilot_streams()?;
        }
        let truth_source = self.truth_source();
        if !truth_source.wait_for(connect_timeout, |i| i.truth_samples > 2) {
            bail!(
                "no ground truth from {autopilot} on {} within {:.0} s: {}",
                truth_source.url(),
                connect_timeout.as_secs_f64(),
                match autopilot {
                    Autopilot::Px4 =>
                        "PX4 sends HIL_STATE_QUATERNION there only when it flies its SIH simulator (airframe sihsim_quadx)",
                    Autopilot::ArduPilot => "ArduPilot sends SIM_STATE only in SITL",
                }
            );
        }
        Ok(())
    }

    /// Waits for an autopilot found armed to disarm: the pilot takes off from the ground.
    fn wait_disarmed_at_start(&self, stop: &StopToken) -> Result<()> {
        let (autopilot, fcu) = (self.autopilot, &self.fcu);
        // A previous run's landing may still be settling: ArduPilot disarms DISARM_DELAY (10 s)
        // after it lands, PX4 after COM_DISARM_LAND (2 s).
        if fcu.inbox().heartbeat.is_some_and(|(_, h)| h.armed()) {
            tracing::info!(
                "{autopilot} is armed: waiting up to {ARMED_AT_START_WAIT_S:.0} s for it to disarm"
            );
            let deadline = Instant::now() + Duration::from_secs_f64(ARMED_AT_START_WAIT_S);
            while fcu.inbox().heartbeat.is_some_and(|(_, h)| h.armed()) {
                if Instant::now() > deadline || stop.is_stopped() {
                    bail!(
                        "{autopilot} is still armed after {ARMED_AT_START_WAIT_S:.0} s: land and disarm it first (the pilot takes off from the ground)"
                    );
                }
                std::thread::sleep(Duration::from_millis(200));
            }
        }
        Ok(())
    }

    /// Where the vehicle rests on the ground, still for a second by the ground truth.
    fn at_rest(&self) -> Result<truth::Geodetic> {
        let autopilot = self.autopilot;
        let deadline = Instant::now() + self.connect_timeout;
        let mut still_since: Option<Instant> = None;
        loop {
            let samples = self.truth_source().take_truth();
            if let Some(s) = samples.last() {
                let v = s.velocity_ned_mps;
                let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                if speed < 0.05 {
                    if still_since
                        .get_or_insert_with(Instant::now)
                        .elapsed()
                        .as_secs_f64()
                        >= 1.0
                    {
                        return Ok(s.position);
                    }
                } else {
                    still_since = None;
                }
            }
            if Instant::now() > deadline {
                bail!("{autopilot}'s vehicle is not at rest on the ground: land it first");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The take-off point, the pad's origin: where the vehicle rests, on the ground's height.
    fn take_off_point(&self, pilot: &Pilot) -> Result<LocalTangentPlane> {
        // The take-off point: the vehicle at rest on the ground.
        let origin = self.at_rest()?;
        // The ground: PX4 SIH's is flat at SIH_LOC_H0, and its ground contact lets a landing
        // vehicle sink into it (by a quarter metre, measured), so where the vehicle rests after a
        // landing says nothing about where the ground is. ArduPilot's ground holds: its vehicle
        // rests with its origin at the same height every time.
        let ground = match self.autopilot {
            Autopilot::Px4 => pilot.read_param("SIH_LOC_H0"),
            Autopilot::ArduPilot => None,
        };
        let origin = match ground {
            Some(alt_m) => {
                tracing::info!(
                    ground_m = alt_m,
                    resting_m = origin.alt_m,
                    "the ground is SIH_LOC_H0"
                );
                truth::Geodetic { alt_m, ..origin }
            }
            None => origin,
        };
        let plane = LocalTangentPlane::new(origin);
        tracing::info!(
            lat = origin.lat_deg,
            lon = origin.lon_deg,
            alt = origin.alt_m,
            "take-off point (the pad's origin)"
        );
        Ok(plane)
    }
}

/// The bus as the daemon sees it: the camera's frames out, what it made of them in.
struct DaemonBus {
    events: bus::MessageSubscriber<DaemonEvent>,
    tracks: bus::MessageSubscriber<TrackState>,
    observations: bus::MessageSubscriber<PadObservation>,
    frames: bus::FramePublisher,
    /// The node the ports above belong to, closed after them.
    _bus: bus::Bus,
}

impl DaemonBus {
    /// Opens the camera's publisher and the daemon's subscribers, as `touchdown sim --sitl` does.
    fn open(config: &Config) -> Result<DaemonBus> {
        let camera = config.camera;
        let bus = bus::Bus::open_namespaced("touchdown-sim", &config.sitl.bus_prefix)
            .context("opening the iceoryx2 bus")?;
        let (w, h) = (camera.width_px, camera.height_px);
        let frames =
            bus.frame_publisher(bus::CAMERA, w, h, PixelFormat::Gray8.bytes_per_pixel())?;
        let observations = bus.message_subscriber::<PadObservation>(bus::OBSERVATIONS)?;
        let tracks = bus.message_subscriber::<TrackState>(bus::TRACK)?;
        let events = bus.message_subscriber::<DaemonEvent>(bus::EVENTS)?;
        Ok(DaemonBus {
            events,
            tracks,
            observations,
            frames,
            _bus: bus,
        })
    }
}

/// The run's log (`--log`), its scene written, or none.
fn open_log(
    config: &Config,
    options: &Options,
    autopilot: Autopilot,
    episode: &Episode,
) -> Result<Option<RunLog>> {
    let what = format!("sim --sitl --autopilot {}", autopilot.config_word());
    let mut log = match &options.log_path {
        Some(path) => Some(RunLog::create(
            path,
            config,
            &what,
            Some(options.seed),
            options.live_port,
        )?),
        None => None,
    };
    if let Some(log) = log.as_mut() {
        log.scene(config, episode);
    }
    Ok(log)
}

/// Starts the pilot's thread: it takes off, flies to the episode's start and holds there.
fn start_pilot(
    pilot: &Arc<Pilot>,
    episode: &Episode,
) -> Result<std::thread::JoinHandle<Result<StartReport>>> {
    let start_ned = episode.start_position_ned_m;
    let start_yaw = episode.start_yaw_rad;
    let pilot = Arc::clone(pilot);
    std::thread::Builder::new()
        .name("pilot".into())
        .spawn(move || pilot.fly_to_start(start_ned, start_yaw))
        .context("starting the pilot")
}

/// One flight, from the pilot's take-off to the summary: the state its phases share.
struct Flight<'a> {
    config: &'a Config,
    options: &'a Options,
    stop: &'a StopToken,
    bar: indicatif::ProgressBar,
    /// End this long after the hold at the start began, s.
    timeout_s: f64,
    pose_timeout_ns: u64,
    frame_period_ns: u64,
    poses: PoseBuffer,
    next_frame_ns: u64,
    sequence: u64,
    scorer: Scorer,
    truths: BTreeMap<u64, (Truth, bool)>,
    pending_obs: BTreeMap<u64, PadObservation>,
    fcu_events: Vec<(f64, String)>,
    /// Where the pilot handed the vehicle over, once it has.
    start: Option<StartReport>,
    engaged_ns: Option<u64>,
    airborne_after_hold: bool,
    contact: Option<(u64, f64)>,
    // Where it touched down: PX4 SIH's ground lets a landed vehicle sink and slide on (by
    // centimetres, until it disarms), so the touchdown is scored where it first met the ground.
    touchdown_pose: Option<Pose>,
    camera_stopped_since: Option<u64>,
    frames_skipped: u64,
    texts_seen: usize,
    last_heartbeat: Option<(u32, bool)>,
    last_landed_state: Option<u8>,
    render_s: f64,
    recent_vd: VecDeque<(u64, f64)>,
    pilot_thread: Option<std::thread::JoinHandle<Result<StartReport>>>,
    pilot: Arc<Pilot>,
    log: Option<RunLog>,
    daemon: DaemonBus,
    renderer: Renderer,
    episode: Episode,
    plane: LocalTangentPlane,
    link: Link,
}

impl<'a> Flight<'a> {
    /// Sets up the episode's camera, the bus and the log, and sends the pilot off to the start.
    fn take_off(
        loaded: &'a LoadedConfig,
        options: &'a Options,
        stop: &'a StopToken,
        link: Link,
        pilot: Pilot,
        plane: LocalTangentPlane,
    ) -> Result<Flight<'a>> {
        let config = &loaded.config;
        let episode = config.scenario.sample(options.seed);
        if episode.wind.mean_ned_mps.iter().any(|v| *v != 0.0) || episode.wind.gust_sigma_mps > 0.0
        {
            tracing::warn!(
                "the scenario's wind is not applied: the autopilot's own physics has its own (PX4 SIH_WIND_*, ArduPilot SIM_WIND_*)"
            );
        }
        let template = config.pad.load_template(&loaded.base_dir())?;
        let renderer = episode::renderer_for(config, &template)?;
        let daemon = DaemonBus::open(config)?;
        let log = open_log(config, options, link.autopilot, &episode)?;

        let pilot = Arc::new(pilot);
        let pilot_thread = Some(start_pilot(&pilot, &episode)?);

        Ok(Flight {
            config,
            options,
            stop,
            bar: if options.progress {
                indicatif::ProgressBar::new_spinner()
            } else {
                indicatif::ProgressBar::hidden()
            },
            timeout_s: options.timeout_s.unwrap_or(config.scenario.timeout_s),
            pose_timeout_ns: (config.sitl.autopilot.pose_timeout_s * 1e9) as u64,
            frame_period_ns: (1e9 / config.camera.rate_hz).round() as u64,
            poses: PoseBuffer::new(3_000_000_000),
            next_frame_ns: bus::monotonic_ns(),
            sequence: 0u64,
            scorer: Scorer::default(),
            truths: BTreeMap::new(),
            pending_obs: BTreeMap::new(),
            fcu_events: Vec::new(),
            start: None,
            engaged_ns: None,
            airborne_after_hold: false,
            contact: None,
            touchdown_pose: None,
            camera_stopped_since: None,
            frames_skipped: 0u64,
            texts_seen: 0usize,
            last_heartbeat: None,
            last_landed_state: None,
            render_s: 0.0f64,
            recent_vd: Default::default(),
            pilot_thread,
            pilot,
            log,
            daemon,
            renderer,
            episode,
            plane,
            link,
        })
    }

    /// Seconds since the run began, of a CLOCK_MONOTONIC instant.
    fn rel_s(&self, t_ns: u64) -> f64 {
        t_ns.saturating_sub(self.link.t0_ns) as f64 * 1e-9
    }

    /// Notes what the autopilot did (or the pilot): logged, in the run's log and its summary.
    fn note(&mut self, t_ns: u64, what: String) {
        tracing::info!("{what}");
        if let Some(log) = self.log.as_mut() {
            log.event(t_ns, "autopilot", &what);
        }
        let t_s = self.rel_s(t_ns);
        self.fcu_events.push((t_s, what));
    }

    /// Flies until the run ends (landed, crashed, timed out, the autopilot or its ground truth
    /// gone, a signal): why it ended. The pilot's failure is an error.
    fn fly_until_landed(&mut self) -> Result<String> {
        loop {
            if self.stop.is_stopped() {
                return Ok("stopped by a signal".into());
            }
            let now_ns = bus::monotonic_ns();
            self.read_truth();
            // The autopilot as its link says: modes, arming, landed state, STATUSTEXT.
            let (heartbeat, landed_state) = {
                let inbox = self.link.fcu.inbox();
                (inbox.heartbeat, inbox.landed_state)
            };
            if let Some(reason) = self.watch_autopilot(now_ns, heartbeat, landed_state) {
                return Ok(reason);
            }
            self.hand_over()?;
            let timeout_s = self.timeout_s;
            if let Some(s) = &self.start
                && self.rel_s(now_ns) - self.rel_s(s.holding_since_ns) > timeout_s
            {
                return Ok(format!("timed out ({timeout_s:.0} s after the hold began)"));
            }
            if let Some(reason) = self.watch_truth_stream(now_ns) {
                return Ok(reason);
            }
            self.render_frames(now_ns)?;
            self.score_daemon();
            if let Some(reason) = self.landed(now_ns, heartbeat, landed_state) {
                return Ok(reason);
            }
            self.show_progress(now_ns);
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Takes the new ground truth: the poses, and the touchdown once the pilot has handed over.
    fn read_truth(&mut self) {
        // Ground truth.
        for s in self.link.truth_source().take_truth() {
            let pose = s.pose(&self.plane);
            self.poses.push(pose);
            self.recent_vd
                .push_back((pose.t_ns, pose.velocity_ned_mps[2]));
            while self
                .recent_vd
                .front()
                .is_some_and(|(t, _)| *t + 300_000_000 < pose.t_ns)
            {
                self.recent_vd.pop_front();
            }
            if self.start.is_some() {
                if pose.height_m() > AIRBORNE_HEIGHT_M {
                    self.airborne_after_hold = true;
                }
                if self.airborne_after_hold
                    && self.contact.is_none()
                    && pose.height_m() < CONTACT_HEIGHT_M
                {
                    let vd = self.recent_vd.iter().map(|(_, v)| *v).fold(0.0, f64::max);
                    self.contact = Some((pose.t_ns, vd));
                    self.touchdown_pose = Some(pose);
                    self.scorer.contact(pose.t_ns);
                    self.note(
                        pose.t_ns,
                        format!("touchdown (ground truth) at {vd:.2} m/s down"),
                    );
                }
            }
            *lock(&self.pilot.pose) = Some(pose);
        }
    }

    /// Notes the autopilot's mode changes, arming, landed state and STATUSTEXTs; the run ends
    /// when its heartbeat stops.
    fn watch_autopilot(
        &mut self,
        now_ns: u64,
        heartbeat: Option<(Instant, Heartbeat)>,
        landed_state: Option<u8>,
    ) -> Option<String> {
        let autopilot = self.link.autopilot;
        if let Some((at, hb)) = heartbeat {
            let key = (hb.custom_mode, hb.armed());
            if self.last_heartbeat != Some(key) {
                let mode = mavlink_link::modes::mode_name(autopilot, hb.custom_mode);
                let what = match self.last_heartbeat {
                    None => format!(
                        "{autopilot} in {mode}, {}",
                        if hb.armed() { "armed" } else { "disarmed" }
                    ),
                    Some((m, _)) if m != hb.custom_mode => format!(
                        "mode {} → {mode}",
                        mavlink_link::modes::mode_name(autopilot, m)
                    ),
                    Some(_) => (if hb.armed() { "armed" } else { "disarmed" }).to_string(),
                };
                if self.start.is_some()
                    && self.engaged_ns.is_none()
                    && self
                        .last_heartbeat
                        .is_some_and(|(m, _)| m != hb.custom_mode)
                {
                    // Without a daemon on the bus, the first mode change after the hold
                    // is the engagement (an offboard client switching to OFFBOARD).
                    self.engaged_ns = Some(now_ns);
                }
                self.note(now_ns, what);
                self.last_heartbeat = Some(key);
            }
            if at.elapsed().as_secs_f64() > AUTOPILOT_SILENT_S {
                return Some(format!(
                    "{autopilot} stopped answering (no heartbeat for {:.1} s)",
                    at.elapsed().as_secs_f64()
                ));
            }
        }
        if landed_state != self.last_landed_state {
            if let Some(s) = landed_state {
                self.note(now_ns, format!("landed state {}", landed_name(s)));
            }
            self.last_landed_state = landed_state;
        }
        for t in self.link.fcu.texts_since(self.texts_seen) {
            self.texts_seen = t.index + 1;
            self.note(now_ns, format!("{autopilot} says: {}", t.text));
        }
        None
    }

    /// The hand-over: once the pilot holds at the start, the daemon's part begins. The pilot's
    /// failure ends the run (the vehicle landed first if it is armed).
    fn hand_over(&mut self) -> Result<()> {
        let autopilot = self.link.autopilot;
        let (start_ned, start_yaw) = (
            self.episode.start_position_ned_m,
            self.episode.start_yaw_rad,
        );
        // The pilot.
        if let Some(handle) = self.pilot_thread.take_if(|h| h.is_finished()) {
            match handle.join() {
                Ok(Ok(report)) => {
                    let p = report.pose;
                    self.note(
                        report.holding_since_ns,
                        format!(
                            "holding at the start: {:.2} m from the pad ({:.2} m north, {:.2} m east), {:.2} m up, heading {:.1}° (asked {:.2} m, {:.2} m up, {:.1}°)",
                            p.position_ned_m[0].hypot(p.position_ned_m[1]),
                            p.position_ned_m[0],
                            p.position_ned_m[1],
                            p.height_m(),
                            p.yaw_rad.to_degrees(),
                            start_ned[0].hypot(start_ned[1]),
                            -start_ned[2],
                            start_yaw.to_degrees()
                        ),
                    );
                    self.start = Some(report);
                }
                Ok(Err(e)) => {
                    self.bar.finish_and_clear();
                    // Never leave the vehicle in the air.
                    let fcu = &self.link.fcu;
                    if fcu.inbox().heartbeat.is_some_and(|(_, h)| h.armed()) {
                        let _ = self.pilot.land_now();
                    }
                    if let Some(log) = self.log.take() {
                        let _ = log.finish(&format!("{e:#}"));
                    }
                    return Err(e.context(format!("the pilot's part ({autopilot})")));
                }
                Err(_) => bail!("the pilot's thread panicked"),
            }
        }
        Ok(())
    }

    /// The camera stops while the ground truth does; the run ends when it stays away.
    fn watch_truth_stream(&mut self, now_ns: u64) -> Option<String> {
        // The camera: every frame whose capture instant the ground truth has passed.
        let latest_t = self.poses.latest().map(|p| p.t_ns);
        if latest_t.is_some_and(|t| now_ns.saturating_sub(t) > self.pose_timeout_ns) {
            if self.camera_stopped_since.is_none() {
                self.camera_stopped_since = Some(now_ns);
                self.note(
                    now_ns,
                    format!(
                        "the ground truth stopped ({:.2} s without a sample): the camera stopped",
                        now_ns.saturating_sub(latest_t.unwrap_or(now_ns)) as f64 * 1e-9
                    ),
                );
            }
            if let Some(since) = self.camera_stopped_since
                && now_ns.saturating_sub(since) as f64 * 1e-9 > TRUTH_LOST_S
            {
                // A blind daemon fails safe by itself; scoring it further measures nothing.
                return Some(format!(
                    "the ground truth stopped for more than {TRUTH_LOST_S:.0} s (the autopilot's simulator no longer publishes the vehicle's pose)"
                ));
            }
        } else if let Some(since) = self.camera_stopped_since.take() {
            self.note(
                now_ns,
                format!(
                    "the ground truth is back after {:.2} s: the camera runs again",
                    now_ns.saturating_sub(since) as f64 * 1e-9
                ),
            );
        }
        None
    }
    /// Renders and publishes every frame whose capture instant the ground truth has passed.
    fn render_frames(&mut self, now_ns: u64) -> Result<()> {
        let frame_period_ns = self.frame_period_ns;
        // Frames too old to render (the truth stalled, or this process did): skipped, not
        // sent late in a burst.
        if now_ns > self.next_frame_ns + self.pose_timeout_ns.max(2 * frame_period_ns) {
            let behind = (now_ns - self.next_frame_ns) / frame_period_ns;
            self.frames_skipped += behind;
            self.next_frame_ns += behind * frame_period_ns;
        }
        while self.next_frame_ns <= now_ns {
            let t_ns = self.next_frame_ns;
            let pose = match self.poses.at(t_ns) {
                PoseAt::Known(p) => p,
                PoseAt::NotYet => break,
                PoseAt::Gone => {
                    self.next_frame_ns += frame_period_ns;
                    self.frames_skipped += 1;
                    continue;
                }
            };
            self.next_frame_ns += frame_period_ns;
            self.render_frame(t_ns, &pose)?;
        }
        Ok(())
    }

    /// Renders the frame of instant `t_ns` from the pose then, publishes it and keeps its truth.
    fn render_frame(&mut self, t_ns: u64, pose: &Pose) -> Result<()> {
        let camera = &self.config.camera;
        let (w, h) = (camera.width_px, camera.height_px);
        let sequence = self.sequence;
        // A moving pad starts moving when the vehicle holds at the start, as a lockstep
        // episode's starts with it there: the pilot flies to the start from a pad at rest.
        let pad_t_s = self.start.map_or(0.0, |s| {
            t_ns.saturating_sub(s.holding_since_ns) as f64 * 1e-9
        });
        let pad = self.episode.pad_at(pad_t_s);
        let view = episode::view_at(
            camera,
            &pose.position_ned_m,
            &pose.body_to_ned,
            pose.velocity_ned_mps,
            pose.angular_rate_body_radps,
            &pad,
        );
        let header = bus::FrameHeader::packed(w, h, PixelFormat::Gray8, t_ns, sequence);
        let mut rendered = None;
        let r0 = Instant::now();
        self.daemon
            .frames
            .publish_with(header, w as usize * h as usize, |buf: &mut [u8]| {
                let truth = self.renderer.render(&view, sequence, buf, w as usize)?;
                self.scorer.frame(buf);
                rendered = Some(truth);
                Ok::<(), render::RenderError>(())
            })
            .map_err(|e| anyhow::anyhow!("publishing camera frame {sequence}: {e}"))?;
        self.render_s += r0.elapsed().as_secs_f64();
        if let Some(r) = rendered {
            let truth = Truth {
                t_ns,
                sequence,
                in_view: r.in_view,
                centre_px: r.centre_px,
                position_ned_m: pose.position_ned_m,
                velocity_ned_mps: pose.velocity_ned_mps,
                roll_rad: pose.roll_rad,
                pitch_rad: pose.pitch_rad,
                yaw_rad: pose.yaw_rad,
                pad_centre_ned_m: pad.centre_ned_m,
                pad_yaw_rad: pad.yaw_rad,
                wind_ned_mps: [0.0; 3],
            };
            crate::builtin::keep_truth(&mut self.log, &mut self.truths, t_ns, truth);
        }
        self.sequence += 1;
        Ok(())
    }

    /// Scores what the daemon made of the frames, and takes its engagement from its phases.
    fn score_daemon(&mut self) {
        // What the daemon made of the frames.
        crate::builtin::score_daemon_outputs(
            &mut self.daemon.observations,
            &mut self.daemon.tracks,
            &mut self.truths,
            &mut self.pending_obs,
            &mut self.scorer,
        );
        while let Ok(Some(e)) = self.daemon.events.receive() {
            if let DaemonEvent::Phase(p) = e {
                if p.from == Phase::Idle
                    && self
                        .engaged_ns
                        .is_none_or(|t| t < self.start.map_or(0, |s| s.holding_since_ns))
                {
                    self.engaged_ns = Some(p.t_ns);
                }
                self.scorer.phase(&PhaseEvent {
                    t_ns: p.t_ns.saturating_sub(self.link.t0_ns),
                    ..p
                });
            }
        }
    }

    /// Whether the run has ended on the ground, or by a disarm in the air: why, if it has.
    fn landed(
        &mut self,
        now_ns: u64,
        heartbeat: Option<(Instant, Heartbeat)>,
        landed_state: Option<u8>,
    ) -> Option<String> {
        // Landed: touched down and disarmed (or still armed on the ground for a while).
        if let Some((contact_ns, vd)) = self.contact {
            let armed = heartbeat.is_some_and(|(_, h)| h.armed());
            let on_ground_for = self.rel_s(now_ns) - self.rel_s(contact_ns);
            // At rest by the ground truth: still, on the ground (wherever the autopilot's own
            // land detector has got to).
            let at_rest = self.poses.latest().is_some_and(|p| {
                p.height_m() < AIRBORNE_HEIGHT_M
                    && p.velocity_ned_mps.iter().map(|v| v * v).sum::<f64>().sqrt() < 0.1
            });
            let settled = !armed
                || (on_ground_for > ARMED_ON_GROUND_S && (landed_state == Some(1) || at_rest));
            if settled {
                self.come_to_rest(now_ns, armed);
                return Some(if vd > HARD_LANDING_MPS {
                    format!(
                        "hit the ground at {vd:.2} m/s (faster than {HARD_LANDING_MPS} m/s: a crash, not a landing)"
                    )
                } else {
                    "landed".into()
                });
            }
        } else if self.start.is_some()
            && self.airborne_after_hold
            && heartbeat.is_some_and(|(_, h)| !h.armed())
            && self.poses.latest().is_some_and(|p| p.height_m() > 0.3)
        {
            return Some("the autopilot disarmed in the air".into());
        }
        None
    }

    /// A settled landing: the vehicle disarmed if it is still armed, and where it came to rest.
    fn come_to_rest(&mut self, now_ns: u64, armed: bool) {
        if armed {
            let what = match self.pilot.disarm_on_ground() {
                Ok(0) => format!(
                    "still armed {ARMED_ON_GROUND_S:.0} s after touchdown, at rest on the ground: the pilot disarmed it"
                ),
                Ok(r) => format!(
                    "still armed {ARMED_ON_GROUND_S:.0} s after touchdown; the pilot's disarm was refused: {}",
                    mavlink_link::result_name(r)
                ),
                Err(e) => format!("still armed after touchdown; the disarm failed: {e:#}"),
            };
            self.note(now_ns, what);
        }
        if let (Some(t), Some(rest)) = (self.touchdown_pose, self.poses.latest().copied()) {
            let moved = (rest.position_ned_m[0] - t.position_ned_m[0])
                .hypot(rest.position_ned_m[1] - t.position_ned_m[1]);
            self.note(
                now_ns,
                format!(
                    "came to rest {:.3} m from where it touched down ({:.3} m below it)",
                    moved,
                    rest.position_ned_m[2] - t.position_ned_m[2]
                ),
            );
        }
    }

    /// The progress line: the pilot's status, then the daemon's phase and where the vehicle is.
    fn show_progress(&self, now_ns: u64) {
        let autopilot = self.link.autopilot;
        let phase = self.scorer.phases.last().map_or_else(
            || "idle".to_string(),
            |p| format!("{:?}", p.1).to_lowercase(),
        );
        let line = match (&self.start, self.poses.latest()) {
            (None, _) => lock(&self.pilot.status).clone(),
            (Some(_), Some(p)) => format!(
                "{autopilot}: daemon {phase}, {:.2} m up, {:.2} m from the pad",
                p.height_m(),
                p.position_ned_m[0].hypot(p.position_ned_m[1])
            ),
            (Some(_), None) => String::new(),
        };
        self.bar
            .set_message(format!("t {:5.1} s  {line}", self.rel_s(now_ns)));
        self.bar.tick();
    }

    /// A run that did not end in a landing leaves the vehicle safe: landed if it is in the air,
    /// disarmed if it is armed on the ground.
    fn leave_vehicle_safe(&mut self, landed: bool, end_pose: Option<Pose>) {
        // Never leave the vehicle in the air.
        let armed_at_end = self
            .link
            .fcu
            .inbox()
            .heartbeat
            .is_some_and(|(_, h)| h.armed());
        let height_at_end = end_pose.map(|p| p.height_m());
        // Airborne by the ground truth, whatever the last heartbeat said.
        if !landed && self.start.is_some() && !height_at_end.is_some_and(|h| h > 0.2) {
            let what = self.disarm_at_end(armed_at_end, height_at_end);
            self.note(bus::monotonic_ns(), what);
        } else if !landed && self.start.is_some() {
            let what = self.land_at_end(height_at_end);
            self.note(bus::monotonic_ns(), what);
        }
    }

    /// The run ended with the vehicle on the ground: disarmed if it is armed; what became of it.
    fn disarm_at_end(&self, armed_at_end: bool, height_at_end: Option<f64>) -> String {
        let at = height_at_end.map_or("an unknown height".into(), |h| format!("{h:.2} m up"));
        if !armed_at_end {
            format!(
                "the run ended with the vehicle disarmed at {at}: nothing for the pilot to land"
            )
        } else {
            // Armed on the ground: the pilot disarms it, so that the next run finds it ready.
            match self.pilot.disarm_on_ground() {
                Ok(0) => format!(
                    "the run ended with the vehicle armed at {at}: nothing for the pilot to land; the pilot disarmed it"
                ),
                Ok(r) => format!(
                    "the run ended with the vehicle armed at {at}: nothing for the pilot to land; the pilot's disarm was refused: {}",
                    mavlink_link::result_name(r)
                ),
                Err(e) => format!(
                    "the run ended with the vehicle armed at {at}: nothing for the pilot to land; the disarm failed: {e:#}"
                ),
            }
        }
    }

    /// The run ended with the vehicle in the air: the pilot lands it; what became of it.
    fn land_at_end(&self, height_at_end: Option<f64>) -> String {
        match self.pilot.land_now() {
            Ok(0) => {
                // Wait for the landing, so that the autopilot is ready for the next run when
                // this one exits.
                if self.wait_disarmed(height_at_end) {
                    "the run ended with the vehicle in the air: the pilot landed it (disarmed)"
                        .to_string()
                } else {
                    format!(
                        "the run ended with the vehicle in the air: the pilot asked it to land; still armed after {LAND_WAIT_S:.0} s"
                    )
                }
            }
            Ok(r) => format!(
                "the run ended with the vehicle in the air; its land request was refused: {}",
                mavlink_link::result_name(r)
            ),
            Err(e) => {
                format!("the run ended with the vehicle in the air; the land request failed: {e:#}")
            }
        }
    }

    /// Waits up to [`LAND_WAIT_S`] for the vehicle to land and disarm (disarming it if it rests
    /// on the ground still armed): whether it did.
    fn wait_disarmed(&self, height_at_end: Option<f64>) -> bool {
        let (fcu, truth_source) = (&self.link.fcu, self.link.truth_source());
        let deadline = Instant::now() + Duration::from_secs_f64(LAND_WAIT_S);
        let mut disarmed = false;
        let mut height_m = height_at_end;
        let mut at_rest_since: Option<Instant> = None;
        let mut forced_disarm = false;
        while Instant::now() < deadline && !self.stop.is_stopped() {
            if let Some(s) = truth_source.take_truth().last() {
                let pose = s.pose(&self.plane);
                height_m = Some(pose.height_m());
                let speed_mps = pose
                    .velocity_ned_mps
                    .iter()
                    .map(|v| v * v)
                    .sum::<f64>()
                    .sqrt();
                let at_rest = pose.height_m() < AIRBORNE_HEIGHT_M && speed_mps < 0.1;
                at_rest_since = if at_rest {
                    at_rest_since.or(Some(Instant::now()))
                } else {
                    None
                };
            }
            // Disarmed, and down by the ground truth (not a stale heartbeat's word).
            if fcu.inbox().heartbeat.is_some_and(|(_, h)| !h.armed())
                && height_m.is_none_or(|h| h < AIRBORNE_HEIGHT_M)
            {
                disarmed = true;
                break;
            }
            // At rest on the ground and still armed: the pilot disarms it, once.
            if !forced_disarm
                && at_rest_since
                    .is_some_and(|t| t.elapsed() > Duration::from_secs_f64(ARMED_ON_GROUND_S))
            {
                forced_disarm = true;
                let _ = self.pilot.disarm_on_ground();
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        disarmed
    }

    /// Notes the camera frames that could not be rendered, if any.
    fn note_frames_skipped(&mut self) {
        if let Some(n) = Some(self.frames_skipped).filter(|n| *n > 0) {
            self.note(
                bus::monotonic_ns(),
                format!("{n} camera frames were not rendered (no ground truth for their instant)"),
            );
        }
    }

    /// The summary, scored from the ground truth as `touchdown sim --sitl` scores it; the log
    /// finished with it.
    fn summary(self, reason: String, landed: bool, end_pose: Option<Pose>) -> Summary {
        // On the pad's clock (a moving pad starts with the hold at the start), as the frames were.
        let pad_origin_ns = self.start.map_or(self.link.t0_ns, |s| s.holding_since_ns);
        let scored = |p: &Pose| ScoredPose {
            t_ns: p.t_ns.saturating_sub(pad_origin_ns),
            position_ned_m: p.position_ned_m,
            yaw_rad: p.yaw_rad,
            velocity_ned_mps: Some(p.velocity_ned_mps),
        };
        let end = end_pose.as_ref().map_or(
            ScoredPose {
                t_ns: 0,
                position_ned_m: [f64::NAN; 3],
                yaw_rad: f64::NAN,
                velocity_ned_mps: None,
            },
            scored,
        );
        let frames_rendered = self.scorer.frames;
        let mut summary = self.scorer.finish_at(
            self.options.seed,
            reason,
            self.touchdown_pose.filter(|_| landed).as_ref().map(scored),
            end,
            &self.episode,
            self.config.detector.symmetry_deg,
        );
        // Time from engagement to touchdown (the pilot's part before is not the daemon's).
        summary.time_s = match (self.engaged_ns, self.contact) {
            (Some(e), Some((c, _))) if landed => c.saturating_sub(e) as f64 * 1e-9,
            (Some(e), _) => bus::monotonic_ns().saturating_sub(e) as f64 * 1e-9,
            _ => f64::NAN,
        };
        summary.fcu_events = self.fcu_events;
        summary.wall_s = self.link.started.elapsed().as_secs_f64();
        summary.frame_ms.render = self.render_s * 1e3 / frames_rendered.max(1) as f64;
        summary.log = self.options.log_path.clone();
        // A log that cannot be finished (a full disk) loses nothing else: the summary says why.
        if let Some(log) = self.log {
            summary.log_error = log.finish_reporting(&summary).1;
        }
        summary
    }
}

fn landed_name(state: u8) -> &'static str {
    match state {
        1 => "ON_GROUND",
        2 => "IN_AIR",
        3 => "TAKEOFF",
        4 => "LANDING",
        _ => "UNDEFINED",
    }
}
