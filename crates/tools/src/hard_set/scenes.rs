//! The hard set: 640 × 480 scenes with what real flights show a detector, one condition at
//! a time, each reproducible from its seed, with the pad's true centre in the ideal image.
//!
//! Conditions: the easy case, wide-angle barrel distortion, motion blur, partial occlusion,
//! camera tilt, harsh light, a small pad, heavy JPEG; and two without the pad (a bare scene,
//! a look-alike target) on which a detector must find nothing. Built on [`detect::scene`]
//! (warps of the pad onto grass) and OpenCV filters, and for the tilted camera on the
//! simulator's renderer (a real perspective camera over the ground), so that every case costs
//! milliseconds.

use msgs::{CameraModel, PointPx};
use opencv::core::{self, Mat, Point, Scalar, Vector};
use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;

use anyhow::{Context, Result, anyhow};
use detect::scene::{self, PadPose, Scene, SceneSpec, SplitMix64};

/// Frame size of every hard case.
pub(crate) const WIDTH_PX: u32 = 640;
pub(crate) const HEIGHT_PX: u32 = 480;

/// One kind of difficulty.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Condition {
    /// A clean pad, 80–200 px, flat to 15° of tilt.
    Easy,
    /// Seen through a k1 = −0.3 wide-angle lens (configs/wide-angle.toml's camera).
    Distortion,
    /// Linear motion blur of 5–15 px.
    MotionBlur,
    /// 15–35 % of the pad covered: a landing leg, a foot, the drone's shadow.
    Occlusion,
    /// The camera tilted 25–45° from the vertical (the paper's wide camera, rendered).
    Tilt,
    /// A glare hot spot, a hard shadow edge across the pad, or a very dark frame.
    Lighting,
    /// The pad 24–45 px across.
    SmallPad,
    /// JPEG at quality 20–40.
    Jpeg,
    /// No pad: grass only.
    NoPad,
    /// No pad, but a look-alike: the pad mirrored, or another black-bordered target.
    LookAlike,
}

impl Condition {
    pub const ALL: [Condition; 10] = [
        Condition::Easy,
        Condition::Distortion,
        Condition::MotionBlur,
        Condition::Occlusion,
        Condition::Tilt,
        Condition::Lighting,
        Condition::SmallPad,
        Condition::Jpeg,
        Condition::NoPad,
        Condition::LookAlike,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Condition::Easy => "easy",
            Condition::Distortion => "distortion",
            Condition::MotionBlur => "motion_blur",
            Condition::Occlusion => "occlusion",
            Condition::Tilt => "tilt",
            Condition::Lighting => "lighting",
            Condition::SmallPad => "small_pad",
            Condition::Jpeg => "jpeg",
            Condition::NoPad => "no_pad",
            Condition::LookAlike => "look_alike",
        }
    }

    /// Whether the scene holds the pad (else any detection is a false positive).
    pub fn has_pad(self) -> bool {
        !matches!(self, Condition::NoPad | Condition::LookAlike)
    }
}

/// One hard scene and its truth.
#[derive(Debug, Clone)]
pub struct HardCase {
    pub condition: Condition,
    pub seed: u64,
    pub scene: Scene,
    /// The pad's true centre in the ideal image (what the detector reports), None without it.
    pub centre_px: Option<PointPx>,
    /// The pad's mean side in the ideal image, px.
    pub side_px: f64,
    /// The lens the frame was seen through (give it to [`detect::Detector::with_lens`]).
    pub lens: Option<CameraModel>,
    /// What was done, for a person reading a miss: "glare", "leg 22 %", ...
    pub detail: String,
    /// The vehicle's roll and pitch as its estimator reports them (the truth with about 1°
    /// of error), rad; None where the scene is a warp with no camera pose behind it.
    pub attitude_rad: Option<[f64; 2]>,
}

impl HardCase {
    /// Whether a detection at `found_px` counts: within max(3 px, 2 % of the side).
    pub fn tolerance_px(&self) -> f64 {
        (0.02 * self.side_px).max(3.0)
    }
}

