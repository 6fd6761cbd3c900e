//! Typed configuration, read from TOML. Unknown keys are errors, and every error names the
//! file and the key.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use control::ControlConfig;
use detect::{DetectorConfig, PadTemplate};
use msgs::CameraModel;
use serde::{Deserialize, Serialize};
use track::TrackerConfig;

pub mod daemon;
pub mod log;
pub mod ranges;
#[cfg(feature = "sim")]
pub mod scenario;
#[cfg(feature = "sim")]
pub mod sitl;

pub use daemon::{DaemonConfig, Engage};
pub use log::LogConfig;
#[cfg(feature = "sim")]
pub use scenario::ScenarioConfig;
#[cfg(feature = "sim")]
pub use sitl::{AutopilotSitlConfig, ClientUrl, SitlConfig};

/// The landing pad.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PadConfig {
    /// An image of the pad (its edges are the image's edges). None: the built-in pad, the
    /// one `touchdown pad` prints.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub template: Option<PathBuf>,
    /// Side of the printed pad, metres (outer edge of the black border).
    pub side_m: f64,
    /// An ArUco or AprilTag marker nested at the pad's centre, found when the camera is too
    /// close to see the pad whole. With the built-in pad it is drawn in (`touchdown pad`
    /// prints it); a `template` image must already show it there.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub marker: Option<detect::MarkerSpec>,
}

impl Default for PadConfig {
    fn default() -> Self {
        Self {
            template: None,
            side_m: 0.9,
            marker: None,
        }
    }
}

impl PadConfig {
    /// Loads the template this section describes. Relative paths are taken from `base_dir`
    /// (the config file's folder), so a config and its pad image travel together.
    pub fn load_template(&self, base_dir: &Path) -> Result<PadTemplate> {
        match &self.template {
            Some(path) => {
                let path = if path.is_relative() {
                    base_dir.join(path)
                } else {
                    path.clone()
                };
                Ok(PadTemplate::from_file(&path, self.side_m)?)
            }
            None => match &self.marker {
                None => Ok(PadTemplate::generated(GENERATED_TEMPLATE_PX, self.side_m)?),
                Some(spec) => Ok(PadTemplate::generated_with_marker(
                    GENERATED_MARKER_TEMPLATE_PX,
                    self.side_m,
                    Some(&detect::MarkerPattern::new(spec)?),
                )?),
            },
        }
    }
}

/// Resolution of the built-in pad with a marker: the marker's cells stay several texels wide
/// in the simulator's texture when the camera is a few centimetres above them.
pub(crate) const GENERATED_MARKER_TEMPLATE_PX: u32 = 1024;

/// Resolution the built-in pad is rendered at for matching (the detector resizes it to its
/// `template_px`; this is only the source).
pub const GENERATED_TEMPLATE_PX: u32 = 512;

/// Everything a run is told. Sections missing from a file take their defaults.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub pad: PadConfig,
    pub camera: CameraModel,
    pub detector: DetectorConfig,
    pub tracker: TrackerConfig,
    pub control: ControlConfig,
    /// The MAVLink link to the flight controller (daemon).
    pub link: mavlink_link::LinkConfig,
    /// How the daemon engages.
    pub daemon: DaemonConfig,
    /// Where and how runs are logged.
    pub log: LogConfig,
    #[cfg(feature = "sim")]
    pub sitl: SitlConfig,
    #[cfg(feature = "sim")]
    pub render: render::RenderConfig,
    #[cfg(feature = "sim")]
    pub sim: sim::SimConfig,
    #[cfg(feature = "sim")]
    pub scenario: ScenarioConfig,
    // A build without the simulator still reads configs written for one: the simulator's
    // sections are kept as they are and not used.
    #[cfg(not(feature = "sim"))]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sitl: Option<toml::Value>,
    #[cfg(not(feature = "sim"))]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub render: Option<toml::Value>,
    #[cfg(not(feature = "sim"))]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sim: Option<toml::Value>,
    #[cfg(not(feature = "sim"))]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario: Option<toml::Value>,
}

