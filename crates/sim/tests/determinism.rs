//! Lockstep: bit-identical replays, sub-stepping, and the cost of a step.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::cmd;
use sim::{FlightMode, SimConfig, Simulator, VehicleState, WindConfig};

fn config() -> SimConfig {
    SimConfig {
        wind: WindConfig {
            mean_ned_mps: [1.5, 2.0, 0.0],
            gust_sigma_mps: 0.8,
            gust_length_m: 30.0,
        },
        ..SimConfig::default()
    }
}

/// 20 s of a scripted flight: Offboard manoeuvres, then Land.
fn fly(seed: u64) -> Vec<VehicleState> {
    let mut s = Simulator::new_hovering(config(), [0.0, 0.0, -3.5], 0.3, seed).unwrap();
    s.set_velocity_setpoint(&cmd(0.0, 0.0, 0.0, 0.0));
    s.request_mode(FlightMode::Offboard).unwrap();
    let mut out = Vec::new();
    for k in 0..1000 {
        let t = k as f64 * 0.02;
        let c = if t < 5.0 {
            cmd(1.0, 0.0, 0.0, 0.2)
        } else if t < 10.0 {
            cmd(-0.5, 0.8, 0.3, -0.3)
        } else {
            cmd(0.0, 0.0, 0.0, 0.0)
        };
        if k == 700 {
            s.request_mode(FlightMode::Land).unwrap();
        }
        s.set_velocity_setpoint(&c);
        s.step(0.02);
        out.push(s.state());
    }
    out
}

fn bits(s: &VehicleState) -> Vec<u64> {
    let mut v: Vec<u64> = s.position_ned_m.iter().map(|x| x.to_bits()).collect();
    v.extend(s.velocity_ned_mps.iter().map(|x| x.to_bits()));
    v.extend(s.body_to_ned.iter().flatten().map(|x| x.to_bits()));
    v.extend(s.angular_rate_body_radps.iter().map(|x| x.to_bits()));
    v.extend(s.motor_speed_radps.iter().map(|x| x.to_bits()));
    v.push(s.t_ns);
    v
}

#[test]
fn same_seed_and_inputs_give_bit_identical_states() {
    let a = fly(42);
    let b = fly(42);
    assert_eq!(a.len(), 1000);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(bits(x), bits(y), "diverged at t = {} ns", x.t_ns);
        assert_eq!(x, y);
    }
    assert_eq!(a.last().unwrap().t_ns, 20_000_000_000);
    // The flight did something: it moved and landed.
    let last = a.last().unwrap();
    assert!(last.landed, "{last:?}");
}

#[test]
fn step_sizes_do_not_change_the_result() {
    let mk = || Simulator::new_hovering(config(), [0.0, 0.0, -3.0], 0.0, 3).unwrap();
    let mut a = mk();
    let mut b = mk();
    let mut c = mk();
    a.step(0.1);
    for _ in 0..25 {
        b.step(0.004);
    }
    // 0.01 s is 2.5 physics periods: the remainder is carried.
    for _ in 0..10 {
        c.step(0.01);
    }
    assert_eq!(a.time_ns(), 100_000_000);
    assert_eq!(b.time_ns(), 100_000_000);
    assert_eq!(c.time_ns(), 100_000_000);
    assert_eq!(bits(&a.state()), bits(&b.state()));
    assert_eq!(bits(&a.state()), bits(&c.state()));
    // Odd sizes: 7 ms = 1.75 periods.
    let mut d = mk();
    d.step(0.007);
    assert_eq!(d.time_ns(), 4_000_000);
    d.step(0.007);
    assert_eq!(d.time_ns(), 12_000_000);
    // Nothing for non-positive or non-finite steps.
    d.step(0.0);
    d.step(-1.0);
    d.step(f64::NAN);
    d.step(f64::INFINITY);
    assert_eq!(d.time_ns(), 12_000_000);
}

/// Cost of `step(0.1)` (25 physics steps) while flying in gusts. Run with
/// `cargo test --release -p sim --test determinism -- --ignored --nocapture`.
#[test]
#[ignore]
fn cost_of_a_physics_step() {
    let mut s = Simulator::new_hovering(config(), [0.0, 0.0, -3.5], 0.0, 1).unwrap();
    s.set_velocity_setpoint(&cmd(1.0, 0.0, 0.0, 0.1));
    s.request_mode(FlightMode::Offboard).unwrap();
    s.step(1.0);
    let n = 400;
    let start = std::time::Instant::now();
    for _ in 0..n {
        s.set_velocity_setpoint(&cmd(1.0, 0.0, 0.0, 0.1));
        s.step(0.1);
    }
    let per_call = start.elapsed() / n;
    println!(
        "step(0.1): {per_call:?} per call, {:?} per physics step",
        per_call / 25
    );
    assert!(per_call < std::time::Duration::from_millis(1));
}