/// The wide-angle camera of the distortion condition (configs/wide-angle.toml).
pub fn wide_angle_camera() -> CameraModel {
    CameraModel {
        width_px: WIDTH_PX,
        height_px: HEIGHT_PX,
        hfov_rad: 1.6353,
        fx_px: Some(300.0),
        fy_px: Some(300.6),
        cx_px: Some(322.3),
        cy_px: Some(236.8),
        distortion: [-0.30, 0.10, 0.0005, -0.0003, 0.0],
        ..CameraModel::default()
    }
}

fn mat_u8(pixels: &[u8], width: i32, height: i32) -> Result<Mat> {
    Mat::new_rows_cols_with_data(height, width, pixels)
        .context("wrapping the scene")?
        .try_clone()
        .context("copying the scene")
}

fn bytes_of(mat: &Mat) -> Result<Vec<u8>> {
    Ok(mat.data_bytes().context("reading the scene")?.to_vec())
}

fn side_of(corners: &[PointPx; 4]) -> f64 {
    (0..4)
        .map(|i| {
            let (a, b) = (corners[i], corners[(i + 1) % 4]);
            (a[0] - b[0]).hypot(a[1] - b[1])
        })
        .sum::<f64>()
        / 4.0
}

/// A random pad pose whose whole pad sits in the frame.
fn pose(rng: &mut SplitMix64, size: (f64, f64), tilt: (f64, f64)) -> PadPose {
    let size_px = rng.range(size.0, size.1);
    let tilt_deg = rng.range(tilt.0, tilt.1);
    // A tilted pad spreads wider on its near side: keep a margin of most of its size.
    let margin = 0.5 * size_px * (1.5 + tilt_deg / 45.0) + 4.0;
    PadPose {
        centre_px: [
            rng.range(margin, WIDTH_PX as f64 - margin),
            rng.range(margin, HEIGHT_PX as f64 - margin),
        ],
        size_px,
        yaw_deg: rng.range(-180.0, 180.0),
        tilt_deg,
        tilt_axis_deg: rng.range(0.0, 180.0),
    }
}

fn spec(seed: u64, pad: Option<PadPose>) -> SceneSpec {
    SceneSpec {
        seed,
        ..SceneSpec::new(WIDTH_PX, HEIGHT_PX, pad)
    }
}

