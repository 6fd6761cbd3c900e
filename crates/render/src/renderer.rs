//! The renderer: per-frame homography from the image to the ground, per-pixel texture
//! lookups, then the sensor model.

use msgs::{CameraModel, PointPx};

use crate::RenderError;
use crate::config::RenderConfig;
use crate::geometry::{
    GroundTruth, Mat3, Projector, View, ground_truth, mat_mul, pad_corners_ned_m,
    rotation_from_vector, transpose,
};
use crate::noise::{GAUSS_BITS, GaussTable, SplitMix64, seed_from};
use crate::texture::{Addressing, MipChain, ground_texture, wrap_fixed};

/// Radiance of rays that miss the ground (sky, or the camera is not above the ground), before
/// illumination and exposure, gray levels.
pub const SKY_RADIANCE: f32 = 190.0;

/// Rays whose down component (for a unit-depth camera ray) is below this are taken as missing
/// the ground: they graze the horizon and would hit it kilometres away.
const MIN_RAY_DOWN: f32 = 1e-6;

/// Largest pad image side accepted, px (its f32 mip pyramid is then ~360 MB).
pub const MAX_PAD_PX: u32 = 8192;

/// Salt of the sensor-noise streams, so they never coincide with the ground texture's.
const NOISE_SALT: u64 = 0x006e_6f69_7365; // "noise"

/// An 8-bit gray image, row major, tightly packed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    /// Width, px.
    pub width_px: u32,
    /// Height, px.
    pub height_px: u32,
    /// `width_px * height_px` bytes, row after row.
    pub pixels: Vec<u8>,
}

impl GrayImage {
    /// Wraps `pixels`, checking that they are `width_px * height_px` bytes and not empty.
    pub fn new(width_px: u32, height_px: u32, pixels: Vec<u8>) -> Result<Self, RenderError> {
        let image = Self {
            width_px,
            height_px,
            pixels,
        };
        image.validate()?;
        Ok(image)
    }

    /// Checks that the buffer matches the size and the size is not zero.
    pub fn validate(&self) -> Result<(), RenderError> {
        if self.width_px == 0 || self.height_px == 0 {
            return Err(RenderError::Image(format!(
                "{}x{} has no pixels",
                self.width_px, self.height_px
            )));
        }
        let needed = self.width_px as usize * self.height_px as usize;
        if self.pixels.len() != needed {
            return Err(RenderError::Image(format!(
                "{}x{} needs {needed} bytes, got {}",
                self.width_px,
                self.height_px,
                self.pixels.len()
            )));
        }
        Ok(())
    }

    /// The pixel at column `x`, row `y`, if inside.
    pub fn get(&self, x: u32, y: u32) -> Option<u8> {
        if x < self.width_px && y < self.height_px {
            self.pixels
                .get(y as usize * self.width_px as usize + x as usize)
                .copied()
        } else {
            None
        }
    }
}

/// The image → ground mapping of one pose, in the f32 form the inner loop uses.
///
/// A pixel `(x, y)` maps to the homogeneous ground point `(n, e, w) = H · (x, y, 1)`, relative
/// to the camera's nadir; the hit is `(n / w, e / w)` when `w > 0`.
#[derive(Debug, Clone, Copy)]
struct FrameSetup {
    /// False when the camera is not above the ground: every ray misses it.
    ground_visible: bool,
    hn: [f32; 3],
    he: [f32; 3],
    hw: [f32; 3],
    /// Pad u, v as affine functions of the ground point: `[constant, per north m, per east m]`.
    pad_u: [f32; 3],
    pad_v: [f32; 3],
    /// Ground texture coordinates of the nadir, wrapped into [0, 1) (east → u, north → v).
    ground_offset: [f32; 2],
    inv_tile_m: f32,
    /// Level of detail = lod_gain · log2(m per pixel) + offset (log2 of texels per pixel).
    /// Without mip-mapping the gain and the offsets are 0: always level 0.
    lod_gain: f32,
    ground_lod_offset: f32,
    pad_lod_offset: f32,
    /// Rows and columns (half-open) outside which no pixel sees the pad: its projected
    /// bounding box plus a margin, or the whole image when a corner is behind the camera.
    pad_rows: (usize, usize),
    pad_columns: (usize, usize),
}

/// The ground texture and its mip chain for `config`, built once per process for each
/// (tile, seed, contrast): a campaign's episodes all fly over the same ground, and building
/// it is a good part of an episode's setup. Read-only once built.
fn shared_ground(config: &RenderConfig) -> std::sync::Arc<MipChain> {
    type Key = (u32, u64, u64);
    static CACHE: std::sync::Mutex<Vec<(Key, std::sync::Arc<MipChain>)>> =
        std::sync::Mutex::new(Vec::new());
    /// Grounds kept (a 1024² chain is about 5.6 MB).
    const KEPT: usize = 2;
    let key = (
        config.ground_tile_px,
        config.ground_seed,
        config.ground_contrast.to_bits(),
    );
    {
        let cache = CACHE.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((_, ground)) = cache.iter().find(|(k, _)| *k == key) {
            return std::sync::Arc::clone(ground);
        }
    }
    let tile = config.ground_tile_px as usize;
    let ground = std::sync::Arc::new(MipChain::build(
        tile,
        tile,
        ground_texture(tile, config.ground_seed, config.ground_contrast as f32),
        Addressing::Wrap,
    ));
    let mut cache = CACHE.lock().unwrap_or_else(|p| p.into_inner());
    if cache.len() >= KEPT {
        cache.remove(0);
    }
    cache.push((key, std::sync::Arc::clone(&ground)));
    ground
}

