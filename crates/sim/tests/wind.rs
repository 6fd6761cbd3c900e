//! Wind: mean plus Dryden gusts, acting through drag; statistics and seeding.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::horizontal_distance;
use sim::{DrydenGust, SimConfig, Simulator, WindConfig, WindModel};

fn windy(mean: [f64; 3], sigma: f64) -> SimConfig {
    SimConfig {
        wind: WindConfig {
            mean_ned_mps: mean,
            gust_sigma_mps: sigma,
            gust_length_m: 50.0,
        },
        ..SimConfig::default()
    }
}

#[test]
fn gusts_have_the_configured_sigma_and_correlation_time() {
    // Airspeed 5 m/s, L = 50 m: T = 10 s. 20 000 s of gusts, sampled at 50 Hz.
    let (sigma, length, airspeed, dt) = (1.5, 50.0, 5.0, 0.02);
    let t_corr = length / airspeed;
    let mut g = DrydenGust::new(sigma, length, airspeed, 7);
    let n = 1_000_000;
    let lag = (t_corr / dt) as usize;
    let mut hist = vec![[0.0; 3]; lag + 1];
    let mut sum = [0.0; 3];
    let mut sum2 = [0.0; 3];
    let mut sum_lag_u = 0.0;
    for k in 0..n {
        let x = g.step(dt, airspeed);
        for i in 0..3 {
            sum[i] += x[i];
            sum2[i] += x[i] * x[i];
        }
        let old = hist[k % (lag + 1)];
        if k > lag {
            sum_lag_u += x[0] * old[0];
        }
        hist[k % (lag + 1)] = x;
    }
    for i in 0..3 {
        let mean = sum[i] / n as f64;
        let sd = (sum2[i] / n as f64 - mean * mean).sqrt();
        println!("gust axis {i}: mean {mean:.3} m/s, sd {sd:.3} m/s (σ = {sigma})");
        assert!((sd - sigma).abs() < 0.1 * sigma, "axis {i}: sd {sd}");
        assert!(mean.abs() < 0.1 * sigma, "axis {i}: mean {mean}");
    }
    // Longitudinal gusts are first order: autocorrelation e^{−1} at one correlation time.
    let rho = sum_lag_u / (n - lag - 1) as f64 / (sum2[0] / n as f64);
    println!("u autocorrelation at T: {rho:.3} (e^-1 = 0.368)");
    assert!((rho - (-1.0f64).exp()).abs() < 0.08, "{rho}");
}

#[test]
fn the_gust_statistics_do_not_depend_on_the_step() {
    // The exact discretisation: the same spectrum at 250 Hz and at 10 Hz.
    for dt in [0.004, 0.1] {
        let mut g = DrydenGust::new(1.0, 20.0, 4.0, 3);
        let n = (20_000.0 / dt) as usize;
        let mut s2 = 0.0;
        for _ in 0..n {
            let x = g.step(dt, 4.0);
            s2 += x[2] * x[2];
        }
        let sd = (s2 / n as f64).sqrt();
        assert!((sd - 1.0).abs() < 0.08, "dt {dt}: sd {sd}");
    }
}

#[test]
fn calm_config_has_no_wind() {
    let mut w = WindModel::new(&WindConfig::default(), 1);
    for _ in 0..100 {
        assert_eq!(w.step(0.004, [1.0, 2.0, 0.0]), [0.0; 3]);
    }
}

#[test]
fn hold_in_3mps_wind_with_gusts_stays_within_a_metre() {
    let start = [0.0, 0.0, -3.5];
    let mut s = Simulator::new_hovering(windy([3.0, 0.0, 0.0], 1.0), start, 0.0, 11).unwrap();
    let mut worst: f64 = 0.0;
    let mut worst_dz: f64 = 0.0;
    let mut wind_sum = [0.0; 3];
    let n = 1500;
    for _ in 0..n {
        s.step(0.02);
        let st = s.state();
        worst = worst.max(horizontal_distance(st.position_ned_m, start));
        worst_dz = worst_dz.max((st.position_ned_m[2] - start[2]).abs());
        let w = s.wind_ned_mps();
        for i in 0..3 {
            wind_sum[i] += w[i] / n as f64;
        }
    }
    println!(
        "hold in 3 m/s + σ 1 m/s gusts, 30 s: worst horizontal {worst:.3} m, vertical {worst_dz:.3} m; mean wind {wind_sum:?}"
    );
    assert!(worst < 1.0, "{worst}");
    assert!(worst_dz < 0.5, "{worst_dz}");
    // The wind did act: it pushed the vehicle about, and to hold against air moving north
    // the vehicle leans south (nose up at yaw 0).
    assert!(worst > 0.02, "{worst}");
    assert!(s.state().pitch_rad > 0.01, "{}", s.state().pitch_rad);
}

#[test]
fn same_seed_same_trajectory_different_seed_different() {
    let run = |seed: u64| {
        let mut s =
            Simulator::new_hovering(windy([2.0, -1.0, 0.0], 1.0), [0.0, 0.0, -3.0], 0.0, seed)
                .unwrap();
        let mut traj = Vec::new();
        for _ in 0..250 {
            s.step(0.02);
            traj.push(s.state());
        }
        traj
    };
    let a = run(5);
    let b = run(5);
    let c = run(6);
    assert_eq!(a, b);
    assert!(
        a.iter()
            .zip(&b)
            .all(|(x, y)| x.position_ned_m.map(f64::to_bits) == y.position_ned_m.map(f64::to_bits))
    );
    assert_ne!(
        a.last().unwrap().position_ned_m,
        c.last().unwrap().position_ned_m
    );
    let d = horizontal_distance(
        a.last().unwrap().position_ned_m,
        c.last().unwrap().position_ned_m,
    );
    assert!(d > 1e-3, "{d}");
}