/// Lays `given` over `base`: tables merge key by key, anything else replaces.
fn overlay(base: &mut toml::Table, given: toml::Table) {
    for (key, value) in given {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(g)) => overlay(b, g),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// A loaded config and where it came from.
#[derive(Debug, Clone)]
pub struct LoadedConfig {
    pub config: Config,
    /// The file, or None for the built-in defaults.
    pub path: Option<PathBuf>,
}

impl LoadedConfig {
    /// Folder that relative paths in the config are taken from.
    pub fn base_dir(&self) -> PathBuf {
        self.path
            .as_ref()
            .and_then(|p| p.parent().map(Path::to_path_buf))
            .unwrap_or_else(|| PathBuf::from("."))
    }
}

impl Config {
    /// Parses TOML text; `origin` names the source in errors.
    ///
    /// A key the file leaves out takes its value in [`Config::default`], also inside a section
    /// the file does give in part (`[control.pid_y]` with only `kp` keeps the default `kd`):
    /// the file is laid over the defaults before it is read.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self> {
        let given: toml::Table =
            toml::from_str(text).with_context(|| format!("config {origin} is not valid"))?;
        let mut merged = toml::Table::try_from(Config::default())
            .context("the built-in defaults do not serialise")?;
        overlay(&mut merged, given);
        let config: Config = toml::Value::Table(merged)
            .try_into()
            .with_context(|| format!("config {origin} is not valid"))?;
        config
            .validate()
            .with_context(|| format!("config {origin} is not valid"))?;
        #[cfg(feature = "sim")]
        config.warn_overridden_wind(origin);
        Ok(config)
    }

    /// Every simulated run takes its wind from `[scenario]` (sampled per seed): a `[sim.wind]`
    /// that differs from calm would be silently replaced, so say so.
    #[cfg(feature = "sim")]
    fn warn_overridden_wind(&self, origin: &str) {
        let (w, s) = (&self.sim.wind, &self.scenario);
        if *w != sim::WindConfig::default() {
            tracing::warn!(
                "config {origin}: [sim.wind] (mean_ned_mps = {:?}, gust_sigma_mps = {}, \
                 gust_length_m = {}) is replaced in every simulated run by the scenario's wind \
                 ([scenario] wind_speed_mps = {:?}, gust_sigma_mps = {}, gust_length_m = {}): \
                 set the wind in [scenario]",
                w.mean_ned_mps,
                w.gust_sigma_mps,
                w.gust_length_m,
                s.wind_speed_mps,
                s.gust_sigma_mps,
                s.gust_length_m
            );
        }
    }

    /// Reads a config file, or the defaults when `path` is None.
    pub fn load(path: Option<&Path>) -> Result<LoadedConfig> {
        let Some(path) = path else {
            return Ok(LoadedConfig {
                config: Config::default(),
                path: None,
            });
        };
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        Ok(LoadedConfig {
            config: Self::from_toml(&text, &path.display().to_string())?,
            path: Some(path.to_path_buf()),
        })
    }

    /// Range checks that serde cannot express: every numeric key against its range
    /// ([`ranges`]), then each section's checks between its keys.
    pub fn validate(&self) -> Result<()> {
        let value = toml::Value::try_from(self).context("the config does not serialise")?;
        ranges::check(&value)?;
        if let Some(marker) = &self.pad.marker {
            marker.validate().map_err(|e| match e {
                detect::DetectError::Config(m) => anyhow::anyhow!(m),
                other => anyhow::Error::new(other),
            })?;
        }
        self.camera
            .validate()
            .map_err(|e| anyhow::anyhow!("camera.{e}"))?;
        // The crates name their keys within their own section: name the full key.
        self.detector.validate().map_err(|e| match e {
            detect::DetectError::Config(m) => anyhow::anyhow!("detector.{m}"),
            other => anyhow::Error::new(other).context("in [detector]"),
        })?;
        track::PadTracker::new(self.tracker.clone()).map_err(|e| match e {
            track::TrackError::InvalidConfig {
                field,
                value,
                reason,
            } => anyhow::anyhow!("tracker.{field} = {}: {reason}", ranges::Number(value)),
            other => anyhow::Error::new(other).context("in [tracker]"),
        })?;
        self.control.validate().map_err(|e| match e {
            control::ControlError::Config(m) => anyhow::anyhow!("control.{m}"),
        })?;
        self.link.validate().map_err(|e| match e {
            mavlink_link::LinkError::InvalidConfig { key, reason } => {
                anyhow::anyhow!("link.{key}: {reason}")
            }
            other => anyhow::Error::new(other).context("in [link]"),
        })?;
        self.daemon.validate()?;
        self.log.record.validate().map_err(|e| match e {
            record::RecordError::InvalidConfig { field, reason } => {
                anyhow::anyhow!("log.record.{field}: {reason}")
            }
            other => anyhow::Error::new(other).context("in [log.record]"),
        })?;
        #[cfg(feature = "sim")]
        {
            self.scenario.validate()?;
            self.sitl.validate()?;
            // The crates name their fields within their own section: name the full key.
            self.sim.validate().map_err(|e| match e {
                sim::SimError::InvalidConfig {
                    field,
                    value,
                    reason,
                } => anyhow::anyhow!("sim.{field} = {} {reason}", ranges::Number(value)),
                other => anyhow::Error::new(other).context("in [sim]"),
            })?;
            self.render.validate().map_err(|e| match e {
                render::RenderError::Config { field, reason } => {
                    anyhow::anyhow!("render.{field} {reason}")
                }
                other => anyhow::Error::new(other).context("in [render]"),
            })?;
        }
        Ok(())
    }

    /// The config as TOML, for logs and `--print-config`.
    pub fn to_toml(&self) -> Result<String> {
        Ok(toml::to_string_pretty(self)?)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn unknown_key_is_named_with_the_file() {
        let err =
            Config::from_toml("[detector]\nratio = 0.7\nratioo = 0.8\n", "my.toml").unwrap_err();
        let text = format!("{err:#}");
        assert!(
            text.contains("my.toml") && text.contains("ratioo"),
            "{text}"
        );
    }

    #[test]
    fn out_of_range_value_is_named() {
        let err = Config::from_toml("[detector]\nratio = 1.5\n", "x.toml").unwrap_err();
        assert!(format!("{err:#}").contains("ratio"), "{err:#}");
        let err = Config::from_toml("[pad]\nside_m = -1\n", "x.toml").unwrap_err();
        assert!(format!("{err:#}").contains("pad.side_m"), "{err:#}");
        let err = Config::from_toml("[tracker]\ncoast_time_s = -1\n", "x.toml").unwrap_err();
        assert!(format!("{err:#}").contains("coast_time_s"), "{err:#}");
    }

    #[test]
    fn wrong_type_is_named() {
        let err = Config::from_toml("[detector]\nkind = \"surf\"\n", "x.toml").unwrap_err();
        let text = format!("{err:#}");
        assert!(text.contains("surf") && text.contains("kind"), "{text}");
    }

    #[test]
    fn control_and_camera_errors_are_named() {
        let err = Config::from_toml("[control.pid_x]\nkp = -1\n", "x.toml").unwrap_err();
        assert!(format!("{err:#}").contains("pid_x.kp"), "{err:#}");
        let err = Config::from_toml("[camera]\nhfov_rad = 4\n", "x.toml").unwrap_err();
        assert!(format!("{err:#}").contains("hfov_rad"), "{err:#}");
        let err = Config::from_toml("[control.descent]\nmode = \"fast\"\n", "x.toml").unwrap_err();
        assert!(format!("{err:#}").contains("fast"), "{err:#}");
    }

    #[test]
    fn a_partial_section_keeps_the_other_defaults() {
        let c = Config::from_toml("[control.pid_y]\nkp = 0.123\n", "x.toml").unwrap();
        let d = Config::default();
        assert_eq!(c.control.pid_y.kp, 0.123);
        assert_eq!(c.control.pid_y.kd, d.control.pid_y.kd);
        assert_eq!(c.control.pid_y.output_limit, d.control.pid_y.output_limit);
        assert_eq!(c.control.pid_x, d.control.pid_x);
    }

    #[test]
    fn defaults_round_trip() {
        let text = Config::default().to_toml().unwrap();
        assert_eq!(
            Config::from_toml(&text, "round trip").unwrap(),
            Config::default()
        );
    }
}