/// The immutable part of a renderer: camera, textures, sensor tables.
#[derive(Debug, Clone)]
struct Scene {
    camera: CameraModel,
    config: RenderConfig,
    pad: MipChain,
    pad_side_m: f64,
    /// Shared by every renderer of the process with the same ground (see `shared_ground`).
    ground: std::sync::Arc<MipChain>,
    gauss: GaussTable,
    /// Per column: illumination · exposure · vignetting's column term (subtracted).
    column_falloff: Vec<f32>,
    /// Vignetting coefficient per squared pixel distance from the principal point.
    vignetting_per_px2: f32,
    /// 0, 1, 2, ... as f32: the column coordinates, so the geometry pass vectorises.
    columns: Vec<f32>,
    /// For a distorted lens, the ideal pixel behind every image pixel; None for a pinhole.
    lens: Option<std::sync::Arc<LensMap>>,
}

/// The ideal-image pixel behind each pixel of a distorted camera image, and the Jacobian of
/// that map (ideal px per image px), row-major per pixel: the renderer follows the ideal
/// pixel's ray and measures its footprint through the Jacobian, so the lens is rendered
/// exactly, not by resampling a pinhole render.
#[derive(Debug)]
struct LensMap {
    ideal_x: Vec<f32>,
    ideal_y: Vec<f32>,
    /// ∂ideal_x/∂x, ∂ideal_x/∂y, ∂ideal_y/∂x, ∂ideal_y/∂y.
    jacobian: [Vec<f32>; 4],
}

impl LensMap {
    /// The map of `camera` (validated: every pixel undistorts), None for a pinhole.
    fn build(camera: &CameraModel) -> Result<Option<Self>, RenderError> {
        if !camera.is_distorted() {
            return Ok(None);
        }
        let (w, h) = (camera.width_px as usize, camera.height_px as usize);
        let n = w * h;
        let mut map = Self {
            ideal_x: Vec::with_capacity(n),
            ideal_y: Vec::with_capacity(n),
            jacobian: std::array::from_fn(|_| Vec::with_capacity(n)),
        };
        let (fx, fy) = (camera.focal_x_px(), camera.focal_y_px());
        for y in 0..h {
            for x in 0..w {
                let p = [x as f64, y as f64];
                let ray = camera.ray_of_ideal_px(p);
                let ideal = camera
                    .undistort_normalised([ray[0], ray[1]])
                    .ok_or_else(|| RenderError::Camera {
                        field: "distortion",
                        reason: format!("does not invert at pixel ({x}, {y})"),
                    })?;
                let px = camera.ideal_px_of_ray([ideal[0], ideal[1], 1.0]);
                // The inverse of the lens's Jacobian (normalised units) is ∂ideal/∂image;
                // in pixels each entry scales by its row's focal over its column's.
                let (_, j) = camera.distort_normalised(ideal);
                let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
                map.ideal_x.push(px[0] as f32);
                map.ideal_y.push(px[1] as f32);
                map.jacobian[0].push((j[1][1] / det) as f32);
                map.jacobian[1].push((-j[0][1] / det * fx / fy) as f32);
                map.jacobian[2].push((-j[1][0] / det * fy / fx) as f32);
                map.jacobian[3].push((j[0][0] / det) as f32);
            }
        }
        Ok(Some(map))
    }
}

/// A software camera over a textured ground plane with the landing pad on it.
///
/// Built once (textures and their mip pyramids are made in [`Renderer::new`]); each
/// [`Renderer::render`] is allocation-free (after the first motion-blurred frame) and
/// deterministic.
#[derive(Clone)]
pub struct Renderer {
    scene: Scene,
    /// Working arrays of one row, one set per rendering thread.
    rows: Vec<RowBuffers>,
    /// A whole frame of radiance, for averaging motion-blur sub-exposures (allocated on first
    /// use).
    accumulator: Vec<f32>,
    /// Threads a frame is rendered on, in bands of rows. Every row's noise is seeded by the
    /// frame and the row, so the pixels are the same whatever the count.
    threads: usize,
}

impl std::fmt::Debug for Renderer {
    // A summary: the textures are megabytes of floats.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("camera", &self.scene.camera)
            .field("config", &self.scene.config)
            .field("pad_side_m", &self.scene.pad_side_m)
            .finish_non_exhaustive()
    }
}

fn validate_camera(camera: &CameraModel) -> Result<(), RenderError> {
    let bad = |field: &'static str, reason: String| Err(RenderError::Camera { field, reason });
    // Pixel indices go through f32 and i32 in the inner loop.
    const MAX_SIDE_PX: u32 = 1 << 15;
    if !(1..=MAX_SIDE_PX).contains(&camera.width_px) {
        return bad(
            "width_px",
            format!("must be in 1 ..= {MAX_SIDE_PX}, got {}", camera.width_px),
        );
    }
    if !(1..=MAX_SIDE_PX).contains(&camera.height_px) {
        return bad(
            "height_px",
            format!("must be in 1 ..= {MAX_SIDE_PX}, got {}", camera.height_px),
        );
    }
    if !(camera.hfov_rad.is_finite()
        && camera.hfov_rad > 0.0
        && camera.hfov_rad < std::f64::consts::PI)
    {
        return bad(
            "hfov_rad",
            format!("must be in (0, π), got {}", camera.hfov_rad),
        );
    }
    if !camera.mount_yaw_deg.is_finite() {
        return bad(
            "mount_yaw_deg",
            format!("must be finite, got {}", camera.mount_yaw_deg),
        );
    }
    camera.validate().map_err(|e| RenderError::Camera {
        field: e.field,
        reason: e.reason,
    })
}

