//! Scenarios: the distributions a simulated landing starts from, and one sampled episode.

use detect::scene::SplitMix64;
use serde::{Deserialize, Serialize};
use sim::WindConfig;
use std::f64::consts::FRAC_PI_2;

/// `[scenario]`: where landings start, where the pad is, the weather. Ranges are `[min, max]`
/// and sampled uniformly per episode from its seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioConfig {
    /// How the vehicle starts: `hovering` (armed, in Hold at the start pose; lockstep and
    /// SITL) or `ground` (disarmed on the ground below it; SITL only, a client takes off).
    pub start: StartMode,
    /// Start height above the ground, m.
    pub start_height_m: [f64; 2],
    /// Horizontal distance from the pad at the start, m (direction uniform).
    pub start_offset_m: [f64; 2],
    /// Vehicle yaw at the start relative to the pad, degrees.
    pub start_yaw_deg: [f64; 2],
    /// Pad yaw (0: template up = north), degrees.
    pub pad_yaw_deg: [f64; 2],
    /// A moving pad: a constant velocity over the ground (north, east), m/s, added to the
    /// path below. Its yaw stays `pad_yaw_deg`.
    pub pad_velocity_ne_mps: [f64; 2],
    /// A moving pad on a vehicle (a rover, a truck bed, a boat deck): its speed along
    /// `pad_path`, m/s. Its yaw follows its heading (plus `pad_yaw_deg`), as a deck does.
    pub pad_speed_mps: [f64; 2],
    /// Its heading at the start, degrees from north (`[0, 360]`: any heading).
    pub pad_heading_deg: [f64; 2],
    pub pad_path: PadPath,
    /// `circle`: the radius, m (turning right).
    pub pad_circle_radius_m: f64,
    /// `stop_and_go`: acceleration and braking, m/s².
    pub pad_accel_mps2: f64,
    /// `stop_and_go`: time at speed, then time stopped, s.
    pub pad_go_s: f64,
    pub pad_stop_s: f64,
    /// Mean wind speed, m/s (direction uniform).
    pub wind_speed_mps: [f64; 2],
    /// Gust intensity (Dryden σ), m/s.
    pub gust_sigma_mps: f64,
    /// Gust scale length, m.
    pub gust_length_m: f64,
    /// An episode that has not landed by then ends as a failure, s (simulated).
    pub timeout_s: f64,
}

impl Default for ScenarioConfig {
    /// The paper's test: 3.5 m up, 1–2 m off, calm.
    fn default() -> Self {
        Self {
            start: StartMode::Hovering,
            start_height_m: [3.5, 3.5],
            start_offset_m: [1.0, 2.0],
            start_yaw_deg: [-40.0, 40.0],
            pad_yaw_deg: [0.0, 0.0],
            pad_velocity_ne_mps: [0.0, 0.0],
            pad_speed_mps: [0.0, 0.0],
            pad_heading_deg: [0.0, 360.0],
            pad_path: PadPath::Straight,
            pad_circle_radius_m: 5.0,
            pad_accel_mps2: 0.5,
            pad_go_s: 4.0,
            pad_stop_s: 2.0,
            wind_speed_mps: [0.0, 0.0],
            gust_sigma_mps: 0.0,
            gust_length_m: 50.0,
            timeout_s: 90.0,
        }
    }
}

