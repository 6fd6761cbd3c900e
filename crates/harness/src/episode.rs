//! One simulated landing in lockstep: the renderer draws the frame, the full pipeline
//! (detect → track → control) decides, the simulated PX4 flies. Deterministic for a seed.

use std::ops::ControlFlow;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use detect::Frame;
use msgs::{
    Command, PadObservation, Phase, PhaseEvent, PixelFormat, TrackState, TrackStatus,
    wrap_angle_deg,
};
use render::{GrayImage, Renderer, View};
use serde::{Deserialize, Serialize};
use sim::{FlightMode, Simulator};

use crate::config::Config;
use crate::pipeline::{FrameInput, FrameResult, Pipeline};
use crate::runlog::RunLog;
use crate::scenario::{Episode, StartMode};

/// What one landing came to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub seed: u64,
    pub landed: bool,
    /// Why it did not land (or "landed").
    pub reason: String,
    /// Simulated time from the start to the first ground contact (or to the end), s.
    pub time_s: f64,
    /// Touchdown position minus pad centre, north and east, m.
    pub error_x_m: f64,
    pub error_y_m: f64,
    pub error_m: f64,
    /// Vehicle heading minus pad heading, wrapped by the pad's symmetry, degrees.
    pub heading_error_deg: f64,
    /// The vehicle's horizontal speed over the pad (a moving deck's) at the first ground
    /// contact, m/s: what the land detector had to take. NaN when it did not land or is not
    /// known (a real autopilot's ground truth has no velocity).
    #[serde(default = "nan")]
    pub touchdown_speed_over_pad_mps: f64,
    /// Tracker centre vs the true pad centre over the frames with the pad in view, px.
    pub centroid_rmse_px: f64,
    /// Raw detector centre vs truth over the frames it found the pad, px.
    pub detection_rmse_px: f64,
    /// Frames with a detection / frames with the pad fully in view.
    pub detection_rate: f64,
    pub frames: u64,
    /// FNV-1a hash of every rendered frame in order: two runs of one seed must agree.
    pub frames_hash: String,
    /// The controller's phase changes: (time s, phase, reason).
    pub phases: Vec<(f64, Phase, String)>,
    /// Wall time the episode took, s (measured by the caller's clock, never the pipeline's).
    #[serde(default)]
    pub wall_s: f64,
    /// Mean wall time per frame of rendering, detection and the rest (tracking, control,
    /// physics), ms: where the time goes. Not part of the deterministic result.
    #[serde(default)]
    pub frame_ms: FrameTimes,
    /// What the flight controller did on the way (mode changes, failsafes, disarm): (time s,
    /// what).
    #[serde(default)]
    pub fcu_events: Vec<(f64, String)>,
    /// The run's log file, if it was logged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log: Option<std::path::PathBuf>,
    /// Why the log could not be written in full (a full disk: the OS's reason and the file);
    /// the landing went on without it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_error: Option<String>,
}

impl Summary {
    /// The row of an episode that could not run (`touchdown campaign` and the wheel record it
    /// so that the table still has every seed).
    pub fn failed(seed: u64, error: &str) -> Summary {
        Summary {
            seed,
            landed: false,
            reason: format!("error: {error}"),
            time_s: f64::NAN,
            error_x_m: f64::NAN,
            error_y_m: f64::NAN,
            error_m: f64::NAN,
            heading_error_deg: f64::NAN,
            touchdown_speed_over_pad_mps: f64::NAN,
            centroid_rmse_px: f64::NAN,
            detection_rmse_px: f64::NAN,
            detection_rate: 0.0,
            frames: 0,
            frames_hash: String::new(),
            phases: vec![],
            wall_s: 0.0,
            frame_ms: FrameTimes::default(),
            fcu_events: vec![],
            log: None,
            log_error: None,
        }
    }
}

/// Where a frame's wall time goes, ms.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct FrameTimes {
    pub render: f64,
    pub detect: f64,
    pub rest: f64,
}

/// What the progress line shows, once per frame.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub t_s: f64,
    pub phase: Phase,
    pub height_m: f64,
    pub error_m: f64,
}