impl Renderer {
    /// A renderer for `camera`, with `pad` (a square gray image whose edges are the pad's
    /// edges) as a square of `pad_side_m` on the ground. Generates the ground texture from
    /// `config.ground_seed` and the mip pyramids of both textures.
    pub fn new(
        camera: CameraModel,
        pad: &GrayImage,
        pad_side_m: f64,
        config: RenderConfig,
    ) -> Result<Self, RenderError> {
        config.validate()?;
        validate_camera(&camera)?;
        pad.validate()?;
        if pad.width_px != pad.height_px {
            return Err(RenderError::Pad(format!(
                "the pad is square, its image must be too: got {}x{}",
                pad.width_px, pad.height_px
            )));
        }
        if pad.width_px > MAX_PAD_PX {
            return Err(RenderError::Pad(format!(
                "a {0}x{0} pad image is larger than the {MAX_PAD_PX}x{MAX_PAD_PX} supported",
                pad.width_px
            )));
        }
        if !(pad_side_m.is_finite() && pad_side_m > 0.0) {
            return Err(RenderError::Pad(format!(
                "pad_side_m must be finite and > 0, got {pad_side_m}"
            )));
        }
        let pad_mips = MipChain::build(
            pad.width_px as usize,
            pad.height_px as usize,
            pad.pixels.iter().map(|&p| f32::from(p)).collect(),
            Addressing::Clamp,
        );
        let ground = shared_ground(&config);
        let [cx, cy] = camera.principal_point_px();
        let corner2 = cx * cx + cy * cy;
        let vignetting_per_px2 = if corner2 > 0.0 {
            (config.vignetting / corner2) as f32
        } else {
            0.0
        };
        let gain = (config.illumination * config.exposure) as f32;
        let column_falloff = (0..camera.width_px)
            .map(|x| {
                let dx = (x as f64 - cx) as f32;
                gain * vignetting_per_px2 * dx * dx
            })
            .collect();
        let width = camera.width_px as usize;
        Ok(Self {
            scene: Scene {
                camera,
                config,
                pad: pad_mips,
                pad_side_m,
                ground,
                gauss: GaussTable::new(),
                column_falloff,
                vignetting_per_px2,
                columns: (0..width).map(|x| x as f32).collect(),
                lens: LensMap::build(&camera)?.map(std::sync::Arc::new),
            },
            rows: vec![RowBuffers::new(width)],
            accumulator: Vec::new(),
            threads: 1,
        })
    }

    /// Renders each frame on `threads` threads (1, the default, renders on the caller's).
    /// The frames are bit for bit the same whatever the count: use more for one simulation
    /// on an otherwise idle machine, 1 where simulations already run one per core.
    pub fn set_threads(&mut self, threads: usize) {
        let height = self.scene.camera.height_px as usize;
        self.threads = threads.clamp(1, height.max(1));
        let width = self.scene.camera.width_px as usize;
        while self.rows.len() < self.threads {
            self.rows.push(RowBuffers::new(width));
        }
    }

    /// Threads each frame is rendered on.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The camera this renderer draws for.
    pub fn camera(&self) -> &CameraModel {
        &self.scene.camera
    }

    /// The configuration it was built with.
    pub fn config(&self) -> &RenderConfig {
        &self.scene.config
    }

    /// The pad's side on the ground, m.
    pub fn pad_side_m(&self) -> f64 {
        self.scene.pad_side_m
    }

    /// Where the pad appears in the image for `view`, without rendering.
    pub fn ground_truth(&self, view: &View) -> GroundTruth {
        ground_truth(&self.scene.camera, self.scene.pad_side_m, view)
    }

