//! The landing state machine, one row per (phase, situation) → (phase, command).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use control::{AbortAction, ControlConfig, ControlInput, Controller, FinalAction};
use msgs::{CameraModel, Command, LandedState, Phase, Telemetry, TrackState, TrackStatus};

const S: u64 = 1_000_000_000;
const T0: u64 = 100 * S;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Pad {
    Centred,
    /// Centre 100 px right, 60 px below the image centre.
    OffCentre,
    /// Centred, turned 30°.
    Turned,
    /// 25 px right of the centre: within the align tolerance, outside the final one.
    Nudged,
    Coasting,
    Lost,
    /// Coasting for longer than `failsafe.coast_servo_s` (0.6 s since the last detection).
    LongCoast,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fcu {
    Flying,
    LinkLost,
    PilotTookOver,
    OnGround,
}

/// What kind of command came out.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Cmd {
    /// Zero velocity.
    Stop,
    /// Moving sideways (towards the pad), no vertical motion.
    Servo,
    /// Descending (vz > 0, down).
    Down,
    /// Climbing (vz < 0).
    Climb,
    Land,
    FcuHold,
    Rtl,
    Nothing,
}

fn kind(c: &Command) -> Cmd {
    match c {
        Command::None => Cmd::Nothing,
        Command::Land => Cmd::Land,
        Command::Hold => Cmd::FcuHold,
        Command::ReturnToLaunch => Cmd::Rtl,
        Command::Velocity(v) if v.vz_mps > 1e-9 => Cmd::Down,
        Command::Velocity(v) if v.vz_mps < -1e-9 => Cmd::Climb,
        Command::Velocity(v) if v.vx_mps.abs() + v.vy_mps.abs() + v.yaw_rate_radps.abs() > 1e-9 => {
            Cmd::Servo
        }
        Command::Velocity(_) => Cmd::Stop,
    }
}

fn track(pad: Pad, t_ns: u64) -> TrackState {
    let cam = CameraModel::default();
    let [cx, cy] = cam.principal_point_px();
    let since_detection_ns = if pad == Pad::LongCoast {
        600_000_000
    } else {
        0
    };
    let (centre, theta, status) = match pad {
        Pad::Centred => ([cx, cy], 0.0, TrackStatus::Locked),
        Pad::OffCentre => ([cx + 100.0, cy + 60.0], 0.0, TrackStatus::Locked),
        Pad::Turned => ([cx, cy], 30.0, TrackStatus::Locked),
        Pad::Nudged => ([cx + 25.0, cy], 0.0, TrackStatus::Locked),
        Pad::Coasting => ([cx, cy], 0.0, TrackStatus::Coasting),
        Pad::Lost => ([cx, cy], 0.0, TrackStatus::Lost),
        Pad::LongCoast => ([cx, cy], 0.0, TrackStatus::Coasting),
    };
    TrackState {
        t_ns,
        status,
        centre_px: centre,
        width_px: 80.0,
        height_px: 80.0,
        theta_deg: theta,
        velocity: [0.0; 5],
        covariance_diag: [1.0; 10],
        since_detection_ns,
        nis: None,
    }
}

fn telemetry(fcu: Fcu, height_m: f64, t_ns: u64) -> Telemetry {
    Telemetry {
        t_ns,
        link_ok: fcu != Fcu::LinkLost,
        armed: true,
        offboard: fcu != Fcu::PilotTookOver,
        landed: if fcu == Fcu::OnGround {
            LandedState::OnGround
        } else {
            LandedState::InAir
        },
        height_m: Some(height_m),
        roll_rad: 0.0,
        pitch_rad: 0.0,
        yaw_rad: 0.0,
        velocity_body_mps: None,
        position_ned_m: None,
        fcu_landing: false,
    }
}

struct Row {
    from: Phase,
    /// Seconds already spent in `from`.
    in_phase_s: f64,
    height_m: f64,
    pad: Pad,
    fcu: Fcu,
    /// Age of the newest camera frame, s.
    frame_age_s: f64,
    /// Steps (at 10 Hz) with this input.
    steps: u32,
    config: fn(&mut ControlConfig),
    to: Phase,
    cmd: Cmd,
}

fn default_config(_: &mut ControlConfig) {}
fn no_search(c: &mut ControlConfig) {
    c.failsafe.max_search_retries = 0;
}
fn abort_rtl(c: &mut ControlConfig) {
    c.failsafe.abort_action = AbortAction::ReturnToLaunch;
    c.failsafe.max_search_retries = 0;
}
fn abort_hold(c: &mut ControlConfig) {
    c.failsafe.abort_action = AbortAction::Hold;
}
fn final_land(c: &mut ControlConfig) {
    c.phases.final_action = FinalAction::Land;
}

