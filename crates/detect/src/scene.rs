//! Synthetic scenes with known ground truth: the pad warped by a known homography onto a
//! grass-like background, with blur and noise. Used by the tests, `touchdown detect --demo`
//! and `touchdown bench`, so that all three exercise the same, reproducible frames.

use msgs::{PixelFormat, PointPx};
use opencv::core::{self, Mat, Size};
use opencv::imgproc;
use opencv::prelude::*;

use crate::error::{CvContext, DetectError};
use crate::frame::Frame;
use crate::geometry::{Homography, apply};
use crate::pad::render_default_pad;

/// SplitMix64: a tiny seeded generator, so scenes are the same on every machine.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.unit().max(1e-300);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// A grass-like texture: value noise over six octaves plus short blade strokes, gray 8-bit.
/// It has corners and blobs at every scale, which is what makes it a fair test of a detector.
pub fn grass_background(width_px: u32, height_px: u32, seed: u64) -> Vec<u8> {
    let (w, h) = (width_px as usize, height_px as usize);
    let mut acc = vec![0.0f32; w * h];
    let mut rng = SplitMix64::new(seed ^ 0x0067_7261_7373);
    for (cell, amplitude) in [
        (64usize, 40.0f32),
        (32, 28.0),
        (16, 20.0),
        (8, 14.0),
        (4, 9.0),
        (2, 5.0),
    ] {
        let gw = w / cell + 2;
        let gh = h / cell + 2;
        let grid: Vec<f32> = (0..gw * gh)
            .map(|_| rng.unit() as f32 * 2.0 - 1.0)
            .collect();
        for y in 0..h {
            let gy = y as f32 / cell as f32;
            let (iy, fy) = (gy as usize, gy.fract());
            let sy = fy * fy * (3.0 - 2.0 * fy);
            for x in 0..w {
                let gx = x as f32 / cell as f32;
                let (ix, fx) = (gx as usize, gx.fract());
                let sx = fx * fx * (3.0 - 2.0 * fx);
                let g = |i: usize, j: usize| grid[j * gw + i];
                let top = g(ix, iy) * (1.0 - sx) + g(ix + 1, iy) * sx;
                let bottom = g(ix, iy + 1) * (1.0 - sx) + g(ix + 1, iy + 1) * sx;
                acc[y * w + x] += amplitude * (top * (1.0 - sy) + bottom * sy);
            }
        }
    }
    // Blades: short bright or dark strokes at random angles.
    let blades = w * h / 60;
    for _ in 0..blades {
        let (x0, y0) = (rng.range(0.0, w as f64), rng.range(0.0, h as f64));
        let angle = rng.range(-0.6, 0.6) - std::f64::consts::FRAC_PI_2;
        let length = rng.range(3.0, 10.0);
        let shade = if rng.unit() < 0.5 { -22.0 } else { 18.0 };
        let steps = length.ceil() as usize;
        for s in 0..steps {
            let x = x0 + angle.cos() * s as f64;
            let y = y0 + angle.sin() * s as f64;
            if x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h {
                acc[y as usize * w + x as usize] += shade;
            }
        }
    }
    acc.iter()
        .map(|v| (105.0 + v).clamp(0.0, 255.0) as u8)
        .collect()
}

/// How the pad sits in the synthetic image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PadPose {
    /// Where the pad's centre lands, px.
    pub centre_px: PointPx,
    /// The pad's side at its centre, px.
    pub size_px: f64,
    /// Rotation about the optical axis, degrees (image y down: positive turns clockwise).
    pub yaw_deg: f64,
    /// Tilt of the pad plane away from the image plane, degrees.
    pub tilt_deg: f64,
    /// Direction of the tilt axis in the image, degrees.
    pub tilt_axis_deg: f64,
}

impl PadPose {
    /// The pad flat and centred in a `w` × `h` frame, `size_px` across.
    pub fn centred(width_px: u32, height_px: u32, size_px: f64) -> Self {
        Self {
            centre_px: [
                (width_px as f64 - 1.0) / 2.0,
                (height_px as f64 - 1.0) / 2.0,
            ],
            size_px,
            yaw_deg: 0.0,
            tilt_deg: 0.0,
            tilt_axis_deg: 0.0,
        }
    }

