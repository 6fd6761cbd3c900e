//! Scenarios: the distributions a simulated landing starts from, and one sampled episode.

use detect::scene::SplitMix64;
use serde::{Deserialize, Serialize};
use sim::WindConfig;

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
    /// A moving pad: its velocity over the ground (north, east), m/s.
    pub pad_velocity_ne_mps: [f64; 2],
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
        Episode {
            seed,
            start_position_ned_m: [offset * bearing.cos(), offset * bearing.sin(), -height],
            start_yaw_rad: yaw,
            pad_yaw_rad: pad_yaw,
            pad_velocity_ne_mps: self.pad_velocity_ne_mps,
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
    pub wind: WindConfig,
}

/// Where the pad is at a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PadPose {
    pub centre_ned_m: [f64; 2],
    pub yaw_rad: f64,
}

impl Episode {
    /// The pad starts at the origin and moves at its constant velocity.
    pub fn pad_at(&self, t_s: f64) -> PadPose {
        PadPose {
            centre_ned_m: [
                self.pad_velocity_ne_mps[0] * t_s,
                self.pad_velocity_ne_mps[1] * t_s,
            ],
            yaw_rad: self.pad_yaw_rad,
        }
    }
}
