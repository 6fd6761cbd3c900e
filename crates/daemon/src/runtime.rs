//! `touchdown daemon`: the flight companion. Camera frames from iceoryx2 → detect → track →
//! control → MAVLink to the flight controller, the same pipeline as the simulator's lockstep
//! mode. It cannot tell the simulator (`touchdown sim --sitl`) from a real vehicle.
//!
//! Time: the pipeline runs on the frames' capture clock. Between frames (the camera stalled)
//! the daemon steps the controller on that same clock, advanced by the time elapsed since the
//! last frame arrived, so that "no frame for 2 s" means 2 s whatever the camera's time base is.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use detect::{Frame, PadTemplate};
use mavlink_link::{LandingTarget, Link, LinkEvent, OutputMode, PositionTarget, Request};
use msgs::{
    Command, DaemonEvent, LandedState, Phase, PhaseEvent, Telemetry, TrackState, TrackStatus,
};
use serde::{Deserialize, Serialize};

use config::{Config, Engage, LoadedConfig};
use flight::StopToken;
use flight::pipeline::{FrameInput, Pipeline};
use flight::runlog::RunLog;
use flight::stats::{percentile, proc_status_mb};

/// Command-line options of `touchdown daemon`.
#[derive(Debug, Clone, Default)]
pub struct DaemonOptions {
    /// Exit after one landing (or abort, or yield) instead of waiting for the next flight.
    pub once: bool,
    /// Exit after this long without a landing, s.
    pub timeout_s: Option<f64>,
    /// Where the MCAP log goes (None: no log).
    pub log_path: Option<PathBuf>,
    /// Port of a live Foxglove view (with the log).
    pub live_port: Option<u16>,
}

/// How a daemon run went, printed at exit.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct DaemonSummary {
    pub frames: u64,
    /// Frames whose header or bytes were unusable (counted, skipped).
    pub bad_frames: u64,
    pub detections: u64,
    pub landed: bool,
    pub phase: Option<Phase>,
    /// Why the run ended.
    pub reason: String,
    pub phases: Vec<(f64, Phase, String)>,
    pub link_events: Vec<String>,
    pub latency: LatencyStats,
    /// Peak resident memory of the process (VmHWM), MB: includes the pages of the shared
    /// libraries it maps (OpenCV and its dependencies), which other processes share.
    pub max_rss_mb: f64,
    /// At exit: resident memory that is the process's own (heap, stacks, anonymous maps), MB.
    pub rss_anon_mb: f64,
    /// At exit: resident file-backed pages (shared libraries, the shared-memory frames), MB.
    pub rss_file_mb: f64,
    /// At exit: resident shared memory (the iceoryx2 segments it has mapped), MB.
    pub rss_shmem_mb: f64,
    /// The log file, if any.
    pub log: Option<PathBuf>,
    /// What the daemon saw and did not act on, and what it warned about: impostor frames,
    /// other commanders, unconfirmed mode claims, ignored "on the ground" claims, missing
    /// FCU or camera.
    #[serde(default)]
    pub trust: TrustStats,
    #[serde(default)]
    pub warnings: Vec<String>,
    /// Why the log could not be written in full (a full disk: the OS's reason and the file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_error: Option<String>,
}

/// Claims the daemon did not believe, counted.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct TrustStats {
    /// Frames with the FCU's system id from another address than the FCU's (ignored).
    pub impostor_frames: u64,
    /// Commands and setpoints for the vehicle from other systems seen on the link.
    pub other_commander_messages: u64,
    /// Heartbeats whose mode change (or disarm) the next heartbeat contradicted (ignored).
    pub unconfirmed_mode_claims: u64,
    /// Frames on which the FCU's "on the ground" was ignored: the pad's size said higher.
    pub ignored_ground_claim_frames: u64,
}

/// Warnings about what the daemon waits for or shares the vehicle with: said once (then
/// again every `REPEAT`), never silently.
#[derive(Debug, Default)]
struct Watch {
    no_heartbeat_warned: Option<Instant>,
    no_frame_warned: Option<Instant>,
    second_commander_warned: bool,
    ground_claim_ignored: bool,
    last_check: Option<Instant>,
}

impl Watch {
    const FIRST: Duration = Duration::from_secs(5);
    const REPEAT: Duration = Duration::from_secs(30);

    /// Whether a "still waiting" warning is due (`warned`: when it was last said; set when
    /// due).
    fn due(started: Instant, warned: &mut Option<Instant>, now: Instant) -> bool {
        let due = match *warned {
            None => now.duration_since(started) >= Self::FIRST,
            Some(at) => now.duration_since(at) >= Self::REPEAT,
        };
        if due {
            *warned = Some(now);
        }
        due
    }
}

/// Where a frame's time goes between the camera's publish and the setpoint leaving.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct LatencyStats {
    pub samples: u64,
    /// Frame publish → the daemon holds it (shared memory hop + polling), median ms.
    pub transport_median_ms: f64,
    /// detect → track → control, median ms.
    pub pipeline_median_ms: f64,
    /// Handing the command to the link (the setpoint is sent at once), median ms.
    pub send_median_ms: f64,
    /// Publish → setpoint sent minus the pipeline's time: what the daemon adds, median and
    /// 95th percentile, ms.
    pub overhead_median_ms: f64,
    pub overhead_p95_ms: f64,
}