    /// The homography from pad coordinates (u right, v down, both 0..1 across the pad) to the
    /// image, through a pinhole camera three pad sides away (real perspective, not affine).
    pub fn homography(&self) -> Homography {
        let (sy, cy) = self.yaw_deg.to_radians().sin_cos();
        let (st, ct) = self.tilt_deg.to_radians().sin_cos();
        let (sa, ca) = self.tilt_axis_deg.to_radians().sin_cos();
        // Tilt: rotate by `tilt` about the in-plane axis (ca, sa, 0) (Rodrigues).
        let k = [ca, sa, 0.0];
        let kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
        let mut tilt = [[0.0; 3]; 3];
        for (i, row) in tilt.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                let kk: f64 = (0..3).map(|m| kx[i][m] * kx[m][j]).sum();
                *v = f64::from(u8::from(i == j)) + st * kx[i][j] + (1.0 - ct) * kk;
            }
        }
        let yaw = [[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]];
        let r: [[f64; 3]; 3] = std::array::from_fn(|i| {
            std::array::from_fn(|j| (0..3).map(|m| tilt[i][m] * yaw[m][j]).sum())
        });
        let distance = 3.0;
        let f = self.size_px * distance;
        let [cx, cyy] = self.centre_px;
        // Camera point of pad (u, v): R · (u − ½, v − ½, 0) + (0, 0, d); image = f·X/Z + c.
        let col = |j: usize| [r[0][j], r[1][j], r[2][j]];
        let (r1, r2) = (col(0), col(1));
        let t = [
            -0.5 * r1[0] - 0.5 * r2[0],
            -0.5 * r1[1] - 0.5 * r2[1],
            -0.5 * r1[2] - 0.5 * r2[2] + distance,
        ];
        let row = |i: usize, k: f64, c: f64| {
            [
                k * r1[i] + c * r1[2],
                k * r2[i] + c * r2[2],
                k * t[i] + c * t[2],
            ]
        };
        let h0 = row(0, f, cx);
        let h1 = row(1, f, cyy);
        let h2 = [r1[2], r2[2], t[2]];
        // Normalise so the centre's w is 1 (keeps numbers comparable across poses).
        let s = 1.0 / distance;
        [h0.map(|v| v * s), h1.map(|v| v * s), h2.map(|v| v * s)]
    }
}

/// What to render.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSpec {
    pub width_px: u32,
    pub height_px: u32,
    /// None renders only the background (a frame without the pad).
    pub pad: Option<PadPose>,
    /// Render the pad's mirror image (a print flipped left to right).
    pub mirrored: bool,
    /// Gaussian blur sigma, px (0: none).
    pub blur_sigma_px: f64,
    /// Additive Gaussian noise sigma, gray levels.
    pub noise_sigma: f64,
    /// Seed of the background and the noise.
    pub seed: u64,
    /// Replace the background with uniform noise (a garbage frame).
    pub pure_noise: bool,
}

impl SceneSpec {
    pub fn new(width_px: u32, height_px: u32, pad: Option<PadPose>) -> Self {
        Self {
            width_px,
            height_px,
            pad,
            mirrored: false,
            blur_sigma_px: 0.6,
            noise_sigma: 3.0,
            seed: 1,
            pure_noise: false,
        }
    }
}

/// A rendered gray frame and where the pad truly is.
#[derive(Debug, Clone)]
pub struct Scene {
    pub pixels: Vec<u8>,
    pub width_px: u32,
    pub height_px: u32,
    /// True corners TL, TR, BR, BL (pad's own), px; None without a pad.
    pub corners_px: Option<[PointPx; 4]>,
    pub centre_px: Option<PointPx>,
}

impl Scene {
    pub fn frame(&self) -> Result<Frame<'_>, DetectError> {
        Frame::packed(
            &self.pixels,
            self.width_px,
            self.height_px,
            PixelFormat::Gray8,
        )
    }
}