impl ScenarioConfig {
    pub fn validate(&self) -> anyhow::Result<()> {
        let range = |name: &str, r: [f64; 2], min: f64| {
            if r.iter().all(|v| v.is_finite()) && r[0] <= r[1] && r[0] >= min {
                Ok(())
            } else {
                Err(anyhow::anyhow!(
                    "scenario.{name} = {r:?} must be [min, max] with min ≤ max, min ≥ {min}"
                ))
            }
        };
        range("start_height_m", self.start_height_m, 0.3)?;
        range("start_offset_m", self.start_offset_m, 0.0)?;
        range("start_yaw_deg", self.start_yaw_deg, -180.0)?;
        range("pad_yaw_deg", self.pad_yaw_deg, -360.0)?;
        range("wind_speed_mps", self.wind_speed_mps, 0.0)?;
        range("pad_speed_mps", self.pad_speed_mps, 0.0)?;
        range("pad_heading_deg", self.pad_heading_deg, -360.0)?;
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(anyhow::anyhow!("scenario.{name} = {v} must be positive"))
            }
        };
        positive("pad_circle_radius_m", self.pad_circle_radius_m)?;
        positive("pad_accel_mps2", self.pad_accel_mps2)?;
        if !(self.pad_go_s.is_finite() && self.pad_go_s >= 0.0) {
            anyhow::bail!("scenario.pad_go_s = {} must not be negative", self.pad_go_s);
        }
        if !(self.pad_stop_s.is_finite() && self.pad_stop_s >= 0.0) {
            anyhow::bail!(
                "scenario.pad_stop_s = {} must not be negative",
                self.pad_stop_s
            );
        }
        if !self.pad_velocity_ne_mps.iter().all(|v| v.is_finite()) {
            anyhow::bail!("scenario.pad_velocity_ne_mps must be finite");
        }
        if !(self.gust_sigma_mps.is_finite() && self.gust_sigma_mps >= 0.0) {
            anyhow::bail!(
                "scenario.gust_sigma_mps = {} must not be negative",
                self.gust_sigma_mps
            );
        }
        if !(self.gust_length_m.is_finite() && self.gust_length_m > 0.0) {
            anyhow::bail!(
                "scenario.gust_length_m = {} must be positive",
                self.gust_length_m
            );
        }
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0) {
            anyhow::bail!("scenario.timeout_s = {} must be positive", self.timeout_s);
        }
        Ok(())
    }

    /// The episode for `seed`: the same seed always gives the same episode.
    pub fn sample(&self, seed: u64) -> Episode {
        let mut rng = SplitMix64::new(seed ^ 0x5eed_5eed_5eed_5eed);
        // Every range takes one draw, fixed or not, so that widening one range leaves the
        // others' values for a seed unchanged.
        let mut pick = |r: [f64; 2]| rng.range(r[0], r[1]);
        let height = pick(self.start_height_m);
        let offset = pick(self.start_offset_m);
        let bearing = pick([0.0, std::f64::consts::TAU]);
        let pad_yaw = pick(self.pad_yaw_deg).to_radians();
        let yaw = pad_yaw + pick(self.start_yaw_deg).to_radians();
        let wind_speed = pick(self.wind_speed_mps);
        let wind_dir = pick([0.0, std::f64::consts::TAU]);
        // Drawn after the older ranges, so that their values for a seed did not change.
        let pad_speed = pick(self.pad_speed_mps);
        let pad_heading = pick(self.pad_heading_deg).to_radians();
        let pad_path = if pad_speed > 0.0 {
            match self.pad_path {
                PadPath::Straight => PathSample::Straight,
                PadPath::Circle => PathSample::Circle {
                    radius_m: self.pad_circle_radius_m,
                },
                PadPath::StopAndGo => PathSample::StopAndGo {
                    accel_mps2: self.pad_accel_mps2,
                    go_s: self.pad_go_s,
                    stop_s: self.pad_stop_s,
                },
            }
        } else {
            PathSample::Straight
        };
        Episode {
            seed,
            start_position_ned_m: [offset * bearing.cos(), offset * bearing.sin(), -height],
            start_yaw_rad: yaw,
            pad_yaw_rad: pad_yaw,
            pad_velocity_ne_mps: self.pad_velocity_ne_mps,
            pad_speed_mps: pad_speed,
            pad_heading_rad: pad_heading,
            pad_path,
            wind: WindConfig {
                mean_ned_mps: [
                    wind_speed * wind_dir.cos(),
                    wind_speed * wind_dir.sin(),
                    0.0,
                ],
                gust_sigma_mps: self.gust_sigma_mps,
                gust_length_m: self.gust_length_m,
            },
        }
    }
}

/// How a moving pad moves (`scenario.pad_path`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PadPath {
    /// On at its speed and heading.
    Straight,
    /// A circle of `pad_circle_radius_m`, turning right.
    Circle,
    /// A rover in traffic: accelerates to its speed, drives `pad_go_s`, brakes to a stop,
    /// waits `pad_stop_s`, again and again.
    StopAndGo,
}

