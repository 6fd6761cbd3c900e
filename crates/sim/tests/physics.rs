//! The rigid body, rotors, motors, drag and ground contact, with PX4 bypassed.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::DT;
use sim::{SimConfig, Simulator, VehicleParams};

fn hover_speed() -> f64 {
    VehicleParams::default().hover_rotor_speed_radps()
}

#[test]
fn hover_speed_carries_the_weight_and_more_speed_climbs_as_predicted() {
    let v = VehicleParams::default();
    assert!((v.hover_rotor_speed_radps() - 560.9).abs() < 0.5);
    assert!((4.0 * v.max_rotor_thrust_n() - 41.67).abs() < 0.05);

    let mut s = Simulator::new_hovering(SimConfig::default(), [0.0, 0.0, -5.0], 0.3, 1).unwrap();
    let w = hover_speed();
    s.set_motor_commands_direct(Some([w; 4]));
    s.step(1.0);
    let st = s.state();
    assert!(st.velocity_ned_mps[2].abs() < 1e-3, "{st:?}");
    assert!((st.position_ned_m[2] + 5.0).abs() < 1e-3, "{st:?}");
    assert!(st.roll_rad.abs() < 1e-4 && st.pitch_rad.abs() < 1e-4);

    // 2 % more speed: 4 % more thrust, a = g · (1.02² − 1) upwards.
    s.set_motor_commands_direct(Some([1.02 * w; 4]));
    s.step(0.1); // motors settle
    let v0 = s.state().velocity_ned_mps[2];
    s.step(0.5);
    let a = (s.state().velocity_ned_mps[2] - v0) / 0.5;
    let expect = -9.81 * (1.02f64.powi(2) - 1.0);
    assert!(
        (a - expect).abs() < 0.03 * expect.abs(),
        "a {a} expected {expect}"
    );
}

#[test]
fn free_fall_follows_half_g_t_squared() {
    let mut config = SimConfig::default();
    // Without air drag: this checks gravity and integration, not aerodynamics.
    config.vehicle.body_drag_area_m2 = 0.0;
    let z0 = -10.0;
    let mut s = Simulator::new_dropped(config, [0.0, 0.0, z0], 0.0, 1).unwrap();
    let mut checked = 0;
    for k in 1..=250 {
        s.step(DT);
        let t = k as f64 * DT;
        let st = s.state();
        assert!(!st.on_ground_contact);
        if k % 25 == 0 && t >= 0.3 {
            let expect = 0.5 * 9.81 * t * t;
            let fell = st.position_ned_m[2] - z0;
            assert!(
                (fell - expect).abs() <= 0.01 * expect,
                "t {t}: fell {fell} expected {expect}"
            );
            let v = st.velocity_ned_mps[2];
            assert!((v - 9.81 * t).abs() <= 0.005 * 9.81 * t, "t {t}: v {v}");
            checked += 1;
        }
    }
    assert_eq!(checked, 8);

    // With the default body drag the same fall is measurably shorter.
    let mut s = Simulator::new_dropped(SimConfig::default(), [0.0, 0.0, z0], 0.0, 1).unwrap();
    s.step(1.0);
    let fell = s.state().position_ned_m[2] - z0;
    assert!(fell < 0.99 * 0.5 * 9.81, "{fell}");
    assert!(fell > 0.9 * 0.5 * 9.81, "{fell}");
}

/// Starts at hover, applies per-rotor thrust factors (1 ± ε, total unchanged), and returns
/// the body angular acceleration measured between 0.1 s and 0.2 s, plus the motor speeds.
fn angular_accel_with(factors: [f64; 4]) -> ([f64; 3], [f64; 4]) {
    let mut s = Simulator::new_hovering(SimConfig::default(), [0.0, 0.0, -20.0], 0.0, 1).unwrap();
    let w = hover_speed();
    // Thrust ∝ ω²: thrust factor f needs speed factor √f.
    s.set_motor_commands_direct(Some(factors.map(|f| w * f.sqrt())));
    s.step(0.1);
    let r0 = s.state().angular_rate_body_radps;
    s.step(0.1);
    let st = s.state();
    let r1 = st.angular_rate_body_radps;
    (
        [
            (r1[0] - r0[0]) / 0.1,
            (r1[1] - r0[1]) / 0.1,
            (r1[2] - r0[2]) / 0.1,
        ],
        st.motor_speed_radps,
    )
}

