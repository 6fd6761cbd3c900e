//! Messages and a full log shared by the integration tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::Path;

use msgs::{
    CameraModel, Command, LandedState, PadObservation, Phase, PhaseEvent, PixelFormat, Telemetry,
    TrackState, TrackStatus, VelocityCommand,
};
use record::{RecordConfig, RecordStats, Recorder, TrackedBox, topics};

/// Floats that only a bit-exact writer and reader keep: shortest-repr edge cases.
pub const AWKWARD: [f64; 6] = [
    0.1 + 0.2,
    std::f64::consts::PI,
    1e-300,
    5e-324,
    -123456.789e-7,
    1.7976931348623157e308,
];

pub fn observation(i: u64) -> PadObservation {
    let k = i as f64;
    PadObservation {
        t_ns: i * 100_000_000,
        centre_px: [320.0 + AWKWARD[0] * k, 240.0 - AWKWARD[1] / (k + 1.0)],
        corners_px: [
            [300.0 + k, 220.0],
            [340.0, 220.0 + AWKWARD[2]],
            [340.0, 260.0 + AWKWARD[4]],
            [300.0, 260.0 - k / 3.0],
        ],
        width_px: 40.0 + AWKWARD[3],
        height_px: 40.0 + k / 7.0,
        theta_deg: -44.999_999_999 + k,
        inliers: 30 + i as u32,
    }
}

pub fn track(i: u64) -> TrackState {
    let k = i as f64;
    TrackState {
        t_ns: i * 100_000_000,
        status: if i.is_multiple_of(3) {
            TrackStatus::Coasting
        } else {
            TrackStatus::Locked
        },
        centre_px: [320.1 + k / 3.0, 239.9],
        width_px: 40.0,
        height_px: 41.0 + AWKWARD[0],
        theta_deg: 2.5 / (k + 1.0),
        velocity: [1.0 / 3.0, -2.0 / 3.0, 0.0, AWKWARD[2], AWKWARD[5]],
        covariance_diag: [1e-4 * (k + 1.0); 10],
        since_detection_ns: i * 7,
        nis: if i.is_multiple_of(2) {
            Some(k / 9.0)
        } else {
            None
        },
    }
}

pub fn command(i: u64) -> Command {
    match i % 4 {
        0 => Command::Velocity(VelocityCommand {
            vx_mps: 0.1 * i as f64,
            vy_mps: -AWKWARD[0],
            vz_mps: 0.25,
            yaw_rate_radps: AWKWARD[1] / 180.0,
        }),
        1 => Command::Hold,
        2 => Command::None,
        _ => Command::Land,
    }
}

pub fn telemetry(i: u64) -> Telemetry {
    Telemetry {
        t_ns: i * 100_000_000,
        link_ok: true,
        armed: i > 0,
        offboard: i.is_multiple_of(2),
        landed: if i == 0 {
            LandedState::OnGround
        } else {
            LandedState::InAir
        },
        height_m: if i % 5 == 4 {
            None
        } else {
            Some(3.5 - 0.025 * i as f64)
        },
        roll_rad: 0.01 * i as f64,
        pitch_rad: -0.02,
        yaw_rad: AWKWARD[1] / 4.0,
        velocity_body_mps: Some([0.1, -0.2, AWKWARD[4]]),
        position_ned_m: None,
        fcu_landing: false,
    }
}

pub fn phase(i: u64) -> PhaseEvent {
    PhaseEvent {
        t_ns: i * 100_000_000,
        from: Phase::Acquire,
        to: Phase::Descend,
        reason: format!("centred for {i} frames — “quotes” and \\ backslash"),
    }
}

/// A test pattern: gray or RGB, `stride` ≥ width × bpp with the padding filled with 0xEE.
pub fn frame(width: u32, height: u32, stride: u32, format: PixelFormat, seed: u64) -> Vec<u8> {
    let bpp = format.bytes_per_pixel();
    let mut data = vec![0xEE; stride as usize * height as usize];
    for y in 0..height as usize {
        for x in 0..width as usize * bpp {
            let v = (x as u64 * 31 + y as u64 * 17 + seed * 101) % 251;
            data[y * stride as usize + x] = v as u8;
        }
    }
    data
}