#[rustfmt::skip]
fn rows() -> Vec<Row> {
    use Cmd::*;
    use Fcu::*;
    use Pad::*;
    use Phase::*;
    let r = |from, in_phase_s, height_m, pad, fcu, frame_age_s, steps, config: fn(&mut ControlConfig), to, cmd| Row {
        from, in_phase_s, height_m, pad, fcu, frame_age_s, steps, config, to, cmd,
    };
    let d = default_config;
    vec![
        //  from      in s  h m  pad        fcu            frame s steps config       →  to        command
        r(Idle,       0.0, 3.5, Centred,   Flying,        0.0,  5,  d,           Acquire,  Stop),
        r(Idle,       0.0, 3.5, Centred,   Flying,        0.0,  3,  d,           Idle,     Stop),
        r(Idle,       0.0, 3.5, Centred,   PilotTookOver, 0.0,  9,  d,           Idle,     Stop),
        r(Idle,       0.0, 3.5, Centred,   LinkLost,      0.0,  9,  d,           Idle,     Nothing),
        r(Idle,       0.0, 0.0, Centred,   OnGround,      0.0,  9,  d,           Idle,     Stop),
        r(Idle,       0.0, 3.5, Coasting,  Flying,        0.0,  9,  d,           Idle,     Stop),
        // Engaged for acquire_timeout_s (3 s) without a lock: search, climbing to the search
        // height from below, descending to it from above (a pad too small to lock from 8 m).
        r(Idle,       0.0, 3.5, Coasting,  Flying,        0.0,  31, d,           Search,   Climb),
        r(Idle,       0.0, 8.0, Coasting,  Flying,        0.0,  31, d,           Search,   Down),
        r(Idle,       0.0, 8.0, Coasting,  PilotTookOver, 0.0,  31, d,           Idle,     Stop),
        r(Acquire,    0.0, 3.5, Centred,   Flying,        0.0,  1,  d,           Align,    Stop),
        r(Acquire,    0.0, 3.5, OffCentre, Flying,        0.0,  1,  d,           Acquire,  Servo),
        r(Acquire,    0.0, 3.5, Turned,    Flying,        0.0,  1,  d,           Acquire,  Servo),
        r(Align,      0.0, 3.5, Centred,   Flying,        0.0,  2,  d,           Descend,  Stop),
        r(Align,      0.0, 3.5, Centred,   Flying,        0.0,  1,  d,           Align,    Stop),
        r(Align,      0.0, 3.5, OffCentre, Flying,        0.0,  1,  d,           Acquire,  Servo),
        r(Descend,    0.0, 2.0, Centred,   Flying,        0.0,  1,  d,           Descend,  Down),
        r(Descend,    0.0, 0.3, Centred,   Flying,        0.0,  1,  d,           Final,    Down),
        r(Descend,    0.0, 0.3, Centred,   Flying,        0.0,  1,  final_land,  Final,    Land),
        r(Descend,    0.0, 2.0, OffCentre, Flying,        0.0,  1,  d,           Align,    Servo),
        // At the final height but 25 px off: correct without descending, then after
        // final_align_timeout_s land where it is.
        r(Descend,    0.0, 0.5, Nudged,    Flying,        0.0,  10, d,           Descend,  Servo),
        r(Descend,    0.0, 0.5, Nudged,    Flying,        0.0,  81, d,           Final,    Down),
        // A missed frame or two: follow the tracker's prediction at the height held; longer
        // than coast_servo_s: hold.
        r(Descend,    0.0, 2.0, Coasting,  Flying,        0.0,  1,  d,           Descend,  Stop),
        r(Descend,    0.0, 2.0, LongCoast, Flying,        0.0,  1,  d,           Hold,     Stop),
        r(Acquire,    0.0, 3.5, LongCoast, Flying,        0.0,  1,  d,           Hold,     Stop),
        r(Descend,    0.0, 2.0, Lost,      Flying,        0.0,  1,  d,           Hold,     Stop),
        r(Descend,    0.0, 0.6, Coasting,  Flying,        0.0,  1,  d,           Final,    Down),
        r(Descend,    0.0, 1.0, Centred,   OnGround,      0.0,  1,  d,           Landed,   Land),
        // "On the ground" while the pad (80 px: about 6 m) and the rangefinder (3 m) say
        // otherwise is not believed: a forged or mistaken claim must not end the descent.
        r(Descend,    0.0, 3.0, Centred,   OnGround,      0.0,  3,  d,           Descend,  Down),
        r(Descend,    0.0, 2.0, Centred,   LinkLost,      0.0,  1,  d,           Yielded,  Nothing),
        r(Descend,    0.0, 2.0, Centred,   PilotTookOver, 0.0,  1,  d,           Yielded,  Nothing),
        r(Descend,    0.0, 2.0, Centred,   Flying,        0.8,  1,  d,           Hold,     Stop),
        r(Acquire,    0.0, 2.0, Centred,   Flying,        4.0,  1,  d,           Aborted,  Land),
        r(Acquire,    0.0, 2.0, Centred,   Flying,        4.0,  1,  abort_hold,  Aborted,  FcuHold),
        r(Hold,       0.0, 2.0, Coasting,  Flying,        0.0,  1,  d,           Hold,     Stop),
        r(Hold,       2.0, 2.0, Coasting,  Flying,        0.0,  1,  d,           Search,   Climb),
        r(Hold,       0.0, 2.0, Lost,      Flying,        0.0,  1,  d,           Search,   Climb),
        r(Hold,       0.0, 2.0, Centred,   Flying,        0.0,  1,  d,           Acquire,  Stop),
        r(Hold,       2.0, 2.0, Coasting,  Flying,        0.0,  1,  no_search,   Aborted,  Land),
        r(Hold,       2.0, 2.0, Coasting,  Flying,        0.0,  1,  abort_rtl,   Aborted,  Rtl),
        r(Hold,       0.0, 2.0, Coasting,  Flying,        1.0,  1,  d,           Hold,     Stop),
        r(Hold,       0.0, 2.0, Coasting,  Flying,        3.5,  1,  d,           Aborted,  Land),
        r(Search,     0.0, 2.0, Lost,      Flying,        0.0,  1,  d,           Search,   Climb),
        r(Search,     0.0, 5.0, Lost,      Flying,        0.0,  1,  d,           Search,   Stop),
        r(Search,     0.0, 8.0, Lost,      Flying,        0.0,  1,  d,           Search,   Down),
        r(Search,     0.0, 4.0, Centred,   Flying,        0.0,  5,  d,           Acquire,  Stop),
        r(Search,    16.0, 5.0, Lost,      Flying,        0.0,  1,  d,           Aborted,  Land),
        r(Search,     0.0, 4.0, Centred,   PilotTookOver, 0.0,  1,  d,           Yielded,  Nothing),
        r(Final,      0.0, 0.3, Lost,      Flying,        0.0,  1,  d,           Final,    Down),
        r(Final,      0.0, 0.3, Lost,      Flying,        9.0,  1,  d,           Final,    Down),
        r(Final,      0.0, 0.3, Centred,   Flying,        0.0,  1,  final_land,  Final,    Land),
        // The FCU left offboard because we asked it to land: not a takeover.
        r(Final,      0.0, 0.3, Lost,      PilotTookOver, 0.0,  3,  final_land,  Final,    Land),
        r(Final,      0.0, 0.3, Lost,      PilotTookOver, 0.0,  1,  d,           Yielded,  Nothing),
        // Frames stopped while holding: keep holding, do not search on stale data.
        r(Hold,       2.0, 2.0, Lost,      Flying,        1.0,  5,  d,           Hold,     Stop),
        r(Final,      0.0, 0.0, Lost,      OnGround,      0.0,  1,  d,           Landed,   Land),
        r(Final,      0.0, 0.3, Lost,      LinkLost,      0.0,  1,  d,           Yielded,  Nothing),
        r(Landed,     0.0, 0.0, Lost,      OnGround,      0.0,  1,  d,           Landed,   Land),
        r(Aborted,    0.0, 2.0, Centred,   Flying,        0.0,  5,  d,           Aborted,  Land),
        r(Yielded,    0.0, 2.0, Centred,   Flying,        0.0,  5,  d,           Yielded,  Nothing),
    ]
}