#[test]
fn torque_signs_and_magnitudes_per_axis() {
    let v = VehicleParams::default();
    let eps = 0.02;
    let t_hover = v.mass_kg * 9.81 / 4.0;
    let dt_rotor = eps * t_hover;
    // Rotors: 0 front-right CCW, 1 rear-left CCW, 2 front-left CW, 3 rear-right CW.

    // More thrust on the right rotors: the right side rises, roll left (negative roll).
    let (a, _) = angular_accel_with([1.0 + eps, 1.0 - eps, 1.0 - eps, 1.0 + eps]);
    let expect = -4.0 * v.rotor_arm_y_m * dt_rotor / v.inertia_kgm2[0];
    assert!(a[0] < 0.0, "{a:?}");
    assert!(
        (a[0] - expect).abs() < 0.03 * expect.abs(),
        "{a:?} vs {expect}"
    );
    assert!(a[1].abs() < 0.02 * expect.abs() && a[2].abs() < 0.02 * expect.abs());

    // More thrust on the front rotors: nose up (positive pitch).
    let (a, _) = angular_accel_with([1.0 + eps, 1.0 - eps, 1.0 + eps, 1.0 - eps]);
    let expect = 4.0 * v.rotor_arm_x_m * dt_rotor / v.inertia_kgm2[1];
    assert!(a[1] > 0.0, "{a:?}");
    assert!((a[1] - expect).abs() < 0.03 * expect, "{a:?} vs {expect}");
    assert!(a[0].abs() < 0.02 * expect && a[2].abs() < 0.02 * expect);

    // More thrust on the CCW rotors: their reaction turns the airframe clockwise seen from
    // above (positive yaw in FRD).
    let (a, _) = angular_accel_with([1.0 + eps, 1.0 + eps, 1.0 - eps, 1.0 - eps]);
    let expect = 4.0 * v.yaw_moment_coefficient_m * dt_rotor / v.inertia_kgm2[2];
    assert!(a[2] > 0.0, "{a:?}");
    assert!((a[2] - expect).abs() < 0.03 * expect, "{a:?} vs {expect}");
    assert!(a[0].abs() < 0.05 * expect && a[1].abs() < 0.05 * expect);
}

/// The time at which `speed` first crosses 63.2 % of the way from `from` to `to`, with linear
/// interpolation between physics steps.
fn time_to_63(s: &mut Simulator, from: f64, to: f64) -> f64 {
    s.set_motor_commands_direct(Some([to; 4]));
    let target = from + (to - from) * (1.0 - (-1.0f64).exp());
    let mut prev = (0.0, from);
    for k in 1..=100 {
        s.step(DT);
        let w = s.state().motor_speed_radps[0];
        let t = k as f64 * DT;
        let crossed = if to > from { w >= target } else { w <= target };
        if crossed {
            let f = (target - prev.1) / (w - prev.1);
            return prev.0 + f * (t - prev.0);
        }
        prev = (t, w);
    }
    f64::INFINITY
}

#[test]
fn motor_lag_up_and_down() {
    let v = VehicleParams::default();
    let mut s = Simulator::new_hovering(SimConfig::default(), [0.0, 0.0, -30.0], 0.0, 1).unwrap();
    let w0 = hover_speed();
    let t_up = time_to_63(&mut s, w0, 800.0);
    s.step(0.2); // settle at 800
    assert!((s.state().motor_speed_radps[0] - 800.0).abs() < 0.01);
    let t_down = time_to_63(&mut s, 800.0, 400.0);
    assert!(
        (t_up - v.motor_tau_up_s).abs() < 0.1 * v.motor_tau_up_s,
        "up {t_up}"
    );
    assert!(
        (t_down - v.motor_tau_down_s).abs() < 0.1 * v.motor_tau_down_s,
        "down {t_down}"
    );
    assert!(t_down > 1.5 * t_up);
    // Commands are clamped to the maximum speed.
    s.set_motor_commands_direct(Some([5000.0; 4]));
    s.step(0.5);
    assert!(s.state().motor_speed_radps[0] <= v.max_rotor_speed_radps + 1e-9);
}

#[test]
fn dropped_from_half_a_metre_comes_to_rest_on_its_feet() {
    let v = VehicleParams::default();
    let gear = v.gear_depth_m();
    let mut s =
        Simulator::new_dropped(SimConfig::default(), [1.0, 2.0, -(0.5 + gear)], 0.4, 1).unwrap();
    let mut deepest_gear_z = f64::NEG_INFINITY;
    let mut touched_at = None;
    for k in 1..=500 {
        s.step(DT);
        let st = s.state();
        deepest_gear_z = deepest_gear_z.max(st.position_ned_m[2] + gear);
        if st.on_ground_contact && touched_at.is_none() {
            touched_at = Some(k as f64 * DT);
        }
    }
    let st = s.state();
    // Falling 0.5 m takes √(2·0.5/g) ≈ 0.32 s.
    let t = touched_at.unwrap();
    assert!((t - 0.32).abs() < 0.03, "touched at {t}");
    assert!(
        deepest_gear_z < 0.01,
        "sank {deepest_gear_z} m into the ground"
    );
    let z = st.position_ned_m[2];
    assert!(z > -0.15 && z < 0.0, "z {z}");
    assert!((z + gear).abs() < 0.01, "z {z}: not standing on the gear");
    let speed = st
        .velocity_ned_mps
        .iter()
        .map(|v| v * v)
        .sum::<f64>()
        .sqrt();
    assert!(speed < 0.01, "still moving at {speed}");
    assert!(st.roll_rad.abs() < 0.01 && st.pitch_rad.abs() < 0.01);
    assert!((st.yaw_rad - 0.4).abs() < 0.01);
    assert!(st.on_ground_contact && st.landed && !st.armed);
    assert!((st.position_ned_m[0] - 1.0).abs() < 0.01 && (st.position_ned_m[1] - 2.0).abs() < 0.01);
}

#[test]
fn on_the_ground_it_stays_put() {
    let mut s = Simulator::new_on_ground(SimConfig::default(), [3.0, -4.0], -2.0, 9).unwrap();
    let st0 = s.state();
    assert!(st0.on_ground_contact && st0.landed && !st0.armed);
    s.step(5.0);
    let st = s.state();
    for i in 0..3 {
        assert!(
            (st.position_ned_m[i] - st0.position_ned_m[i]).abs() < 0.005,
            "{st:?}"
        );
    }
    assert!((st.position_ned_m[2] + VehicleParams::default().gear_depth_m()).abs() < 0.01);
}