/// Builds the case of `condition` for `seed`.
pub fn hard_case(condition: Condition, seed: u64) -> Result<HardCase> {
    let mut rng = SplitMix64::new(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ condition as u64);
    let scene_seed = seed.wrapping_mul(16).wrapping_add(condition as u64);
    let mut detail = String::new();
    let mut lens = None;
    let mut attitude_rad = None;
    let scene = match condition {
        Condition::Easy => scene::render(
            &spec(scene_seed, Some(pose(&mut rng, (80.0, 200.0), (0.0, 15.0)))),
            None,
        )?,
        Condition::Distortion => {
            let camera = wide_angle_camera();
            lens = Some(camera);
            distorted(&camera, &mut rng, scene_seed)?
        }
        Condition::MotionBlur => {
            let mut s = scene::render(
                &spec(scene_seed, Some(pose(&mut rng, (80.0, 200.0), (0.0, 15.0)))),
                None,
            )?;
            let length = rng.range(5.0, 15.0);
            let angle = rng.range(0.0, 180.0);
            detail = format!("{length:.0} px at {angle:.0}°");
            s.pixels = motion_blur(&s.pixels, length, angle)?;
            s
        }
        Condition::Occlusion => {
            let mut s = scene::render(
                &spec(scene_seed, Some(pose(&mut rng, (90.0, 200.0), (0.0, 15.0)))),
                None,
            )?;
            let corners = s.corners_px.ok_or_else(|| anyhow!("no pad"))?;
            let (pixels, what) = occlude(&s.pixels, &corners, &mut rng)?;
            s.pixels = pixels;
            detail = what;
            s
        }
        Condition::Tilt => {
            let (s, tilt_deg, attitude) = tilted(&mut rng, scene_seed)?;
            attitude_rad = Some(attitude);
            detail = format!(
                "{tilt_deg:.0}°, {:.0} px",
                s.corners_px.as_ref().map_or(0.0, side_of)
            );
            s
        }
        Condition::Lighting => {
            let mut s = scene::render(
                &spec(scene_seed, Some(pose(&mut rng, (80.0, 200.0), (0.0, 15.0)))),
                None,
            )?;
            let corners = s.corners_px.ok_or_else(|| anyhow!("no pad"))?;
            let (pixels, what) = light(&s.pixels, &corners, &mut rng);
            s.pixels = pixels;
            detail = what.into();
            s
        }
        Condition::SmallPad => scene::render(
            &spec(scene_seed, Some(pose(&mut rng, (24.0, 45.0), (0.0, 15.0)))),
            None,
        )?,
        Condition::Jpeg => {
            let mut s = scene::render(
                &spec(scene_seed, Some(pose(&mut rng, (80.0, 200.0), (0.0, 15.0)))),
                None,
            )?;
            let quality = rng.range(20.0, 40.0).round() as i32;
            detail = format!("quality {quality}");
            s.pixels = jpeg(&s.pixels, quality)?;
            s
        }
        Condition::NoPad => scene::render(&spec(scene_seed, None), None)?,
        Condition::LookAlike => {
            let p = pose(&mut rng, (80.0, 200.0), (0.0, 15.0));
            if rng.unit() < 0.5 {
                detail = "the pad mirrored".into();
                let mut sp = spec(scene_seed, Some(p));
                sp.mirrored = true;
                let mut s = scene::render(&sp, None)?;
                s.corners_px = None;
                s.centre_px = None;
                s
            } else {
                detail = "an H pad".into();
                let target = h_pad(512)?;
                let mut s = scene::render(&spec(scene_seed, Some(p)), Some(&target))?;
                s.corners_px = None;
                s.centre_px = None;
                s
            }
        }
    };
    let side_px = scene.corners_px.as_ref().map_or(0.0, side_of);
    let centre_px = scene.centre_px;
    Ok(HardCase {
        condition,
        seed,
        scene,
        centre_px,
        side_px,
        lens,
        detail,
        attitude_rad,
    })
}

