//! Whatever comes in, what goes out is finite and within limits.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use control::{ControlConfig, ControlInput, Controller, PaperTerms, Pid, PidConfig};
use msgs::{CameraModel, Command, LandedState, Phase, Telemetry, TrackState, TrackStatus};
use proptest::prelude::*;

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -1e4f64..1e4,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => any::<f64>(),
    ]
}

fn any_status() -> impl Strategy<Value = TrackStatus> {
    prop_oneof![
        Just(TrackStatus::Uninitialised),
        Just(TrackStatus::Locked),
        Just(TrackStatus::Coasting),
        Just(TrackStatus::Lost),
    ]
}

fn any_landed() -> impl Strategy<Value = LandedState> {
    prop_oneof![
        Just(LandedState::InAir),
        Just(LandedState::OnGround),
        Just(LandedState::Unknown)
    ]
}

#[derive(Debug, Clone)]
struct Step {
    dt_ns: i64,
    status: TrackStatus,
    centre: [f64; 2],
    size: [f64; 2],
    theta: f64,
    frame_age_ns: u64,
    link_ok: bool,
    offboard: bool,
    landed: LandedState,
    height: Option<f64>,
    attitude: [f64; 2],
}

fn any_step() -> impl Strategy<Value = Step> {
    (
        (
            -50_000_000i64..400_000_000,
            any_status(),
            [any_f64(), any_f64()],
            [any_f64(), any_f64()],
            any_f64(),
        ),
        (
            0u64..5_000_000_000,
            prop::bool::weighted(0.95),
            prop::bool::weighted(0.95),
            any_landed(),
        ),
        (prop::option::of(any_f64()), [any_f64(), any_f64()]),
    )
        .prop_map(
            |(
                (dt_ns, status, centre, size, theta),
                (frame_age_ns, link_ok, offboard, landed),
                (height, attitude),
            )| Step {
                dt_ns,
                status,
                centre,
                size,
                theta,
                frame_age_ns,
                link_ok,
                offboard,
                landed,
                height,
                attitude,
            },
        )
}

fn check(c: &Controller, cmd: &Command) -> Result<(), TestCaseError> {
    let l = c.limits();
    if let Command::Velocity(v) = cmd {
        for x in [v.vx_mps, v.vy_mps, v.vz_mps, v.yaw_rate_radps] {
            prop_assert!(x.is_finite(), "{v:?}");
        }
        prop_assert!(
            v.vx_mps.abs() <= l.lateral_mps && v.vy_mps.abs() <= l.lateral_mps,
            "{v:?}"
        );
        prop_assert!(
            v.vz_mps <= l.descent_mps && -v.vz_mps <= l.climb_mps,
            "{v:?}"
        );
        prop_assert!(v.yaw_rate_radps.abs() <= l.yaw_rate_radps, "{v:?}");
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn commands_stay_finite_and_within_limits(
        steps in prop::collection::vec(any_step(), 1..60),
        start in prop_oneof![Just(Phase::Idle), Just(Phase::Acquire), Just(Phase::Descend), Just(Phase::Hold), Just(Phase::Search), Just(Phase::Final)],
        paper in any::<bool>(),
    ) {
        let config = if paper { ControlConfig::paper(PaperTerms::Pid) } else { ControlConfig::default() };
        let mut c = Controller::new(config, CameraModel::default(), 0.9).unwrap();
        let mut t: u64 = 10_000_000_000;
        c.force_phase(start, t, Some(2.0));
        for s in steps {
            t = t.saturating_add_signed(s.dt_ns);
            let input = ControlInput {
                t_ns: t,
                track: TrackState {
                    t_ns: t,
                    status: s.status,
                    centre_px: s.centre,
                    width_px: s.size[0],
                    height_px: s.size[1],
                    theta_deg: s.theta,
                    velocity: [0.0; 5],
                    covariance_diag: [1.0; 10],
                    since_detection_ns: 0,
                    nis: None,
                },
                last_frame_t_ns: Some(t.saturating_sub(s.frame_age_ns)),
                observed_centre_px: None,
                observed_theta_deg: None,
                telemetry: Telemetry {
                    t_ns: t,
                    link_ok: s.link_ok,
                    armed: true,
                    offboard: s.offboard,
                    landed: s.landed,
                    height_m: s.height,
                    roll_rad: s.attitude[0],
                    pitch_rad: s.attitude[1],
                    yaw_rad: 0.0,
                    velocity_body_mps: None,
                    position_ned_m: None,
                    fcu_landing: false,
                },
            };
            let out = c.step(&input);
            check(&c, &out.command)?;
            if matches!(out.phase, Phase::Yielded) {
                prop_assert_eq!(out.command, Command::None);
            }
        }
    }

    #[test]
    fn pid_output_and_integrator_stay_clamped(
        samples in prop::collection::vec((0u64..300_000_000, any_f64(), any_f64()), 1..200),
        kp in 0.0f64..10.0, ki in 0.0f64..10.0, kd in 0.0f64..10.0,
        limit in 0.01f64..10.0, ilimit in 0.0f64..5.0,
    ) {
        let mut pid = Pid::new(PidConfig { kp, ki, kd, output_limit: limit, integrator_limit: ilimit, ..PidConfig::default() });
        let mut t = 0u64;
        for (dt, sp, m) in samples {
            t += dt;
            let out = pid.update(t, sp, m);
            prop_assert!(out.is_finite() && out.abs() <= limit, "{out}");
            prop_assert!(pid.integral().abs() <= ilimit, "{}", pid.integral());
        }
    }
}
