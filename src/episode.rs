//! One simulated landing in lockstep: the renderer draws the frame, the full pipeline
//! (detect → track → control) decides, the simulated PX4 flies. Deterministic for a seed.

use std::time::Instant;

use anyhow::{Context, Result};
use detect::Frame;
use msgs::{Command, Phase, PixelFormat, TrackStatus, wrap_angle_deg};
use render::{GrayImage, Renderer, View};
use serde::{Deserialize, Serialize};
use sim::{FlightMode, Simulator};

use crate::config::Config;
use crate::pipeline::{FrameInput, Pipeline};
use crate::scenario::Episode;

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

/// Runs one landing. `on_frame` is called after every frame (for a progress line).
pub fn run(
    config: &Config,
    base_dir: &std::path::Path,
    episode: &Episode,
    mut on_frame: impl FnMut(&Progress),
) -> Result<Summary> {
    let camera = config.camera;
    let template = config.pad.load_template(base_dir)?;
    let mut pipeline = Pipeline::new(config, &template)?;
    let pad_image = pad_image(&template)?;
    let mut renderer = Renderer::new(camera, &pad_image, config.pad.side_m, config.render)
        .context("setting up the camera renderer")?;
    let mut sim_config = config.sim.clone();
    sim_config.wind = episode.wind;
    let mut vehicle = Simulator::new_hovering(
        sim_config,
        episode.start_position_ned_m,
        episode.start_yaw_rad,
        episode.seed,
    )
    .context("starting the simulator")?;

    let (w, h) = (camera.width_px, camera.height_px);
    let mut frame_buf = vec![0u8; w as usize * h as usize];
    let frame_dt_s = 1.0 / camera.rate_hz;
    // PX4 wants ≥ 2 Hz of setpoints; stream at twice the camera rate like a companion would.
    let stream_substeps = 2;
    let max_frames = (config.scenario.timeout_s * camera.rate_hz).ceil() as u64;

    let mut command = Command::STOP;
    let mut phases = Vec::new();
    let mut track_sq = (0.0f64, 0u64);
    let mut detect_sq = (0.0f64, 0u64);
    let mut in_view_frames = 0u64;
    let mut detected_in_view = 0u64;
    let mut reason = String::from("timed out");
    let mut touchdown_at = None;
    let mut contact_ns: Option<u64> = None;
    let mut frames = 0;
    let mut offboard_requested = false;
    let mut hash = FNV_OFFSET;
    let mut times = FrameTimes::default();

    for k in 0..max_frames {
        frames = k + 1;
        let t_ns = vehicle.time_ns();
        let state = vehicle.state();
        let pad = episode.pad_at(t_ns as f64 * 1e-9);
        let view = View {
            camera_position_ned_m: camera_position(
                &state.position_ned_m,
                &state.body_to_ned,
                camera.mount_offset_m,
            ),
            body_to_ned: state.body_to_ned,
            pad_centre_ned_m: pad.centre_ned_m,
            pad_yaw_rad: pad.yaw_rad,
            velocity_ned_mps: state.velocity_ned_mps,
            angular_rate_body_radps: state.angular_rate_body_radps,
        };
        let t0 = Instant::now();
        let truth = renderer.render(&view, k, &mut frame_buf, w as usize)?;
        let t1 = Instant::now();
        hash = fnv1a(hash, &frame_buf);
        let frame = Frame::packed(&frame_buf, w, h, PixelFormat::Gray8)?;
        let input = FrameInput {
            t_ns,
            sequence: k,
            telemetry: vehicle.telemetry(),
        };
        let out = pipeline.on_frame(&frame, &input);
        let t2 = Instant::now();
        let track = out.track;
        // Frames not searched (committed to the touchdown) are neither hits nor misses.
        if truth.in_view && out.searched {
            in_view_frames += 1;
            if let Some(o) = &out.observation {
                detected_in_view += 1;
                let d2 = sq_dist(o.centre_px, truth.centre_px);
                detect_sq = (detect_sq.0 + d2, detect_sq.1 + 1);
            }
            if track.status != TrackStatus::Uninitialised && track.status != TrackStatus::Lost {
                track_sq = (
                    track_sq.0 + sq_dist(track.centre_px, truth.centre_px),
                    track_sq.1 + 1,
                );
            }
        }
        if let Some(e) = &out.event {
            phases.push((e.t_ns as f64 * 1e-9, e.to, e.reason.clone()));
        }
        command = apply(&mut vehicle, out.command, command, &mut offboard_requested);

        if state.on_ground_contact && contact_ns.is_none() && k > 0 {
            contact_ns = Some(state.t_ns);
        }
        let error = horizontal_error(&state.position_ned_m, pad.centre_ned_m);
        on_frame(&Progress {
            t_s: t_ns as f64 * 1e-9,
            phase: out.phase,
            height_m: -state.position_ned_m[2],
            error_m: error.2,
        });
        match out.phase {
            Phase::Landed => {
                let now = vehicle.state();
                if !now.armed || now.landed {
                    touchdown_at = Some(now);
                    reason = "landed".into();
                    break;
                }
            }
            Phase::Aborted => {
                reason = format!("aborted: {}", last_reason(&phases));
                break;
            }
            Phase::Yielded => {
                reason = format!("yielded: {}", last_reason(&phases));
                break;
            }
            _ => {}
        }
        for _ in 0..stream_substeps {
            if let Command::Velocity(v) = command {
                vehicle.set_velocity_setpoint(&v);
            }
            vehicle.step(frame_dt_s / stream_substeps as f64);
        }
        times.render += (t1 - t0).as_secs_f64();
        times.detect += (t2 - t1).as_secs_f64();
        times.rest += t2.elapsed().as_secs_f64();
    }
    let end = touchdown_at.unwrap_or_else(|| vehicle.state());
    let pad = episode.pad_at(end.t_ns as f64 * 1e-9);
    let (ex, ey, e) = horizontal_error(&end.position_ned_m, pad.centre_ned_m);
    let heading = wrap_angle_deg(
        (end.yaw_rad - pad.yaw_rad).to_degrees(),
        config.detector.symmetry_deg,
    );
    let rmse = |(s, n): (f64, u64)| {
        if n == 0 {
            f64::NAN
        } else {
            (s / n as f64).sqrt()
        }
    };
    Ok(Summary {
        seed: episode.seed,
        landed: touchdown_at.is_some(),
        reason,
        // Time to touchdown: the first ground contact (the FCU's land detector confirms later).
        time_s: contact_ns
            .filter(|_| touchdown_at.is_some())
            .unwrap_or(end.t_ns) as f64
            * 1e-9,
        error_x_m: ex,
        error_y_m: ey,
        error_m: e,
        heading_error_deg: heading,
        centroid_rmse_px: rmse(track_sq),
        detection_rmse_px: rmse(detect_sq),
        detection_rate: if in_view_frames == 0 {
            0.0
        } else {
            detected_in_view as f64 / in_view_frames as f64
        },
        frames,
        frames_hash: format!("{hash:016x}"),
        phases,
        wall_s: 0.0,
        frame_ms: FrameTimes {
            render: times.render * 1e3 / frames.max(1) as f64,
            detect: times.detect * 1e3 / frames.max(1) as f64,
            rest: times.rest * 1e3 / frames.max(1) as f64,
        },
    })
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

fn last_reason(phases: &[(f64, Phase, String)]) -> String {
    phases.last().map(|p| p.2.clone()).unwrap_or_default()
}

fn sq_dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

fn horizontal_error(p: &[f64; 3], pad: [f64; 2]) -> (f64, f64, f64) {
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