/// Runs the daemon until the vehicle has landed (with `once`), a signal, or the timeout.
pub fn run(
    loaded: &LoadedConfig,
    options: &DaemonOptions,
    stop: &StopToken,
) -> Result<DaemonSummary> {
    let mut daemon = Daemon::setup(loaded, options)?;
    let end_reason = loop {
        if let Some(reason) = daemon.step(stop)? {
            break reason;
        }
    };
    daemon.finish(end_reason)
}

/// What one pass of the loop decided: the run's phase, its change (if any), the telemetry.
type PhaseOutput = (Phase, Option<PhaseEvent>, Telemetry);

/// The running daemon: what [`run`] sets up, steps and sums up.
// Fields drop in the order declared: the reverse of the order they are made in, as the
// locals of one function would.
#[derive(Debug)]
struct Daemon<'a> {
    watch: Watch,
    was_armed: bool,
    latency: LatencySamples,
    tick: Duration,
    last_tick: Instant,
    refused: Option<String>,
    clock: FrameClock,
    precland: PrecisionLanding,
    actor: Actor,
    summary: DaemonSummary,
    started: Instant,
    log: Option<RunLog>,
    events: bus::MessagePublisher<DaemonEvent>,
    commands: bus::MessagePublisher<Command>,
    tracks: bus::MessagePublisher<TrackState>,
    observations: bus::MessagePublisher<msgs::PadObservation>,
    frames: bus::FrameSubscriber,
    /// The bus connection, open as long as its ports above.
    _bus: bus::Bus,
    link: Link,
    pipeline: Pipeline,
    template: PadTemplate,
    config: &'a Config,
    options: &'a DaemonOptions,
}

impl<'a> Daemon<'a> {
    /// Opens the pipeline, the link, the bus and the log (and arms, with link.allow_arming).
    fn setup(loaded: &'a LoadedConfig, options: &'a DaemonOptions) -> Result<Self> {
        let config = &loaded.config;
        let template = config.pad.load_template(&loaded.base_dir())?;
        let pipeline = Pipeline::new(config, &template)?;
        let link = Link::connect(&config.link)
            .with_context(|| format!("opening the MAVLink link {}", config.link.url))?;
        let bus = bus::Bus::open_namespaced("touchdown-daemon", &config.daemon.bus_prefix)
            .context("opening the iceoryx2 bus")?;
        let frames = bus.frame_subscriber(bus::CAMERA)?;
        let observations = bus.message_publisher::<msgs::PadObservation>(bus::OBSERVATIONS)?;
        let tracks = bus.message_publisher::<TrackState>(bus::TRACK)?;
        let commands = bus.message_publisher::<Command>(bus::COMMANDS)?;
        let events = bus.message_publisher::<DaemonEvent>(bus::EVENTS)?;
        let log = match &options.log_path {
            Some(path) => Some(RunLog::create(
                path,
                config,
                "daemon",
                None,
                options.live_port,
            )?),
            None => None,
        };
        tracing::info!(link = %config.link.url, "daemon running");

        let started = Instant::now();
        let summary = DaemonSummary {
            log: options.log_path.clone(),
            ..DaemonSummary::default()
        };
        let actor = Actor::new(config);
        let precland = PrecisionLanding::default();
        let clock = FrameClock::starting_at(started);
        let refused: Option<String> = None;
        let last_tick = Instant::now();
        let tick = Duration::from_secs_f64(1.0 / config.daemon.tick_hz);
        let latency = LatencySamples::default();
        let was_armed = false;
        let watch = Watch::default();
        // Normally the pilot arms. With link.allow_arming the daemon arms the vehicle itself.
        if config.link.allow_arming {
            link.request(Request::Arm);
        }
        Ok(Self {
            watch,
            was_armed,
            latency,
            tick,
            last_tick,
            refused,
            clock,
            precland,
            actor,
            summary,
            started,
            log,
            events,
            commands,
            tracks,
            observations,
            frames,
            _bus: bus,
            link,
            pipeline,
            template,
            config,
            options,
        })
    }

    /// One pass of the loop: link events, watch, a frame or a tick. Some: why the run ends.
    fn step(&mut self, stop: &StopToken) -> Result<Option<String>> {
        if stop.is_stopped() {
            return Ok(Some("stopped by a signal".to_string()));
        }
        if self
            .options
            .timeout_s
            .is_some_and(|t| self.started.elapsed().as_secs_f64() > t)
        {
            return Ok(Some("timed out".to_string()));
        }
        self.drain_link_events();
        if let Some(reason) = &self.refused {
            return Ok(Some(format!("refused to fly: {reason}")));
        }
        // What the daemon waits for or shares the vehicle with: looked at once a second, not
        // at every poll of the loop.
        self.watch_the_vehicle();
        // The newest frame: after a slow step, older frames are stale and skipped.
        let received = self.frames.receive_latest();
        let phase_output = match received {
            Err(e) => {
                self.summary.bad_frames += 1;
                tracing::warn!("camera frame rejected: {e}");
                None
            }
            Ok(Some(sample)) => self.on_frame(sample),
            Ok(None) => self.between_frames(),
        };
        let Some((phase, event, telemetry)) = phase_output else {
            return Ok(None);
        };
        self.on_phase(phase, event, telemetry)
    }