/// The ground truth of one rendered frame, for scoring and logs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Truth {
    pub t_ns: u64,
    pub sequence: u64,
    /// The pad fully in view.
    pub in_view: bool,
    /// The pad's centre in the image, px.
    pub centre_px: [f64; 2],
    /// Body origin, NED, m.
    pub position_ned_m: [f64; 3],
    pub velocity_ned_mps: [f64; 3],
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    pub pad_centre_ned_m: [f64; 2],
    pub pad_yaw_rad: f64,
    /// Wind at the vehicle, NED, m/s.
    pub wind_ned_mps: [f64; 3],
}

/// Adds up how a landing went, frame by frame, and writes its [`Summary`]. Shared by the
/// lockstep runner and the SITL vehicle so that both report the same way.
#[derive(Debug)]
pub struct Scorer {
    track_sq: (f64, u64),
    detect_sq: (f64, u64),
    in_view_frames: u64,
    detected_in_view: u64,
    pub phases: Vec<(f64, Phase, String)>,
    pub fcu_events: Vec<(f64, String)>,
    contact_ns: Option<u64>,
    pub frames: u64,
    hash: u64,
}

impl Default for Scorer {
    fn default() -> Self {
        Self {
            track_sq: (0.0, 0),
            detect_sq: (0.0, 0),
            in_view_frames: 0,
            detected_in_view: 0,
            phases: Vec::new(),
            fcu_events: Vec::new(),
            contact_ns: None,
            frames: 0,
            hash: FNV_OFFSET,
        }
    }
}

impl Scorer {
    /// A rendered frame (before the pipeline saw it).
    pub fn rendered(&mut self, pixels: &[u8], state: &sim::VehicleState) {
        self.frame(pixels);
        if state.on_ground_contact && self.frames > 1 {
            self.contact(state.t_ns);
        }
    }

    /// A rendered frame, for a vehicle whose ground contact is reported by [`Scorer::contact`].
    pub fn frame(&mut self, pixels: &[u8]) {
        self.frames += 1;
        self.hash = fnv1a(self.hash, pixels);
    }

    /// The vehicle touched the ground at `t_ns` (only the first contact counts).
    pub fn contact(&mut self, t_ns: u64) {
        self.contact_ns.get_or_insert(t_ns);
    }

    /// What the pipeline made of a frame with ground truth `truth`.
    pub fn scored(
        &mut self,
        truth: &Truth,
        searched: bool,
        observation: Option<&PadObservation>,
        track: &TrackState,
    ) {
        // Frames not searched (committed to the touchdown) are neither hits nor misses.
        if !(truth.in_view && searched) {
            return;
        }
        self.in_view_frames += 1;
        if let Some(o) = observation {
            self.detected_in_view += 1;
            let d2 = sq_dist(o.centre_px, truth.centre_px);
            self.detect_sq = (self.detect_sq.0 + d2, self.detect_sq.1 + 1);
        }
        if track.status != TrackStatus::Uninitialised && track.status != TrackStatus::Lost {
            self.track_sq = (
                self.track_sq.0 + sq_dist(track.centre_px, truth.centre_px),
                self.track_sq.1 + 1,
            );
        }
    }

    pub fn phase(&mut self, e: &PhaseEvent) {
        self.phases
            .push((e.t_ns as f64 * 1e-9, e.to, e.reason.clone()));
    }

    pub fn fcu_event(&mut self, e: &sim::SimEvent) {
        self.fcu_events.push((e.t_ns as f64 * 1e-9, e.what.clone()));
    }

    pub fn last_reason(&self) -> String {
        last_reason(&self.phases)
    }

    /// The summary: `touchdown_at` is the vehicle's state when it landed (None: it did not),
    /// `end` its state at the end.
    pub fn finish(
        self,
        seed: u64,
        reason: String,
        touchdown_at: Option<sim::VehicleState>,
        end: sim::VehicleState,
        episode: &Episode,
        symmetry_deg: f64,
    ) -> Summary {
        let pose = |s: &sim::VehicleState| ScoredPose {
            t_ns: s.t_ns,
            position_ned_m: s.position_ned_m,
            yaw_rad: s.yaw_rad,
            velocity_ned_mps: Some(s.velocity_ned_mps),
        };
        self.finish_at(
            seed,
            reason,
            touchdown_at.as_ref().map(pose),
            pose(&end),
            episode,
            symmetry_deg,
        )
    }

