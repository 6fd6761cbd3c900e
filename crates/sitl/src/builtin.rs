//! `touchdown sim --sitl`: the simulated vehicle as its own process. It runs in real time (or
//! at a set speed factor), speaks MAVLink on UDP where PX4 SITL does, and publishes camera
//! frames on iceoryx2, rendered straight into the shared-memory sample. It flies whatever
//! talks to it: `touchdown daemon`, MAVSDK, MAVROS, QGroundControl, a pymavlink script.
//!
//! It scores the landing the way lockstep mode does. The tracking figures come from what the
//! daemon publishes on the bus (observations and tracker state), matched to the rendered
//! frames' ground truth by capture time; without a daemon on the bus they stay empty (NaN).

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use msgs::{PadObservation, PixelFormat, TrackState};
use serde::{Deserialize, Serialize};
use sim::SimEventKind;
use sim::mavlink_vehicle::{VehicleLink, VehicleLinkConfig};

use config::LoadedConfig;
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
    let config = &loaded.config;
    let sitl = &config.sitl;
    sitl.validate()?;
    let episode = config.scenario.sample(options.seed);
    let camera = config.camera;
    let template = config.pad.load_template(&loaded.base_dir())?;
    let mut renderer = episode::renderer_for(config, &template)?;
    let mut vehicle = episode::start_vehicle(config, &episode)?;
    let mut link = VehicleLink::bind(&sitl.mavlink).with_context(|| {
        format!(
            "opening the simulated PX4's MAVLink port {}",
            sitl.mavlink.bind
        )
    })?;
    let bus = bus::Bus::open_namespaced("touchdown-sim", &sitl.bus_prefix)
        .context("opening the iceoryx2 bus")?;
    let (w, h) = (camera.width_px, camera.height_px);
    let frames = bus.frame_publisher(bus::CAMERA, w, h, PixelFormat::Gray8.bytes_per_pixel())?;
    let mut observations = bus.message_subscriber::<PadObservation>(bus::OBSERVATIONS)?;
    let mut tracks = bus.message_subscriber::<TrackState>(bus::TRACK)?;
    let mut events = bus.message_subscriber::<DaemonEvent>(bus::EVENTS)?;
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
    let mut next_frame_ns = vehicle.time_ns();
    let mut sequence = 0u64;
    let mut scorer = Scorer::default();
    // Ground truth of recent frames by capture time, to score what the daemon publishes.
    let mut truths: BTreeMap<u64, (Truth, bool)> = BTreeMap::new();
    let mut pending_obs: BTreeMap<u64, PadObservation> = BTreeMap::new();
    let mut touchdown_at = None;
    let mut airborne = !vehicle.state().landed;
    let start_ns = vehicle.time_ns();
    let wall0 = Instant::now();
    // Simulated time given up when the process fell behind the clock (starved of CPU): the
    // simulation slows down rather than racing to catch up, which would let simulated time
    // pass with no setpoints arriving (a false offboard loss) and frames come in bursts.
    let mut slipped_ns = 0u64;
    let mut slips = 0u64;
    let reason = loop {
        if stop.is_stopped() {
            break "stopped by a signal".to_string();
        }
        let t_ns = vehicle.time_ns();
        if (t_ns - start_ns) as f64 * 1e-9 >= timeout_s {
            break "timed out".to_string();
        }
        // Real time (times the speed factor): wait while the simulation is ahead of the clock.
        let mut due_ns = (start_ns + (wall0.elapsed().as_nanos() as f64 * sitl.speed) as u64)
            .saturating_sub(slipped_ns);
        if due_ns > t_ns + MAX_LAG_NS {
            let lag = due_ns - t_ns;
            slipped_ns += lag;
            due_ns = t_ns;
            slips += 1;
            if slips == 1 || slips.is_power_of_two() {
                tracing::warn!(
                    "the simulation fell {:.0} ms behind real time (starved of CPU): it slows down instead of catching up ({slips} times so far)",
                    lag as f64 * 1e-6
                );
            }
        }
        if t_ns > due_ns {
            link.poll(&mut vehicle);
            let ahead = Duration::from_nanos(((t_ns - due_ns) as f64 / sitl.speed) as u64);
            std::thread::sleep(ahead.min(Duration::from_micros(500)));
            continue;
        }
        for event in link.poll(&mut vehicle) {
            tracing::debug!("mavlink: {event:?}");
        }
        if t_ns >= next_frame_ns {
            next_frame_ns += frame_period_ns;
            let camera_on = options
                .camera_stop_s
                .is_none_or(|s| ((t_ns - start_ns) as f64 * 1e-9) < s);
            if camera_on {
                let state = vehicle.state();
                let pad = episode.pad_at(t_ns as f64 * 1e-9);
                let view = episode::view_of(&camera, &state, &pad);
                let mut rendered = None;
                let header = bus::FrameHeader::packed(w, h, PixelFormat::Gray8, t_ns, sequence);
                let len = w as usize * h as usize;
                // Rendered straight into the shared-memory sample: no copy.
                frames
                    .publish_with(header, len, |buf: &mut [u8]| {
                        let truth = renderer.render(&view, sequence, buf, w as usize)?;
                        scorer.rendered(buf, &state);
                        rendered = Some(truth);
                        Ok::<(), render::RenderError>(())
                    })
                    .map_err(|e| anyhow::anyhow!("publishing camera frame {sequence}: {e}"))?;
                if let Some(r) = rendered {
                    let truth =
                        episode::truth_of(sequence, &state, &pad, &r, vehicle.wind_ned_mps());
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
        }
        episode::move_deck(&mut vehicle, &episode, airborne);
        vehicle.step(period_s);
        link.publish_telemetry(&vehicle);
        for e in vehicle.drain_events() {
            tracing::info!("vehicle: {}", e.what);
            if let Some(log) = log.as_mut() {
                log.sim_event(&e);
            }
            scorer.fcu_event(&e);
            match e.kind {
                SimEventKind::Takeoff => airborne = true,
                SimEventKind::Disarmed { .. } if airborne && touchdown_at.is_none() => {
                    let state = vehicle.state();
                    if state.landed || state.on_ground_contact {
                        touchdown_at = Some(state);
                    }
                }
                _ => {}
            }
        }
        // What the daemon made of the frames.
        score_daemon_outputs(
            &mut observations,
            &mut tracks,
            &mut truths,
            &mut pending_obs,
            &mut scorer,
        );
        while let Ok(Some(e)) = events.receive() {
            if let DaemonEvent::Phase(p) = e {
                scorer.phase(&p);
            }
        }
        // Linger after the landing so that clients see the disarmed heartbeat (1 Hz), as a
        // real PX4 SITL would still be there to send it.
        if touchdown_at.is_some_and(|s| t_ns >= s.t_ns + LINGER_AFTER_LANDING_NS) {
            break "landed".to_string();
        }
        if sequence.is_multiple_of(10) {
            let s = vehicle.state();
            bar.set_message(format!(
                "t {:5.1} s  {:?}  height {:4.2} m",
                t_ns as f64 * 1e-9,
                s.mode,
                -s.position_ned_m[2]
            ));
            bar.tick();
        }
    };
    bar.finish_and_clear();
    let mut summary = scorer.finish(
        options.seed,
        reason,
        touchdown_at,
        vehicle.state(),
        &episode,
        config.detector.symmetry_deg,
    );
    summary.wall_s = wall0.elapsed().as_secs_f64();
    if slips > 0 {
        summary.fcu_events.push((
            vehicle.time_ns() as f64 * 1e-9,
            format!(
                "the simulation fell behind real time {slips} times and slowed down by {:.2} s in all",
                slipped_ns as f64 * 1e-9 / sitl.speed
            ),
        ));
    }
    summary.log = options.log_path.clone();
    // A log that cannot be finished (a full disk) loses nothing else: the summary says why.
    if let Some(log) = log {
        summary.log_error = log.finish_reporting(&summary).1;
    }
    Ok(summary)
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