#[test]
fn transitions_follow_the_table() {
    let mut failures = Vec::new();
    for (i, row) in rows().iter().enumerate() {
        let mut config = ControlConfig::default();
        (row.config)(&mut config);
        let mut c = Controller::new(config, CameraModel::default(), 0.9).unwrap();
        let entered = T0 - (row.in_phase_s * 1e9) as u64;
        c.force_phase(row.from, entered, Some(row.height_m));
        let mut t = T0;
        let mut out = None;
        let mut last_event = None;
        for _ in 0..row.steps {
            t += S / 10;
            let frame = t.saturating_sub((row.frame_age_s * 1e9) as u64);
            let input = ControlInput {
                t_ns: t,
                track: track(row.pad, frame),
                last_frame_t_ns: Some(frame),
                observed_centre_px: None,
                observed_theta_deg: None,
                telemetry: telemetry(row.fcu, row.height_m, t),
            };
            let o = c.step(&input);
            if o.event.is_some() {
                last_event = o.event.clone().map(|e| (e, t));
            }
            out = Some(o);
        }
        let out = out.unwrap();
        let got = (out.phase, kind(&out.command));
        if got != (row.to, row.cmd) {
            failures.push(format!(
                "row {i}: {:?} + {:?}/{:?} at {} m, frame {} s old, {} steps: expected {:?}/{:?}, got {:?}/{:?} ({:?})",
                row.from, row.pad, row.fcu, row.height_m, row.frame_age_s, row.steps, row.to, row.cmd, got.0, got.1, out.command
            ));
        }
        if row.to != row.from {
            // Every transition is an event with a reason and the time (in the last step).
            let e = last_event;
            let ok = e.as_ref().is_some_and(|(e, at)| {
                e.to == row.to && e.t_ns == *at && e.from == row.from && !e.reason.is_empty()
            });
            if !ok && got.0 == row.to {
                failures.push(format!(
                    "row {i}: transition to {:?} without a proper event: {e:?}",
                    row.to
                ));
            }
        }
    }
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}

