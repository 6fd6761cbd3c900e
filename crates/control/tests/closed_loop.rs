//! Closed loop against a small kinematic plant: a point mass with a first-order velocity
//! response, the paper's camera projecting the pad, the real tracker, and the controller.
//! From offsets up to 2 m and headings up to 45°, every preset must centre, align, descend and
//! land, with the signs right on every axis.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use control::{ControlConfig, ControlInput, Controller, DescentMode, PaperTerms};
use msgs::{
    CameraModel, Command, LandedState, PadObservation, Phase, Telemetry, VelocityCommand,
    wrap_angle_deg,
};
use track::{PadTracker, TrackerConfig};

const PAD_SIDE_M: f64 = 0.9;
const SIM_DT_S: f64 = 0.01;
const FRAME_EVERY: u32 = 10; // 10 Hz camera
const TAU_V_S: f64 = 0.3;
const TAU_YAW_S: f64 = 0.2;
const LAND_SPEED_MPS: f64 = 0.7; // PX4 MPC_LAND_SPEED

#[derive(Debug, Clone, Copy)]
struct Plant {
    n: f64,
    e: f64,
    h: f64,
    yaw: f64,
    vn: f64,
    ve: f64,
    vd: f64,
    yaw_rate: f64,
}

impl Plant {
    fn step(&mut self, cmd: &Command) {
        let (tn, te, td, tr) = match *cmd {
            Command::Velocity(v) => {
                let (s, c) = self.yaw.sin_cos();
                (
                    c * v.vx_mps - s * v.vy_mps,
                    s * v.vx_mps + c * v.vy_mps,
                    v.vz_mps,
                    v.yaw_rate_radps,
                )
            }
            Command::Land => (0.0, 0.0, LAND_SPEED_MPS, 0.0),
            Command::Hold | Command::None | Command::ReturnToLaunch => (0.0, 0.0, 0.0, 0.0),
        };
        let a = SIM_DT_S / TAU_V_S;
        self.vn += a * (tn - self.vn);
        self.ve += a * (te - self.ve);
        self.vd += a * (td - self.vd);
        self.yaw_rate += SIM_DT_S / TAU_YAW_S * (tr - self.yaw_rate);
        if self.h <= 0.0 {
            // On the ground: friction holds it.
            (self.vn, self.ve, self.vd) = (0.0, 0.0, self.vd.min(0.0));
        }
        self.n += self.vn * SIM_DT_S;
        self.e += self.ve * SIM_DT_S;
        self.h = (self.h - self.vd * SIM_DT_S).max(0.0);
        self.yaw += self.yaw_rate * SIM_DT_S;
    }
}

/// The pad at the origin, its template "up" pointing along `pad_yaw` (rad from north).
fn observe(
    p: &Plant,
    pad_yaw: f64,
    cam: &CameraModel,
    t_ns: u64,
    noise: &mut u64,
) -> Option<PadObservation> {
    if p.h < 0.05 {
        return None;
    }
    let f = cam.focal_x_px();
    let [cx, cy] = cam.principal_point_px();
    let (fs, fc) = pad_yaw.sin_cos();
    let fwd = [fc, fs];
    let right = [-fs, fc];
    let half = PAD_SIDE_M / 2.0;
    let world = |a: f64, b: f64| {
        [
            half * (a * fwd[0] + b * right[0]),
            half * (a * fwd[1] + b * right[1]),
        ]
    };
    let (ys, yc) = p.yaw.sin_cos();
    let mut jitter = || {
        *noise = noise
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*noise >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.6 // ±0.3 px
    };
    let mut project = |w: [f64; 2]| {
        let (dn, de) = (w[0] - p.n, w[1] - p.e);
        let bf = yc * dn + ys * de;
        let br = -ys * dn + yc * de;
        [cx + f * br / p.h + jitter(), cy - f * bf / p.h + jitter()]
    };
    let corners = [
        project(world(1.0, -1.0)),
        project(world(1.0, 1.0)),
        project(world(-1.0, 1.0)),
        project(world(-1.0, -1.0)),
    ];
    let centre = project([0.0, 0.0]);
    let inside = corners.iter().all(|c| {
        c[0] >= 0.0
            && c[1] >= 0.0
            && c[0] <= cam.width_px as f64 - 1.0
            && c[1] <= cam.height_px as f64 - 1.0
    });
    if !inside {
        return None; // the detector rejects a pad that is partly out of frame
    }
    let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let [tl, tr, br, bl] = corners;
    Some(PadObservation {
        t_ns,
        centre_px: centre,
        corners_px: corners,
        width_px: 0.5 * (d(tl, tr) + d(bl, br)),
        height_px: 0.5 * (d(tl, bl) + d(tr, br)),
        theta_deg: wrap_angle_deg((br[1] - bl[1]).atan2(br[0] - bl[0]).to_degrees(), 90.0),
        inliers: 50,
    })
}

