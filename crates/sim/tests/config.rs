//! Configs: defaults, validation naming the bad field, serde rules; pose checks.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use serde::Deserialize;
use serde::de::value::{Error as DeError, MapDeserializer};
use sim::{OffboardLossAction, Px4Params, SimConfig, SimError, Simulator, VehicleParams};

#[test]
fn defaults_are_the_f450_and_px4() {
    let c = SimConfig::default();
    assert_eq!(c.physics_rate_hz, 250.0);
    assert!(c.rangefinder);
    assert_eq!(c.offboard_loss, OffboardLossAction::Land);
    assert_eq!(c.vehicle.mass_kg, 1.65);
    assert_eq!(c.vehicle.inertia_kgm2, [0.014959, 0.022005, 0.028033]);
    assert_eq!(c.px4.mpc_xy_vel_p_acc, 1.8);
    assert_eq!(c.px4.mc_roll_p, 6.5);
    assert_eq!(c.wind.gust_length_m, 50.0);
    c.validate().unwrap();
    let v = c.vehicle;
    assert!((v.hover_thrust_fraction() - 0.3884).abs() < 1e-3);
    assert!((v.gear_depth_m() - 0.1).abs() < 1e-12);
}

#[test]
fn validation_names_the_field() {
    let mut c = SimConfig::default();
    c.vehicle.mass_kg = -1.0;
    let e = c.validate().unwrap_err();
    assert!(e.to_string().contains("vehicle.mass_kg"), "{e}");
    let mut c = SimConfig::default();
    c.vehicle.mass_kg = 10.0; // more than 41.7 N can lift
    assert!(matches!(
        c.validate(),
        Err(SimError::InvalidConfig {
            field: "vehicle.mass_kg",
            ..
        })
    ));
    let mut c = SimConfig::default();
    c.px4.mpc_tiltmax_air_deg = 95.0;
    assert!(
        c.validate()
            .unwrap_err()
            .to_string()
            .contains("mpc_tiltmax_air_deg")
    );
    let c = SimConfig {
        physics_rate_hz: f64::NAN,
        ..SimConfig::default()
    };
    assert!(
        c.validate()
            .unwrap_err()
            .to_string()
            .contains("physics_rate_hz")
    );
    let mut c = SimConfig::default();
    c.wind.gust_length_m = 0.0;
    assert!(
        c.validate()
            .unwrap_err()
            .to_string()
            .contains("wind.gust_length_m")
    );
    let mut c = SimConfig::default();
    c.px4.mpc_thr_min = 0.5; // above hover
    assert!(
        c.validate()
            .unwrap_err()
            .to_string()
            .contains("mpc_thr_min")
    );
    assert!(Simulator::new_hovering(c, [0.0, 0.0, -3.0], 0.0, 1).is_err());
}

#[test]
fn serde_defaults_and_unknown_fields() {
    let one =
        |k: &'static str, v: f64| MapDeserializer::<_, DeError>::new(vec![(k, v)].into_iter());
    let v = VehicleParams::deserialize(one("mass_kg", 2.0)).unwrap();
    assert_eq!(v.mass_kg, 2.0);
    assert_eq!(v.inertia_kgm2, VehicleParams::default().inertia_kgm2);
    let e = VehicleParams::deserialize(one("mass_kgs", 2.0)).unwrap_err();
    assert!(e.to_string().contains("mass_kgs"), "{e}");
    let p = Px4Params::deserialize(one("mc_roll_p", 4.0)).unwrap();
    assert_eq!(p.mc_roll_p, 4.0);
    assert_eq!(p.mc_pitch_p, 6.5);
    assert!(Px4Params::deserialize(one("MC_ROLL_P", 4.0)).is_err());
    let c = SimConfig::deserialize(one("physics_rate_hz", 500.0)).unwrap();
    assert_eq!(c.physics_rate_hz, 500.0);
    assert_eq!(c.vehicle, VehicleParams::default());
    assert!(SimConfig::deserialize(one("rate_hz", 500.0)).is_err());
}

#[test]
fn bad_poses_are_refused() {
    let c = SimConfig::default();
    let e = Simulator::new_hovering(c.clone(), [0.0, 0.0, 1.0], 0.0, 1).unwrap_err();
    assert!(e.to_string().contains("position_ned_m[2]"), "{e}");
    let e = Simulator::new_hovering(c.clone(), [f64::NAN, 0.0, -3.0], 0.0, 1).unwrap_err();
    assert!(e.to_string().contains("position_ned_m[0]"), "{e}");
    let e = Simulator::new_on_ground(c.clone(), [0.0, 0.0], f64::INFINITY, 1).unwrap_err();
    assert!(e.to_string().contains("yaw_rad"), "{e}");
    // Another physics rate works too.
    let c500 = SimConfig {
        physics_rate_hz: 500.0,
        ..c
    };
    let mut s = Simulator::new_hovering(c500, [0.0, 0.0, -3.0], 0.0, 1).unwrap();
    assert_eq!(s.physics_period_ns(), 2_000_000);
    s.step(2.0);
    assert!((s.state().position_ned_m[2] + 3.0).abs() < 0.02);
}