    /// [`Scorer::finish`] for any vehicle: its pose when it landed (None: it did not) and at
    /// the end, times on the episode's clock (the pad moves on it).
    pub fn finish_at(
        self,
        seed: u64,
        reason: String,
        touchdown_at: Option<ScoredPose>,
        end: ScoredPose,
        episode: &Episode,
        symmetry_deg: f64,
    ) -> Summary {
        let end = touchdown_at.unwrap_or(end);
        let pad = episode.pad_at(end.t_ns as f64 * 1e-9);
        let (ex, ey, e) = horizontal_error(&end.position_ned_m, pad.centre_ned_m);
        let heading = wrap_angle_deg((end.yaw_rad - pad.yaw_rad).to_degrees(), symmetry_deg);
        let touchdown_speed_over_pad_mps = match (touchdown_at, end.velocity_ned_mps) {
            (Some(_), Some(v)) => {
                (v[0] - pad.velocity_ne_mps[0]).hypot(v[1] - pad.velocity_ne_mps[1])
            }
            _ => f64::NAN,
        };
        let rmse = |(s, n): (f64, u64)| {
            if n == 0 {
                f64::NAN
            } else {
                (s / n as f64).sqrt()
            }
        };
        // The daemon's verdict counts: a vehicle that came down after the daemon yielded or
        // aborted, or while it was still servoing (a failsafe landed it), was landed by
        // someone else, wherever it came down. Without phases (another client flew) the
        // touchdown alone decides.
        let handed_over = self
            .phases
            .last()
            .filter(|p| !matches!(p.1, Phase::Final | Phase::Landed));
        let reason = match handed_over {
            Some((_, phase, why)) if touchdown_at.is_some() && reason == "landed" => match phase {
                Phase::Yielded => format!("came down after the daemon yielded: {why}"),
                Phase::Aborted => format!("came down after the daemon aborted: {why}"),
                other => format!(
                    "came down while the daemon was still in {other:?} (a failsafe or the pilot landed it)"
                ),
            },
            _ => reason,
        };
        Summary {
            seed,
            landed: touchdown_at.is_some() && handed_over.is_none(),
            reason,
            // Time to touchdown: the first ground contact (the FCU's land detector confirms
            // later).
            time_s: self
                .contact_ns
                .filter(|_| touchdown_at.is_some())
                .unwrap_or(end.t_ns) as f64
                * 1e-9,
            error_x_m: ex,
            error_y_m: ey,
            error_m: e,
            heading_error_deg: heading,
            touchdown_speed_over_pad_mps,
            centroid_rmse_px: rmse(self.track_sq),
            detection_rmse_px: rmse(self.detect_sq),
            detection_rate: if self.in_view_frames == 0 {
                0.0
            } else {
                self.detected_in_view as f64 / self.in_view_frames as f64
            },
            frames: self.frames,
            frames_hash: format!("{:016x}", self.hash),
            phases: self.phases,
            fcu_events: self.fcu_events,
            wall_s: 0.0,
            frame_ms: FrameTimes::default(),
            log: None,
            log_error: None,
        }
    }
}

/// Where a vehicle was, for scoring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredPose {
    pub t_ns: u64,
    /// Body origin, NED, m.
    pub position_ned_m: [f64; 3],
    pub yaw_rad: f64,
    /// NED, m/s, where known.
    pub velocity_ned_mps: Option<[f64; 3]>,
}

fn nan() -> f64 {
    f64::NAN
}

/// Moves the simulated ground with the pad once the vehicle has flown: the first contact
/// after a flight is with the pad's deck, which carries the vehicle along (a rover, a ship).
pub fn move_deck(vehicle: &mut Simulator, episode: &Episode, airborne: bool) {
    if !airborne {
        return;
    }
    let pad = episode.pad_at(vehicle.time_ns() as f64 * 1e-9);
    vehicle.set_ground_motion(pad.centre_ned_m, pad.velocity_ne_mps, pad.yaw_rate_radps);
}

/// The camera's view and the ground truth of the scene for the vehicle's state now.
pub fn view_of(
    camera: &msgs::CameraModel,
    state: &sim::VehicleState,
    pad: &crate::scenario::PadPose,
) -> View {
    view_at(
        camera,
        &state.position_ned_m,
        &state.body_to_ned,
        state.velocity_ned_mps,
        state.angular_rate_body_radps,
        pad,
    )
}