#[derive(Debug)]
struct Landing {
    landed: bool,
    time_s: f64,
    error_m: f64,
    heading_error_deg: f64,
    phases: Vec<Phase>,
    first_velocity: Option<VelocityCommand>,
    /// Fastest commanded descent, m/s.
    max_descent_mps: f64,
}

fn fly(config: ControlConfig, start: (f64, f64, f64), pad_yaw_deg: f64) -> Landing {
    fly_with(config, start, pad_yaw_deg, true)
}

/// `local_position`: whether the FCU reports its local position (else vision is the only
/// height source).
fn fly_with(
    config: ControlConfig,
    start: (f64, f64, f64),
    pad_yaw_deg: f64,
    local_position: bool,
) -> Landing {
    let cam = CameraModel::default();
    let mut controller = Controller::new(config, cam, PAD_SIDE_M).unwrap();
    let mut tracker = PadTracker::new(TrackerConfig::default()).unwrap();
    let mut plant = Plant {
        n: start.0,
        e: start.1,
        h: 3.5,
        yaw: start.2.to_radians(),
        vn: 0.0,
        ve: 0.0,
        vd: 0.0,
        yaw_rate: 0.0,
    };
    let pad_yaw = pad_yaw_deg.to_radians();
    let mut command = Command::STOP;
    let mut phases = vec![Phase::Idle];
    let mut first_velocity = None;
    let mut noise = 12345u64;
    let mut landed_at = None;
    let mut max_descent_mps = 0.0f64;
    for k in 0..(180.0 / SIM_DT_S) as u64 {
        let t_ns = k * 10_000_000;
        if k % FRAME_EVERY as u64 == 0 {
            let obs = observe(&plant, pad_yaw, &cam, t_ns, &mut noise);
            let track = tracker.step(t_ns, obs.as_ref());
            let on_ground = plant.h <= 0.0;
            let telemetry = Telemetry {
                t_ns,
                link_ok: true,
                armed: true,
                offboard: true,
                landed: if on_ground {
                    LandedState::OnGround
                } else {
                    LandedState::InAir
                },
                height_m: None, // no rangefinder ...
                roll_rad: 0.0,
                pitch_rad: 0.0,
                yaw_rad: plant.yaw,
                velocity_body_mps: None,
                // ... but the FCU's local position, as every FCU has: it confirms the vision
                // height, so the descent is not capped to the unconfirmed speed.
                position_ned_m: local_position.then_some([plant.n, plant.e, -plant.h]),
                fcu_landing: false,
            };
            let out = controller.step(&ControlInput {
                t_ns,
                track,
                last_frame_t_ns: Some(t_ns),
                observed_centre_px: None,
                observed_theta_deg: None,
                telemetry,
            });
            command = out.command;
            if let Command::Velocity(v) = command {
                max_descent_mps = max_descent_mps.max(v.vz_mps);
            }
            if let Some(e) = out.event {
                phases.push(e.to);
            }
            if first_velocity.is_none()
                && matches!(out.phase, Phase::Acquire)
                && let Command::Velocity(v) = command
            {
                // The step that enters Acquire still sends zero; take the first real one.
                if v.vx_mps != 0.0 || v.vy_mps != 0.0 || v.yaw_rate_radps != 0.0 {
                    first_velocity = Some(v);
                }
            }
            if out.phase == Phase::Landed {
                landed_at = Some(t_ns as f64 * 1e-9);
                break;
            }
            if matches!(out.phase, Phase::Aborted | Phase::Yielded) {
                break;
            }
        }
        plant.step(&command);
    }
    let heading = wrap_angle_deg(plant.yaw.to_degrees() - pad_yaw_deg, 90.0);
    Landing {
        landed: landed_at.is_some(),
        time_s: landed_at.unwrap_or(f64::NAN),
        error_m: plant.n.hypot(plant.e),
        heading_error_deg: heading,
        phases,
        first_velocity,
        max_descent_mps,
    }
}