/// Renders `spec` with the built-in pad, or with `pad_gray` (a grayscale pad image) if given.
pub fn render(spec: &SceneSpec, pad_gray: Option<&Mat>) -> Result<Scene, DetectError> {
    let (w, h) = (spec.width_px as usize, spec.height_px as usize);
    let mut rng = SplitMix64::new(spec.seed);
    let mut img: Vec<f32> = if spec.pure_noise {
        (0..w * h).map(|_| rng.range(0.0, 256.0) as f32).collect()
    } else {
        grass_background(spec.width_px, spec.height_px, spec.seed)
            .into_iter()
            .map(f32::from)
            .collect()
    };
    let mut corners = None;
    let mut centre = None;
    if let Some(pose) = spec.pad {
        let hp = pose.homography();
        // Render the pad at about twice its size in the image so the warp does not alias.
        let side = (pose.size_px * 2.0).clamp(64.0, 2048.0) as u32;
        let raster = match pad_gray {
            Some(m) => {
                let mut out = Mat::default();
                imgproc::resize(
                    m,
                    &mut out,
                    Size::new(side as i32, side as i32),
                    0.0,
                    0.0,
                    imgproc::INTER_AREA,
                )
                .cv("resizing the pad")?;
                out
            }
            None => mat_from_gray(&render_default_pad(side), side, side)?,
        };
        let raster = if spec.mirrored {
            let mut out = Mat::default();
            core::flip(&raster, &mut out, 1).cv("mirroring the pad")?;
            out
        } else {
            raster
        };
        // Raster pixel centres sit at u = (x + ½) / side.
        let n = side as f64;
        let to_unit = [
            [1.0 / n, 0.0, 0.5 / n],
            [0.0, 1.0 / n, 0.5 / n],
            [0.0, 0.0, 1.0],
        ];
        let m: [[f64; 3]; 3] = std::array::from_fn(|i| {
            std::array::from_fn(|j| (0..3).map(|k| hp[i][k] * to_unit[k][j]).sum())
        });
        let m_mat = Mat::from_slice_2d(&m).cv("building the warp")?;
        let size = Size::new(w as i32, h as i32);
        let mut warped = Mat::default();
        imgproc::warp_perspective(
            &raster,
            &mut warped,
            &m_mat,
            size,
            imgproc::INTER_LINEAR,
            core::BORDER_CONSTANT,
            core::Scalar::all(0.0),
        )
        .cv("warping the pad")?;
        let ones = Mat::new_rows_cols_with_default(
            side as i32,
            side as i32,
            core::CV_32F,
            core::Scalar::all(1.0),
        )
        .cv("building the mask")?;
        let mut mask = Mat::default();
        imgproc::warp_perspective(
            &ones,
            &mut mask,
            &m_mat,
            size,
            imgproc::INTER_LINEAR,
            core::BORDER_CONSTANT,
            core::Scalar::all(0.0),
        )
        .cv("warping the mask")?;
        let pad_px = warped.data_bytes().cv("reading the warped pad")?;
        let mask_px = mask.data_typed::<f32>().cv("reading the mask")?;
        for ((out, &p), &a) in img.iter_mut().zip(pad_px).zip(mask_px) {
            *out = *out * (1.0 - a) + f32::from(p) * a;
        }
        let unit = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let mut c = [[0.0; 2]; 4];
        for (out, u) in c.iter_mut().zip(unit) {
            *out = apply(&hp, u)
                .ok_or_else(|| DetectError::Config("pad pose maps to infinity".into()))?;
        }
        corners = Some(c);
        centre = apply(&hp, [0.5, 0.5]);
    }
    let mut bytes: Vec<u8> = img
        .iter()
        .map(|v| v.round().clamp(0.0, 255.0) as u8)
        .collect();
    if spec.blur_sigma_px > 0.0 {
        let src = mat_from_gray(&bytes, spec.width_px, spec.height_px)?;
        let mut out = Mat::default();
        imgproc::gaussian_blur_def(&src, &mut out, Size::new(0, 0), spec.blur_sigma_px)
            .cv("blurring the scene")?;
        bytes = out.data_bytes().cv("reading the blurred scene")?.to_vec();
    }
    if spec.noise_sigma > 0.0 {
        for b in bytes.iter_mut() {
            *b = (f64::from(*b) + spec.noise_sigma * rng.normal())
                .round()
                .clamp(0.0, 255.0) as u8;
        }
    }
    Ok(Scene {
        pixels: bytes,
        width_px: spec.width_px,
        height_px: spec.height_px,
        corners_px: corners,
        centre_px: centre,
    })
}

fn mat_from_gray(pixels: &[u8], width: u32, height: u32) -> Result<Mat, DetectError> {
    crate::template::gray_from_bytes(pixels, width, height)
}

/// An owned copy of a gray scene as a `Mat` (for writing it to a file).
pub fn scene_mat(scene: &Scene) -> Result<Mat, DetectError> {
    mat_from_gray(&scene.pixels, scene.width_px, scene.height_px)
}