/// The pad seen through `camera`'s lens: the scene is rendered in the ideal image (on a
/// canvas wide enough for the whole field the lens sees), then every camera pixel samples
/// it at its ideal pixel.
fn distorted(camera: &CameraModel, rng: &mut SplitMix64, seed: u64) -> Result<Scene> {
    // Where the lens's image reaches in the ideal image.
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for k in 0..=32 {
        let s = k as f64 / 32.0;
        for p in [
            [s * (WIDTH_PX as f64 - 1.0), 0.0],
            [s * (WIDTH_PX as f64 - 1.0), HEIGHT_PX as f64 - 1.0],
            [0.0, s * (HEIGHT_PX as f64 - 1.0)],
            [WIDTH_PX as f64 - 1.0, s * (HEIGHT_PX as f64 - 1.0)],
        ] {
            let q = camera
                .undistort_px(p)
                .ok_or_else(|| anyhow!("the lens does not invert"))?;
            for i in 0..2 {
                lo[i] = lo[i].min(q[i]);
                hi[i] = hi[i].max(q[i]);
            }
        }
    }
    let offset = [(-lo[0]).ceil() + 2.0, (-lo[1]).ceil() + 2.0];
    let canvas = [
        (hi[0] + offset[0]).ceil() as u32 + 2,
        (hi[1] + offset[1]).ceil() as u32 + 2,
    ];
    // The pad somewhere in the camera's image, anywhere out to its corners.
    let size_px = rng.range(70.0, 170.0);
    let margin = 0.5 * size_px * 1.2;
    let image_centre = [
        rng.range(margin * 0.8, WIDTH_PX as f64 - margin * 0.8),
        rng.range(margin * 0.8, HEIGHT_PX as f64 - margin * 0.8),
    ];
    let ideal = camera
        .undistort_px(image_centre)
        .ok_or_else(|| anyhow!("the lens does not invert"))?;
    let pose = PadPose {
        centre_px: [ideal[0] + offset[0], ideal[1] + offset[1]],
        size_px,
        yaw_deg: rng.range(-180.0, 180.0),
        tilt_deg: rng.range(0.0, 10.0),
        tilt_axis_deg: rng.range(0.0, 180.0),
    };
    let mut wide = scene::render(
        &SceneSpec {
            seed,
            noise_sigma: 0.0,
            ..SceneSpec::new(canvas[0], canvas[1], Some(pose))
        },
        None,
    )?;
    let src = mat_u8(&wide.pixels, canvas[0] as i32, canvas[1] as i32)?;
    let (w, h) = (WIDTH_PX as usize, HEIGHT_PX as usize);
    let (mut xs, mut ys) = (Vec::with_capacity(w * h), Vec::with_capacity(w * h));
    for y in 0..h {
        for x in 0..w {
            let q = camera
                .undistort_px([x as f64, y as f64])
                .ok_or_else(|| anyhow!("the lens does not invert"))?;
            xs.push((q[0] + offset[0]) as f32);
            ys.push((q[1] + offset[1]) as f32);
        }
    }
    let map_x =
        Mat::new_rows_cols_with_data(h as i32, w as i32, &xs).context("building the lens map")?;
    let map_y =
        Mat::new_rows_cols_with_data(h as i32, w as i32, &ys).context("building the lens map")?;
    let mut out = Mat::default();
    imgproc::remap(
        &src,
        &mut out,
        &map_x,
        &map_y,
        imgproc::INTER_LINEAR,
        core::BORDER_REFLECT,
        Scalar::all(0.0),
    )
    .context("seeing the scene through the lens")?;
    let mut pixels = bytes_of(&out)?;
    let mut noise = SplitMix64::new(seed ^ 0x006e_6f69_7365);
    for b in pixels.iter_mut() {
        *b = (f64::from(*b) + 3.0 * noise.normal())
            .round()
            .clamp(0.0, 255.0) as u8;
    }
    let shift = |p: PointPx| [p[0] - offset[0], p[1] - offset[1]];
    wide.corners_px = wide.corners_px.map(|c| c.map(shift));
    wide.centre_px = wide.centre_px.map(shift);
    Ok(Scene {
        pixels,
        width_px: WIDTH_PX,
        height_px: HEIGHT_PX,
        corners_px: wide.corners_px,
        centre_px: wide.centre_px,
    })
}