/// One height source that nothing confirms (vision alone: no rangefinder, no local position)
/// never gives a fast descent; confirmed by the FCU's local height, the same landing descends
/// at full speed.
#[test]
fn vision_height_alone_caps_the_descent() {
    let config = ControlConfig::default();
    let cap = config.height_check.unconfirmed_descent_mps;
    assert!(cap < config.descent.max_speed_mps);
    let alone = fly_with(config.clone(), STARTS[0], 0.0, false);
    let confirmed = fly_with(config, STARTS[0], 0.0, true);
    assert!(alone.landed && confirmed.landed, "{alone:?} {confirmed:?}");
    assert!(
        alone.max_descent_mps <= cap + 1e-9,
        "vision alone descended at {:.2} m/s (cap {cap} m/s)",
        alone.max_descent_mps
    );
    assert!(
        confirmed.max_descent_mps > 2.0 * cap,
        "confirmed: {:.2} m/s",
        confirmed.max_descent_mps
    );
    assert!(confirmed.time_s < alone.time_s, "{alone:?} {confirmed:?}");
}

/// Starts: (north m, east m, vehicle yaw deg) with the pad at the origin, yaw 0.
const STARTS: [(f64, f64, f64); 6] = [
    (2.0, 0.0, 0.0),
    (0.0, -2.0, 20.0),
    (-1.4, 1.4, 44.0),
    (1.0, 1.5, -44.0),
    (-2.0, -0.5, -30.0),
    (0.3, -0.2, 10.0),
];

/// The paper's system with each of its presets, and the same gains with smooth descent.
fn presets() -> Vec<(String, ControlConfig)> {
    let mut out = vec![];
    for (name, terms) in [
        ("P", PaperTerms::P),
        ("PD", PaperTerms::Pd),
        ("PID", PaperTerms::Pid),
    ] {
        out.push((format!("{name} paper"), ControlConfig::paper(terms)));
        out.push((format!("{name} smooth"), smooth(terms)));
    }
    out
}

/// The paper's gains with the default (smooth) descent.
fn smooth(terms: PaperTerms) -> ControlConfig {
    let paper = ControlConfig::paper(terms);
    ControlConfig {
        pid_x: paper.pid_x,
        pid_y: paper.pid_y,
        pid_yaw: paper.pid_yaw,
        ..ControlConfig::default()
    }
}

