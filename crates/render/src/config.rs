//! The `[render]` configuration and its validation.

use serde::{Deserialize, Serialize};

use crate::RenderError;

/// Largest ground texture tile side accepted, texels (4096² f32 plus mips is ~90 MB).
pub const MAX_GROUND_TILE_PX: u32 = 4096;
/// Smallest ground texture tile side accepted, texels.
pub const MIN_GROUND_TILE_PX: u32 = 16;
/// Most sub-exposures a motion-blurred frame may average (each costs a full render).
pub const MAX_MOTION_BLUR_SAMPLES: u32 = 64;

/// How the scene is textured and how the sensor degrades the image: `[render]` in a TOML
/// config.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderConfig {
    /// Trilinear mip-mapped texture sampling. Off samples level 0 bilinearly, which aliases
    /// when the texture is minified.
    pub mipmapping: bool,
    /// Size of one ground texture texel on the ground, m.
    pub ground_texel_m: f64,
    /// Side of the procedural ground texture tile, texels (a power of two); the tile repeats
    /// every `ground_tile_px * ground_texel_m` metres.
    pub ground_tile_px: u32,
    /// Seed of the ground texture and (with the frame index) of the sensor noise.
    pub ground_seed: u64,
    /// Contrast of the ground texture around its mean: 1 is the nominal grass, 0 a flat
    /// gray ground (for tests that want the pad alone), above 1 harsher grass.
    pub ground_contrast: f64,
    /// Gain applied to the radiance (camera exposure), 1 = nominal.
    pub exposure: f64,
    /// Scene brightness scale (lighting), 1 = nominal.
    pub illumination: f64,
    /// Standard deviation of the additive Gaussian read noise, gray levels.
    pub noise_sigma: f64,
    /// Photon noise scale: the shot noise has sigma = `shot_noise * sqrt(value)`, value in
    /// gray levels.
    pub shot_noise: f64,
    /// Radial brightness falloff: 0 is off, otherwise the corners get `1 - vignetting` of the
    /// centre's brightness. In [0, 1].
    pub vignetting: f64,
    /// Average several sub-exposures along the motion (velocity and angular rate).
    pub motion_blur: bool,
    /// Sub-exposures per motion-blurred frame, 1 ..= 64.
    pub motion_blur_samples: u32,
    /// Exposure time the motion blur spreads over, s (centred on the view's time).
    pub exposure_time_s: f64,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            mipmapping: true,
            ground_texel_m: 0.01,
            ground_tile_px: 1024,
            ground_seed: 1,
            ground_contrast: 1.0,
            exposure: 1.0,
            illumination: 1.0,
            noise_sigma: 2.0,
            shot_noise: 0.3,
            vignetting: 0.2,
            motion_blur: false,
            motion_blur_samples: 4,
            exposure_time_s: 0.01,
        }
    }
}

fn finite_non_negative(field: &'static str, value: f64) -> Result<(), RenderError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(RenderError::Config {
            field,
            reason: format!("must be finite and >= 0, got {value}"),
        })
    }
}

impl RenderConfig {
    /// Checks every field; the error names the first one out of range.
    pub fn validate(&self) -> Result<(), RenderError> {
        if !(self.ground_texel_m.is_finite() && self.ground_texel_m > 0.0) {
            return Err(RenderError::Config {
                field: "ground_texel_m",
                reason: format!("must be finite and > 0, got {}", self.ground_texel_m),
            });
        }
        let tile = self.ground_tile_px;
        if !tile.is_power_of_two() || !(MIN_GROUND_TILE_PX..=MAX_GROUND_TILE_PX).contains(&tile) {
            return Err(RenderError::Config {
                field: "ground_tile_px",
                reason: format!(
                    "must be a power of two in {MIN_GROUND_TILE_PX} ..= {MAX_GROUND_TILE_PX}, got {tile}"
                ),
            });
        }
        finite_non_negative("ground_contrast", self.ground_contrast)?;
        finite_non_negative("exposure", self.exposure)?;
        finite_non_negative("illumination", self.illumination)?;
        finite_non_negative("noise_sigma", self.noise_sigma)?;
        finite_non_negative("shot_noise", self.shot_noise)?;
        if !(0.0..=1.0).contains(&self.vignetting) {
            return Err(RenderError::Config {
                field: "vignetting",
                reason: format!("must be in [0, 1], got {}", self.vignetting),
            });
        }
        if !(1..=MAX_MOTION_BLUR_SAMPLES).contains(&self.motion_blur_samples) {
            return Err(RenderError::Config {
                field: "motion_blur_samples",
                reason: format!(
                    "must be in 1 ..= {MAX_MOTION_BLUR_SAMPLES}, got {}",
                    self.motion_blur_samples
                ),
            });
        }
        finite_non_negative("exposure_time_s", self.exposure_time_s)?;
        Ok(())
    }
}
