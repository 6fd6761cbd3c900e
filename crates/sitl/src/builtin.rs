//! `touchdown sim --sitl`: the simulated vehicle as its own process. It runs in real time (or
//! at a set speed factor), speaks MAVLink on UDP where PX4 SITL does, and publishes camera
//! frames on iceoryx2, rendered straight into the shared-memory sample. It flies whatever
//! talks to it: `touchdown daemon`, MAVSDK, MAVROS, QGroundControl, a pymavlink script.
//!
//! It scores the landing the way lockstep mode does. The tracking figures come from what the
//! daemon publishes on the bus (observations and tracker state), matched to the rendered
//! frames' ground truth by capture time; without a daemon on the bus they stay empty (NaN).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use detect::PadTemplate;
use msgs::{CameraModel, PadObservation, PixelFormat, TrackState};
use sim::SimEventKind;
use sim::mavlink_vehicle::VehicleLink;

use config::scenario::Episode;
use config::{Config, LoadedConfig};
use flight::{RunLog, StopToken};
use harness::episode;
use harness::scoring::{Scorer, Summary};
use msgs::{DaemonEvent, Truth};

/// How far the simulation may fall behind the clock before it slows down instead, ns of
/// simulated time: a few physics steps.
const MAX_LAG_NS: u64 = 20_000_000;

/// Command-line options of `touchdown sim --sitl`.
#[derive(Debug, Clone, Default)]
pub struct SitlOptions {
    pub seed: u64,
    /// End after this much simulated time, s (default: scenario.timeout_s).
    pub timeout_s: Option<f64>,
    /// Stop publishing camera frames after this much simulated time, s (a camera failure,
    /// for tests of the daemon's failsafes).
    pub camera_stop_s: Option<f64>,
    pub progress: bool,
    pub log_path: Option<std::path::PathBuf>,
    /// Port of a live Foxglove view (with the log).
    pub live_port: Option<u16>,
}

/// Sim time the process keeps running (heartbeats, telemetry) after the vehicle has landed
/// and disarmed, ns.
const LINGER_AFTER_LANDING_NS: u64 = 1_500_000_000;

/// Runs the vehicle until it has landed and disarmed (and [`LINGER_AFTER_LANDING_NS`] more),
/// the timeout, or a signal.
pub fn run(loaded: &LoadedConfig, options: &SitlOptions, stop: &StopToken) -> Result<Summary> {
    let mut builtin = BuiltinRun::setup(loaded, options)?;
    let reason = loop {
        if let Some(reason) = builtin.step(stop)? {
            break reason;
        }
    };
    builtin.finish(reason)
}

/// The running simulated vehicle: what [`run`] sets up, steps and scores.
// Fields drop in the order declared: the reverse of the order they are made in, as the
// locals of one function would.
#[derive(Debug)]
struct BuiltinRun<'a> {
    slips: u64,
    slipped_ns: u64,
    wall0: Instant,
    start_ns: u64,
    airborne: bool,
    touchdown_at: Option<sim::VehicleState>,
    pending_obs: BTreeMap<u64, PadObservation>,
    truths: BTreeMap<u64, (Truth, bool)>,
    scorer: Scorer,
    sequence: u64,
    next_frame_ns: u64,
    frame_period_ns: u64,
    period_s: f64,
    timeout_s: f64,
    bar: indicatif::ProgressBar,
    log: Option<RunLog>,
    events: bus::MessageSubscriber<DaemonEvent>,
    tracks: bus::MessageSubscriber<TrackState>,
    observations: bus::MessageSubscriber<PadObservation>,
    frames: bus::FramePublisher,
    /// The bus connection, open as long as its ports above.
    _bus: bus::Bus,
    link: VehicleLink,
    vehicle: sim::Simulator,
    renderer: render::Renderer,
    /// The pad's template, kept for the run as the renderer's source.
    _template: PadTemplate,
    camera: CameraModel,
    episode: Episode,
    config: &'a Config,
    options: &'a SitlOptions,
}