#[test]
fn every_preset_lands_from_every_start() {
    let mut failures = vec![];
    let mut table = vec![];
    for (name, config) in presets() {
        let mut times = vec![];
        let mut errors = vec![];
        let mut headings = vec![];
        for start in STARTS {
            let l = fly(config.clone(), start, 0.0);
            if !l.landed || l.error_m > 0.10 || l.heading_error_deg.abs() > 3.0 {
                failures.push(format!("{name} from {start:?}: {l:?}"));
            }
            times.push(l.time_s);
            errors.push(l.error_m);
            headings.push(l.heading_error_deg.abs());
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
        table.push(format!(
            "{name:<12} time mean {:5.1} s max {:5.1} s | error mean {:.3} m max {:.3} m | heading max {:.2}°",
            mean(&times), max(&times), mean(&errors), max(&errors), max(&headings)
        ));
    }
    eprintln!(
        "closed loop on the kinematic plant, 6 starts each, from 3.5 m:\n{}",
        table.join("\n")
    );
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}

#[test]
fn smooth_descent_is_at_least_twice_as_fast_as_the_paper_gate() {
    // The same gains (the default's), only the descent logic differs.
    let gains = ControlConfig::default();
    let paper = ControlConfig {
        pid_x: gains.pid_x,
        pid_y: gains.pid_y,
        pid_yaw: gains.pid_yaw,
        ..ControlConfig::paper(PaperTerms::Pd)
    };
    let smooth = gains;
    assert_eq!(paper.descent.mode, DescentMode::Paper);
    assert_eq!(smooth.descent.mode, DescentMode::Smooth);
    let (mut tp, mut ts, mut ep, mut es, mut hp, mut hs) =
        (0.0, 0.0, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for start in STARTS {
        let a = fly(paper.clone(), start, 0.0);
        let b = fly(smooth.clone(), start, 0.0);
        assert!(a.landed && b.landed, "{a:?} {b:?}");
        tp += a.time_s;
        ts += b.time_s;
        ep = ep.max(a.error_m);
        es = es.max(b.error_m);
        hp = hp.max(a.heading_error_deg.abs());
        hs = hs.max(b.heading_error_deg.abs());
    }
    eprintln!(
        "default gains over {} starts: paper gate {tp:.1} s, smooth {ts:.1} s in total ({:.2}x); worst error {ep:.3} m vs {es:.3} m; worst heading {hp:.2}° vs {hs:.2}°",
        STARTS.len(),
        tp / ts
    );
    assert!(
        tp >= 2.0 * ts,
        "smooth {ts:.1} s is not 2× faster than paper {tp:.1} s"
    );
    // The same final error: both within a centimetre and the paper's 1.2° heading.
    assert!(
        es <= 0.01 && ep <= 0.01,
        "position: smooth {es:.3} m, paper {ep:.3} m"
    );
    assert!(
        hs <= 1.2 && hp <= 1.2,
        "heading: smooth {hs:.2}°, paper {hp:.2}°"
    );
}

#[test]
fn first_command_points_at_the_pad_on_every_axis() {
    let config = ControlConfig::default();
    // Pad north of the vehicle (vehicle facing north): forward. Pad east: right.
    for (start, expect) in [
        ((-1.5, 0.0, 0.0), "forward"),
        ((1.5, 0.0, 0.0), "back"),
        ((0.0, -1.5, 0.0), "right"),
        ((0.0, 1.5, 0.0), "left"),
    ] {
        let l = fly(config.clone(), start, 0.0);
        let v = l.first_velocity.unwrap();
        let ok = match expect {
            "forward" => v.vx_mps > 0.0 && v.vx_mps.abs() > 10.0 * v.vy_mps.abs(),
            "back" => v.vx_mps < 0.0 && v.vx_mps.abs() > 10.0 * v.vy_mps.abs(),
            "right" => v.vy_mps > 0.0 && v.vy_mps.abs() > 10.0 * v.vx_mps.abs(),
            _ => v.vy_mps < 0.0 && v.vy_mps.abs() > 10.0 * v.vx_mps.abs(),
        };
        assert!(ok, "pad {expect} of the vehicle: first command {v:?}");
    }
    // Vehicle turned 30° clockwise from the pad: it must turn back (negative yaw rate).
    let l = fly(config.clone(), (0.0, 0.0, 30.0), 0.0);
    assert!(
        l.first_velocity.unwrap().yaw_rate_radps < 0.0,
        "{:?}",
        l.first_velocity
    );
    // Facing east with the pad north: the pad is to the vehicle's left.
    let l = fly(config, (-1.5, 0.0, 90.0), 0.0);
    let v = l.first_velocity.unwrap();
    assert!(
        v.vy_mps < 0.0 && v.vy_mps.abs() > 10.0 * v.vx_mps.abs(),
        "{v:?}"
    );
}

#[test]
fn the_phases_run_in_order() {
    let l = fly(ControlConfig::default(), (1.0, 1.0, 20.0), 0.0);
    assert!(l.landed, "{l:?}");
    let order = [
        Phase::Idle,
        Phase::Acquire,
        Phase::Align,
        Phase::Descend,
        Phase::Final,
        Phase::Landed,
    ];
    let mut it = l.phases.iter();
    for p in order {
        assert!(
            it.any(|q| *q == p),
            "{p:?} missing or out of order in {:?}",
            l.phases
        );
    }
}
