//! Software camera renderer for simulation: a pinhole camera over a textured ground plane
//! (NED, the ground is z = 0) with the landing pad lying on it.
//!
//! Per pixel the ray through the pixel centre is intersected with the ground through the
//! image → ground homography of the frame (worked out once per frame and pose, evaluated per
//! row as an affine function of the column), the pad or the procedural grass texture is sampled trilinearly from its mip
//! pyramid at the level the pixel's ground footprint asks for (the homography's Jacobian), the
//! pad's edges are antialiased by their box-filter coverage, and a sensor model adds
//! illumination, exposure, vignetting, shot and read noise and optional motion blur.
//!
//! Conventions: world NED in metres, the ground is z = 0 and the vehicle flies at negative z;
//! the camera frame is x right, y down, z along the optical axis ([`msgs::CameraModel`]);
//! pixel coordinates follow OpenCV (pixel (0, 0) is centred at (0, 0)). The pad is a square of
//! `pad_side_m` whose texture is the caller's gray image; with `pad_yaw_rad = ψ` the template's
//! "up" points along (cos ψ, sin ψ) in (north, east). [`GroundTruth`] says where its corners
//! land in the image.
//!
//! Rendering is deterministic: the same inputs, config seed and frame index give the same
//! bytes (single-threaded; the noise of each row has its own seeded stream).
//!
//! ```
//! # fn main() -> Result<(), render::RenderError> {
//! use render::{GrayImage, RenderConfig, Renderer, View};
//! let pad = GrayImage::new(2, 2, vec![10, 245, 245, 10])?;
//! let mut renderer = Renderer::new(
//!     msgs::CameraModel::default(),
//!     &pad,
//!     0.9,
//!     RenderConfig { ground_tile_px: 64, ..RenderConfig::default() },
//! )?;
//! let (image, truth) = renderer.render_image(&View::level([0.0, 0.0, -2.0], 0.0), 0)?;
//! assert_eq!(image.pixels.len(), 640 * 480);
//! assert!(truth.in_view);
//! # Ok(())
//! # }
//! ```

#![warn(missing_docs)]

mod config;
mod error;
mod geometry;
mod noise;
mod renderer;
mod texture;

pub use config::{MAX_GROUND_TILE_PX, MAX_MOTION_BLUR_SAMPLES, MIN_GROUND_TILE_PX, RenderConfig};
pub use error::RenderError;
pub use geometry::{GroundTruth, Mat3, View, body_to_ned_from_euler, pad_corners_ned_m};
pub use renderer::{
    GrayImage, MAX_PAD_PX, Renderer, SKY_RADIANCE, ned_to_camera, project_point_px,
};