    /// Renders one 8-bit gray frame into the caller's buffer (rows of `stride_bytes`, at least
    /// width bytes; bytes past each row's width are left untouched), so a shared-memory buffer
    /// can be passed. `frame_index` seeds the noise of this frame (with the config's seed), so
    /// frames are reproducible. Returns the ground truth of the view (of its centre instant,
    /// with motion blur).
    pub fn render(
        &mut self,
        view: &View,
        frame_index: u64,
        out: &mut [u8],
        stride_bytes: usize,
    ) -> Result<GroundTruth, RenderError> {
        view.validate()?;
        let width = self.scene.camera.width_px as usize;
        let height = self.scene.camera.height_px as usize;
        if stride_bytes < width {
            return Err(RenderError::Buffer(format!(
                "stride {stride_bytes} B is shorter than a row of {width} px"
            )));
        }
        let needed = stride_bytes
            .checked_mul(height - 1)
            .and_then(|n| n.checked_add(width))
            .ok_or_else(|| {
                RenderError::Buffer(format!(
                    "stride {stride_bytes} B overflows the address space"
                ))
            })?;
        if out.len() < needed {
            return Err(RenderError::Buffer(format!(
                "{} B given, {width}x{height} with stride {stride_bytes} B needs {needed} B",
                out.len()
            )));
        }
        let scene = &self.scene;
        let config = &scene.config;
        let samples = config.motion_blur_samples as usize;
        let moving = view.velocity_ned_mps.iter().any(|v| *v != 0.0)
            || view.angular_rate_body_radps.iter().any(|v| *v != 0.0);
        let blurred = config.motion_blur && samples > 1 && moving && config.exposure_time_s > 0.0;
        // Sub-exposures at the centres of equal slices of the exposure, centred on the view's
        // instant; or the one instant.
        let setups: Vec<FrameSetup> = if blurred {
            (0..samples)
                .map(|k| {
                    let t_s = ((k as f64 + 0.5) / samples as f64 - 0.5) * config.exposure_time_s;
                    scene.setup(&sub_exposure(view, t_s))
                })
                .collect()
        } else {
            vec![scene.setup(view)]
        };
        if blurred {
            self.accumulator.resize(width * height, 0.0);
            self.accumulator.fill(0.0);
        }
        let scale = 1.0 / setups.len() as f32;
        // One band of rows: radiance (summed over the sub-exposures in their order, so each
        // pixel adds the same numbers in the same order as a single thread would), then the
        // sensor. `out` starts at the band's first row; `acc` is the band's accumulator.
        let band =
            |y0: usize, y1: usize, out: &mut [u8], acc: &mut [f32], rows: &mut RowBuffers| {
                if blurred {
                    for setup in &setups {
                        for (y, acc_row) in (y0..y1).zip(acc.chunks_exact_mut(width)) {
                            scene.radiance_row(setup, y, rows);
                            for (a, r) in acc_row.iter_mut().zip(&rows.radiance) {
                                *a += r;
                            }
                        }
                    }
                    for (y, acc_row) in (y0..y1).zip(acc.chunks_exact(width)) {
                        let start = (y - y0) * stride_bytes;
                        let out_row = &mut out[start..start + width];
                        let (values, sigmas) = (&mut rows.values, &mut rows.sigmas);
                        scene.sensor_row(y, acc_row, scale, frame_index, values, sigmas, out_row);
                    }
                } else {
                    for y in y0..y1 {
                        scene.radiance_row(&setups[0], y, rows);
                        let start = (y - y0) * stride_bytes;
                        let out_row = &mut out[start..start + width];
                        let (radiance, values, sigmas) =
                            (&rows.radiance, &mut rows.values, &mut rows.sigmas);
                        scene.sensor_row(y, radiance, 1.0, frame_index, values, sigmas, out_row);
                    }
                }
            };
        let threads = self.threads.clamp(1, height);
        let out = &mut out[..needed];
        let acc: &mut [f32] = if blurred {
            &mut self.accumulator[..width * height]
        } else {
            &mut []
        };
        if threads == 1 {
            band(0, height, out, acc, &mut self.rows[0]);
        } else {
            // Bands of equal height; each takes its rows of `out` and of the accumulator.
            let edges: Vec<usize> = (0..=threads).map(|i| i * height / threads).collect();
            let (mut out_rest, mut acc_rest) = (out, acc);
            let band = &band;
            std::thread::scope(|scope| {
                for (i, rows) in self.rows.iter_mut().take(threads).enumerate() {
                    let (y0, y1) = (edges[i], edges[i + 1]);
                    let out_len = if i + 1 == threads {
                        out_rest.len()
                    } else {
                        (y1 - y0) * stride_bytes
                    };
                    let (out_band, rest) = std::mem::take(&mut out_rest).split_at_mut(out_len);
                    out_rest = rest;
                    let acc_len = if blurred { (y1 - y0) * width } else { 0 };
                    let (acc_band, rest) = std::mem::take(&mut acc_rest).split_at_mut(acc_len);
                    acc_rest = rest;
                    scope.spawn(move || band(y0, y1, out_band, acc_band, rows));
                }
            });
        }
        Ok(self.ground_truth(view))
    }

    /// Renders into a new packed [`GrayImage`] (allocates; [`Renderer::render`] does not).
    pub fn render_image(
        &mut self,
        view: &View,
        frame_index: u64,
    ) -> Result<(GrayImage, GroundTruth), RenderError> {
        let (w, h) = (self.scene.camera.width_px, self.scene.camera.height_px);
        let mut pixels = vec![0u8; w as usize * h as usize];
        let truth = self.render(view, frame_index, &mut pixels, w as usize)?;
        Ok((
            GrayImage {
                width_px: w,
                height_px: h,
                pixels,
            },
            truth,
        ))
    }
}

/// The view `t_s` seconds from `view`'s instant: moved along the velocity, turned by the body
/// rates (a constant-rate rotation about the body axes). The camera's lever arm is ignored.
fn sub_exposure(view: &View, t_s: f64) -> View {
    let mut v = *view;
    for (p, vel) in v
        .camera_position_ned_m
        .iter_mut()
        .zip(view.velocity_ned_mps)
    {
        *p += vel * t_s;
    }
    let turn = rotation_from_vector(view.angular_rate_body_radps.map(|w| w * t_s));
    v.body_to_ned = mat_mul(&view.body_to_ned, &turn);
    v
}

#[inline(always)]
fn min_f(a: f32, b: f32) -> f32 {
    if a < b { a } else { b }
}

