//! `touchdown detect`: one JSON line per image.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use detect::scene::{PadPose, Scene, SceneSpec, render};
use detect::{Detection, Detector, Frame};
use msgs::{PixelFormat, PointPx};
use opencv::core::{self, Mat, Point, Scalar};
use opencv::imgproc;
use opencv::prelude::*;
use serde::Serialize;

/// One line of `touchdown detect` output.
#[derive(Debug, Clone, Serialize)]
pub struct DetectLine {
    pub image: String,
    pub found: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub centre_px: Option<PointPx>,
    /// Template order: TL, TR, BR, BL.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub corners_px: Option<[PointPx; 4]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub width_px: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height_px: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub theta_deg: Option<f64>,
    pub inliers: u32,
    /// Detection time (wall clock, measured here in the tool, never inside the pipeline).
    pub ms: f64,
    /// Why not found, in words.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// Why not found, as a stable code.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason_code: Option<&'static str>,
    pub keypoints: u32,
    pub matches: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub correlation: Option<f64>,
    /// Demo scenes only: where the pad truly is.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth_centre_px: Option<PointPx>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub centre_error_px: Option<f64>,
}

impl DetectLine {
    pub fn from_detection(image: String, d: &Detection, ms: f64) -> Self {
        let obs = d.outcome.as_ref().ok();
        let miss = d.outcome.as_ref().err();
        Self {
            image,
            found: obs.is_some(),
            centre_px: obs.map(|o| o.centre_px),
            corners_px: obs.map(|o| o.corners_px),
            width_px: obs.map(|o| o.width_px),
            height_px: obs.map(|o| o.height_px),
            theta_deg: obs.map(|o| o.theta_deg),
            inliers: obs.map_or(0, |o| o.inliers),
            ms,
            reason: miss.map(ToString::to_string),
            reason_code: miss.map(|m| m.code()),
            keypoints: d.keypoints,
            matches: d.matches,
            correlation: d.correlation,
            truth_centre_px: None,
            centre_error_px: None,
        }
    }
}

/// Largest image side `touchdown detect` takes, px (the largest camera a config allows).
pub const MAX_SIDE_PX: i32 = 16384;

/// An image read from disk, as the detector wants it: 8-bit gray or BGR, continuous.
#[derive(Debug)]
pub struct LoadedImage {
    mat: Mat,
    format: PixelFormat,
}

impl LoadedImage {
    pub fn read(path: &Path) -> Result<Self> {
        if !path.is_file() {
            bail!("image {}: no such file", path.display());
        }
        // Larger frames only exhaust memory inside OpenCV's feature detectors (SIFT doubles
        // the image first): refused from the file's header, by name.
        let raw = detect::image_file::read(path, MAX_SIDE_PX as u32).map_err(|e| match e {
            detect::image_file::ImageFileError::TooLarge { width, height, .. } => anyhow::anyhow!(
                "image {}: {width} × {height} px is larger than the detector takes ({MAX_SIDE_PX} px a side); scale it down",
                path.display()
            ),
            other => anyhow::anyhow!("image {}: {other}", path.display()),
        })?;
        Self::from_mat(raw).with_context(|| format!("image {}", path.display()))
    }

    pub fn from_mat(raw: Mat) -> Result<Self> {
        let mut m8 = Mat::default();
        let scale = if raw.depth() == core::CV_16U {
            1.0 / 257.0
        } else {
            1.0
        };
        raw.convert_to(&mut m8, core::CV_8U, scale, 0.0)?;
        let (mat, format) = match m8.channels() {
            1 => (m8, PixelFormat::Gray8),
            3 => (m8, PixelFormat::Bgr8),
            4 => {
                let mut bgr = Mat::default();
                imgproc::cvt_color_def(&m8, &mut bgr, imgproc::COLOR_BGRA2BGR)?;
                (bgr, PixelFormat::Bgr8)
            }
            n => bail!("{n} channels; expected 1, 3 or 4"),
        };
        let mat = if mat.is_continuous() {
            mat
        } else {
            mat.try_clone()?
        };
        Ok(Self { mat, format })
    }

    pub fn frame(&self) -> Result<Frame<'_>> {
        Ok(Frame::packed(
            self.mat.data_bytes()?,
            self.mat.cols() as u32,
            self.mat.rows() as u32,
            self.format,
        )?)
    }

    pub fn mat(&self) -> &Mat {
        &self.mat
    }
}

/// Runs the detector on one frame and times it.
pub fn detect_timed(detector: &mut Detector, frame: &Frame<'_>) -> Result<(Detection, f64)> {
    let start = Instant::now();
    let detection = detector.detect(frame, 0)?;
    Ok((detection, start.elapsed().as_secs_f64() * 1e3))
}