impl<'a> BuiltinRun<'a> {
    /// Samples the episode, starts the vehicle, opens its MAVLink port, the bus and the log.
    fn setup(loaded: &'a LoadedConfig, options: &'a SitlOptions) -> Result<Self> {
        let config = &loaded.config;
        let sitl = &config.sitl;
        sitl.validate()?;
        let episode = config.scenario.sample(options.seed);
        let camera = config.camera;
        let template = config.pad.load_template(&loaded.base_dir())?;
        let renderer = episode::renderer_for(config, &template)?;
        let vehicle = episode::start_vehicle(config, &episode)?;
        let link = VehicleLink::bind(&sitl.mavlink).with_context(|| {
            format!(
                "opening the simulated PX4's MAVLink port {}",
                sitl.mavlink.bind
            )
        })?;
        let bus = bus::Bus::open_namespaced("touchdown-sim", &sitl.bus_prefix)
            .context("opening the iceoryx2 bus")?;
        let (w, h) = (camera.width_px, camera.height_px);
        let frames =
            bus.frame_publisher(bus::CAMERA, w, h, PixelFormat::Gray8.bytes_per_pixel())?;
        let observations = bus.message_subscriber::<PadObservation>(bus::OBSERVATIONS)?;
        let tracks = bus.message_subscriber::<TrackState>(bus::TRACK)?;
        let events = bus.message_subscriber::<DaemonEvent>(bus::EVENTS)?;
        let mut log = match &options.log_path {
            Some(path) => Some(RunLog::create(
                path,
                config,
                "sim --sitl",
                Some(options.seed),
                options.live_port,
            )?),
            None => None,
        };
        if let Some(log) = log.as_mut() {
            log.scene(config, &episode);
        }
        tracing::info!(
            bind = %link.local_addr(),
            remote = %sitl.mavlink.remote,
            "simulated PX4 up"
        );

        let bar = if options.progress {
            indicatif::ProgressBar::new_spinner()
        } else {
            indicatif::ProgressBar::hidden()
        };
        let timeout_s = options.timeout_s.unwrap_or(config.scenario.timeout_s);
        let period_ns = vehicle.physics_period_ns();
        let period_s = period_ns as f64 * 1e-9;
        let frame_period_ns = (1e9 / camera.rate_hz).round() as u64;
        let next_frame_ns = vehicle.time_ns();
        let sequence = 0u64;
        let scorer = Scorer::default();
        // Ground truth of recent frames by capture time, to score what the daemon publishes.
        let truths: BTreeMap<u64, (Truth, bool)> = BTreeMap::new();
        let pending_obs: BTreeMap<u64, PadObservation> = BTreeMap::new();
        let touchdown_at = None;
        let airborne = !vehicle.state().landed;
        let start_ns = vehicle.time_ns();
        let wall0 = Instant::now();
        // Simulated time given up when the process fell behind the clock (starved of CPU): the
        // simulation slows down rather than racing to catch up, which would let simulated time
        // pass with no setpoints arriving (a false offboard loss) and frames come in bursts.
        let slipped_ns = 0u64;
        let slips = 0u64;
        Ok(Self {
            slips,
            slipped_ns,
            wall0,
            start_ns,
            airborne,
            touchdown_at,
            pending_obs,
            truths,
            scorer,
            sequence,
            next_frame_ns,
            frame_period_ns,
            period_s,
            timeout_s,
            bar,
            log,
            events,
            tracks,
            observations,
            frames,
            _bus: bus,
            link,
            vehicle,
            renderer,
            _template: template,
            camera,
            episode,
            config,
            options,
        })
    }

