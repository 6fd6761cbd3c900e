//! One simulated landing in lockstep: the renderer draws the frame, the full pipeline
//! (detect → track → control) decides, the simulated PX4 flies. Deterministic for a seed.

use std::ops::ControlFlow;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use detect::Frame;
use msgs::{Command, Phase, PixelFormat, Truth};
use render::{GrayImage, Renderer, View};
use sim::{FlightMode, Simulator};

use config::Config;
use config::scenario::{Episode, PadPose, StartMode};
use flight::pipeline::{FrameInput, FrameResult, Pipeline, uninitialised_track};
use flight::{RunLog, StopToken};

use crate::scoring::horizontal_error;
pub use crate::scoring::{FrameTimes, ScoredPose, Scorer, Summary};

/// What the progress line shows, once per frame.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub t_s: f64,
    pub phase: Phase,
    pub height_m: f64,
    pub error_m: f64,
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
pub fn view_of(camera: &msgs::CameraModel, state: &sim::VehicleState, pad: &PadPose) -> View {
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
    pad: &PadPose,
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
    pad: &PadPose,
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
pub(crate) fn set_render_threads(threads: usize) {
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

/// Reason of an episode that its stop token stopped (SIGINT/SIGTERM, through the binary's
/// handler): it was not flown to its end.
pub const INTERRUPTED_REASON: &str = "interrupted (SIGINT/SIGTERM)";

/// What happens to one rendered frame on its way to the pipeline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Delivery {
    /// Give the pipeline this frame (the latest, or an older one when late), stamped `t_ns`.
    Frame { t_ns: u64 },
    /// No frame now: the daemon's tick steps the controller.
    Nothing,
}

/// What may stand between the simulated world and the pipeline: the hook through which
/// `touchdown faults` (its `Injector`) changes frames, their delivery, the telemetry and
/// the wind. The loop knows nothing of faults; without a disturbance frames and telemetry
/// pass as they are.
pub trait Disturbance {
    /// The episode's wind, changed before the run starts.
    fn wind(&self, wind: sim::WindConfig) -> sim::WindConfig {
        wind
    }
    /// Changes the rendered frame in `pixels` (`width` × `height`, gray) in place, and says
    /// what the pipeline gets.
    fn frame(
        &mut self,
        t_ns: u64,
        pixels: &mut [u8],
        width: usize,
        height: usize,
        truth: &render::GroundTruth,
    ) -> Delivery;
    /// The telemetry the pipeline sees now.
    fn telemetry(&mut self, t_ns: u64, vehicle: &mut Simulator) -> msgs::Telemetry;
    /// The pipeline's command of this frame.
    fn commanded(&mut self, command: &Command);
}

/// Runs one landing. `on_frame` is called after every frame (for a progress line); `log`
/// records the run.
pub fn run(
    config: &Config,
    base_dir: &std::path::Path,
    episode: &Episode,
    log: Option<&mut RunLog>,
    stop: &StopToken,
    mut on_frame: impl FnMut(&Progress),
) -> Result<Summary> {
    run_observed(config, base_dir, episode, log, stop, |sample| {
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
pub(crate) const STOPPED_REASON: &str = "stopped by the caller";

/// [`run`], with an observer that sees every frame in full (for time series) and may end the
/// run: `ControlFlow::Break` ends it after that frame (unless the frame ended it anyway), with
/// reason [`STOPPED_REASON`]. Used by the Python wheel, which records series and stops on
/// Ctrl-C.
pub fn run_observed(
    config: &Config,
    base_dir: &std::path::Path,
    episode: &Episode,
    log: Option<&mut RunLog>,
    stop: &StopToken,
    observe: impl FnMut(&FrameSample<'_>) -> ControlFlow<()>,
) -> Result<Summary> {
    run_inner(config, base_dir, episode, log, stop, observe, None)
}

/// [`run`] through a [`Disturbance`] (`touchdown faults`: the telemetry goes through the
/// MAVLink receive path, and the injector changes frames, their delivery and the link).
pub(crate) fn run_disturbed(
    config: &Config,
    base_dir: &std::path::Path,
    episode: &Episode,
    log: Option<&mut RunLog>,
    stop: &StopToken,
    disturbance: &mut dyn Disturbance,
) -> Result<Summary> {
    let mut episode = episode.clone();
    episode.wind = disturbance.wind(episode.wind);
    run_inner(
        config,
        base_dir,
        &episode,
        log,
        stop,
        |_| ControlFlow::Continue(()),
        Some(disturbance),
    )
}

/// The lockstep loop: frame after frame until the pipeline's phase, the stop token or the
/// observer ends the run, or the scenario's time is up.
fn run_inner(
    config: &Config,
    base_dir: &std::path::Path,
    episode: &Episode,
    mut log: Option<&mut RunLog>,
    stop: &StopToken,
    mut observe: impl FnMut(&FrameSample<'_>) -> ControlFlow<()>,
    mut disturbance: Option<&mut dyn Disturbance>,
) -> Result<Summary> {
    let mut run = Lockstep::start(config, base_dir, episode)?;
    let max_frames = (config.scenario.timeout_s * run.camera.rate_hz).ceil() as u64;

    let mut reason = String::from("timed out");
    let mut touchdown_at = None;
    if let Some(log) = log.as_deref_mut() {
        log.scene(config, episode);
    }

    for k in 0..max_frames {
        if stop.is_stopped() {
            reason = INTERRUPTED_REASON.into();
            break;
        }
        let step = run.frame(
            k,
            log.as_deref_mut(),
            disturbance.as_deref_mut(),
            &mut observe,
        )?;
        if let ControlFlow::Break((why, touchdown)) = step {
            reason = why;
            touchdown_at = touchdown;
            break;
        }
    }
    Ok(run.finish(reason, touchdown_at))
}

/// PX4 wants ≥ 2 Hz of setpoints; stream at twice the camera rate like a companion would.
const STREAM_SUBSTEPS: u32 = 2;

/// How a lockstep run ended: its reason, and where it touched down if it landed.
type Ending = (String, Option<sim::VehicleState>);

/// A lockstep run's parts, and what it carries from one frame to the next.
struct Lockstep<'a> {
    config: &'a Config,
    episode: &'a Episode,
    camera: msgs::CameraModel,
    pipeline: Pipeline,
    renderer: Renderer,
    vehicle: Simulator,
    frame_buf: Vec<u8>,
    frame_dt_s: f64,
    command: Command,
    scorer: Scorer,
    // Scored where the vehicle first met the ground (after flying), not where the land
    // detector confirmed it a second later: a moving pad moves on meanwhile.
    airborne: bool,
    first_contact: Option<sim::VehicleState>,
    offboard_requested: bool,
    times: FrameTimes,
}

/// Frame `k` as rendered: the world when it was, and when rendering began and ended.
struct Seen {
    t_ns: u64,
    state: sim::VehicleState,
    pad: PadPose,
    rendered: render::GroundTruth,
    truth: Truth,
    t0: Instant,
    t1: Instant,
}

impl<'a> Lockstep<'a> {
    /// Sets a run up: the pipeline and the renderer (side by side), the vehicle hovering.
    fn start(config: &'a Config, base_dir: &std::path::Path, episode: &'a Episode) -> Result<Self> {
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
        let pipeline = pipeline?;
        let renderer =
            renderer.map_err(|_| anyhow::anyhow!("setting up the camera renderer panicked"))??;
        let vehicle = start_vehicle(config, episode)?;

        let (w, h) = (camera.width_px, camera.height_px);
        Ok(Lockstep {
            config,
            episode,
            camera,
            pipeline,
            renderer,
            vehicle,
            frame_buf: vec![0u8; w as usize * h as usize],
            frame_dt_s: 1.0 / camera.rate_hz,
            command: Command::STOP,
            scorer: Scorer::default(),
            airborne: false,
            first_contact: None,
            offboard_requested: false,
            times: FrameTimes::default(),
        })
    }

    /// Frame `k`: rendered, through the disturbance to the pipeline, its command flown.
    /// `Break` when the frame ended the run.
    fn frame(
        &mut self,
        k: u64,
        mut log: Option<&mut RunLog>,
        disturbance: Option<&mut (dyn Disturbance + '_)>,
        observe: &mut impl FnMut(&FrameSample<'_>) -> ControlFlow<()>,
    ) -> Result<ControlFlow<Ending>> {
        let seen = self.render(k)?;
        let (input, out, t2) = self.pass(k, &seen, log.as_deref_mut(), disturbance)?;
        self.command = apply(
            &mut self.vehicle,
            out.command,
            self.command,
            &mut self.offboard_requested,
        );
        for e in self.vehicle.drain_events() {
            if let Some(log) = log.as_deref_mut() {
                log.sim_event(&e);
            }
            self.scorer.fcu_event(&e);
        }

        let error = horizontal_error(&seen.state.position_ned_m, seen.pad.centre_ned_m);
        let flow = observe(&FrameSample {
            progress: Progress {
                t_s: seen.t_ns as f64 * 1e-9,
                phase: out.phase,
                height_m: -seen.state.position_ned_m[2],
                error_m: error.2,
            },
            truth: &seen.truth,
            input: &input,
            result: &out,
        });
        if let Some(ending) = self.ending(out.phase) {
            return Ok(ControlFlow::Break(ending));
        }
        if flow.is_break() {
            return Ok(ControlFlow::Break((STOPPED_REASON.into(), None)));
        }
        for _ in 0..STREAM_SUBSTEPS {
            if let Command::Velocity(v) = self.command {
                self.vehicle.set_velocity_setpoint(&v);
            }
            move_deck(&mut self.vehicle, self.episode, self.airborne);
            self.vehicle.step(self.frame_dt_s / STREAM_SUBSTEPS as f64);
        }
        self.times.render += (seen.t1 - seen.t0).as_secs_f64();
        self.times.detect += (t2 - seen.t1).as_secs_f64();
        self.times.rest += t2.elapsed().as_secs_f64();
        Ok(ControlFlow::Continue(()))
    }

    /// Renders frame `k` of the world as it is now into the frame buffer (and notes the first
    /// ground contact after flying).
    fn render(&mut self, k: u64) -> Result<Seen> {
        let t_ns = self.vehicle.time_ns();
        let state = self.vehicle.state();
        self.airborne |= !state.on_ground_contact;
        if self.airborne && state.on_ground_contact && self.first_contact.is_none() {
            self.first_contact = Some(state);
        }
        let pad = self.episode.pad_at(t_ns as f64 * 1e-9);
        let view = view_of(&self.camera, &state, &pad);
        let w = self.camera.width_px;
        let t0 = Instant::now();
        let rendered = self
            .renderer
            .render(&view, k, &mut self.frame_buf, w as usize)?;
        let t1 = Instant::now();
        self.scorer.rendered(&self.frame_buf, &state);
        let truth = truth_of(k, &state, &pad, &rendered, self.vehicle.wind_ned_mps());
        Ok(Seen {
            t_ns,
            state,
            pad,
            rendered,
            truth,
            t0,
            t1,
        })
    }

    /// Frame `k` (`seen`) through the disturbance to the pipeline, scored and logged, and the
    /// pipeline's command told to the disturbance: what the pipeline was given, what it made
    /// of it, and when it was done.
    fn pass(
        &mut self,
        k: u64,
        seen: &Seen,
        mut log: Option<&mut RunLog>,
        mut disturbance: Option<&mut (dyn Disturbance + '_)>,
    ) -> Result<(FrameInput, FrameResult, Instant)> {
        let (t_ns, truth) = (seen.t_ns, &seen.truth);
        let (w, h) = (self.camera.width_px, self.camera.height_px);
        // Faults change the frame (or withhold it) and reach the telemetry through the
        // MAVLink receive path; without them the vehicle's telemetry is used as it is.
        let (delivery, telemetry) = match disturbance.as_deref_mut() {
            Some(f) => {
                let delivery = f.frame(
                    t_ns,
                    &mut self.frame_buf,
                    w as usize,
                    h as usize,
                    &seen.rendered,
                );
                (delivery, f.telemetry(t_ns, &mut self.vehicle))
            }
            None => (Delivery::Frame { t_ns }, self.vehicle.telemetry()),
        };
        let frame = Frame::packed(&self.frame_buf, w, h, PixelFormat::Gray8)?;
        let input = FrameInput {
            t_ns: match delivery {
                Delivery::Frame { t_ns } => t_ns,
                Delivery::Nothing => t_ns,
            },
            sequence: k,
            telemetry,
        };
        let out = match delivery {
            Delivery::Frame { .. } => self.pipeline.on_frame(&frame, &input),
            // No frame: the daemon's tick steps the controller on.
            Delivery::Nothing => {
                tick_without_frame(&mut self.pipeline, log.as_deref_mut(), t_ns, k, &telemetry)
            }
        };
        let t2 = Instant::now();
        // Only frames the pipeline saw as they were rendered are scored against the truth.
        if input.t_ns == t_ns && matches!(delivery, Delivery::Frame { .. }) {
            self.scorer
                .scored(truth, out.searched, out.observation.as_ref(), &out.track);
        }
        if let Some(e) = &out.event {
            self.scorer.phase(e);
        }
        if let Some(log) = log {
            if matches!(delivery, Delivery::Frame { .. }) {
                log.frame(&frame, &input, &out);
            }
            log.truth(truth);
        }
        if let Some(f) = disturbance {
            f.commanded(&out.command);
        }
        Ok((input, out, t2))
    }

    /// Whether the pipeline's `phase` ends the run, and how.
    fn ending(&mut self, phase: Phase) -> Option<Ending> {
        match phase {
            Phase::Landed => {
                let now = self.vehicle.state();
                if !now.armed || now.landed {
                    let touchdown_at = Some(self.first_contact.take().unwrap_or(now));
                    return Some(("landed".into(), touchdown_at));
                }
                None
            }
            Phase::Aborted => Some((format!("aborted: {}", self.scorer.last_reason()), None)),
            Phase::Yielded => Some((format!("yielded: {}", self.scorer.last_reason()), None)),
            _ => None,
        }
    }

    /// The run's summary, with the mean wall time per frame of each part.
    fn finish(self, reason: String, touchdown_at: Option<sim::VehicleState>) -> Summary {
        let frames = self.scorer.frames.max(1) as f64;
        let mut summary = self.scorer.finish(
            self.episode.seed,
            reason,
            touchdown_at,
            self.vehicle.state(),
            self.episode,
            self.config.detector.symmetry_deg,
        );
        summary.frame_ms = FrameTimes {
            render: self.times.render * 1e3 / frames,
            detect: self.times.detect * 1e3 / frames,
            rest: self.times.rest * 1e3 / frames,
        };
        summary
    }
}

/// A frame's result when the pipeline got no frame: the daemon's tick stepped the controller
/// on (logged as a tick), the track is the last one.
fn tick_without_frame(
    pipeline: &mut Pipeline,
    log: Option<&mut RunLog>,
    t_ns: u64,
    k: u64,
    telemetry: &msgs::Telemetry,
) -> FrameResult {
    let c = pipeline.on_tick(t_ns, telemetry);
    if let Some(log) = log {
        log.tick(t_ns, telemetry, &c);
    }
    FrameResult {
        t_ns,
        sequence: k,
        searched: false,
        observation: None,
        miss: Some("no frame (injected fault)".into()),
        track: pipeline
            .last_track()
            .unwrap_or_else(|| uninitialised_track(t_ns)),
        command: c.command,
        phase: c.phase,
        event: c.event,
        diagnostics: c.diagnostics,
        marker: None,
    }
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