    /// The link's events: each to the log, the summary and the bus; notes results, refusals.
    fn drain_link_events(&mut self) {
        for event in self.link.drain_events() {
            if let LinkEvent::CommandResult { id, .. } = &event
                && self.actor.pending == Some(*id)
            {
                self.actor.pending = None;
            }
            if let LinkEvent::AutopilotRefused { reason } = &event {
                self.refused = Some(reason.clone());
            }
            let text = describe_link_event(&event);
            tracing::info!("link: {text}");
            self.summary.link_events.push(text.clone());
            let _ = self
                .events
                .publish(&DaemonEvent::Link { what: text.clone() });
            if let Some(log) = &mut self.log {
                log.event(
                    self.clock.now_ns(Instant::now()).unwrap_or(0),
                    "link",
                    &text,
                );
            }
        }
    }
    /// Warns of a missing heartbeat or camera, or a second commander (once a second at most).
    fn watch_the_vehicle(&mut self) {
        let config = self.config;
        let now = Instant::now();
        if self
            .watch
            .last_check
            .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1))
        {
            self.watch.last_check = Some(now);
            let waited_s = now.duration_since(self.started).as_secs_f64();
            if self.link.telemetry().heartbeat.is_none()
                && Watch::due(self.started, &mut self.watch.no_heartbeat_warned, now)
            {
                warn(
                    &mut self.summary,
                    format!(
                        "no heartbeat from the flight controller on {} after {waited_s:.0} s: is the autopilot running and sending MAVLink to this address?",
                        config.link.url,
                    ),
                );
            }
            if self.summary.frames == 0
                && self.summary.bad_frames == 0
                && Watch::due(self.started, &mut self.watch.no_frame_warned, now)
            {
                warn(
                    &mut self.summary,
                    format!(
                        "no camera frame on {} after {waited_s:.0} s: is the camera (touchdown camera, or sim --sitl) running with daemon.bus_prefix = \"{}\"?",
                        self.frames.service_name(),
                        config.daemon.bus_prefix
                    ),
                );
            }
            // Two daemons on one bus command one vehicle: each fights the other.
            let writers = self.commands.publishers();
            if !self.watch.second_commander_warned && writers > 1 {
                self.watch.second_commander_warned = true;
                warn(
                    &mut self.summary,
                    format!(
                        "{} publishers of {} on the bus: another daemon shares this camera and probably this vehicle; two commanders fight, stop one (or give each its own daemon.bus_prefix)",
                        writers,
                        self.commands.service_name()
                    ),
                );
            }
        }
    }

    /// A camera frame through the pipeline and out. None: the frame was unusable (skipped).
    fn on_frame(&mut self, sample: bus::Frame) -> Option<PhaseOutput> {
        let config = self.config;
        let arrived = Instant::now();
        let header = *sample.header();
        self.clock.on_frame(header.t_ns, arrived);
        let telemetry = self.link.snapshot(header.t_ns);
        let frame = match Frame::new(
            sample.pixels(),
            header.width_px,
            header.height_px,
            header.stride_bytes as usize,
            sample.format(),
        ) {
            Ok(f) => f,
            Err(e) => {
                self.summary.bad_frames += 1;
                tracing::warn!("camera frame {} unusable: {e}", header.sequence);
                return None;
            }
        };
        let input = FrameInput {
            t_ns: header.t_ns,
            sequence: header.sequence,
            telemetry,
        };
        let t0 = Instant::now();
        let mut result = self.pipeline.on_frame(&frame, &input);
        let t1 = Instant::now();
        let ignored = result.diagnostics.ground_claim_ignored;
        if ignored {
            self.summary.trust.ignored_ground_claim_frames += 1;
            if !self.watch.ground_claim_ignored {
                let text = format!(
                    "the FCU says \"on the ground\" but the pad's size puts the vehicle {:.2} m up: not believed",
                    result.diagnostics.height_vision_m.unwrap_or(f64::NAN)
                );
                warn(&mut self.summary, text);
            }
        }
        self.watch.ground_claim_ignored = ignored;
        self.actor.act(
            &self.link,
            &result.command,
            &telemetry,
            &result.track,
            Some(&result.diagnostics),
            config,
        );
        if self.actor.output == OutputMode::LandingTarget {
            // The autopilot flies the landing: its progress is the run's phase.
            result.event = self
                .precland
                .step(&self.link, config, &telemetry, &result.track);
            result.phase = self.precland.phase;
        }
        let t2 = Instant::now();
        self.summary.frames += 1;
        self.summary.detections += u64::from(result.observation.is_some());
        self.latency.push(
            bus::monotonic_ns().saturating_sub(header.published_mono_ns),
            arrived,
            t0,
            t1,
            t2,
        );
        if let Some(o) = &result.observation {
            let _ = self.observations.publish(o);
        }
        let _ = self.tracks.publish(&result.track);
        let _ = self.commands.publish(&result.command);
        if let Some(log) = &mut self.log {
            log.frame(&frame, &input, &result);
        }
        drop(sample);
        Some((result.phase, result.event.clone(), telemetry))
    }

    /// No new frame: a controller tick when one is due, else a short sleep (None).
    fn between_frames(&mut self) -> Option<PhaseOutput> {
        let config = self.config;
        let now = Instant::now();
        match self.clock.now_ns(now) {
            Some(t_ns) if now.duration_since(self.last_tick) >= self.tick => {
                self.last_tick = now;
                let telemetry = self.link.snapshot(t_ns);
                let out = self.pipeline.on_tick(t_ns, &telemetry);
                let track = self
                    .pipeline
                    .last_track()
                    .unwrap_or_else(|| flight::pipeline::uninitialised_track(t_ns));
                // Between frames the track is old news: no new position target.
                self.actor
                    .act(&self.link, &out.command, &telemetry, &track, None, config);
                if out.command != Command::None {
                    let _ = self.commands.publish(&out.command);
                }
                if let Some(log) = &mut self.log {
                    log.tick(t_ns, &telemetry, &out);
                }
                if self.actor.output == OutputMode::LandingTarget {
                    let event = self.precland.step(&self.link, config, &telemetry, &track);
                    Some((self.precland.phase, event, telemetry))
                } else {
                    Some((out.phase, out.event, telemetry))
                }
            }
            _ => {
                // Nothing to do: poll again soon (well under a millisecond, so
                // that polling adds little to the frame's latency).
                std::thread::sleep(Duration::from_micros(200));
                None
            }
        }
    }

    /// The pass's phase: told, the end (with `once`), or a new flight. Some: why the run ends.
    fn on_phase(
        &mut self,
        phase: Phase,
        event: Option<PhaseEvent>,
        telemetry: Telemetry,
    ) -> Result<Option<String>> {
        let config = self.config;
        if let Some(e) = &event {
            tracing::info!("phase {:?} → {:?}: {}", e.from, e.to, e.reason);
            // Seconds since the daemon started: frame times may count from the machine's boot.
            self.summary
                .phases
                .push((self.clock.since_start_s(e.t_ns), e.to, e.reason.clone()));
            let _ = self.events.publish(&DaemonEvent::Phase(e.clone()));
        }
        self.summary.phase = Some(phase);
        let finished = match phase {
            Phase::Landed => !telemetry.armed || telemetry.landed == LandedState::OnGround,
            Phase::Aborted | Phase::Yielded => true,
            _ => false,
        };
        if finished && self.options.once {
            self.summary.landed = phase == Phase::Landed;
            return Ok(Some(
                format!("{phase:?}: {}", last_reason(&self.summary.phases)).to_lowercase(),
            ));
        }
        // A new flight (disarmed after one, then armed again) starts from a fresh pipeline.
        if self.was_armed && !telemetry.armed && phase != Phase::Idle {
            tracing::info!("vehicle disarmed: ready for the next flight");
            self.summary.landed |= phase == Phase::Landed;
            self.pipeline = Pipeline::new(config, &self.template)?;
            self.actor = Actor::new(config);
            self.precland = PrecisionLanding::default();
        }
        self.was_armed = telemetry.armed;
        Ok(None)
    }

    /// After the loop: the last request awaited, the summary filled in, log and link closed.
    fn finish(mut self, end_reason: String) -> Result<DaemonSummary> {
        self.link.stop_stream();
        // A land (hold, RTL) just asked for must reach the FCU before the link closes: wait for
        // its result, as long as its retries can take.
        self.wait_for_pending();
        let summary = &mut self.summary;
        summary.reason = end_reason;
        let rx = self.link.stats().rx;
        summary.trust.impostor_frames = rx.impostor;
        summary.trust.other_commander_messages = rx.other_commander_messages;
        summary.trust.unconfirmed_mode_claims = rx.unconfirmed_mode_claims;
        summary.latency = self.latency.stats();
        summary.max_rss_mb = proc_status_mb("VmHWM:").unwrap_or(f64::NAN);
        summary.rss_anon_mb = proc_status_mb("RssAnon:").unwrap_or(f64::NAN);
        summary.rss_file_mb = proc_status_mb("RssFile:").unwrap_or(f64::NAN);
        summary.rss_shmem_mb = proc_status_mb("RssShmem:").unwrap_or(f64::NAN);
        // A log that cannot be finished (a full disk) loses nothing else: the summary says why.
        if let Some(log) = self.log {
            summary.log_error = log.finish_reporting(&*summary).1;
        }
        self.link.close();
        if let Some(reason) = self.refused {
            anyhow::bail!("{reason} (the daemon commanded nothing)");
        }
        Ok(self.summary)
    }

    /// Waits for the result of the pending mode request (land, hold, RTL), if there is one.
    fn wait_for_pending(&mut self) {
        let config = self.config;
        if let Some(id) = self.actor.pending {
            let attempts = f64::from(config.link.command_retries + 1);
            let deadline = Instant::now()
                + Duration::from_secs_f64(config.link.command_timeout_s * attempts + 0.5);
            'wait: while Instant::now() < deadline {
                for event in self.link.drain_events() {
                    let text = describe_link_event(&event);
                    self.summary.link_events.push(text.clone());
                    if matches!(&event, LinkEvent::CommandResult { id: done, .. } if *done == id) {
                        tracing::info!("link: {text}");
                        break 'wait;
                    }
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    }
}

/// Turns the pipeline's commands into MAVLink: velocity commands stream (PX4 wants a steady
/// stream), mode commands are sent once, and nothing is sent unless engaged.
#[derive(Debug)]
struct Actor {
    previous: Command,
    offboard_requested: bool,
    streaming: bool,
    output: OutputMode,
    engage: Engage,
    /// The last mode request (land, hold, RTL), until its result is known: the daemon does not
    /// exit with it unsent.
    pending: Option<mavlink_link::RequestId>,
    /// Position-setpoint output: the last target made from a frame, and when.
    last_target: Option<(u64, PositionTarget)>,
}

/// Position-setpoint output: how long the last target from a frame stands in for new ones
/// while the pad is out of view, ns.
const TARGET_HOLD_NS: u64 = 3_000_000_000;

impl Actor {
    fn new(config: &Config) -> Self {
        Self {
            previous: Command::None,
            offboard_requested: false,
            streaming: false,
            output: config.link.output,
            engage: config.daemon.engage,
            pending: None,
            last_target: None,
        }
    }

    /// The position target for velocity command `v` in position-setpoint output: the pad's
    /// position in the FCU's local frame, from this frame's view (`diagnostics`), or the last
    /// one; with the pad's velocity in the FCU's frame as feed-forward (for a static pad, the
    /// bias of the FCU's velocity estimate, without which its position loop settles off the
    /// target by bias / MPC_XY_P). None: fly `v` as a velocity.
    fn position_target(
        &mut self,
        v: &msgs::VelocityCommand,
        tel: &Telemetry,
        diagnostics: Option<&control::Diagnostics>,
    ) -> Option<PositionTarget> {
        let here = tel.position_ned_m?;
        let pad_velocity = diagnostics
            .and_then(|d| d.pad_velocity_ned_mps)
            .unwrap_or([0.0, 0.0]);
        if let Some(offset) = diagnostics.and_then(|d| d.pad_offset_body_m) {
            let (sy, cy) = tel.yaw_rad.sin_cos();
            let target = PositionTarget {
                position_ned_m: [
                    here[0] + cy * offset[0] - sy * offset[1],
                    here[1] + sy * offset[0] + cy * offset[1],
                    here[2],
                ],
                velocity_ned_mps: [pad_velocity[0], pad_velocity[1], v.vz_mps],
                yaw_rate_radps: v.yaw_rate_radps,
            };
            self.last_target = Some((tel.t_ns, target));
            return Some(target);
        }
        // Out of view: the last target stands (the pad does not move in the FCU's frame: its
        // position estimate follows GPS; only its velocity estimate is biased, which the
        // feed-forward carries on cancelling).
        let (t0, last) = self.last_target?;
        if tel.t_ns.saturating_sub(t0) > TARGET_HOLD_NS {
            return None;
        }
        Some(PositionTarget {
            position_ned_m: [last.position_ned_m[0], last.position_ned_m[1], here[2]],
            velocity_ned_mps: [pad_velocity[0], pad_velocity[1], v.vz_mps],
            yaw_rate_radps: v.yaw_rate_radps,
        })
    }

    fn act(
        &mut self,
        link: &Link,
        command: &Command,
        telemetry: &Telemetry,
        track: &TrackState,
        diagnostics: Option<&control::Diagnostics>,
        config: &Config,
    ) {
        if self.output == OutputMode::LandingTarget {
            // The autopilot lands by itself: it gets the pad's direction and distance only.
            if track.status == TrackStatus::Locked
                && let Some(target) = landing_target(config, track, telemetry)
            {
                link.send_landing_target(&target);
            }
            return;
        }
        match *command {
            Command::Velocity(v) if telemetry.armed => {
                let target = (self.output == OutputMode::PositionSetpoints)
                    .then(|| self.position_target(&v, telemetry, diagnostics))
                    .flatten();
                match target {
                    Some(t) => link.set_position(t),
                    None => link.set_velocity(v),
                }
                self.streaming = true;
                let pad_locked = track.status == TrackStatus::Locked;
                if self.engage == Engage::RequestOffboard
                    && !self.offboard_requested
                    && !telemetry.offboard
                    && pad_locked
                    && telemetry.landed != LandedState::OnGround
                    && matches!(self.previous, Command::Velocity(_))
                {
                    // PX4 takes offboard only with a stream running: this goes with the
                    // second setpoint.
                    link.request(Request::Offboard);
                    self.offboard_requested = true;
                }
            }
            Command::Velocity(_) | Command::None => self.stop(link),
            Command::Land | Command::Hold | Command::ReturnToLaunch => {
                self.stop(link);
                if self.previous != *command {
                    self.pending = Some(link.request(match command {
                        Command::Land => Request::Land,
                        Command::Hold => Request::Hold,
                        _ => Request::ReturnToLaunch,
                    }));
                }
            }
        }
        self.previous = *command;
    }

    fn stop(&mut self, link: &Link) {
        if self.streaming {
            link.stop_stream();
            self.streaming = false;
        }
    }
}

/// The pad as LANDING_TARGET describes it: the angles of its centre off the optical axis along
/// the image's x (right) and y (down) axes, as PX4's landing-target estimator and ArduPilot's
/// companion precision landing read them (the camera's mounting is the autopilot's parameter:
/// PX4 LTEST_SENS_ROT, ArduPilot PLND_YAW_ALIGN), the distance along the ray from the pad's
/// apparent size, and its angular size. With the vehicle's local position and attitude it
/// also carries the pad's position in the FCU's local NED frame (what PX4's precision landing
/// takes): the ray through the pad's centre, followed down to the pad's height below the camera.
pub fn landing_target(
    config: &Config,
    track: &TrackState,
    telemetry: &Telemetry,
) -> Option<LandingTarget> {
    let camera = &config.camera;
    // The track is in the ideal image: its ray is the pinhole's.
    let [tx, ty, _] = camera.ray_of_ideal_px(track.centre_px);
    let height = control::mapping::vision_height_m(camera, config.pad.side_m, track.width_px)?;
    let distance = height * (1.0 + tx * tx + ty * ty).sqrt();
    let attitude = [telemetry.roll_rad, telemetry.pitch_rad, telemetry.yaw_rad];
    let position_ned_m = telemetry.position_ned_m.and_then(|body| {
        let camera_ned = control::mapping::camera_position_ned(camera, body, attitude);
        control::mapping::ground_point_ned(camera, track.centre_px, attitude, camera_ned, height)
            .map(|p| p.map(|v| v as f32))
    });
    Some(LandingTarget {
        time_usec: track.t_ns / 1000,
        angle_x_rad: tx.atan() as f32,
        angle_y_rad: ty.atan() as f32,
        distance_m: distance as f32,
        size_x_rad: (track.width_px / camera.focal_x_px()).atan() as f32,
        size_y_rad: (track.height_px / camera.focal_y_px()).atan() as f32,
        position_ned_m,
    })
}

/// The autopilot's own precision landing (`link.output = "landing_target"`): the daemon feeds
/// it the pad and, with `engage = "request_offboard"`, asks for the landing once the pad is
/// locked (PX4 AUTO.PRECLAND, ArduPilot LAND); the autopilot flies it. Its progress is the
/// run's phase: Idle → Final (the autopilot is landing) → Landed, or Yielded when the pilot
/// switches away.
#[derive(Debug, Default)]
struct PrecisionLanding {
    phase: Phase,
    locked_frames: u32,
    requested: bool,
    /// When the FCU was last seen out of its landing mode while landing, ns.
    out_of_mode_since_ns: Option<u64>,
}

/// How long the FCU may show another mode while landing before it counts as the pilot's.
const LEFT_LANDING_GRACE_NS: u64 = 1_000_000_000;

impl PrecisionLanding {
    fn step(
        &mut self,
        link: &Link,
        config: &Config,
        tel: &Telemetry,
        track: &TrackState,
    ) -> Option<PhaseEvent> {
        let t = tel.t_ns;
        let next = match self.phase {
            Phase::Idle => {
                self.locked_frames = if track.status == TrackStatus::Locked {
                    self.locked_frames.saturating_add(1)
                } else {
                    0
                };
                let flying = tel.link_ok && tel.armed && tel.landed != LandedState::OnGround;
                if flying && tel.fcu_landing {
                    Some((
                        Phase::Final,
                        "the FCU flies its precision landing on the pad".to_string(),
                    ))
                } else {
                    let wanted = config.daemon.engage == Engage::RequestOffboard
                        && flying
                        && self.locked_frames >= config.control.phases.acquire_locked_frames;
                    if wanted && !self.requested {
                        self.requested = true;
                        tracing::info!("pad locked: asking the FCU for its precision landing");
                        link.request(Request::PrecisionLand);
                    }
                    None
                }
            }
            Phase::Final => {
                if tel.landed == LandedState::OnGround || !tel.armed {
                    Some((Phase::Landed, "touchdown reported by the FCU".to_string()))
                } else if !tel.link_ok {
                    Some((Phase::Yielded, "FCU link lost".to_string()))
                } else if tel.fcu_landing {
                    self.out_of_mode_since_ns = None;
                    None
                } else {
                    let since = *self.out_of_mode_since_ns.get_or_insert(t);
                    (t.saturating_sub(since) >= LEFT_LANDING_GRACE_NS).then(|| {
                        (
                            Phase::Yielded,
                            "the FCU left its landing mode (pilot took over)".to_string(),
                        )
                    })
                }
            }
            _ => None,
        };
        let (to, reason) = next?;
        let event = PhaseEvent {
            t_ns: t,
            from: self.phase,
            to,
            reason,
        };
        self.phase = to;
        Some(event)
    }
}

fn describe_link_event(event: &LinkEvent) -> String {
    match event {
        LinkEvent::Connected {
            autopilot,
            vehicle_type,
        } => format!("connected (autopilot {autopilot}, vehicle type {vehicle_type})"),
        LinkEvent::Lost { silent_s } => format!("FCU link lost (silent for {silent_s:.1} s)"),
        LinkEvent::Regained => "FCU link regained".into(),
        LinkEvent::ModeChanged { from, to } => {
            format!("mode {} → {to}", from.as_deref().unwrap_or("?"))
        }
        LinkEvent::Takeover { mode } => format!("pilot took over (mode {mode})"),
        LinkEvent::Armed => "armed".into(),
        LinkEvent::Disarmed => "disarmed".into(),
        LinkEvent::CommandResult {
            request: Request::MessageInterval { message_id, .. },
            result,
            ..
        } => match result {
            Ok(()) => format!("stream of message {message_id} requested"),
            Err(e) => format!("stream of message {message_id} not granted: {e}"),
        },
        LinkEvent::CommandResult {
            request, result, ..
        } => match result {
            Ok(()) => format!("{request:?} accepted"),
            Err(e) => format!("{request:?} failed: {e}"),
        },
        LinkEvent::StatusText { severity, text } => format!("FCU says ({severity}): {text}"),
        LinkEvent::AutopilotRefused { reason } => format!("refused: {reason}"),
        LinkEvent::TelemetryRequested { messages } => format!(
            "the FCU did not stream {} by itself: asked for them (MAV_CMD_SET_MESSAGE_INTERVAL)",
            messages.join(", ")
        ),
        LinkEvent::TelemetryMissing {
            message,
            consequence,
        } => format!("the FCU sends no {message} although asked: {consequence}"),
        LinkEvent::Impostor {
            from,
            message_id,
            count,
        } => format!(
            "ignored message {message_id} claiming the FCU's ids from {from} (not the FCU's address; {count} so far from there)"
        ),
        LinkEvent::AutopilotMoved { from, to } => {
            format!("the FCU is heard from {to} now (was {from}), after the link was lost")
        }
        LinkEvent::OtherCommander {
            system,
            component,
            message_id,
        } => format!(
            "another commander (system {system}, component {component}) sends message {message_id} to the vehicle on this link"
        ),
        LinkEvent::UnconfirmedModeClaim { claim } => {
            format!("a heartbeat claimed {claim} and the next contradicted it: not acted on")
        }
    }
}

/// A warning for the log and the summary.
fn warn(summary: &mut DaemonSummary, text: String) {
    tracing::warn!("{text}");
    summary.warnings.push(text);
}

fn last_reason(phases: &[(f64, Phase, String)]) -> String {
    phases.last().map(|p| p.2.clone()).unwrap_or_default()
}

/// The frames' clock, continued between frames by the local monotonic clock.
#[derive(Debug)]
struct FrameClock {
    last: Option<(u64, Instant)>,
    /// When the daemon started ...
    started: Instant,
    /// ... on the frames' clock (from the first frame's arrival).
    started_ns: Option<u64>,
}

impl Default for FrameClock {
    fn default() -> Self {
        Self::starting_at(Instant::now())
    }
}

impl FrameClock {
    fn starting_at(started: Instant) -> Self {
        Self {
            last: None,
            started,
            started_ns: None,
        }
    }

    fn on_frame(&mut self, t_ns: u64, arrived: Instant) {
        self.last = Some((t_ns, arrived));
        if self.started_ns.is_none() {
            let since = arrived.duration_since(self.started).as_nanos();
            self.started_ns = Some(t_ns.saturating_sub(u64::try_from(since).unwrap_or(u64::MAX)));
        }
    }

    /// A time on the frames' clock as seconds since the daemon started.
    fn since_start_s(&self, t_ns: u64) -> f64 {
        t_ns.saturating_sub(self.started_ns.unwrap_or(t_ns)) as f64 * 1e-9
    }

    fn now_ns(&self, now: Instant) -> Option<u64> {
        self.last.map(|(t, at)| {
            t.saturating_add(u64::try_from(now.duration_since(at).as_nanos()).unwrap_or(u64::MAX))
        })
    }
}

#[derive(Debug, Default)]
struct LatencySamples {
    transport_ms: Vec<f64>,
    pipeline_ms: Vec<f64>,
    send_ms: Vec<f64>,
    overhead_ms: Vec<f64>,
}

impl LatencySamples {
    fn push(
        &mut self,
        since_publish_ns: u64,
        arrived: Instant,
        t0: Instant,
        t1: Instant,
        t2: Instant,
    ) {
        // `since_publish_ns` was taken after t2: the transport part is what precedes arrival.
        let after_arrival_ns = t2.duration_since(arrived).as_nanos() as f64;
        let total_ms = since_publish_ns as f64 * 1e-6;
        let transport_ms = (total_ms - after_arrival_ns * 1e-6).max(0.0);
        let pipeline_ms = (t1 - t0).as_secs_f64() * 1e3;
        let send_ms = (t2 - t1).as_secs_f64() * 1e3;
        self.transport_ms.push(transport_ms);
        self.pipeline_ms.push(pipeline_ms);
        self.send_ms.push(send_ms);
        self.overhead_ms.push((total_ms - pipeline_ms).max(0.0));
    }

    fn stats(&self) -> LatencyStats {
        LatencyStats {
            samples: self.overhead_ms.len() as u64,
            transport_median_ms: percentile(&self.transport_ms, 50.0),
            pipeline_median_ms: percentile(&self.pipeline_ms, 50.0),
            send_median_ms: percentile(&self.send_ms, 50.0),
            overhead_median_ms: percentile(&self.overhead_ms, 50.0),
            overhead_p95_ms: percentile(&self.overhead_ms, 95.0),
        }
    }
}

/// The run's summary, for a person.
pub fn print_summary(out: &mut impl std::io::Write, s: &DaemonSummary) -> Result<()> {
    writeln!(
        out,
        "daemon stopped: {} ({} frames, {} with the pad, {} unusable)",
        s.reason, s.frames, s.detections, s.bad_frames
    )?;
    if !s.phases.is_empty() {
        writeln!(out, "  phases, s since the daemon started:")?;
    }
    for (t, phase, reason) in &s.phases {
        writeln!(out, "  {t:9.2} s  {phase:?}: {reason}")?;
    }
    for e in &s.link_events {
        writeln!(out, "  link: {e}")?;
    }
    for w in &s.warnings {
        writeln!(out, "  warning: {w}")?;
    }
    let t = &s.trust;
    if t.impostor_frames
        + t.other_commander_messages
        + t.unconfirmed_mode_claims
        + t.ignored_ground_claim_frames
        > 0
    {
        writeln!(
            out,
            "  not believed: {} impostor frames, {} unconfirmed mode claims, {} frames of \"on the ground\" from metres up; {} messages from other commanders seen",
            t.impostor_frames,
            t.unconfirmed_mode_claims,
            t.ignored_ground_claim_frames,
            t.other_commander_messages
        )?;
    }
    let l = &s.latency;
    writeln!(
        out,
        "  latency (median): publish → held {:.2} ms, pipeline {:.2} ms, send {:.3} ms; added by the daemon {:.2} ms (p95 {:.2} ms)",
        l.transport_median_ms,
        l.pipeline_median_ms,
        l.send_median_ms,
        l.overhead_median_ms,
        l.overhead_p95_ms
    )?;
    writeln!(
        out,
        "  memory: peak resident {:.1} MB; at exit its own (anonymous) {:.1} MB, shared libraries and files {:.1} MB, shared memory {:.1} MB",
        s.max_rss_mb, s.rss_anon_mb, s.rss_file_mb, s.rss_shmem_mb
    )?;
    if let Some(log) = &s.log {
        match &s.log_error {
            Some(e) => writeln!(out, "  log {} (INCOMPLETE: {e})", log.display())?,
            None => writeln!(out, "  log {}", log.display())?,
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn track_at(centre_px: [f64; 2], width_px: f64) -> TrackState {
        TrackState {
            centre_px,
            width_px,
            height_px: width_px,
            status: TrackStatus::Locked,
            t_ns: 2_500_000_000,
            ..flight::pipeline::uninitialised_track(0)
        }
    }

    #[test]
    fn landing_target_angles_follow_the_image_axes() {
        let config = Config::default();
        let f = config.camera.focal_x_px();
        let [cx, cy] = config.camera.principal_point_px();
        // The pad 90 px wide: f · 0.9 m / 90 px ≈ 2.06 m below.
        let centred =
            landing_target(&config, &track_at([cx, cy], 90.0), &Telemetry::default()).unwrap();
        assert_eq!((centred.angle_x_rad, centred.angle_y_rad), (0.0, 0.0));
        assert!((f64::from(centred.distance_m) - f * 0.9 / 90.0).abs() < 1e-4);
        assert_eq!(centred.time_usec, 2_500_000);
        // Right of centre and below: positive x, positive y; 45° when the offset equals f.
        let off = landing_target(
            &config,
            &track_at([cx + f, cy + 0.5 * f], 90.0),
            &Telemetry::default(),
        )
        .unwrap();
        assert!((f64::from(off.angle_x_rad) - std::f64::consts::FRAC_PI_4).abs() < 1e-6);
        assert!((f64::from(off.angle_y_rad) - 0.5f64.atan()).abs() < 1e-6);
        assert!(off.distance_m > centred.distance_m);
        // No usable width: no distance, no message.
        assert!(landing_target(&config, &track_at([cx, cy], 0.0), &Telemetry::default()).is_none());
    }

    #[test]
    fn the_frame_clock_continues_between_frames() {
        let mut clock = FrameClock::default();
        let t0 = Instant::now();
        assert_eq!(clock.now_ns(t0), None);
        clock.on_frame(5_000, t0);
        assert_eq!(clock.now_ns(t0), Some(5_000));
        assert_eq!(clock.now_ns(t0 + Duration::from_millis(3)), Some(3_005_000));
    }

    #[test]
    fn phase_times_count_from_the_daemons_start_not_the_cameras_clock() {
        // A real camera stamps frames with CLOCK_MONOTONIC: seconds since the machine booted.
        let started = Instant::now();
        let mut clock = FrameClock::starting_at(started);
        let boot_s = 5533u64;
        clock.on_frame(boot_s * 1_000_000_000, started + Duration::from_secs(2));
        let t = clock.since_start_s((boot_s + 3) * 1_000_000_000);
        assert!((t - 5.0).abs() < 1e-9, "{t}");
    }
}