/// The camera's view from a vehicle at `position_ned_m` with attitude `body_to_ned` (velocity
/// and body rates for motion blur).
pub fn view_at(
    camera: &msgs::CameraModel,
    position_ned_m: &[f64; 3],
    body_to_ned: &[[f64; 3]; 3],
    velocity_ned_mps: [f64; 3],
    angular_rate_body_radps: [f64; 3],
    pad: &crate::scenario::PadPose,
) -> View {
    View {
        camera_position_ned_m: camera_position(position_ned_m, body_to_ned, camera.mount_offset_m),
        body_to_ned: *body_to_ned,
        pad_centre_ned_m: pad.centre_ned_m,
        pad_yaw_rad: pad.yaw_rad,
        velocity_ned_mps,
        angular_rate_body_radps,
    }
}

/// Ground truth of a frame rendered at `state`.
pub fn truth_of(
    sequence: u64,
    state: &sim::VehicleState,
    pad: &crate::scenario::PadPose,
    rendered: &render::GroundTruth,
    wind_ned_mps: [f64; 3],
) -> Truth {
    Truth {
        t_ns: state.t_ns,
        sequence,
        in_view: rendered.in_view,
        centre_px: rendered.centre_px,
        position_ned_m: state.position_ned_m,
        velocity_ned_mps: state.velocity_ned_mps,
        roll_rad: state.roll_rad,
        pitch_rad: state.pitch_rad,
        yaw_rad: state.yaw_rad,
        pad_centre_ned_m: pad.centre_ned_m,
        pad_yaw_rad: pad.yaw_rad,
        wind_ned_mps,
    }
}

/// The simulator for an episode, started as the scenario says.
pub fn start_vehicle(config: &Config, episode: &Episode) -> Result<Simulator> {
    let mut sim_config = config.sim.clone();
    sim_config.wind = episode.wind;
    let vehicle = match config.scenario.start {
        StartMode::Hovering => Simulator::new_hovering(
            sim_config,
            episode.start_position_ned_m,
            episode.start_yaw_rad,
            episode.seed,
        ),
        StartMode::Ground => Simulator::new_on_ground(
            sim_config,
            [
                episode.start_position_ned_m[0],
                episode.start_position_ned_m[1],
            ],
            episode.start_yaw_rad,
            episode.seed,
        ),
    };
    vehicle.context("starting the simulator")
}

/// Threads each lockstep frame is rendered on (see [`set_render_threads`]).
static RENDER_THREADS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(1);

/// Renders the frames of the lockstep runs that start after this on `threads` threads: for
/// one simulation on an otherwise idle machine. Campaigns keep 1 (their episodes already run
/// one per core). The frames, and so the results, are the same bit for bit whatever the count.
pub fn set_render_threads(threads: usize) {
    RENDER_THREADS.store(threads.max(1), std::sync::atomic::Ordering::Relaxed);
}

/// The renderer for a config: the pad template as its texture.
pub fn renderer_for(config: &Config, template: &detect::PadTemplate) -> Result<Renderer> {
    let pad_image = pad_image(template)?;
    let mut renderer = Renderer::new(config.camera, &pad_image, config.pad.side_m, config.render)
        .context("setting up the camera renderer")?;
    renderer.set_threads(RENDER_THREADS.load(std::sync::atomic::Ordering::Relaxed));
    Ok(renderer)
}

/// Set by SIGINT/SIGTERM (once [`watch_signals`] has run): the running episodes stop at the
/// next frame, with the reason [`INTERRUPTED_REASON`], so that their logs are finished.
pub fn interrupted() -> &'static std::sync::Arc<std::sync::atomic::AtomicBool> {
    static FLAG: std::sync::OnceLock<std::sync::Arc<std::sync::atomic::AtomicBool>> =
        std::sync::OnceLock::new();
    FLAG.get_or_init(Default::default)
}

/// The signal that set [`interrupted`] (SIGINT = 2, SIGTERM = 15; 0: none yet).
pub fn interrupting_signal() -> &'static std::sync::Arc<std::sync::atomic::AtomicUsize> {
    static SIGNAL: std::sync::OnceLock<std::sync::Arc<std::sync::atomic::AtomicUsize>> =
        std::sync::OnceLock::new();
    SIGNAL.get_or_init(Default::default)
}

/// Reason of an episode that SIGINT/SIGTERM stopped: it was not flown to its end.
pub const INTERRUPTED_REASON: &str = "interrupted (SIGINT/SIGTERM)";