#[test]
fn servo_signs_point_at_the_pad() {
    // Pad right of and below the image centre: it lies to the right and behind.
    let mut c = Controller::new(ControlConfig::default(), CameraModel::default(), 0.9).unwrap();
    c.force_phase(Phase::Acquire, T0, Some(3.5));
    let out = c.step(&ControlInput {
        t_ns: T0 + S / 10,
        track: track(Pad::OffCentre, T0 + S / 10),
        last_frame_t_ns: Some(T0 + S / 10),
        observed_centre_px: None,
        observed_theta_deg: None,
        telemetry: telemetry(Fcu::Flying, 3.5, T0 + S / 10),
    });
    let Command::Velocity(v) = out.command else {
        panic!("{:?}", out.command)
    };
    assert!(v.vy_mps > 0.0, "move right: {v:?}");
    assert!(v.vx_mps < 0.0, "move back: {v:?}");
    // Pad turned clockwise in the image: yaw clockwise.
    let out = c.step(&ControlInput {
        t_ns: T0 + 2 * S / 10,
        track: track(Pad::Turned, T0 + 2 * S / 10),
        last_frame_t_ns: Some(T0 + 2 * S / 10),
        observed_centre_px: None,
        observed_theta_deg: None,
        telemetry: telemetry(Fcu::Flying, 3.5, T0 + 2 * S / 10),
    });
    let Command::Velocity(v) = out.command else {
        panic!("{:?}", out.command)
    };
    assert!(v.yaw_rate_radps > 0.0, "{v:?}");
}

#[test]
fn searches_are_bounded() {
    // Lose the pad again and again: after max_search_retries searches the landing aborts.
    let mut config = ControlConfig::default();
    config.failsafe.max_search_retries = 2;
    let mut c = Controller::new(config, CameraModel::default(), 0.9).unwrap();
    c.force_phase(Phase::Acquire, T0, Some(3.0));
    let mut t = T0;
    let mut phases = vec![];
    for round in 0..3 {
        for k in 0..40 {
            t += S / 10;
            // Each round: pad visible 0.5 s, then lost.
            let pad = if k < 5 { Pad::Centred } else { Pad::Lost };
            let out = c.step(&ControlInput {
                t_ns: t,
                track: track(pad, t),
                last_frame_t_ns: Some(t),
                observed_centre_px: None,
                observed_theta_deg: None,
                telemetry: telemetry(Fcu::Flying, 3.0, t),
            });
            if let Some(e) = out.event {
                phases.push((round, e.to));
            }
        }
    }
    let searches = phases.iter().filter(|(_, p)| *p == Phase::Search).count();
    assert_eq!(searches, 2, "{phases:?}");
    assert_eq!(c.phase(), Phase::Aborted, "{phases:?}");
}