/// One episode's path, with its parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PathSample {
    Straight,
    Circle {
        radius_m: f64,
    },
    StopAndGo {
        accel_mps2: f64,
        go_s: f64,
        stop_s: f64,
    },
}

/// How an episode starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StartMode {
    Hovering,
    Ground,
}

/// One sampled landing.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    pub seed: u64,
    pub start_position_ned_m: [f64; 3],
    pub start_yaw_rad: f64,
    pub pad_yaw_rad: f64,
    pub pad_velocity_ne_mps: [f64; 2],
    /// Speed along the path, m/s (0: the pad moves only at `pad_velocity_ne_mps`).
    pub pad_speed_mps: f64,
    /// Heading at the start, rad from north.
    pub pad_heading_rad: f64,
    pub pad_path: PathSample,
    pub wind: WindConfig,
}

/// Where the pad is at a time, and how it moves then.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PadPose {
    pub centre_ned_m: [f64; 2],
    pub yaw_rad: f64,
    /// Its velocity over the ground (north, east), m/s.
    pub velocity_ne_mps: [f64; 2],
    /// Its yaw rate, rad/s.
    pub yaw_rate_radps: f64,
}

impl Episode {
    /// The pad starts at the origin; negative times are the start.
    pub fn pad_at(&self, t_s: f64) -> PadPose {
        let t = if t_s.is_finite() { t_s.max(0.0) } else { 0.0 };
        let v = self.pad_speed_mps;
        let h0 = self.pad_heading_rad;
        // Distance along the path and speed now (the heading of a straight path is fixed).
        let (along_m, speed, heading, yaw_rate) = match self.pad_path {
            PathSample::Straight => (v * t, v, h0, 0.0),
            PathSample::Circle { radius_m } => {
                let w = v / radius_m;
                (v * t, v, h0 + w * t, w)
            }
            PathSample::StopAndGo {
                accel_mps2,
                go_s,
                stop_s,
            } => {
                let (s, speed) = stop_and_go(t, v, accel_mps2, go_s, stop_s);
                (s, speed, h0, 0.0)
            }
        };
        let (pos, vel) = match self.pad_path {
            PathSample::Circle { radius_m } if v > 0.0 => {
                // Turning right about a centre to the right of the start heading.
                let centre = [
                    -radius_m * (h0 - FRAC_PI_2).cos(),
                    -radius_m * (h0 - FRAC_PI_2).sin(),
                ];
                let phi = heading - FRAC_PI_2;
                (
                    [
                        centre[0] + radius_m * phi.cos(),
                        centre[1] + radius_m * phi.sin(),
                    ],
                    [speed * heading.cos(), speed * heading.sin()],
                )
            }
            _ => (
                [along_m * h0.cos(), along_m * h0.sin()],
                [speed * h0.cos(), speed * h0.sin()],
            ),
        };
        let c = self.pad_velocity_ne_mps;
        let moving = v > 0.0;
        PadPose {
            centre_ned_m: [pos[0] + c[0] * t, pos[1] + c[1] * t],
            // A deck's yaw follows its heading; a pad only carried along keeps its own.
            yaw_rad: self.pad_yaw_rad + if moving { heading } else { 0.0 },
            velocity_ne_mps: [vel[0] + c[0], vel[1] + c[1]],
            yaw_rate_radps: yaw_rate,
        }
    }
}