/// Makes the first SIGINT or SIGTERM set [`interrupted`] (and [`interrupting_signal`]) instead
/// of killing the process; a second one exits at once, with 128 + the signal (130 for Ctrl-C),
/// so that a stop that takes too long can always be cut short.
pub fn watch_signals() -> Result<()> {
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered before the flag is set, so that it sees the flag of an earlier signal
        // only.
        signal_hook::flag::register_conditional_shutdown(
            signal,
            128 + signal,
            std::sync::Arc::clone(interrupted()),
        )
        .context("installing the signal handler")?;
        signal_hook::flag::register_usize(
            signal,
            std::sync::Arc::clone(interrupting_signal()),
            signal as usize,
        )
        .context("installing the signal handler")?;
        signal_hook::flag::register(signal, std::sync::Arc::clone(interrupted()))
            .context("installing the signal handler")?;
    }
    Ok(())
}

/// Runs one landing. `on_frame` is called after every frame (for a progress line); `log`
/// records the run.
pub fn run(
    config: &Config,
    base_dir: &std::path::Path,
    episode: &Episode,
    log: Option<&mut RunLog>,
    mut on_frame: impl FnMut(&Progress),
) -> Result<Summary> {
    run_observed(config, base_dir, episode, log, |sample| {
        on_frame(&sample.progress);
        ControlFlow::Continue(())
    })
}

/// One frame of a lockstep run as [`run_observed`] shows it: the progress line's numbers, the
/// ground truth, what the pipeline was given and what it made of the frame.
#[derive(Debug, Clone, Copy)]
pub struct FrameSample<'a> {
    pub progress: Progress,
    pub truth: &'a Truth,
    pub input: &'a FrameInput,
    pub result: &'a FrameResult,
}

/// Reason of a run that [`run_observed`]'s observer stopped.
pub const STOPPED_REASON: &str = "stopped by the caller";

