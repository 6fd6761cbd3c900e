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

use flight::sync::lock;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use mavlink_link::Autopilot;
use msgs::{PadObservation, Phase, PhaseEvent, PixelFormat, TrackState};
use serde::{Deserialize, Serialize};

use config::{AutopilotSitlConfig, LoadedConfig};
use flight::{RunLog, StopToken};
use harness::episode;
use harness::scoring::{ScoredPose, Scorer, Summary};
use msgs::{DaemonEvent, Truth};
use client::Client;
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
    let config = &loaded.config;
    let ap_config = &config.sitl.autopilot;
    ap_config.validate()?;
    let autopilot = options.autopilot;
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
    let started = Instant::now();
    let t0_ns = bus::monotonic_ns();
    let connect_timeout = Duration::from_secs_f64(ap_config.connect_timeout_s);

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
    let status: pilot::Status = Arc::new(Mutex::new(String::new()));
    let latest_pose: Arc<Mutex<Option<Pose>>> = Arc::new(Mutex::new(None));
    let params: Vec<(String, f64)> = ap_config
        .params
        .iter()
        .map(|(k, v)| (k.clone(), *v))
        .collect();
    let pilot = Pilot {
        autopilot,
        fcu: Arc::clone(&fcu),
        // Set below, once the take-off point is known.
        plane: LocalTangentPlane::new(truth::Geodetic {
            lat_deg: 0.0,
            lon_deg: 0.0,
            alt_m: 0.0,
        }),
        pose: Arc::clone(&latest_pose),
        status: Arc::clone(&status),
        ready_timeout: Duration::from_secs_f64(ap_config.ready_timeout_s),
        params,
    };
    if autopilot == Autopilot::ArduPilot {
        pilot.request_ardupilot_streams()?;
    }
    let truth_source: &Client = truth_link.as_ref().unwrap_or(&fcu);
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
    // The take-off point: the vehicle at rest on the ground.
    let origin = {
        let deadline = Instant::now() + connect_timeout;
        let mut still_since: Option<Instant> = None;
        loop {
            let samples = truth_source.take_truth();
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
                        break s.position;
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
    };
    // The ground: PX4 SIH's is flat at SIH_LOC_H0, and its ground contact lets a landing
    // vehicle sink into it (by a quarter metre, measured), so where the vehicle rests after a
    // landing says nothing about where the ground is. ArduPilot's ground holds: its vehicle
    // rests with its origin at the same height every time.
    let ground = match autopilot {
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
    let pilot = Pilot { plane, ..pilot };
    tracing::info!(
        lat = origin.lat_deg,
        lon = origin.lon_deg,
        alt = origin.alt_m,
        "take-off point (the pad's origin)"
    );

    let episode = config.scenario.sample(options.seed);
    if episode.wind.mean_ned_mps.iter().any(|v| *v != 0.0) || episode.wind.gust_sigma_mps > 0.0 {
        tracing::warn!(
            "the scenario's wind is not applied: the autopilot's own physics has its own (PX4 SIH_WIND_*, ArduPilot SIM_WIND_*)"
        );
    }
    let camera = config.camera;
    let template = config.pad.load_template(&loaded.base_dir())?;
    let mut renderer = episode::renderer_for(config, &template)?;
    let bus = bus::Bus::open_namespaced("touchdown-sim", &config.sitl.bus_prefix)
        .context("opening the iceoryx2 bus")?;
    let (w, h) = (camera.width_px, camera.height_px);
    let frames = bus.frame_publisher(bus::CAMERA, w, h, PixelFormat::Gray8.bytes_per_pixel())?;
    let mut observations = bus.message_subscriber::<PadObservation>(bus::OBSERVATIONS)?;
    let mut tracks = bus.message_subscriber::<TrackState>(bus::TRACK)?;
    let mut events = bus.message_subscriber::<DaemonEvent>(bus::EVENTS)?;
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
        log.scene(config, &episode);
    }

    let start_ned = episode.start_position_ned_m;
    let start_yaw = episode.start_yaw_rad;
    let pilot = Arc::new(pilot);
    let pilot_thread = {
        let pilot = Arc::clone(&pilot);
        std::thread::Builder::new()
            .name("pilot".into())
            .spawn(move || pilot.fly_to_start(start_ned, start_yaw))
            .context("starting the pilot")?
    };
    let mut pilot_thread = Some(pilot_thread);

    let bar = if options.progress {
        indicatif::ProgressBar::new_spinner()
    } else {
        indicatif::ProgressBar::hidden()
    };
    let rel_s = |t_ns: u64| t_ns.saturating_sub(t0_ns) as f64 * 1e-9;
    let timeout_s = options.timeout_s.unwrap_or(config.scenario.timeout_s);
    let pose_timeout_ns = (ap_config.pose_timeout_s * 1e9) as u64;
    let frame_period_ns = (1e9 / camera.rate_hz).round() as u64;
    let mut poses = PoseBuffer::new(3_000_000_000);
    let mut next_frame_ns = bus::monotonic_ns();
    let mut sequence = 0u64;
    let mut scorer = Scorer::default();
    let mut truths: BTreeMap<u64, (Truth, bool)> = BTreeMap::new();
    let mut pending_obs: BTreeMap<u64, PadObservation> = BTreeMap::new();
    let mut fcu_events: Vec<(f64, String)> = Vec::new();
    let mut note = |log: &mut Option<RunLog>, t_ns: u64, what: String| {
        tracing::info!("{what}");
        if let Some(log) = log.as_mut() {
            log.event(t_ns, "autopilot", &what);
        }
        fcu_events.push((rel_s(t_ns), what));
    };
    let mut start: Option<StartReport> = None;
    let mut engaged_ns: Option<u64> = None;
    let mut airborne_after_hold = false;
    let mut contact: Option<(u64, f64)> = None;
    // Where it touched down: PX4 SIH's ground lets a landed vehicle sink and slide on (by
    // centimetres, until it disarms), so the touchdown is scored where it first met the ground.
    let mut touchdown_pose: Option<Pose> = None;
    let mut camera_stopped_since: Option<u64> = None;
    let mut frames_skipped = 0u64;
    let mut texts_seen = 0usize;
    let mut last_heartbeat: Option<(u32, bool)> = None;
    let mut last_landed_state: Option<u8> = None;
    let mut render_s = 0.0f64;
    let mut recent_vd: std::collections::VecDeque<(u64, f64)> = Default::default();

    let reason: String = loop {
        if stop.is_stopped() {
            break "stopped by a signal".into();
        }
        let now_ns = bus::monotonic_ns();
        // Ground truth.
        for s in truth_source.take_truth() {
            let pose = s.pose(&plane);
            poses.push(pose);
            recent_vd.push_back((pose.t_ns, pose.velocity_ned_mps[2]));
            while recent_vd
                .front()
                .is_some_and(|(t, _)| *t + 300_000_000 < pose.t_ns)
            {
                recent_vd.pop_front();
            }
            if start.is_some() {
                if pose.height_m() > AIRBORNE_HEIGHT_M {
                    airborne_after_hold = true;
                }
                if airborne_after_hold && contact.is_none() && pose.height_m() < CONTACT_HEIGHT_M {
                    let vd = recent_vd.iter().map(|(_, v)| *v).fold(0.0, f64::max);
                    contact = Some((pose.t_ns, vd));
                    touchdown_pose = Some(pose);
                    scorer.contact(pose.t_ns);
                    note(
                        &mut log,
                        pose.t_ns,
                        format!("touchdown (ground truth) at {vd:.2} m/s down"),
                    );
                }
            }
            *lock(&latest_pose) = Some(pose);
        }
        // The autopilot as its link says: modes, arming, landed state, STATUSTEXT.
        let (heartbeat, landed_state) = {
            let inbox = fcu.inbox();
            (inbox.heartbeat, inbox.landed_state)
        };
        if let Some((at, hb)) = heartbeat {
            let key = (hb.custom_mode, hb.armed());
            if last_heartbeat != Some(key) {
                let mode = mavlink_link::modes::mode_name(autopilot, hb.custom_mode);
                let what = match last_heartbeat {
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
                if start.is_some()
                    && engaged_ns.is_none()
                    && last_heartbeat.is_some_and(|(m, _)| m != hb.custom_mode)
                {
                    // Without a daemon on the bus, the first mode change after the hold
                    // is the engagement (an offboard client switching to OFFBOARD).
                    engaged_ns = Some(now_ns);
                }
                note(&mut log, now_ns, what);
                last_heartbeat = Some(key);
            }
            if at.elapsed().as_secs_f64() > AUTOPILOT_SILENT_S {
                break format!(
                    "{autopilot} stopped answering (no heartbeat for {:.1} s)",
                    at.elapsed().as_secs_f64()
                );
            }
        }
        if landed_state != last_landed_state {
            if let Some(s) = landed_state {
                note(&mut log, now_ns, format!("landed state {}", landed_name(s)));
            }
            last_landed_state = landed_state;
        }
        for t in fcu.texts_since(texts_seen) {
            texts_seen = t.index + 1;
            note(&mut log, now_ns, format!("{autopilot} says: {}", t.text));
        }
        // The pilot.
        if let Some(handle) = pilot_thread.take_if(|h| h.is_finished()) {
            match handle.join() {
                Ok(Ok(report)) => {
                    let p = report.pose;
                    note(
                        &mut log,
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
                    start = Some(report);
                }
                Ok(Err(e)) => {
                    bar.finish_and_clear();
                    // Never leave the vehicle in the air.
                    if fcu.inbox().heartbeat.is_some_and(|(_, h)| h.armed()) {
                        let _ = pilot.land_now();
                    }
                    if let Some(log) = log {
                        let _ = log.finish(&format!("{e:#}"));
                    }
                    return Err(e.context(format!("the pilot's part ({autopilot})")));
                }
                Err(_) => bail!("the pilot's thread panicked"),
            }
        }
        if let Some(s) = &start
            && rel_s(now_ns) - rel_s(s.holding_since_ns) > timeout_s
        {
            break format!("timed out ({timeout_s:.0} s after the hold began)");
        }
        // The camera: every frame whose capture instant the ground truth has passed.
        let latest_t = poses.latest().map(|p| p.t_ns);
        if latest_t.is_some_and(|t| now_ns.saturating_sub(t) > pose_timeout_ns) {
            if camera_stopped_since.is_none() {
                camera_stopped_since = Some(now_ns);
                note(
                    &mut log,
                    now_ns,
                    format!(
                        "the ground truth stopped ({:.2} s without a sample): the camera stopped",
                        now_ns.saturating_sub(latest_t.unwrap_or(now_ns)) as f64 * 1e-9
                    ),
                );
            }
            if let Some(since) = camera_stopped_since
                && now_ns.saturating_sub(since) as f64 * 1e-9 > TRUTH_LOST_S
            {
                // A blind daemon fails safe by itself; scoring it further measures nothing.
                break format!(
                    "the ground truth stopped for more than {TRUTH_LOST_S:.0} s (the autopilot's simulator no longer publishes the vehicle's pose)"
                );
            }
        } else if let Some(since) = camera_stopped_since.take() {
            note(
                &mut log,
                now_ns,
                format!(
                    "the ground truth is back after {:.2} s: the camera runs again",
                    now_ns.saturating_sub(since) as f64 * 1e-9
                ),
            );
        }
        // Frames too old to render (the truth stalled, or this process did): skipped, not
        // sent late in a burst.
        if now_ns > next_frame_ns + pose_timeout_ns.max(2 * frame_period_ns) {
            let behind = (now_ns - next_frame_ns) / frame_period_ns;
            frames_skipped += behind;
            next_frame_ns += behind * frame_period_ns;
        }
        while next_frame_ns <= now_ns {
            let t_ns = next_frame_ns;
            let pose = match poses.at(t_ns) {
                PoseAt::Known(p) => p,
                PoseAt::NotYet => break,
                PoseAt::Gone => {
                    next_frame_ns += frame_period_ns;
                    frames_skipped += 1;
                    continue;
                }
            };
            next_frame_ns += frame_period_ns;
            // A moving pad starts moving when the vehicle holds at the start, as a lockstep
            // episode's starts with it there: the pilot flies to the start from a pad at rest.
            let pad_t_s = start.map_or(0.0, |s| {
                t_ns.saturating_sub(s.holding_since_ns) as f64 * 1e-9
            });
            let pad = episode.pad_at(pad_t_s);
            let view = episode::view_at(
                &camera,
                &pose.position_ned_m,
                &pose.body_to_ned,
                pose.velocity_ned_mps,
                pose.angular_rate_body_radps,
                &pad,
            );
            let header = bus::FrameHeader::packed(w, h, PixelFormat::Gray8, t_ns, sequence);
            let mut rendered = None;
            let r0 = Instant::now();
            frames
                .publish_with(header, w as usize * h as usize, |buf: &mut [u8]| {
                    let truth = renderer.render(&view, sequence, buf, w as usize)?;
                    scorer.frame(buf);
                    rendered = Some(truth);
                    Ok::<(), render::RenderError>(())
                })
                .map_err(|e| anyhow::anyhow!("publishing camera frame {sequence}: {e}"))?;
            render_s += r0.elapsed().as_secs_f64();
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
                if let Some(log) = log.as_mut() {
                    log.truth(&truth);
                }
                truths.insert(t_ns, (truth, false));
                while truths.len() > 64 {
                    truths.pop_first();
                }
            }
            sequence += 1;
        }
        // What the daemon made of the frames.
        crate::builtin::score_daemon_outputs(
            &mut observations,
            &mut tracks,
            &mut truths,
            &mut pending_obs,
            &mut scorer,
        );
        while let Ok(Some(e)) = events.receive() {
            if let DaemonEvent::Phase(p) = e {
                if p.from == Phase::Idle
                    && engaged_ns.is_none_or(|t| t < start.map_or(0, |s| s.holding_since_ns))
                {
                    engaged_ns = Some(p.t_ns);
                }
                scorer.phase(&PhaseEvent {
                    t_ns: p.t_ns.saturating_sub(t0_ns),
                    ..p
                });
            }
        }
        // Landed: touched down and disarmed (or still armed on the ground for a while).
        if let Some((contact_ns, vd)) = contact {
            let armed = heartbeat.is_some_and(|(_, h)| h.armed());
            let on_ground_for = rel_s(now_ns) - rel_s(contact_ns);
            // At rest by the ground truth: still, on the ground (wherever the autopilot's own
            // land detector has got to).
            let at_rest = poses.latest().is_some_and(|p| {
                p.height_m() < AIRBORNE_HEIGHT_M
                    && p.velocity_ned_mps.iter().map(|v| v * v).sum::<f64>().sqrt() < 0.1
            });
            let settled = !armed
                || (on_ground_for > ARMED_ON_GROUND_S && (landed_state == Some(1) || at_rest));
            if settled {
                if armed {
                    let what = match pilot.disarm_on_ground() {
                        Ok(0) => format!(
                            "still armed {ARMED_ON_GROUND_S:.0} s after touchdown, at rest on the ground: the pilot disarmed it"
                        ),
                        Ok(r) => format!(
                            "still armed {ARMED_ON_GROUND_S:.0} s after touchdown; the pilot's disarm was refused: {}",
                            mavlink_link::result_name(r)
                        ),
                        Err(e) => format!("still armed after touchdown; the disarm failed: {e:#}"),
                    };
                    note(&mut log, now_ns, what);
                }
                if let (Some(t), Some(rest)) = (touchdown_pose, poses.latest()) {
                    let moved = (rest.position_ned_m[0] - t.position_ned_m[0])
                        .hypot(rest.position_ned_m[1] - t.position_ned_m[1]);
                    note(
                        &mut log,
                        now_ns,
                        format!(
                            "came to rest {:.3} m from where it touched down ({:.3} m below it)",
                            moved,
                            rest.position_ned_m[2] - t.position_ned_m[2]
                        ),
                    );
                }
                break if vd > HARD_LANDING_MPS {
                    format!(
                        "hit the ground at {vd:.2} m/s (faster than {HARD_LANDING_MPS} m/s: a crash, not a landing)"
                    )
                } else {
                    "landed".into()
                };
            }
        } else if start.is_some()
            && airborne_after_hold
            && heartbeat.is_some_and(|(_, h)| !h.armed())
            && poses.latest().is_some_and(|p| p.height_m() > 0.3)
        {
            break "the autopilot disarmed in the air".into();
        }
        let phase = scorer.phases.last().map_or_else(
            || "idle".to_string(),
            |p| format!("{:?}", p.1).to_lowercase(),
        );
        let line = match (&start, poses.latest()) {
            (None, _) => lock(&status).clone(),
            (Some(_), Some(p)) => format!(
                "{autopilot}: daemon {phase}, {:.2} m up, {:.2} m from the pad",
                p.height_m(),
                p.position_ned_m[0].hypot(p.position_ned_m[1])
            ),
            (Some(_), None) => String::new(),
        };
        bar.set_message(format!("t {:5.1} s  {line}", rel_s(now_ns)));
        bar.tick();
        std::thread::sleep(Duration::from_millis(2));
    };
    bar.finish_and_clear();
    let landed = reason == "landed";
    let end_pose = poses.latest().copied();
    // Never leave the vehicle in the air.
    let armed_at_end = fcu.inbox().heartbeat.is_some_and(|(_, h)| h.armed());
    let height_at_end = end_pose.map(|p| p.height_m());
    // Airborne by the ground truth, whatever the last heartbeat said.
    if !landed && start.is_some() && !height_at_end.is_some_and(|h| h > 0.2) {
        let at = height_at_end.map_or("an unknown height".into(), |h| format!("{h:.2} m up"));
        let what = if !armed_at_end {
            format!(
                "the run ended with the vehicle disarmed at {at}: nothing for the pilot to land"
            )
        } else {
            // Armed on the ground: the pilot disarms it, so that the next run finds it ready.
            match pilot.disarm_on_ground() {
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
        };
        note(&mut log, bus::monotonic_ns(), what);
    } else if !landed && start.is_some() {
        let what = match pilot.land_now() {
            Ok(0) => {
                // Wait for the landing, so that the autopilot is ready for the next run when
                // this one exits.
                let deadline = Instant::now() + Duration::from_secs_f64(LAND_WAIT_S);
                let mut disarmed = false;
                let mut height_m = height_at_end;
                let mut at_rest_since: Option<Instant> = None;
                let mut forced_disarm = false;
                while Instant::now() < deadline && !stop.is_stopped() {
                    if let Some(s) = truth_source.take_truth().last() {
                        let pose = s.pose(&plane);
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
                        && at_rest_since.is_some_and(|t| {
                            t.elapsed() > Duration::from_secs_f64(ARMED_ON_GROUND_S)
                        })
                    {
                        forced_disarm = true;
                        let _ = pilot.disarm_on_ground();
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
                if disarmed {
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
        };
        note(&mut log, bus::monotonic_ns(), what);
    }
    if let Some(n) = Some(frames_skipped).filter(|n| *n > 0) {
        note(
            &mut log,
            bus::monotonic_ns(),
            format!("{n} camera frames were not rendered (no ground truth for their instant)"),
        );
    }
    // The pilot's thread ends with the run (its waits notice the disarm or time out).
    drop(pilot_thread);
    // On the pad's clock (a moving pad starts with the hold at the start), as the frames were.
    let pad_origin_ns = start.map_or(t0_ns, |s| s.holding_since_ns);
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
    let frames_rendered = scorer.frames;
    let mut summary = scorer.finish_at(
        options.seed,
        reason,
        touchdown_pose.filter(|_| landed).as_ref().map(scored),
        end,
        &episode,
        config.detector.symmetry_deg,
    );
    // Time from engagement to touchdown (the pilot's part before is not the daemon's).
    summary.time_s = match (engaged_ns, contact) {
        (Some(e), Some((c, _))) if landed => c.saturating_sub(e) as f64 * 1e-9,
        (Some(e), _) => bus::monotonic_ns().saturating_sub(e) as f64 * 1e-9,
        _ => f64::NAN,
    };
    summary.fcu_events = fcu_events;
    summary.wall_s = started.elapsed().as_secs_f64();
    summary.frame_ms.render = render_s * 1e3 / frames_rendered.max(1) as f64;
    summary.log = options.log_path.clone();
    // A log that cannot be finished (a full disk) loses nothing else: the summary says why.
    if let Some(log) = log {
        summary.log_error = log.finish_reporting(&summary).1;
    }
    Ok(summary)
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