/// The paper's camera (640 × 480, 2.0 rad across) tilted 25–45° from the vertical, 1–2.5 m
/// over the pad, which appears anywhere in the frame: the simulator's renderer, so the
/// perspective is a real camera's over a real ground.
fn tilted(rng: &mut SplitMix64, seed: u64) -> Result<(Scene, f64, [f64; 2])> {
    use render::{GrayImage, RenderConfig, Renderer, View, body_to_ned_from_euler};
    static RENDERER: std::sync::Mutex<Option<Renderer>> = std::sync::Mutex::new(None);
    let mut guard = RENDERER
        .lock()
        .map_err(|_| anyhow!("the tilt renderer panicked"))?;
    let renderer = match guard.as_mut() {
        Some(r) => r,
        None => {
            let side = 1024;
            let pad = GrayImage {
                width_px: side,
                height_px: side,
                pixels: detect::pad::render_default_pad(side),
            };
            let r = Renderer::new(CameraModel::default(), &pad, 0.9, RenderConfig::default())?;
            guard.insert(r)
        }
    };
    let camera = *renderer.camera();
    for _attempt in 0..200 {
        let height_m = rng.range(1.0, 2.5);
        let axis = rng.range(0.0, std::f64::consts::TAU);
        let tilt = rng.range(25.0f64, 45.0).to_radians();
        let (roll, pitch) = (tilt * axis.cos(), tilt * axis.sin());
        let body_to_ned = body_to_ned_from_euler(roll, pitch, rng.range(-3.1, 3.1));
        let tilt_deg = body_to_ned[2][2].clamp(-1.0, 1.0).acos().to_degrees();
        if !(25.0..=45.0).contains(&tilt_deg) {
            continue;
        }
        // The pad under a random pixel of the frame.
        let pixel = [
            rng.range(60.0, WIDTH_PX as f64 - 60.0),
            rng.range(60.0, HEIGHT_PX as f64 - 60.0),
        ];
        let ray_camera = camera.ray_of_ideal_px(pixel);
        let c2b = camera.camera_to_body();
        let ray_body: [f64; 3] =
            std::array::from_fn(|i| (0..3).map(|k| c2b[i][k] * ray_camera[k]).sum());
        let ray: [f64; 3] =
            std::array::from_fn(|i| (0..3).map(|k| body_to_ned[i][k] * ray_body[k]).sum());
        if ray[2] <= 0.2 {
            continue;
        }
        let t = height_m / ray[2];
        let view = View {
            camera_position_ned_m: [0.0, 0.0, -height_m],
            body_to_ned,
            pad_centre_ned_m: [t * ray[0], t * ray[1]],
            pad_yaw_rad: rng.range(-3.1, 3.1),
            velocity_ned_mps: [0.0; 3],
            angular_rate_body_radps: [0.0; 3],
        };
        let truth = renderer.ground_truth(&view);
        if !truth.in_view || !(60.0..=220.0).contains(&truth.width_px) {
            continue;
        }
        let (image, truth) = renderer.render_image(&view, seed)?;
        let scene = Scene {
            pixels: image.pixels,
            width_px: image.width_px,
            height_px: image.height_px,
            corners_px: Some(truth.corners_px),
            centre_px: Some(truth.centre_px),
        };
        // The estimator's attitude: about 1° off.
        let error = 1.0f64.to_radians();
        let reported = [roll + error * rng.normal(), pitch + error * rng.normal()];
        return Ok((scene, tilt_deg, reported));
    }
    Err(anyhow!("could not place a tilted view of the pad"))
}

/// Linear motion blur: a line kernel `length_px` long at `angle_deg`.
fn motion_blur(pixels: &[u8], length_px: f64, angle_deg: f64) -> Result<Vec<u8>> {
    let k = (length_px.ceil() as i32) | 1;
    let mut kernel = Mat::new_rows_cols_with_default(k, k, core::CV_32F, Scalar::all(0.0))
        .context("building the blur kernel")?;
    let (s, c) = angle_deg.to_radians().sin_cos();
    let half = 0.5 * (k - 1) as f64;
    let steps = (4.0 * length_px) as i32;
    for i in 0..=steps {
        let t = (i as f64 / steps as f64 - 0.5) * length_px;
        let (x, y) = ((half + t * c).round() as i32, (half + t * s).round() as i32);
        if (0..k).contains(&x) && (0..k).contains(&y) {
            *kernel
                .at_2d_mut::<f32>(y, x)
                .context("writing the blur kernel")? += 1.0;
        }
    }
    let sum = core::sum_elems(&kernel).context("normalising the blur kernel")?[0];
    let mut normalised = Mat::default();
    kernel
        .convert_to(&mut normalised, core::CV_32F, 1.0 / sum, 0.0)
        .context("normalising the blur kernel")?;
    let src = mat_u8(pixels, WIDTH_PX as i32, HEIGHT_PX as i32)?;
    let mut out = Mat::default();
    imgproc::filter_2d(
        &src,
        &mut out,
        -1,
        &normalised,
        Point::new(-1, -1),
        0.0,
        core::BORDER_REFLECT,
    )
    .context("blurring")?;
    bytes_of(&out)
}