/// [`run`], with an observer that sees every frame in full (for time series) and may end the
/// run: `ControlFlow::Break` ends it after that frame (unless the frame ended it anyway), with
/// reason [`STOPPED_REASON`]. Used by the Python wheel, which records series and stops on
/// Ctrl-C.
pub fn run_observed(
    config: &Config,
    base_dir: &std::path::Path,
    episode: &Episode,
    log: Option<&mut RunLog>,
    observe: impl FnMut(&FrameSample<'_>) -> ControlFlow<()>,
) -> Result<Summary> {
    run_inner(config, base_dir, episode, log, observe, None)
}

/// [`run`] with faults injected (`touchdown faults`): the telemetry goes through the MAVLink
/// receive path, and the injector changes frames, their delivery and the link.
pub fn run_with_faults(
    config: &Config,
    base_dir: &std::path::Path,
    episode: &Episode,
    log: Option<&mut RunLog>,
    faults: &mut crate::faults::Injector,
) -> Result<Summary> {
    let mut episode = episode.clone();
    episode.wind = faults.wind(episode.wind);
    run_inner(
        config,
        base_dir,
        &episode,
        log,
        |_| ControlFlow::Continue(()),
        Some(faults),
    )
}

fn run_inner(
    config: &Config,
    base_dir: &std::path::Path,
    episode: &Episode,
    mut log: Option<&mut RunLog>,
    mut observe: impl FnMut(&FrameSample<'_>) -> ControlFlow<()>,
    mut faults: Option<&mut crate::faults::Injector>,
) -> Result<Summary> {
    if config.scenario.start != StartMode::Hovering {
        bail!(
            "scenario.start = \"ground\" needs a client to take off: use `touchdown sim --sitl`; \
             lockstep runs start hovering"
        );
    }
    let camera = config.camera;
    let template = config.pad.load_template(base_dir)?;
    // The template's features and the renderer's textures do not depend on each other: built
    // side by side (a good part of a single run's setup).
    let (pipeline, renderer) = std::thread::scope(|scope| {
        let renderer = scope.spawn(|| renderer_for(config, &template));
        let pipeline = Pipeline::new(config, &template);
        (pipeline, renderer.join())
    });
    let mut pipeline = pipeline?;
    let mut renderer =
        renderer.map_err(|_| anyhow::anyhow!("setting up the camera renderer panicked"))??;
    let mut vehicle = start_vehicle(config, episode)?;

    let (w, h) = (camera.width_px, camera.height_px);
    let mut frame_buf = vec![0u8; w as usize * h as usize];
    let frame_dt_s = 1.0 / camera.rate_hz;
    // PX4 wants ≥ 2 Hz of setpoints; stream at twice the camera rate like a companion would.
    let stream_substeps = 2;
    let max_frames = (config.scenario.timeout_s * camera.rate_hz).ceil() as u64;

    let mut command = Command::STOP;
    let mut scorer = Scorer::default();
    let mut reason = String::from("timed out");
    let mut touchdown_at = None;
    // Scored where the vehicle first met the ground (after flying), not where the land
    // detector confirmed it a second later: a moving pad moves on meanwhile.
    let mut airborne = false;
    let mut first_contact: Option<sim::VehicleState> = None;
    let mut offboard_requested = false;
    let mut times = FrameTimes::default();
    if let Some(log) = log.as_deref_mut() {
        log.scene(config, episode);
    }

    for k in 0..max_frames {
        if interrupted().load(std::sync::atomic::Ordering::Relaxed) {
            reason = INTERRUPTED_REASON.into();
            break;
        }
        let t_ns = vehicle.time_ns();
        let state = vehicle.state();
        airborne |= !state.on_ground_contact;
        if airborne && state.on_ground_contact && first_contact.is_none() {
            first_contact = Some(state);
        }
        let pad = episode.pad_at(t_ns as f64 * 1e-9);
        let view = view_of(&camera, &state, &pad);
        let t0 = Instant::now();
        let rendered = renderer.render(&view, k, &mut frame_buf, w as usize)?;
        let t1 = Instant::now();
        scorer.rendered(&frame_buf, &state);
        let truth = truth_of(k, &state, &pad, &rendered, vehicle.wind_ned_mps());
        // Faults change the frame (or withhold it) and reach the telemetry through the
        // MAVLink receive path; without them the vehicle's telemetry is used as it is.
        let (delivery, telemetry) = match faults.as_deref_mut() {
            Some(f) => {
                let (delivery, late) =
                    f.frame(t_ns, &mut frame_buf, w as usize, h as usize, &rendered);
                if late {
                    frame_buf.copy_from_slice(&f.delivered);
                }
                (delivery, f.telemetry(t_ns, &mut vehicle))
            }
            None => (crate::faults::Delivery::Frame { t_ns }, vehicle.telemetry()),
        };
        let frame = Frame::packed(&frame_buf, w, h, PixelFormat::Gray8)?;
        let input = FrameInput {
            t_ns: match delivery {
                crate::faults::Delivery::Frame { t_ns } => t_ns,
                crate::faults::Delivery::Nothing => t_ns,
            },
            sequence: k,
            telemetry,
        };
        let out = match delivery {
            crate::faults::Delivery::Frame { .. } => pipeline.on_frame(&frame, &input),
            // No frame: the daemon's tick steps the controller on.
            crate::faults::Delivery::Nothing => {
                let c = pipeline.on_tick(t_ns, &telemetry);
                if let Some(log) = log.as_deref_mut() {
                    log.tick(t_ns, &telemetry, &c);
                }
                FrameResult {
                    t_ns,
                    sequence: k,
                    searched: false,
                    observation: None,
                    miss: Some("no frame (injected fault)".into()),
                    track: pipeline
                        .last_track()
                        .unwrap_or_else(|| crate::pipeline::uninitialised_track(t_ns)),
                    command: c.command,
                    phase: c.phase,
                    event: c.event,
                    diagnostics: c.diagnostics,
                    marker: None,
                }
            }
        };
        let t2 = Instant::now();
        // Only frames the pipeline saw as they were rendered are scored against the truth.
        if input.t_ns == t_ns && matches!(delivery, crate::faults::Delivery::Frame { .. }) {
            scorer.scored(&truth, out.searched, out.observation.as_ref(), &out.track);
        }
        if let Some(e) = &out.event {
            scorer.phase(e);
        }
        if let Some(log) = log.as_deref_mut() {
            if matches!(delivery, crate::faults::Delivery::Frame { .. }) {
                log.frame(&frame, &input, &out);
            }
            log.truth(&truth);
        }
        if let Some(f) = faults.as_deref_mut() {
            f.commanded(&out.command);
        }
        command = apply(&mut vehicle, out.command, command, &mut offboard_requested);
        for e in vehicle.drain_events() {
            if let Some(log) = log.as_deref_mut() {
                log.sim_event(&e);
            }
            scorer.fcu_event(&e);
        }

        let error = horizontal_error(&state.position_ned_m, pad.centre_ned_m);
        let flow = observe(&FrameSample {
            progress: Progress {
                t_s: t_ns as f64 * 1e-9,
                phase: out.phase,
                height_m: -state.position_ned_m[2],
                error_m: error.2,
            },
            truth: &truth,
            input: &input,
            result: &out,
        });
        match out.phase {
            Phase::Landed => {
                let now = vehicle.state();
                if !now.armed || now.landed {
                    touchdown_at = Some(first_contact.take().unwrap_or(now));
                    reason = "landed".into();
                    break;
                }
            }
            Phase::Aborted => {
                reason = format!("aborted: {}", scorer.last_reason());
                break;
            }
            Phase::Yielded => {
                reason = format!("yielded: {}", scorer.last_reason());
                break;
            }
            _ => {}
        }
        if flow.is_break() {
            reason = STOPPED_REASON.into();
            break;
        }
        for _ in 0..stream_substeps {
            if let Command::Velocity(v) = command {
                vehicle.set_velocity_setpoint(&v);
            }
            move_deck(&mut vehicle, episode, airborne);
            vehicle.step(frame_dt_s / stream_substeps as f64);
        }
        times.render += (t1 - t0).as_secs_f64();
        times.detect += (t2 - t1).as_secs_f64();
        times.rest += t2.elapsed().as_secs_f64();
    }
    let frames = scorer.frames.max(1) as f64;
    let mut summary = scorer.finish(
        episode.seed,
        reason,
        touchdown_at,
        vehicle.state(),
        episode,
        config.detector.symmetry_deg,
    );
    summary.frame_ms = FrameTimes {
        render: times.render * 1e3 / frames,
        detect: times.detect * 1e3 / frames,
        rest: times.rest * 1e3 / frames,
    };
    Ok(summary)
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

fn fnv1a(mut hash: u64, bytes: &[u8]) -> u64 {
    for b in bytes {
        hash ^= u64::from(*b);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    hash
}

/// Sends the pipeline's command to the simulated FCU the way the daemon does: velocity
/// setpoints stream continuously; the first ones are followed by the switch to offboard (the
/// pilot's or the daemon's request); mode commands are sent once.
fn apply(
    vehicle: &mut Simulator,
    command: Command,
    previous: Command,
    offboard_requested: &mut bool,
) -> Command {
    match command {
        Command::Velocity(v) => {
            vehicle.set_velocity_setpoint(&v);
            if !*offboard_requested && vehicle.state().mode != FlightMode::Offboard {
                // PX4 accepts offboard only with a setpoint stream: this is the first setpoint,
                // so the request goes with the next one.
                if matches!(previous, Command::Velocity(_)) {
                    *offboard_requested = vehicle.request_mode(FlightMode::Offboard).is_ok();
                }
            }
        }
        Command::Land if previous != Command::Land => {
            let _ = vehicle.request_mode(FlightMode::Land);
        }
        Command::Hold | Command::ReturnToLaunch if previous != command => {
            // The simulator has no return-to-launch: holding is the safe stand-in.
            let _ = vehicle.request_mode(FlightMode::Hold);
        }
        _ => {}
    }
    command
}

pub fn last_reason(phases: &[(f64, Phase, String)]) -> String {
    phases.last().map(|p| p.2.clone()).unwrap_or_default()
}

fn sq_dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

pub fn horizontal_error(p: &[f64; 3], pad: [f64; 2]) -> (f64, f64, f64) {
    let (ex, ey) = (p[0] - pad[0], p[1] - pad[1]);
    (ex, ey, ex.hypot(ey))
}

/// The camera's position: the body origin plus the mount offset (forward, right) turned into NED.
fn camera_position(p: &[f64; 3], r: &[[f64; 3]; 3], offset: [f64; 2]) -> [f64; 3] {
    std::array::from_fn(|i| p[i] + r[i][0] * offset[0] + r[i][1] * offset[1])
}

/// The template as the renderer's texture: the same picture the detector looks for.
fn pad_image(template: &detect::PadTemplate) -> Result<GrayImage> {
    let (w, h) = template.size_px();
    let bytes = template.gray_bytes()?;
    Ok(GrayImage {
        width_px: w,
        height_px: h,
        pixels: bytes,
    })
}