    /// One pass: paced to the clock, a frame when due, a physics step. Some: why the run ends.
    fn step(&mut self, stop: &StopToken) -> Result<Option<String>> {
        if stop.is_stopped() {
            return Ok(Some("stopped by a signal".to_string()));
        }
        let t_ns = self.vehicle.time_ns();
        if (t_ns - self.start_ns) as f64 * 1e-9 >= self.timeout_s {
            return Ok(Some("timed out".to_string()));
        }
        // Real time (times the speed factor): wait while the simulation is ahead of the clock.
        let due_ns = self.due_ns(t_ns);
        if t_ns > due_ns {
            self.link.poll(&mut self.vehicle);
            let ahead =
                Duration::from_nanos(((t_ns - due_ns) as f64 / self.config.sitl.speed) as u64);
            std::thread::sleep(ahead.min(Duration::from_micros(500)));
            return Ok(None);
        }
        for event in self.link.poll(&mut self.vehicle) {
            tracing::debug!("mavlink: {event:?}");
        }
        if t_ns >= self.next_frame_ns {
            self.next_frame_ns += self.frame_period_ns;
            let camera_on = self
                .options
                .camera_stop_s
                .is_none_or(|s| ((t_ns - self.start_ns) as f64 * 1e-9) < s);
            if camera_on {
                self.publish_frame(t_ns)?;
            }
        }
        self.step_vehicle();
        // What the daemon made of the frames.
        self.score_daemon();
        // Linger after the landing so that clients see the disarmed heartbeat (1 Hz), as a
        // real PX4 SITL would still be there to send it.
        if self
            .touchdown_at
            .is_some_and(|s| t_ns >= s.t_ns + LINGER_AFTER_LANDING_NS)
        {
            return Ok(Some("landed".to_string()));
        }
        if self.sequence.is_multiple_of(10) {
            self.show_progress(t_ns);
        }
        Ok(None)
    }

    /// The simulated time the clock says is due, ns; a lag past [`MAX_LAG_NS`] is given up.
    fn due_ns(&mut self, t_ns: u64) -> u64 {
        let sitl = &self.config.sitl;
        let mut due_ns = (self.start_ns
            + (self.wall0.elapsed().as_nanos() as f64 * sitl.speed) as u64)
            .saturating_sub(self.slipped_ns);
        if due_ns > t_ns + MAX_LAG_NS {
            let lag = due_ns - t_ns;
            self.slipped_ns += lag;
            due_ns = t_ns;
            self.slips += 1;
            let slips = self.slips;
            if slips == 1 || slips.is_power_of_two() {
                tracing::warn!(
                    "the simulation fell {:.0} ms behind real time (starved of CPU): it slows down instead of catching up ({slips} times so far)",
                    lag as f64 * 1e-6
                );
            }
        }
        due_ns
    }

    /// Renders the camera frame at `t_ns` onto the bus and keeps its ground truth.
    fn publish_frame(&mut self, t_ns: u64) -> Result<()> {
        let (w, h) = (self.camera.width_px, self.camera.height_px);
        let sequence = self.sequence;
        let state = self.vehicle.state();
        let pad = self.episode.pad_at(t_ns as f64 * 1e-9);
        let view = episode::view_of(&self.camera, &state, &pad);
        let mut rendered = None;
        let header = bus::FrameHeader::packed(w, h, PixelFormat::Gray8, t_ns, sequence);
        let len = w as usize * h as usize;
        let (renderer, scorer) = (&mut self.renderer, &mut self.scorer);
        // Rendered straight into the shared-memory sample: no copy.
        self.frames
            .publish_with(header, len, |buf: &mut [u8]| {
                let truth = renderer.render(&view, sequence, buf, w as usize)?;
                scorer.rendered(buf, &state);
                rendered = Some(truth);
                Ok::<(), render::RenderError>(())
            })
            .map_err(|e| anyhow::anyhow!("publishing camera frame {sequence}: {e}"))?;
        if let Some(r) = rendered {
            let truth = episode::truth_of(sequence, &state, &pad, &r, self.vehicle.wind_ned_mps());
            keep_truth(&mut self.log, &mut self.truths, t_ns, truth);
        }
        self.sequence += 1;
        Ok(())
    }