#[test]
fn search_climb_stops_at_the_search_height_without_a_height_sensor() {
    // No FCU height and no pad: the height is dead-reckoned from the commanded climb, so the
    // climb from 2 m to the 5 m search height (less its 0.2 m dead band) at 0.5 m/s takes
    // 5.6 s and then stops.
    let mut c = Controller::new(ControlConfig::default(), CameraModel::default(), 0.9).unwrap();
    c.force_phase(Phase::Search, T0, Some(2.0));
    let mut climbing_steps = 0;
    let mut last = Cmd::Climb;
    for k in 1..=140 {
        let t = T0 + k * S / 10;
        let mut tel = telemetry(Fcu::Flying, 0.0, t);
        tel.height_m = None;
        let out = c.step(&ControlInput {
            t_ns: t,
            track: track(Pad::Lost, t),
            last_frame_t_ns: Some(t),
            observed_centre_px: None,
            observed_theta_deg: None,
            telemetry: tel,
        });
        assert_eq!(out.phase, Phase::Search, "step {k}: {:?}", out.event);
        last = kind(&out.command);
        if last == Cmd::Climb {
            climbing_steps += 1;
        }
    }
    assert!(
        (56..=58).contains(&climbing_steps),
        "climbed for {climbing_steps} steps"
    );
    assert_eq!(last, Cmd::Stop);
}

#[test]
fn the_blind_final_holds_over_the_pad_and_climbs_when_carried_off_it() {
    let mut c = Controller::new(ControlConfig::default(), CameraModel::default(), 0.9).unwrap();
    c.force_phase(Phase::Final, T0, Some(0.5));
    let step = |c: &mut Controller, t: u64, pad: Pad, north_m: f64| {
        let mut tel = telemetry(Fcu::Flying, 0.5, t);
        tel.position_ned_m = Some([north_m, 0.0, -0.5]);
        c.step(&ControlInput {
            t_ns: t,
            track: track(pad, t),
            last_frame_t_ns: Some(t),
            observed_centre_px: None,
            observed_theta_deg: None,
            telemetry: tel,
        })
    };
    // The pad seen centred below the vehicle at the origin: that is where it is.
    let out = step(&mut c, T0 + S / 10, Pad::Centred, 0.0);
    assert_eq!(out.phase, Phase::Final);
    // Out of view, a gust carries the vehicle 0.2 m north: it is pulled back south.
    let out = step(&mut c, T0 + 2 * S / 10, Pad::Lost, 0.2);
    assert_eq!(out.phase, Phase::Final);
    let Command::Velocity(v) = out.command else {
        panic!("{:?}", out.command)
    };
    assert!(v.vx_mps < -0.1 && v.vz_mps > 0.0, "{v:?}");
    // Carried 0.35 m off: it climbs to find the pad rather than touch down off it.
    let out = step(&mut c, T0 + 3 * S / 10, Pad::Lost, 0.35);
    assert_eq!(out.phase, Phase::Search, "{out:?}");
    assert_eq!(kind(&out.command), Cmd::Climb);
    let reason = out.event.unwrap().reason;
    assert!(
        reason.starts_with("drifted 0.35 m from the pad in the blind final"),
        "{reason}"
    );
}

#[test]
fn the_wait_at_the_final_height_starts_again_with_each_new_descent() {
    // A real PX4 flight: 7.5 s at the final height off centre, the pad lost, found again
    // low, realigned; the next descent must wait its own final_align_timeout_s (8 s), not
    // land at once 50 px off on the first wait's clock.
    let mut c = Controller::new(ControlConfig::default(), CameraModel::default(), 0.9).unwrap();
    c.force_phase(Phase::Descend, T0, Some(0.5));
    let mut t = T0;
    let mut phases: Vec<(Phase, String)> = Vec::new();
    // Steps at 10 Hz, 0.5 m up and `north_m` north, until `until` or `steps` done; the
    // transitions into `phases`.
    let mut run = |c: &mut Controller, pad: Pad, north_m: f64, steps: u32, until: Option<Phase>| {
        let mut out = None;
        for _ in 0..steps {
            t += S / 10;
            let o = c.step(&ControlInput {
                t_ns: t,
                track: track(pad, t),
                last_frame_t_ns: Some(t),
                observed_centre_px: None,
                observed_theta_deg: None,
                telemetry: Telemetry {
                    position_ned_m: Some([north_m, 0.0, -0.5]),
                    ..telemetry(Fcu::Flying, 0.5, t)
                },
            });
            if let Some(e) = &o.event {
                phases.push((e.to, e.reason.clone()));
            }
            let done = until == Some(o.phase);
            out = Some(o);
            if done {
                break;
            }
        }
        (out.unwrap(), phases.clone())
    };
    assert_eq!(
        run(&mut c, Pad::Nudged, 0.0, 75, None).0.phase,
        Phase::Descend
    );
    // Lost 0.4 m from where it was: not landed on blind.
    let (out, seen) = run(&mut c, Pad::Lost, 0.4, 2, None);
    assert_eq!(out.phase, Phase::Search, "{seen:?}");
    let (out, seen) = run(&mut c, Pad::Nudged, 0.0, 60, Some(Phase::Descend));
    assert_eq!(out.phase, Phase::Descend, "{seen:?}");
    assert!(seen.iter().any(|(p, _)| *p == Phase::Align), "{seen:?}");
    let (out, seen) = run(&mut c, Pad::Nudged, 0.0, 70, None);
    assert_eq!(
        out.phase,
        Phase::Descend,
        "landed on the old wait: {seen:?}"
    );
    let (out, seen) = run(&mut c, Pad::Nudged, 0.0, 11, Some(Phase::Final));
    assert_eq!(out.phase, Phase::Final, "{seen:?}");
    let (_, reason) = seen.last().unwrap();
    assert!(
        reason.contains("after 8.0 s at the final height"),
        "{reason}"
    );
}