/// Covers 15–35 % of the pad with a leg (a dark bar across it from outside), a foot (a dark
/// blob over an edge) or the drone's shadow (a darkened disc).
fn occlude(
    pixels: &[u8],
    corners: &[PointPx; 4],
    rng: &mut SplitMix64,
) -> Result<(Vec<u8>, String)> {
    let (w, h) = (WIDTH_PX as i32, HEIGHT_PX as i32);
    let pad_poly: Vector<Point> = corners
        .iter()
        .map(|c| Point::new(c[0].round() as i32, c[1].round() as i32))
        .collect();
    let mut pad_mask = Mat::new_rows_cols_with_default(h, w, core::CV_8U, Scalar::all(0.0))
        .context("building the pad mask")?;
    imgproc::fill_convex_poly_def(&mut pad_mask, &pad_poly, Scalar::all(255.0))
        .context("drawing the pad mask")?;
    let pad_area = core::count_non_zero(&pad_mask)
        .context("measuring the pad")?
        .max(1) as f64;
    let side = side_of(corners);
    let centre = [
        corners.iter().map(|c| c[0]).sum::<f64>() / 4.0,
        corners.iter().map(|c| c[1]).sum::<f64>() / 4.0,
    ];
    let kind = (rng.next_u64() % 3) as usize;
    for _attempt in 0..40 {
        let mut mask = Mat::new_rows_cols_with_default(h, w, core::CV_8U, Scalar::all(0.0))
            .context("building the occluder")?;
        let angle = rng.range(0.0, std::f64::consts::TAU);
        let (s, c) = angle.sin_cos();
        match kind {
            0 => {
                // A leg: a bar from outside the pad towards its middle.
                let width = rng.range(0.15, 0.3) * side;
                let reach = rng.range(0.3, 0.8) * side;
                let start = [centre[0] + c * 1.2 * side, centre[1] + s * 1.2 * side];
                let end = [
                    centre[0] + c * (0.5 * side - reach),
                    centre[1] + s * (0.5 * side - reach),
                ];
                imgproc::line(
                    &mut mask,
                    Point::new(start[0] as i32, start[1] as i32),
                    Point::new(end[0] as i32, end[1] as i32),
                    Scalar::all(255.0),
                    width.max(2.0) as i32,
                    imgproc::LINE_8,
                    0,
                )
                .context("drawing a leg")?;
            }
            _ => {
                // A foot or the shadow: a blob over the pad's edge.
                let radius = rng.range(0.2, 0.4) * side;
                let at = rng.range(0.25, 0.55) * side;
                imgproc::circle(
                    &mut mask,
                    Point::new((centre[0] + c * at) as i32, (centre[1] + s * at) as i32),
                    radius as i32,
                    Scalar::all(255.0),
                    -1,
                    imgproc::LINE_8,
                    0,
                )
                .context("drawing a blob")?;
            }
        }
        let mut both = Mat::default();
        core::bitwise_and_def(&mask, &pad_mask, &mut both).context("measuring the occlusion")?;
        let covered =
            core::count_non_zero(&both).context("measuring the occlusion")? as f64 / pad_area;
        if !(0.15..=0.35).contains(&covered) {
            continue;
        }
        let m = mask.data_bytes().context("reading the occluder")?;
        let mut out = pixels.to_vec();
        let shade = rng.range(20.0, 70.0);
        for (i, (p, &v)) in out.iter_mut().zip(m).enumerate() {
            if v > 0 {
                *p = match kind {
                    // The shadow darkens what is under it; a leg or a foot hides it.
                    2 => (f64::from(*p) * 0.35).round() as u8,
                    _ => (shade + 8.0 * (((i * 7919) % 13) as f64 / 13.0 - 0.5)) as u8,
                };
            }
        }
        let name = ["leg", "foot", "shadow"][kind];
        return Ok((out, format!("{name} {:.0} %", 100.0 * covered)));
    }
    Err(anyhow!(
        "could not place an occluder covering 15–35 % of the pad"
    ))
}