    /// One physics step (the deck moved first), its telemetry sent and its events handled.
    fn step_vehicle(&mut self) {
        episode::move_deck(&mut self.vehicle, &self.episode, self.airborne);
        self.vehicle.step(self.period_s);
        self.link.publish_telemetry(&self.vehicle);
        for e in self.vehicle.drain_events() {
            tracing::info!("vehicle: {}", e.what);
            if let Some(log) = self.log.as_mut() {
                log.sim_event(&e);
            }
            self.scorer.fcu_event(&e);
            match e.kind {
                SimEventKind::Takeoff => self.airborne = true,
                SimEventKind::Disarmed { .. } if self.airborne && self.touchdown_at.is_none() => {
                    let state = self.vehicle.state();
                    if state.landed || state.on_ground_contact {
                        self.touchdown_at = Some(state);
                    }
                }
                _ => {}
            }
        }
    }

    /// Scores the tracks and observations the daemon published, and follows its phases.
    fn score_daemon(&mut self) {
        score_daemon_outputs(
            &mut self.observations,
            &mut self.tracks,
            &mut self.truths,
            &mut self.pending_obs,
            &mut self.scorer,
        );
        while let Ok(Some(e)) = self.events.receive() {
            if let DaemonEvent::Phase(p) = e {
                self.scorer.phase(&p);
            }
        }
    }

    /// The progress spinner's line: simulated time, mode and height.
    fn show_progress(&self, t_ns: u64) {
        let s = self.vehicle.state();
        self.bar.set_message(format!(
            "t {:5.1} s  {:?}  height {:4.2} m",
            t_ns as f64 * 1e-9,
            s.mode,
            -s.position_ned_m[2]
        ));
        self.bar.tick();
    }

    /// After the loop: the landing scored, the slow-downs reported, the log finished.
    fn finish(self, reason: String) -> Result<Summary> {
        let config = self.config;
        let options = self.options;
        let sitl = &config.sitl;
        self.bar.finish_and_clear();
        let mut summary = self.scorer.finish(
            options.seed,
            reason,
            self.touchdown_at,
            self.vehicle.state(),
            &self.episode,
            config.detector.symmetry_deg,
        );
        summary.wall_s = self.wall0.elapsed().as_secs_f64();
        let (slips, slipped_ns) = (self.slips, self.slipped_ns);
        if slips > 0 {
            summary.fcu_events.push((
                self.vehicle.time_ns() as f64 * 1e-9,
                format!(
                    "the simulation fell behind real time {slips} times and slowed down by {:.2} s in all",
                    slipped_ns as f64 * 1e-9 / sitl.speed
                ),
            ));
        }
        summary.log = options.log_path.clone();
        // A log that cannot be finished (a full disk) loses nothing else: the summary says why.
        if let Some(log) = self.log {
            summary.log_error = log.finish_reporting(&summary).1;
        }
        Ok(summary)
    }
}

/// Logs a frame's ground truth and keeps it (the last 64 frames) for scoring the daemon's
/// track of that frame when it comes.
pub(crate) fn keep_truth(
    log: &mut Option<RunLog>,
    truths: &mut BTreeMap<u64, (Truth, bool)>,
    t_ns: u64,
    truth: Truth,
) {
    if let Some(log) = log.as_mut() {
        log.truth(&truth);
    }
    truths.insert(t_ns, (truth, false));
    while truths.len() > 64 {
        truths.pop_first();
    }
}

/// Scores what the daemon published on the bus: each track against the truth of its frame
/// (once), with the observation of the same frame if it came.
pub(crate) fn score_daemon_outputs(
    observations: &mut bus::MessageSubscriber<PadObservation>,
    tracks: &mut bus::MessageSubscriber<TrackState>,
    truths: &mut BTreeMap<u64, (Truth, bool)>,
    pending_obs: &mut BTreeMap<u64, PadObservation>,
    scorer: &mut Scorer,
) {
    while let Ok(Some(o)) = observations.receive() {
        pending_obs.insert(o.t_ns, o);
    }
    while let Ok(Some(track)) = tracks.receive() {
        if let Some((truth, scored)) = truths.get_mut(&track.t_ns)
            && !*scored
        {
            let obs = pending_obs.remove(&track.t_ns);
            scorer.scored(truth, true, obs.as_ref(), &track);
            *scored = true;
        }
        pending_obs.retain(|t, _| *t > track.t_ns);
    }
}