/// The demo scenes: the built-in pad at several sizes, angles and tilts on grass, one of them
/// mirrored (a misprint that must be rejected) and one without a pad at all.
pub fn demo_scenes() -> Result<Vec<(String, Scene)>> {
    // (name, pad side px, centre px, yaw deg, tilt deg, mirrored print)
    type Demo = (&'static str, f64, [f64; 2], f64, f64, bool);
    let poses: [Demo; 6] = [
        ("demo-high", 60.0, [250.0, 140.0], -37.0, 5.0, false),
        ("demo-centred", 140.0, [319.5, 239.5], 12.0, 0.0, false),
        ("demo-tilted", 180.0, [360.0, 250.0], 130.0, 25.0, false),
        ("demo-close", 300.0, [320.0, 240.0], -80.0, 10.0, false),
        (
            "demo-mirrored-print",
            150.0,
            [300.0, 220.0],
            20.0,
            0.0,
            true,
        ),
        ("demo-no-pad", 0.0, [0.0, 0.0], 0.0, 0.0, false),
    ];
    let mut out = Vec::new();
    for (i, (name, size, centre, yaw, tilt, mirrored)) in poses.into_iter().enumerate() {
        let pad = (size > 0.0).then_some(PadPose {
            centre_px: centre,
            size_px: size,
            yaw_deg: yaw,
            tilt_deg: tilt,
            tilt_axis_deg: 35.0,
        });
        let mut spec = SceneSpec::new(640, 480, pad);
        spec.mirrored = mirrored;
        spec.seed = 100 + i as u64;
        let mut scene = render(&spec, None)?;
        if mirrored {
            // A mirrored print is not the pad: there is no truth to compare with.
            scene.centre_px = None;
            scene.corners_px = None;
        }
        out.push((name.to_string(), scene));
    }
    Ok(out)
}

/// Draws the detection over the image: the quad, its TL corner, the centre, and the reason
/// for a miss.
pub fn annotate(image: &Mat, line: &DetectLine) -> Result<Mat> {
    let mut out = Mat::default();
    if image.channels() == 1 {
        imgproc::cvt_color_def(image, &mut out, imgproc::COLOR_GRAY2BGR)?;
    } else {
        out = image.try_clone()?;
    }
    let p = |c: PointPx| Point::new(c[0].round() as i32, c[1].round() as i32);
    let green = Scalar::new(60.0, 220.0, 60.0, 0.0);
    let red = Scalar::new(40.0, 40.0, 230.0, 0.0);
    if let (Some(corners), Some(centre)) = (line.corners_px, line.centre_px) {
        for i in 0..4 {
            imgproc::line(
                &mut out,
                p(corners[i]),
                p(corners[(i + 1) % 4]),
                green,
                2,
                imgproc::LINE_AA,
                0,
            )?;
        }
        imgproc::circle(&mut out, p(corners[0]), 6, red, 2, imgproc::LINE_AA, 0)?;
        imgproc::draw_marker(
            &mut out,
            p(centre),
            red,
            imgproc::MARKER_CROSS,
            14,
            2,
            imgproc::LINE_AA,
        )?;
    }
    let text = match (&line.reason, line.theta_deg) {
        (Some(reason), _) => format!("miss: {reason}"),
        (None, Some(theta)) => format!("found: theta {theta:.1} deg, {} inliers", line.inliers),
        _ => String::new(),
    };
    let colour = if line.found { green } else { red };
    imgproc::put_text(
        &mut out,
        &text,
        Point::new(8, 22),
        imgproc::FONT_HERSHEY_SIMPLEX,
        0.55,
        Scalar::all(0.0),
        4,
        imgproc::LINE_AA,
        false,
    )?;
    imgproc::put_text(
        &mut out,
        &text,
        Point::new(8, 22),
        imgproc::FONT_HERSHEY_SIMPLEX,
        0.55,
        colour,
        1,
        imgproc::LINE_AA,
        false,
    )?;
    Ok(out)
}

/// Writes `mat` as a PNG, naming the file in any error.
pub fn write_image(path: &Path, mat: &Mat) -> Result<()> {
    let is_png = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !is_png {
        bail!(
            "cannot write {}: touchdown writes PNG images (name it .png)",
            path.display()
        );
    }
    detect::image_file::write_png(path, mat)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Where an annotated copy of `image` goes in `dir`.
pub fn annotated_path(dir: &Path, image: &str) -> PathBuf {
    let stem = Path::new(image)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| image.to_string());
    dir.join(format!("{stem}.detect.png"))
}