#[inline(always)]
fn max_f(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

#[inline(always)]
fn clamp01(a: f32) -> f32 {
    min_f(max_f(a, 0.0), 1.0)
}

/// Calls `f(key, range)` for each maximal run of equal keys.
#[inline(always)]
fn for_each_run(keys: &[i32], mut f: impl FnMut(i32, std::ops::Range<usize>)) {
    let mut start = 0;
    while let Some(&key) = keys.get(start) {
        let len = keys[start..].iter().take_while(|&&k| k == key).count();
        f(key, start..start + len);
        start += len;
    }
}

/// Per-row working arrays of the sampling passes, one entry per column.
#[derive(Debug, Clone, Default)]
struct RowBuffers {
    /// 1 where the ray hits the ground, 0 for sky.
    hit: Vec<f32>,
    /// Ground texture coordinates, fixed point (see `texture::WRAP_BITS`).
    ground_u: Vec<i32>,
    ground_v: Vec<i32>,
    /// Ground mip level · 2 + 1 if blended with the next level; −1 where no ground is seen.
    ground_key: Vec<i32>,
    /// Blend fraction towards the next ground level.
    ground_frac: Vec<f32>,
    /// Fraction of the pixel that sees the ground: 1 − coverage.
    ground_weight: Vec<f32>,
    /// Pad texture coordinates, normalised.
    pad_u: Vec<f32>,
    pad_v: Vec<f32>,
    /// As `ground_key` for the pad: −1 where the pad does not cover the pixel.
    pad_key: Vec<i32>,
    pad_frac: Vec<f32>,
    /// Fraction of the pixel the pad covers.
    coverage: Vec<f32>,
    /// The row's radiance, the passes' result.
    radiance: Vec<f32>,
    /// Sensor stage: gray values before quantisation, and their noise sigma.
    values: Vec<f32>,
    sigmas: Vec<f32>,
}

impl RowBuffers {
    fn new(width: usize) -> Self {
        let v = || vec![0.0; width];
        let i = || vec![0; width];
        Self {
            hit: v(),
            ground_u: i(),
            ground_v: i(),
            ground_key: i(),
            ground_frac: v(),
            ground_weight: v(),
            pad_u: v(),
            pad_v: v(),
            pad_key: i(),
            pad_frac: v(),
            coverage: v(),
            radiance: v(),
            values: v(),
            sigmas: v(),
        }
    }
}

/// The lens map of a pinhole: never read (the `LENS = false` geometry takes empty slices).
static NO_LENS: LensMap = LensMap {
    ideal_x: Vec::new(),
    ideal_y: Vec::new(),
    jacobian: [Vec::new(), Vec::new(), Vec::new(), Vec::new()],
};

/// Cheap log2 for positive normal floats: exponent plus a quadratic in the mantissa (error
/// < 0.005, plenty for choosing a mip level, and no libm call per pixel).
#[inline(always)]
fn fast_log2(x: f32) -> f32 {
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    exponent as f32 + (-0.344_848_43 * m + 2.024_665_8) * m - 1.674_877_6
}

impl Scene {
    /// Works out the image → ground homography and the texture mappings of one pose.
    fn setup(&self, view: &View) -> FrameSetup {
        let camera = &self.camera;
        let (fx, fy) = (camera.focal_x_px(), camera.focal_y_px());
        let [cx, cy] = camera.principal_point_px();
        let camera_to_ned: Mat3 = mat_mul(&view.body_to_ned, &camera.camera_to_body());
        // Ray of ideal pixel (x, y): M · K⁻¹ · (x, y, 1), with K⁻¹ = [[1/fx, 0, −cx/fx],
        // [0, 1/fy, −cy/fy], [0, 0, 1]]; its down component is 1 at the principal point of a
        // level camera.
        let m = camera_to_ned;
        let a: Mat3 = std::array::from_fn(|i| {
            [
                m[i][0] / fx,
                m[i][1] / fy,
                if fx == fy {
                    // As before calibrated intrinsics, so pinhole renders stay bit for bit.
                    m[i][2] - (m[i][0] * cx + m[i][1] * cy) / fx
                } else {
                    m[i][2] - m[i][0] * cx / fx - m[i][1] * cy / fy
                },
            ]
        });
        let [pn, pe, pd] = view.camera_position_ned_m;
        let height_m = -pd;
        // Ground hit relative to the nadir: height · (d_n, d_e) / d_z.
        let row = |r: [f64; 3], s: f64| r.map(|v| (v * s) as f32);
        let side = self.pad_side_m;
        let (sin_yaw, cos_yaw) = view.pad_yaw_rad.sin_cos();
        // Nadir relative to the pad centre.
        let (rn, re) = (pn - view.pad_centre_ned_m[0], pe - view.pad_centre_ned_m[1]);
        // u = 0.5 + r·right / s, v = 0.5 − r·up / s with up = (cos, sin), right = (−sin, cos).
        let pad_u = [
            0.5 + (-rn * sin_yaw + re * cos_yaw) / side,
            -sin_yaw / side,
            cos_yaw / side,
        ];
        let pad_v = [
            0.5 - (rn * cos_yaw + re * sin_yaw) / side,
            -cos_yaw / side,
            -sin_yaw / side,
        ];
        let tile_m = self.config.ground_tile_px as f64 * self.config.ground_texel_m;
        let mip = self.config.mipmapping;
        let (pad_rows, pad_columns) = self.pad_bounds(view);
        FrameSetup {
            ground_visible: height_m > 0.0,
            hn: row(a[0], height_m),
            he: row(a[1], height_m),
            hw: row(a[2], 1.0),
            pad_u: pad_u.map(|v| v as f32),
            pad_v: pad_v.map(|v| v as f32),
            ground_offset: [
                (pe / tile_m).rem_euclid(1.0) as f32,
                (pn / tile_m).rem_euclid(1.0) as f32,
            ],
            inv_tile_m: (1.0 / tile_m) as f32,
            lod_gain: if mip { 1.0 } else { 0.0 },
            ground_lod_offset: if mip {
                -self.config.ground_texel_m.log2() as f32
            } else {
                0.0
            },
            pad_lod_offset: if mip {
                self.pad.log2_width() - side.log2() as f32
            } else {
                0.0
            },
            pad_rows,
            pad_columns,
        }
    }

    /// The pad's projected bounding box (rows, columns; half-open, clamped to the image) with
    /// a margin wider than any pixel footprint's reach; the whole image when a corner is
    /// behind the camera (the projection then wraps around).
    fn pad_bounds(&self, view: &View) -> ((usize, usize), (usize, usize)) {
        let (w, h) = (
            self.camera.width_px as usize,
            self.camera.height_px as usize,
        );
        let projector = Projector::new(&self.camera, view.camera_position_ned_m, &view.body_to_ned);
        let corners = pad_corners_ned_m(view.pad_centre_ned_m, view.pad_yaw_rad, self.pad_side_m);
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let mut extend = |px: PointPx| {
            for k in 0..2 {
                lo[k] = lo[k].min(px[k]);
                hi[k] = hi[k].max(px[k]);
            }
        };
        if self.lens.is_some() {
            // A lens bends the edges: bound points along them, in the camera's image.
            const PER_EDGE: usize = 16;
            for (i, a) in corners.iter().enumerate() {
                let b = corners[(i + 1) % 4];
                for k in 0..PER_EDGE {
                    let t = k as f64 / PER_EDGE as f64;
                    let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), 0.0];
                    match projector.project_image(p) {
                        Some(px) if px.iter().all(|v| v.is_finite()) => extend(px),
                        _ => return ((0, h), (0, w)),
                    }
                }
            }
        } else {
            for c in corners {
                let (px, in_front) = projector.project([c[0], c[1], 0.0]);
                if !in_front || !px.iter().all(|v| v.is_finite()) {
                    return ((0, h), (0, w));
                }
                extend(px);
            }
        }
        // Coverage reaches about one pixel beyond the edge; 3 px is a safe margin.
        const MARGIN_PX: f64 = 3.0;
        let span = |lo: f64, hi: f64, size: usize| {
            let a = (lo - MARGIN_PX).floor().clamp(0.0, size as f64) as usize;
            let b = (hi + MARGIN_PX).ceil().clamp(0.0, size as f64) as usize;
            (a, b.max(a))
        };
        (span(lo[1], hi[1], h), span(lo[0], hi[0], w))
    }

    /// Radiance of row `y` (before illumination, exposure and vignetting) into `rows.radiance`.
    ///
    /// Three passes over the row instead of one loop: the geometry pass is branch-free and
    /// vectorises, and the sampling passes go in runs of one mip level with short dependency
    /// chains, so many pixels are in flight at once (one fused loop is latency-bound: divide →
    /// footprint → log → level → texel address → load → blend is one long chain per pixel).
    fn radiance_row(&self, s: &FrameSetup, y: usize, rows: &mut RowBuffers) {
        let n = rows.radiance.len();
        if !s.ground_visible {
            rows.radiance.fill(SKY_RADIANCE);
            return;
        }
        // Only the columns near the pad's bounding box need the pad's share of the geometry.
        let pad_span = if (s.pad_rows.0..s.pad_rows.1).contains(&y) {
            s.pad_columns.0.min(n)..s.pad_columns.1.min(n)
        } else {
            0..0
        };
        if let Some(lens) = &self.lens {
            self.geometry::<false, true>(s, y, 0..pad_span.start, rows, lens);
            self.geometry::<true, true>(s, y, pad_span.clone(), rows, lens);
            self.geometry::<false, true>(s, y, pad_span.end..n, rows, lens);
        } else {
            self.geometry::<false, false>(s, y, 0..pad_span.start, rows, &NO_LENS);
            self.geometry::<true, false>(s, y, pad_span.clone(), rows, &NO_LENS);
            self.geometry::<false, false>(s, y, pad_span.end..n, rows, &NO_LENS);
        }

        // Pass 2: the ground where the pad does not cover it all, in runs of one level.
        let radiance = &mut rows.radiance[..n];
        for_each_run(&rows.ground_key[..n], |key, range| {
            let out = &mut radiance[range.clone()];
            if key < 0 {
                // Sky, or wholly inside the pad (pass 3 adds the pad there).
                for (o, &h) in out.iter_mut().zip(&rows.hit[range]) {
                    *o = SKY_RADIANCE * (1.0 - h);
                }
            } else {
                self.ground.wrap_run(
                    (key >> 1) as usize,
                    key & 1 == 1,
                    &rows.ground_u[range.clone()],
                    &rows.ground_v[range.clone()],
                    &rows.ground_frac[range.clone()],
                    &rows.ground_weight[range],
                    out,
                );
            }
        });
        // Pass 3: the pad where it covers the pixel at all.
        let offset = pad_span.start;
        for_each_run(&rows.pad_key[pad_span], |key, range| {
            if key >= 0 {
                let range = range.start + offset..range.end + offset;
                self.pad.clamp_run_add(
                    (key >> 1) as usize,
                    key & 1 == 1,
                    &rows.pad_u[range.clone()],
                    &rows.pad_v[range.clone()],
                    &rows.pad_frac[range.clone()],
                    &rows.coverage[range.clone()],
                    &mut radiance[range],
                );
            }
        });
    }

    /// Pass 1 over `columns` of row `y`: ground point, footprint, mip levels and texture
    /// coordinates, branch-free so that it vectorises. With `PAD` also the pad's coordinates
    /// and coverage; without, the pad is taken to be absent (coverage 0) and its arrays are
    /// not written. With `LENS` each pixel looks along its ideal pixel's ray in `lens`, and
    /// its footprint goes through the lens's Jacobian.
    #[inline(always)]
    fn geometry<const PAD: bool, const LENS: bool>(
        &self,
        s: &FrameSetup,
        y: usize,
        columns: std::ops::Range<usize>,
        rows: &mut RowBuffers,
        lens: &LensMap,
    ) {
        let r = columns.start.min(columns.end)..columns.end.min(rows.radiance.len());
        let row_start = y * rows.radiance.len();
        let lens_range = if LENS {
            row_start + r.start..row_start + r.end
        } else {
            0..0
        };
        let (ideal_x, ideal_y) = (
            &lens.ideal_x[lens_range.clone()],
            &lens.ideal_y[lens_range.clone()],
        );
        let [j00, j01, j10, j11] = [0, 1, 2, 3].map(|k| &lens.jacobian[k][lens_range.clone()]);
        let yf = y as f32;
        let (hn, he, hw) = (s.hn, s.he, s.hw);
        let base_n = hn[1] * yf + hn[2];
        let base_e = he[1] * yf + he[2];
        let base_w = hw[1] * yf + hw[2];
        let n = r.len();
        let columns = &self.columns[r.clone()];
        let hit = &mut rows.hit[r.clone()][..n];
        let ground_u = &mut rows.ground_u[r.clone()][..n];
        let ground_v = &mut rows.ground_v[r.clone()][..n];
        let ground_key = &mut rows.ground_key[r.clone()][..n];
        let ground_frac = &mut rows.ground_frac[r.clone()][..n];
        let ground_weight = &mut rows.ground_weight[r.clone()][..n];
        let coverage = &mut rows.coverage[r.clone()][..n];
        let pad_u = &mut rows.pad_u[r.clone()][..n];
        let pad_v = &mut rows.pad_v[r.clone()][..n];
        let pad_key = &mut rows.pad_key[r.clone()][..n];
        let pad_frac = &mut rows.pad_frac[r][..n];
        for x in 0..n {
            let (w_raw, n_raw, e_raw) = if LENS {
                let (xf, yf) = (ideal_x[x], ideal_y[x]);
                (
                    hw[0] * xf + hw[1] * yf + hw[2],
                    hn[0] * xf + hn[1] * yf + hn[2],
                    he[0] * xf + he[1] * yf + he[2],
                )
            } else {
                let xf = columns[x];
                (
                    base_w + hw[0] * xf,
                    base_n + hn[0] * xf,
                    base_e + he[0] * xf,
                )
            };
            let is_hit = w_raw > MIN_RAY_DOWN;
            // Sky pixels get a harmless denominator; their results are discarded.
            let w = if is_hit { w_raw } else { 1.0 };
            let iw = 1.0 / w;
            let gn = n_raw * iw;
            let ge = e_raw * iw;
            // Jacobian of the ground point w.r.t. the (ideal) pixel: the quotient rule on the
            // homography.
            let gn_x = (hn[0] - gn * hw[0]) * iw;
            let ge_x = (he[0] - ge * hw[0]) * iw;
            let gn_y = (hn[1] - gn * hw[1]) * iw;
            let ge_y = (he[1] - ge * hw[1]) * iw;
            // Through the lens: ∂ground/∂image = ∂ground/∂ideal · ∂ideal/∂image.
            let (gn_x, ge_x, gn_y, ge_y) = if LENS {
                (
                    gn_x * j00[x] + gn_y * j10[x],
                    ge_x * j00[x] + ge_y * j10[x],
                    gn_x * j01[x] + gn_y * j11[x],
                    ge_x * j01[x] + ge_y * j11[x],
                )
            } else {
                (gn_x, ge_x, gn_y, ge_y)
            };
            // Isotropic footprint: the longer of the pixel's two ground-space edges, m.
            let fx2 = gn_x * gn_x + ge_x * ge_x;
            let fy2 = gn_y * gn_y + ge_y * ge_y;
            let footprint2 = max_f(fx2, fy2);
            // log2 of the footprint in m, from its square.
            let lod_m = s.lod_gain * 0.5 * fast_log2(footprint2);
            let c = if PAD {
                let pu = s.pad_u[0] + s.pad_u[1] * gn + s.pad_u[2] * ge;
                let pv = s.pad_v[0] + s.pad_v[1] * gn + s.pad_v[2] * ge;
                // Box-filter coverage of the pad: for each pair of opposite edges, the
                // pixel's extent across them is |∂/∂x| + |∂/∂y| of the coordinate normal to
                // them.
                let pu_x = s.pad_u[1] * gn_x + s.pad_u[2] * ge_x;
                let pu_y = s.pad_u[1] * gn_y + s.pad_u[2] * ge_y;
                let pv_x = s.pad_v[1] * gn_x + s.pad_v[2] * ge_x;
                let pv_y = s.pad_v[1] * gn_y + s.pad_v[2] * ge_y;
                let extent_u = max_f(pu_x.abs() + pu_y.abs(), 1e-20);
                let extent_v = max_f(pv_x.abs() + pv_y.abs(), 1e-20);
                // One division for both: 1 / (eu · ev).
                let inv = 1.0 / (extent_u * extent_v);
                let cu = clamp01(0.5 + min_f(pu, 1.0 - pu) * extent_v * inv);
                let cv = clamp01(0.5 + min_f(pv, 1.0 - pv) * extent_u * inv);
                let c = if is_hit { cu * cv } else { 0.0 };
                let (level, frac) = self.pad.level_of(lod_m + s.pad_lod_offset);
                pad_u[x] = pu;
                pad_v[x] = pv;
                // Run key: level · 2 + blends-with-next, or −1 where the pad is not seen.
                pad_key[x] = if c > 0.0 {
                    level * 2 + i32::from(frac > 0.0)
                } else {
                    -1
                };
                pad_frac[x] = frac;
                coverage[x] = c;
                c
            } else {
                0.0
            };
            hit[x] = if is_hit { 1.0 } else { 0.0 };
            ground_weight[x] = 1.0 - c;
            ground_u[x] = wrap_fixed(s.ground_offset[0] + ge * s.inv_tile_m);
            ground_v[x] = wrap_fixed(s.ground_offset[1] + gn * s.inv_tile_m);
            let (level, frac) = self.ground.level_of(lod_m + s.ground_lod_offset);
            ground_key[x] = if is_hit && c < 1.0 {
                level * 2 + i32::from(frac > 0.0)
            } else {
                -1
            };
            ground_frac[x] = frac;
        }
    }

    /// Sensor model of row `y`: `radiance · scale` × illumination × exposure × vignetting,
    /// shot and read noise, rounded to u8.
    #[allow(clippy::too_many_arguments)]
    fn sensor_row(
        &self,
        y: usize,
        radiance: &[f32],
        scale: f32,
        frame_index: u64,
        values: &mut [f32],
        sigmas: &mut [f32],
        out: &mut [u8],
    ) {
        let n = out
            .len()
            .min(radiance.len())
            .min(values.len())
            .min(sigmas.len());
        let (radiance, values, sigmas, out) = (
            &radiance[..n],
            &mut values[..n],
            &mut sigmas[..n],
            &mut out[..n],
        );
        let falloff = &self.column_falloff[..n];
        let config = &self.config;
        let gain = (config.illumination * config.exposure) as f32;
        let dy = (y as f64 - self.camera.principal_point_px()[1]) as f32;
        let row_gain = gain * (1.0 - self.vignetting_per_px2 * dy * dy);
        let shot2 = (config.shot_noise * config.shot_noise) as f32;
        let read2 = (config.noise_sigma * config.noise_sigma) as f32;
        // Vectorised passes around the one scalar pass that draws the noise.
        for x in 0..n {
            values[x] = radiance[x] * scale * (row_gain - falloff[x]);
        }
        if shot2 != 0.0 || read2 != 0.0 {
            for x in 0..n {
                // Shot and read noise are independent Gaussians: one draw with their summed
                // variance.
                sigmas[x] = (shot2 * max_f(values[x], 0.0) + read2).sqrt();
            }
            let mut rng = SplitMix64::new(seed_from(&[
                config.ground_seed,
                NOISE_SALT,
                frame_index,
                y as u64,
            ]));
            const PER_WORD: usize = (64 / GAUSS_BITS) as usize;
            for (v, sigma) in values.chunks_mut(PER_WORD).zip(sigmas.chunks(PER_WORD)) {
                let mut bits = rng.next_u64();
                for (v, &sigma) in v.iter_mut().zip(sigma) {
                    *v += sigma * self.gauss.get(bits);
                    bits >>= GAUSS_BITS;
                }
            }
        }
        for x in 0..n {
            out[x] = quantise(values[x]);
        }
    }
}