/// Distance (m) and speed (m/s) at `t_s` of a rover that accelerates at `accel` to `speed`,
/// drives `go_s`, brakes as hard, stands `stop_s`, and repeats.
fn stop_and_go(t_s: f64, speed: f64, accel: f64, go_s: f64, stop_s: f64) -> (f64, f64) {
    let ramp_s = speed / accel;
    let ramp_m = 0.5 * speed * ramp_s;
    let period_s = 2.0 * ramp_s + go_s + stop_s;
    let per_cycle_m = 2.0 * ramp_m + speed * go_s;
    if period_s <= 0.0 {
        return (0.0, 0.0);
    }
    let cycles = (t_s / period_s).floor();
    let u = t_s - cycles * period_s;
    let base = cycles * per_cycle_m;
    if u < ramp_s {
        (base + 0.5 * accel * u * u, accel * u)
    } else if u < ramp_s + go_s {
        (base + ramp_m + speed * (u - ramp_s), speed)
    } else if u < 2.0 * ramp_s + go_s {
        let b = u - ramp_s - go_s;
        (
            base + ramp_m + speed * go_s + speed * b - 0.5 * accel * b * b,
            speed - accel * b,
        )
    } else {
        (base + per_cycle_m, 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(config: &ScenarioConfig) -> Episode {
        config.sample(7)
    }

    /// Positions and the reported velocities agree (a central difference), for every path.
    #[test]
    fn paths_move_as_their_velocity_says() {
        for path in [PadPath::Straight, PadPath::Circle, PadPath::StopAndGo] {
            let c = ScenarioConfig {
                pad_speed_mps: [0.8, 0.8],
                pad_heading_deg: [30.0, 30.0],
                pad_path: path,
                pad_velocity_ne_mps: [0.1, -0.2],
                ..ScenarioConfig::default()
            };
            let e = episode(&c);
            assert_eq!(e.pad_at(0.0).centre_ned_m, [0.0, 0.0], "{path:?}");
            for k in 1..300 {
                let t = k as f64 * 0.1;
                let (a, b) = (e.pad_at(t - 1e-4), e.pad_at(t + 1e-4));
                let v = e.pad_at(t).velocity_ne_mps;
                for (i, v_i) in v.iter().enumerate() {
                    let d = (b.centre_ned_m[i] - a.centre_ned_m[i]) / 2e-4;
                    assert!((d - v_i).abs() < 1e-3, "{path:?} t {t}: {d} vs {v_i}");
                }
                let dyaw = (b.yaw_rad - a.yaw_rad) / 2e-4;
                assert!((dyaw - e.pad_at(t).yaw_rate_radps).abs() < 1e-3);
            }
        }
    }

    #[test]
    fn a_circle_comes_back_and_a_rover_stops() {
        let c = ScenarioConfig {
            pad_speed_mps: [0.5, 0.5],
            pad_heading_deg: [90.0, 90.0],
            pad_path: PadPath::Circle,
            pad_circle_radius_m: 5.0,
            ..ScenarioConfig::default()
        };
        let e = episode(&c);
        let lap_s = std::f64::consts::TAU * 5.0 / 0.5;
        let half = e.pad_at(lap_s / 2.0);
        // Heading east, turning right: half a lap later 10 m south, heading west.
        assert!((half.centre_ned_m[0] + 10.0).abs() < 1e-9, "{half:?}");
        assert!(half.centre_ned_m[1].abs() < 1e-9, "{half:?}");
        let back = e.pad_at(lap_s).centre_ned_m;
        assert!(back[0].hypot(back[1]) < 1e-9, "{back:?}");
        let go = ScenarioConfig {
            pad_speed_mps: [1.0, 1.0],
            pad_path: PadPath::StopAndGo,
            pad_accel_mps2: 0.5,
            pad_go_s: 4.0,
            pad_stop_s: 2.0,
            ..ScenarioConfig::default()
        };
        let e = episode(&go);
        // 2 s ramp, 4 s at speed, 2 s braking, 2 s stopped: 1 + 4 + 1 = 6 m a cycle.
        let stopped = e.pad_at(9.0);
        assert_eq!(stopped.velocity_ne_mps, [0.0, 0.0]);
        let d = stopped.centre_ned_m;
        assert!((d[0].hypot(d[1]) - 6.0).abs() < 1e-9, "{d:?}");
        assert!(
            (e.pad_at(14.0).velocity_ne_mps[0].hypot(e.pad_at(14.0).velocity_ne_mps[1]) - 1.0)
                .abs()
                < 1e-9
        );
    }

    #[test]
    fn bad_paths_are_named() {
        let cases = [
            (
                ScenarioConfig {
                    pad_circle_radius_m: 0.0,
                    ..ScenarioConfig::default()
                },
                "pad_circle_radius_m",
            ),
            (
                ScenarioConfig {
                    pad_speed_mps: [1.0, 0.5],
                    ..ScenarioConfig::default()
                },
                "pad_speed_mps",
            ),
        ];
        for (c, field) in cases {
            let e = c
                .validate()
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(e.contains(field), "{e}");
        }
    }
}