/// One step at 10 Hz in `phase` with the pad centred, the FCU's body velocity `velocity`.
fn step_with_velocity(
    c: &mut Controller,
    t: u64,
    height_m: f64,
    velocity: [f64; 3],
) -> control::ControlOutput {
    let mut tel = telemetry(Fcu::Flying, height_m, t);
    tel.velocity_body_mps = Some(velocity);
    tel.position_ned_m = Some([0.0, 0.0, -height_m]);
    c.step(&ControlInput {
        t_ns: t,
        track: track(Pad::Centred, t),
        last_frame_t_ns: Some(t),
        observed_centre_px: None,
        observed_theta_deg: None,
        telemetry: tel,
    })
}

#[test]
fn the_final_descent_waits_while_a_gust_carries_the_vehicle_across_the_pad() {
    let mut c = Controller::new(ControlConfig::default(), CameraModel::default(), 0.9).unwrap();
    c.force_phase(Phase::Descend, T0, Some(0.55));
    // Centred below the final height, but moving over the pad at 0.4 m/s: it waits.
    let out = step_with_velocity(&mut c, T0 + S / 10, 0.55, [0.4, 0.0, 0.0]);
    assert_eq!(out.phase, Phase::Descend, "{:?}", out.event);
    // Still over the pad: the final begins.
    let out = step_with_velocity(&mut c, T0 + 2 * S / 10, 0.55, [0.05, 0.0, 0.0]);
    assert_eq!(out.phase, Phase::Final, "{:?}", out.event);
    assert_eq!(kind(&out.command), Cmd::Down);
}

#[test]
fn the_wind_compensation_asks_for_what_the_fcu_does_not_fly_and_stops_at_touchdown() {
    let mut c = Controller::new(ControlConfig::default(), CameraModel::default(), 0.9).unwrap();
    c.force_phase(Phase::Align, T0, Some(2.0));
    // Commanded to hover over the pad, the FCU is pushed south at 0.3 m/s for 2 s.
    let mut last = None;
    for k in 1..=20 {
        let out = step_with_velocity(&mut c, T0 + k * S / 10, 2.0, [-0.3, 0.0, 0.0]);
        last = Some(out);
    }
    let out = last.unwrap();
    let Command::Velocity(v) = out.command else {
        panic!("{:?}", out.command)
    };
    let w = out.diagnostics.wind_compensation_mps.unwrap();
    assert!(w[0] > 0.2 && w[1].abs() < 0.01, "{w:?}");
    assert!(v.vx_mps > 0.2, "the command leans into the push: {v:?}");
    // In the final, touching down (the descent stalls below 0.2 m): nothing is added.
    c.force_phase(Phase::Final, T0 + 3 * S, Some(0.15));
    let t = T0 + 3 * S + S / 10;
    let _ = step_with_velocity(&mut c, t, 0.15, [0.0, 0.0, 0.6]);
    let out = step_with_velocity(&mut c, t + S / 10, 0.15, [0.0, 0.0, 0.02]);
    let Command::Velocity(v) = out.command else {
        panic!("{:?}", out.command)
    };
    assert!(v.vx_mps.abs() < 0.05, "still leaning on the ground: {v:?}");
}