/// A glare hot spot on the pad, a hard shadow edge across it, or the whole frame very dark.
fn light(pixels: &[u8], corners: &[PointPx; 4], rng: &mut SplitMix64) -> (Vec<u8>, &'static str) {
    let side = side_of(corners);
    let centre = [
        corners.iter().map(|c| c[0]).sum::<f64>() / 4.0,
        corners.iter().map(|c| c[1]).sum::<f64>() / 4.0,
    ];
    let w = WIDTH_PX as usize;
    let mut out = pixels.to_vec();
    match rng.next_u64() % 3 {
        0 => {
            let spot = [
                centre[0] + rng.range(-0.3, 0.3) * side,
                centre[1] + rng.range(-0.3, 0.3) * side,
            ];
            let sigma = rng.range(0.12, 0.3) * side;
            let amplitude = rng.range(150.0, 255.0);
            for (i, p) in out.iter_mut().enumerate() {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let r2 = (x - spot[0]).powi(2) + (y - spot[1]).powi(2);
                let v = f64::from(*p) + amplitude * (-r2 / (2.0 * sigma * sigma)).exp();
                *p = v.round().clamp(0.0, 255.0) as u8;
            }
            (out, "glare")
        }
        1 => {
            // A straight shadow edge through the pad, one side at 30–50 % of the light.
            let angle = rng.range(0.0, std::f64::consts::PI);
            let (s, c) = angle.sin_cos();
            let through = rng.range(-0.25, 0.25) * side;
            let dim = rng.range(0.3, 0.5);
            for (i, p) in out.iter_mut().enumerate() {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                if (x - centre[0]) * c + (y - centre[1]) * s > through {
                    *p = (f64::from(*p) * dim).round() as u8;
                }
            }
            (out, "shadow edge")
        }
        _ => {
            let gain = rng.range(0.08, 0.15);
            let mut noise = SplitMix64::new(rng.next_u64());
            for p in out.iter_mut() {
                let v = f64::from(*p) * gain + 1.5 * noise.normal();
                *p = v.round().clamp(0.0, 255.0) as u8;
            }
            (out, "very dark")
        }
    }
}

fn jpeg(pixels: &[u8], quality: i32) -> Result<Vec<u8>> {
    let src = mat_u8(pixels, WIDTH_PX as i32, HEIGHT_PX as i32)?;
    let mut buffer = Vector::<u8>::new();
    let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, quality]);
    imgcodecs::imencode(".jpg", &src, &mut buffer, &params).context("encoding the JPEG")?;
    let decoded =
        imgcodecs::imdecode(&buffer, imgcodecs::IMREAD_GRAYSCALE).context("decoding the JPEG")?;
    bytes_of(&decoded)
}

/// A look-alike target: a black-bordered white square with a black "H", as helipads have.
fn h_pad(side_px: i32) -> Result<Mat> {
    let mut m = Mat::new_rows_cols_with_default(side_px, side_px, core::CV_8U, Scalar::all(0.0))
        .context("building the H pad")?;
    let s = side_px as f64;
    let rect = |m: &mut Mat, x0: f64, y0: f64, x1: f64, y1: f64, v: f64| {
        imgproc::rectangle(
            m,
            core::Rect::new(
                (x0 * s) as i32,
                (y0 * s) as i32,
                ((x1 - x0) * s) as i32,
                ((y1 - y0) * s) as i32,
            ),
            Scalar::all(v),
            -1,
            imgproc::LINE_8,
            0,
        )
        .context("drawing the H pad")
    };
    rect(&mut m, 0.1, 0.1, 0.9, 0.9, 255.0)?;
    rect(&mut m, 0.28, 0.22, 0.4, 0.78, 0.0)?;
    rect(&mut m, 0.6, 0.22, 0.72, 0.78, 0.0)?;
    rect(&mut m, 0.4, 0.45, 0.6, 0.55, 0.0)?;
    Ok(m)
}