/// The same frame, tightly packed.
pub fn tight(width: u32, height: u32, format: PixelFormat, seed: u64) -> Vec<u8> {
    let stride = width * format.bytes_per_pixel() as u32;
    frame(width, height, stride, format, seed)
}

pub fn run_metadata() -> BTreeMap<String, String> {
    BTreeMap::from([
        (
            record::metadata_keys::CONFIG.to_string(),
            "[camera]\nwidth_px = 64\n".to_string(),
        ),
        (record::metadata_keys::SEED.to_string(), "42".to_string()),
        (
            record::metadata_keys::VERSION.to_string(),
            "0.1.0".to_string(),
        ),
        (
            record::metadata_keys::COMMAND_LINE.to_string(),
            "touchdown sim --seed 42".to_string(),
        ),
    ])
}

pub const FRAMES: u64 = 12;
pub const WIDTH: u32 = 64;
pub const HEIGHT: u32 = 48;

/// Writes a log with every kind of message: `FRAMES` frames (RGB with a padded stride on
/// /camera/image, gray on /camera/gray), JSON of six msgs types, annotations, poses, a scene
/// and a summary.
/// Every frame must be kept, so the queue holds all of them.
pub fn write_full_log(path: &Path, config: &RecordConfig) -> RecordStats {
    let config = RecordConfig {
        queue_capacity: 2 * FRAMES as usize,
        ..config.clone()
    };
    let recorder = Recorder::create(path, &config, &run_metadata()).unwrap();
    let camera = CameraModel {
        width_px: WIDTH,
        height_px: HEIGHT,
        ..CameraModel::default()
    };
    recorder.scene(0, [1.5, -0.5], 0.3, 0.9, &camera);
    recorder.json("/config/camera", 0, &camera).unwrap();
    for i in 0..FRAMES {
        let t_ns = i * 100_000_000;
        let rgb = frame(WIDTH, HEIGHT, WIDTH * 3 + 5, PixelFormat::Rgb8, i);
        assert!(recorder.image(
            topics::CAMERA_IMAGE,
            t_ns,
            "camera",
            WIDTH,
            HEIGHT,
            WIDTH * 3 + 5,
            PixelFormat::Rgb8,
            &rgb
        ));
        let gray = tight(WIDTH, HEIGHT, PixelFormat::Gray8, i);
        assert!(recorder.image(
            "/camera/gray",
            t_ns,
            "camera",
            WIDTH,
            HEIGHT,
            WIDTH,
            PixelFormat::Gray8,
            &gray
        ));
        recorder
            .json(topics::PIPELINE_INPUT, t_ns, &telemetry(i))
            .unwrap();
        recorder
            .json(topics::PIPELINE_OBSERVATION, t_ns, &observation(i))
            .unwrap();
        recorder
            .json(topics::PIPELINE_TRACK, t_ns, &track(i))
            .unwrap();
        recorder
            .json(topics::PIPELINE_COMMAND, t_ns, &command(i))
            .unwrap();
        let obs = observation(i);
        let tracked = TrackedBox::from(&track(i));
        recorder.annotations(
            topics::CAMERA_ANNOTATIONS,
            t_ns,
            (i.is_multiple_of(2)).then_some(obs.corners_px),
            Some(tracked),
        );
        let (s, c) = (0.1 * i as f64).sin_cos();
        recorder.vehicle_pose(
            t_ns,
            [0.1 * i as f64, -0.2, -3.5 + 0.025 * i as f64],
            [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
        );
        if i.is_multiple_of(5) {
            recorder
                .json(topics::PIPELINE_PHASE, t_ns, &phase(i))
                .unwrap();
        }
    }
    recorder
        .attach_summary(&serde_json::json!({"landed": true, "error_m": AWKWARD[0]}))
        .unwrap();
    recorder.finish().unwrap()
}