/// Rounds to the nearest gray level (ties to even) and saturates to 0 ..= 255, without the
/// saturating `as` that keeps the loop from vectorising.
#[inline(always)]
fn quantise(v: f32) -> u8 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2^23: the sum's mantissa holds the integer
    let v = clamp_f(v, 0.0, 255.0);
    ((v + MAGIC).to_bits() - MAGIC.to_bits()) as u8
}

#[inline(always)]
fn clamp_f(v: f32, lo: f32, hi: f32) -> f32 {
    min_f(max_f(v, lo), hi)
}

/// The NED → camera rotation of a view (for callers that project points themselves).
pub fn ned_to_camera(camera: &CameraModel, view: &View) -> Mat3 {
    transpose(&mat_mul(&view.body_to_ned, &camera.camera_to_body()))
}

/// Where the NED point `point_ned_m` appears in the image of `view` (pixel-centre
/// convention, possibly outside the frame); None when it is not in front of the camera.
pub fn project_point_px(
    camera: &CameraModel,
    view: &View,
    point_ned_m: [f64; 3],
) -> Option<msgs::PointPx> {
    let projector = Projector::new(camera, view.camera_position_ned_m, &view.body_to_ned);
    let (px, in_front) = projector.project(point_ned_m);
    in_front.then_some(px)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_log2_is_close() {
        for x in [1e-4f32, 0.01, 0.3, 1.0, 1.5, 2.0, 7.0, 1e3] {
            assert!((fast_log2(x) - x.log2()).abs() < 0.01, "{x}");
        }
    }
}
