use msgs::{CameraModel, PadObservation, PointPx};
use opencv::calib3d;
use opencv::core::{self, DMatch, KeyPoint, Mat, Point2f, Ptr, Rect, Vector};
use opencv::features2d::{self, BFMatcher, Feature2D};
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{CvContext, DetectError};
use crate::frame::Frame;
use crate::geometry::{Degenerate, GeometryContext, Homography, SanityLimits, pad_geometry};
use crate::template::PadTemplate;

/// Which OpenCV feature detector and descriptor to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DetectorKind {
    /// Float descriptors, matched with L1 as in the paper. The most accurate; the default.
    Sift,
    /// Binary descriptors (Hamming). Fast, less precise at small scales.
    Orb,
    /// Binary descriptors (Hamming).
    Brisk,
    /// Binary descriptors (Hamming), nonlinear scale space.
    Akaze,
}

impl DetectorKind {
    pub const ALL: [DetectorKind; 4] = [Self::Sift, Self::Orb, Self::Brisk, Self::Akaze];

    pub fn name(self) -> &'static str {
        match self {
            Self::Sift => "sift",
            Self::Orb => "orb",
            Self::Brisk => "brisk",
            Self::Akaze => "akaze",
        }
    }

    /// The distance the paper uses for this descriptor.
    fn norm(self) -> i32 {
        match self {
            Self::Sift => core::NORM_L1,
            Self::Orb | Self::Brisk | Self::Akaze => core::NORM_HAMMING,
        }
    }
}

impl DetectorKind {
    /// What to add to this detector's keypoint coordinates to put them in OpenCV's pixel-centre
    /// convention. SIFT doubles the image with a linear resize, which samples the source at
    /// i/2 − ¼, and then halves the coordinates as if it sampled at i/2: every SIFT keypoint
    /// sits ¼ px right of and below where it was found (OpenCV before 4.8, and later ones
    /// unless `enable_precise_upscale` is set). Measured on synthetic scenes: a mean centre
    /// bias of (+0.28, +0.26) px without this, (0.0, 0.0) ± noise with it.
    fn keypoint_offset_px(self) -> f32 {
        match self {
            Self::Sift => -0.25,
            Self::Orb | Self::Brisk | Self::Akaze => 0.0,
        }
    }
}

impl std::str::FromStr for DetectorKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| format!("unknown detector {s:?}; expected sift, orb, brisk or akaze"))
    }
}

/// SIFT parameters (OpenCV's names and defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SiftParams {
    /// Keep the best N features per frame; 0 keeps all.
    pub max_features: i32,
    pub octave_layers: i32,
    pub contrast_threshold: f64,
    pub edge_threshold: f64,
    pub sigma: f64,
    /// Searches wider or taller than this are taken a tile at a time (tiles of at most this
    /// side, each with a margin of context), px; 0 never tiles. OpenCV's SIFT first doubles
    /// the image: a whole 640×480 frame builds a 1280×960 float scale space, about 48 MB at
    /// once; in 2×2 tiles the peak is about a third. Keypoints come only from each tile's own
    /// part, so each is found once and with its context; with `max_features` > 0 (keep the
    /// best N of the whole frame) searches are never tiled.
    pub tile_px: u32,
}
impl Default for SiftParams {
    fn default() -> Self {
        Self {
            max_features: 0,
            octave_layers: 3,
            contrast_threshold: 0.04,
            edge_threshold: 10.0,
            sigma: 1.6,
            tile_px: 320,
        }
    }
}

/// Context around each tile's own part, px: SIFT's blur and descriptor windows at the scales
/// that carry a pad's corners reach this far.
const TILE_MARGIN_PX: i32 = 48;

/// ORB parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OrbParams {
    pub max_features: i32,
    pub scale_factor: f32,
    pub levels: i32,
    pub fast_threshold: i32,
}
impl Default for OrbParams {
    fn default() -> Self {
        Self {
            max_features: 1000,
            scale_factor: 1.2,
            levels: 8,
            fast_threshold: 20,
        }
    }
}

/// BRISK parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BriskParams {
    pub threshold: i32,
    pub octaves: i32,
    pub pattern_scale: f32,
}
impl Default for BriskParams {
    fn default() -> Self {
        Self {
            threshold: 30,
            octaves: 3,
            pattern_scale: 1.0,
        }
    }
}

/// AKAZE parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AkazeParams {
    pub threshold: f32,
    pub octaves: i32,
    pub octave_layers: i32,
}
impl Default for AkazeParams {
    fn default() -> Self {
        Self {
            threshold: 0.001,
            octaves: 4,
            octave_layers: 4,
        }
    }
}

/// Searching only a window around where the tracker expects the pad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoiConfig {
    pub enabled: bool,
    /// Half the window's side, in multiples of the pad's expected size (0.71 just holds a pad
    /// at 45°; the rest is room for motion between frames).
    pub half_window_pad_sizes: f64,
    /// The window is never smaller than this, px.
    pub min_window_px: u32,
    /// Search the full frame when the window misses.
    pub fallback_full_frame: bool,
    /// When the tracked pad is larger than this, the window is searched at a reduced
    /// resolution (halved until the pad fits), px: a pad filling the frame close to the ground
    /// then costs what a small one does. 0 never reduces.
    pub max_pad_px: f64,
}
impl Default for RoiConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            half_window_pad_sizes: 1.1,
            min_window_px: 96,
            fallback_full_frame: true,
            max_pad_px: 80.0,
        }
    }
}

/// Everything the detector can be told, as it appears under `[detector]` in a config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    pub kind: DetectorKind,
    /// The template is resized so its longer side is this many pixels before features are
    /// taken from it: larger finds the pad closer up, smaller matches faster.
    pub template_px: u32,
    /// Lowe's ratio test: best match distance below `ratio` × second best.
    pub ratio: f64,
    /// RANSAC inlier threshold, px.
    pub ransac_reproj_px: f64,
    pub ransac_max_iters: i32,
    pub ransac_confidence: f64,
    /// The pad's rotational symmetry for θ, degrees (90 for a square pad).
    pub symmetry_deg: f64,
    pub sanity: SanityLimits,
    /// Appearance check: the frame, rectified through H, must correlate with the template's
    /// inner part at least this much (normalised cross-correlation, -1..1; 0 turns it off).
    /// Catches what geometry cannot: a mirrored print, a homography fitted to look-alike
    /// features.
    pub min_correlation: f64,
    /// A frame whose gray levels span less than this (1st to 99th percentile) is searched a
    /// second time, contrast-stretched, when the first search misses: a very dark or washed
    /// out frame has too little contrast for the features' thresholds. 0: never.
    pub retry_low_contrast_range: f64,
    /// When the camera is tilted more than this from the vertical and the first search
    /// misses, the frame is searched a second time as a level camera would see it (the
    /// vehicle's attitude, [`Detector::set_attitude`], rotates the view): features do not
    /// survive strong perspective, and the sanity checks then judge a pad seen square-on.
    /// 90: never.
    pub retry_level_min_tilt_deg: f64,
    pub roi: RoiConfig,
    pub sift: SiftParams,
    pub orb: OrbParams,
    pub brisk: BriskParams,
    pub akaze: AkazeParams,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            kind: DetectorKind::Sift,
            template_px: 320,
            ratio: 0.8,
            ransac_reproj_px: 2.0,
            ransac_max_iters: 2000,
            ransac_confidence: 0.995,
            symmetry_deg: 90.0,
            sanity: SanityLimits::default(),
            min_correlation: 0.5,
            retry_low_contrast_range: 100.0,
            retry_level_min_tilt_deg: 10.0,
            roi: RoiConfig::default(),
            sift: SiftParams::default(),
            orb: OrbParams::default(),
            brisk: BriskParams::default(),
            akaze: AkazeParams::default(),
        }
    }
}

impl DetectorConfig {
    /// Checks ranges that OpenCV would otherwise reject with an obscure message (or accept and
    /// misbehave).
    pub fn validate(&self) -> Result<(), DetectError> {
        let bad = |what: &str| Err(DetectError::Config(what.to_string()));
        if !(32..=4096).contains(&self.template_px) {
            return bad("template_px must be within 32..=4096");
        }
        if self.sift.tile_px != 0 && !(64..=16384).contains(&self.sift.tile_px) {
            // Smaller tiles are mostly margin (and thousands of them a frame).
            return bad("sift.tile_px must be 0 (never tile) or within 64..=16384");
        }
        if !(self.ratio > 0.0 && self.ratio <= 1.0) {
            return bad("ratio must be in (0, 1]");
        }
        if !(self.ransac_reproj_px > 0.0 && self.ransac_reproj_px.is_finite()) {
            return bad("ransac_reproj_px must be positive");
        }
        if self.ransac_max_iters < 1 {
            return bad("ransac_max_iters must be at least 1");
        }
        if !(self.ransac_confidence > 0.0 && self.ransac_confidence < 1.0) {
            return bad("ransac_confidence must be in (0, 1)");
        }
        if !(self.symmetry_deg > 0.0 && self.symmetry_deg <= 360.0) {
            return bad("symmetry_deg must be in (0, 360]");
        }
        if !(-1.0..=1.0).contains(&self.min_correlation) {
            return bad("min_correlation must be within -1..=1");
        }
        if !(0.0..=255.0).contains(&self.retry_low_contrast_range) {
            return bad("retry_low_contrast_range must be within 0..=255 gray levels");
        }
        if !(0.0..=90.0).contains(&self.retry_level_min_tilt_deg) {
            return bad("retry_level_min_tilt_deg must be within 0..=90 degrees");
        }
        if self.sanity.min_inliers < 4 {
            return bad("sanity.min_inliers must be at least 4 (a homography needs 4 points)");
        }
        if !(self.roi.half_window_pad_sizes >= 0.5 && self.roi.half_window_pad_sizes.is_finite()) {
            return bad("roi.half_window_pad_sizes must be at least 0.5");
        }
        if !(self.roi.max_pad_px == 0.0
            || (self.roi.max_pad_px >= 24.0 && self.roi.max_pad_px.is_finite()))
        {
            return bad("roi.max_pad_px must be 0 (off) or at least 24");
        }
        Ok(())
    }

    /// The OpenCV feature detector and descriptor this config describes.
    pub fn feature2d(&self) -> Result<Ptr<Feature2D>, DetectError> {
        let ctx = "creating the feature detector";
        Ok(match self.kind {
            DetectorKind::Sift => {
                let p = self.sift;
                features2d::SIFT::create(
                    p.max_features,
                    p.octave_layers,
                    p.contrast_threshold,
                    p.edge_threshold,
                    p.sigma,
                )
                .cv(ctx)?
                .into()
            }
            DetectorKind::Orb => {
                let p = self.orb;
                features2d::ORB::create(
                    p.max_features,
                    p.scale_factor,
                    p.levels,
                    31,
                    0,
                    2,
                    features2d::ORB_ScoreType::HARRIS_SCORE,
                    31,
                    p.fast_threshold,
                )
                .cv(ctx)?
                .into()
            }
            DetectorKind::Brisk => {
                let p = self.brisk;
                features2d::BRISK::create(p.threshold, p.octaves, p.pattern_scale)
                    .cv(ctx)?
                    .into()
            }
            DetectorKind::Akaze => {
                let p = self.akaze;
                features2d::AKAZE::create(
                    features2d::AKAZE_DescriptorType::DESCRIPTOR_MLDB,
                    0,
                    3,
                    p.threshold,
                    p.octaves,
                    p.octave_layers,
                    features2d::KAZE_DiffusivityType::DIFF_PM_G2,
                )
                .cv(ctx)?
                .into()
            }
        })
    }
}

/// A window of the frame, px.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Region {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl Region {
    fn full(frame: &Frame<'_>) -> Self {
        Self {
            x: 0,
            y: 0,
            width: frame.width_px(),
            height: frame.height_px(),
        }
    }
    fn area(&self) -> u64 {
        self.width as u64 * self.height as u64
    }
}

/// Where the tracker expects the pad: centre and size, px.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RoiHint {
    pub centre_px: PointPx,
    pub size_px: f64,
}

/// Why a frame gave no pad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum Miss {
    /// The frame (or window) has too few features to match: blank, dark, blurred.
    NoFeatures { keypoints: u32 },
    /// Too few matches passed the ratio test.
    TooFewMatches { matches: u32, required: u32 },
    /// RANSAC found no homography.
    NoHomography { matches: u32 },
    /// RANSAC's homography failed a plausibility test.
    Degenerate(Degenerate),
    /// The geometry is plausible but the frame there does not look like the pad.
    Appearance { correlation: f64, required: f64 },
}

impl Miss {
    /// A short stable name, for tables and JSON.
    pub fn code(&self) -> &'static str {
        match self {
            Miss::NoFeatures { .. } => "no_features",
            Miss::TooFewMatches { .. } => "too_few_matches",
            Miss::NoHomography { .. } => "no_homography",
            Miss::Appearance { .. } => "appearance",
            Miss::Degenerate(d) => match d {
                Degenerate::NonFinite => "degenerate_non_finite",
                Degenerate::Mirrored => "degenerate_mirrored",
                Degenerate::NonConvex => "degenerate_non_convex",
                Degenerate::TooSmall { .. } => "degenerate_too_small",
                Degenerate::TooLarge { .. } => "degenerate_too_large",
                Degenerate::SideRatio { .. } => "degenerate_side_ratio",
                Degenerate::TooFewInliers { .. } => "too_few_inliers",
                Degenerate::OutOfFrame => "out_of_frame",
            },
        }
    }
}

impl std::fmt::Display for Miss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Miss::NoFeatures { keypoints } => write!(f, "no features ({keypoints} keypoints)"),
            Miss::TooFewMatches { matches, required } => {
                write!(f, "too few matches ({matches}, {required} required)")
            }
            Miss::NoHomography { matches } => write!(f, "no homography from {matches} matches"),
            Miss::Degenerate(d) => write!(f, "degenerate homography: {d}"),
            Miss::Appearance {
                correlation,
                required,
            } => write!(
                f,
                "does not look like the pad (correlation {correlation:.2}, {required:.2} required)"
            ),
        }
    }
}

/// The result of one frame: the pad or why not, and what was searched.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    pub outcome: Result<PadObservation, Miss>,
    /// The region of the last search (the full frame after a fallback).
    pub region: Region,
    /// A window search was tried first.
    pub used_roi: bool,
    /// The window missed and the full frame was searched.
    pub fell_back: bool,
    /// Keypoints in the last searched region.
    pub keypoints: u32,
    /// Matches that passed the ratio test in the last searched region.
    pub matches: u32,
    /// The homography behind a found pad (template px → frame px).
    pub homography: Option<Homography>,
    /// The appearance check's correlation, when it ran.
    pub correlation: Option<f64>,
    /// The last search ran on the region reduced by this factor (1: full resolution).
    pub scale: u32,
}

/// Finds one known pad in frames. Holds OpenCV objects and scratch buffers reused frame to
/// frame, so it is `Send` but used from one thread at a time.
pub struct Detector {
    config: DetectorConfig,
    features: Ptr<Feature2D>,
    matcher: Ptr<BFMatcher>,
    template_keypoints: Vector<KeyPoint>,
    template_descriptors: Mat,
    template_w_px: f64,
    template_h_px: f64,
    side_m: f64,
    /// The template's inner part, small, for the appearance check.
    thumbnail: Mat,
    /// Thumbnail pixel → template pixel.
    thumbnail_to_template: Homography,
    patch: Mat,
    correlation: Mat,
    gray: Mat,
    /// The search window reduced for a large pad.
    reduced: Mat,
    keypoints: Vector<KeyPoint>,
    descriptors: Mat,
    /// One tile's features, before those of its own part are kept.
    tile_keypoints: Vector<KeyPoint>,
    tile_descriptors: Mat,
    knn: Vector<Vector<DMatch>>,
    src: Vector<Point2f>,
    dst: Vector<Point2f>,
    inlier_mask: Mat,
    /// The camera, when its lens distorts (see [`Detector::with_lens`]).
    lens: Option<CameraModel>,
    /// The camera, when given (for the level retry).
    camera: Option<CameraModel>,
    /// The lens's [`CameraModel::max_ideal_radius`] (infinite without one).
    max_ideal_radius: f64,
    /// The vehicle's roll and pitch for the next frames, rad.
    attitude_rad: Option<[f64; 2]>,
    /// The retries' images.
    stretched: Mat,
    levelled: Mat,
    /// Rectifying maps of the appearance check through the lens.
    map_x: Mat,
    map_y: Mat,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("config", &self.config)
            .field("template_keypoints", &self.template_keypoints.len())
            .field("template_px", &(self.template_w_px, self.template_h_px))
            .finish()
    }
}

impl Detector {
    /// Prepares the template's features once.
    pub fn new(template: &PadTemplate, config: DetectorConfig) -> Result<Self, DetectError> {
        config.validate()?;
        let mut features = config.feature2d()?;
        let template_gray = template.resized(config.template_px)?;
        let mut template_keypoints = Vector::new();
        let mut template_descriptors = Mat::default();
        features
            .detect_and_compute(
                &template_gray,
                &core::no_array(),
                &mut template_keypoints,
                &mut template_descriptors,
                false,
            )
            .cv("taking features from the template")?;
        if template_keypoints.len() < config.sanity.min_inliers as usize {
            return Err(DetectError::Template {
                path: template.source().into(),
                reason: format!(
                    "only {} {} features in the template at {} px; it needs more texture",
                    template_keypoints.len(),
                    config.kind.name(),
                    config.template_px
                ),
            });
        }
        let matcher = BFMatcher::create(config.kind.norm(), false).cv("creating the matcher")?;
        let (thumbnail, thumbnail_to_template) = thumbnail(&template_gray)?;
        Ok(Self {
            thumbnail,
            thumbnail_to_template,
            patch: Mat::default(),
            correlation: Mat::default(),
            template_w_px: template_gray.cols() as f64,
            template_h_px: template_gray.rows() as f64,
            side_m: template.side_m(),
            config,
            features,
            matcher,
            template_keypoints,
            template_descriptors,
            gray: Mat::default(),
            reduced: Mat::default(),
            keypoints: Vector::new(),
            descriptors: Mat::default(),
            tile_keypoints: Vector::new(),
            tile_descriptors: Mat::default(),
            knn: Vector::new(),
            src: Vector::new(),
            dst: Vector::new(),
            inlier_mask: Mat::default(),
            lens: None,
            camera: None,
            max_ideal_radius: f64::INFINITY,
            attitude_rad: None,
            stretched: Mat::default(),
            levelled: Mat::default(),
            map_x: Mat::default(),
            map_y: Mat::default(),
        })
    }

    /// Detects in frames from `camera`. With a distorting lens the keypoints are undistorted
    /// (not the image: that would cost a remap of every frame) before the homography, so
    /// corners, centre, size and angle come out in the ideal image, where the controller's
    /// rays are; ROI hints are read in the ideal image too. A pinhole camera changes nothing.
    pub fn with_lens(mut self, camera: &CameraModel) -> Result<Self, DetectError> {
        camera
            .validate()
            .map_err(|e| DetectError::Camera(format!("camera.{e}")))?;
        self.lens = camera.is_distorted().then_some(*camera);
        self.camera = Some(*camera);
        self.max_ideal_radius = camera.max_ideal_radius();
        Ok(self)
    }

    /// The vehicle's roll and pitch at the frames to come, rad (None: unknown), for the level
    /// retry ([`DetectorConfig::retry_level_min_tilt_deg`]); needs the camera
    /// ([`Detector::with_lens`]).
    pub fn set_attitude(&mut self, attitude_rad: Option<[f64; 2]>) {
        self.attitude_rad = attitude_rad.filter(|a| a.iter().all(|v| v.is_finite()));
    }

    /// The camera whose lens the detector undistorts, if any.
    pub fn lens(&self) -> Option<&CameraModel> {
        self.lens.as_ref()
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// Physical side of the pad, metres.
    pub fn pad_side_m(&self) -> f64 {
        self.side_m
    }

    /// Features found in the template.
    pub fn template_keypoints(&self) -> usize {
        self.template_keypoints.len()
    }

    /// Searches the whole frame.
    pub fn detect(&mut self, frame: &Frame<'_>, t_ns: u64) -> Result<Detection, DetectError> {
        self.detect_with_hint(frame, t_ns, None)
    }

    /// Searches a window around `hint` first when ROI search is on, then (if configured) the
    /// full frame on a miss.
    pub fn detect_with_hint(
        &mut self,
        frame: &Frame<'_>,
        t_ns: u64,
        hint: Option<RoiHint>,
    ) -> Result<Detection, DetectError> {
        frame.check_lens(self.lens.as_ref())?;
        let mut buffer = std::mem::take(&mut self.gray);
        let result = frame
            .gray(&mut buffer)
            .and_then(|gray| self.detect_gray(gray.mat(), Region::full(frame), t_ns, hint));
        self.gray = buffer;
        result
    }

    fn detect_gray(
        &mut self,
        gray: &Mat,
        full: Region,
        t_ns: u64,
        hint: Option<RoiHint>,
    ) -> Result<Detection, DetectError> {
        let window = hint
            .filter(|_| self.config.roi.enabled)
            .map(|h| self.hint_in_image(h))
            .and_then(|h| self.window(h, full));
        let result = match window {
            Some((region, scale)) => {
                let found = self.search(gray, region, full, t_ns, scale)?;
                if found.outcome.is_ok() || !self.config.roi.fallback_full_frame {
                    Detection {
                        used_roi: true,
                        ..found
                    }
                } else {
                    Detection {
                        used_roi: true,
                        fell_back: true,
                        ..self.search(gray, full, full, t_ns, 1)?
                    }
                }
            }
            None => self.search(gray, full, full, t_ns, 1)?,
        };
        // A window that missed without a full-frame fallback stays a window's miss.
        let may_retry = !result.used_roi || self.config.roi.fallback_full_frame;
        let result = if result.outcome.is_err() && may_retry {
            match self.retry(gray, full, t_ns)? {
                Some(found) => Detection {
                    used_roi: result.used_roi,
                    fell_back: result.used_roi,
                    ..found
                },
                None => result,
            }
        } else {
            result
        };
        Ok(result)
    }

    /// The second search after a miss: contrast-stretched when the frame is flat, then as a
    /// level camera would see it when the camera is tilted. None when neither applies or
    /// neither finds the pad (the first miss then stands).
    fn retry(
        &mut self,
        gray: &Mat,
        full: Region,
        t_ns: u64,
    ) -> Result<Option<Detection>, DetectError> {
        let range = self.config.retry_low_contrast_range;
        if range > 0.0 {
            let (lo, hi) = percentiles(gray)?;
            if f64::from(hi) - f64::from(lo) < range && hi > lo {
                let gain = 255.0 / (f64::from(hi) - f64::from(lo));
                // Taken out of self for the searches (which borrow self), put back after.
                let mut stretched = std::mem::take(&mut self.stretched);
                gray.convert_to(&mut stretched, core::CV_8U, gain, -gain * f64::from(lo))
                    .cv("stretching the frame's contrast")?;
                let found = match self.search(&stretched, full, full, t_ns, 1) {
                    Ok(found) if found.outcome.is_ok() => Ok(Some(found)),
                    Ok(_) => self.retry_level(&stretched, full, t_ns),
                    Err(e) => Err(e),
                };
                self.stretched = stretched;
                return found;
            }
        }
        self.retry_level(gray, full, t_ns)
    }

    /// Searches the frame warped to a level camera's view (see
    /// [`DetectorConfig::retry_level_min_tilt_deg`]).
    fn retry_level(
        &mut self,
        gray: &Mat,
        full: Region,
        t_ns: u64,
    ) -> Result<Option<Detection>, DetectError> {
        let (Some(camera), Some([roll, pitch])) = (self.camera, self.attitude_rad) else {
            return Ok(None);
        };
        let tilt_deg = (roll.cos() * pitch.cos())
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        if tilt_deg < self.config.retry_level_min_tilt_deg || tilt_deg > 80.0 {
            return Ok(None);
        }
        let (to_level, from_level) = level_homographies(&camera, roll, pitch);
        let Some(canvas) = self.level_canvas(&to_level, &from_level, full) else {
            return Ok(None);
        };
        self.build_levelling_maps(&canvas)?;
        let mut levelled = std::mem::take(&mut self.levelled);
        imgproc::remap(
            gray,
            &mut levelled,
            &self.map_x,
            &self.map_y,
            imgproc::INTER_LINEAR,
            core::BORDER_CONSTANT,
            core::Scalar::all(0.0),
        )
        .cv("levelling the frame")?;
        // The canvas is already ideal: search it as a pinhole frame of its own size.
        let lens = self.lens.take();
        let canvas_region = Region {
            x: 0,
            y: 0,
            width: canvas.width_px as u32,
            height: canvas.height_px as u32,
        };
        let found = self.search(&levelled, canvas_region, canvas_region, t_ns, 1);
        self.lens = lens;
        self.levelled = levelled;
        let found = found?;
        Ok(self.level_detection_in_frame(found, &canvas.to_ideal, full, t_ns))
    }

    /// The canvas for the level view of the frame: its border's level view bounds it, at
    /// most twice the frame's pixels (scaled down beyond that). None when the level view of
    /// the ground is too small to search.
    fn level_canvas(
        &self,
        to_level: &Homography,
        from_level: &Homography,
        full: Region,
    ) -> Option<LevelCanvas> {
        let (w, h) = (full.width as f64, full.height as f64);
        let (lo, hi) = self.level_view_bounds(to_level, full);
        let (bw, bh) = (hi[0] - lo[0], hi[1] - lo[1]);
        if !(bw.is_finite() && bh.is_finite() && bw > 16.0 && bh > 16.0) {
            return None;
        }
        let scale = (2.0 * w * h / (bw * bh)).sqrt().min(1.0);
        let (cw, ch) = ((bw * scale).ceil() as i32, (bh * scale).ceil() as i32);
        // Canvas pixel → level ideal pixel → frame ideal pixel.
        let canvas_to_level: Homography = [
            [1.0 / scale, 0.0, lo[0]],
            [0.0, 1.0 / scale, lo[1]],
            [0.0, 0.0, 1.0],
        ];
        Some(LevelCanvas {
            width_px: cw,
            height_px: ch,
            to_ideal: mul3(from_level, &canvas_to_level),
        })
    }

    /// The bounding box (least, greatest corner) of the level view of the frame's border below
    /// the level horizon, level ideal px.
    fn level_view_bounds(&self, to_level: &Homography, full: Region) -> ([f64; 2], [f64; 2]) {
        let (w, h) = (full.width as f64, full.height as f64);
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for i in 0..=16 {
            let t = i as f64 / 16.0;
            for p in [
                [t * (w - 1.0), 0.0],
                [t * (w - 1.0), h - 1.0],
                [0.0, t * (h - 1.0)],
                [w - 1.0, t * (h - 1.0)],
            ] {
                let ideal = match &self.lens {
                    Some(lens) => match lens.undistort_px(p) {
                        Some(q) => q,
                        None => continue,
                    },
                    None => p,
                };
                let z = to_level[2][0] * ideal[0] + to_level[2][1] * ideal[1] + to_level[2][2];
                if z <= 0.05 {
                    continue; // above the level horizon: not ground
                }
                if let Some(q) = crate::geometry::apply(to_level, ideal) {
                    for a in 0..2 {
                        lo[a] = lo[a].min(q[a]);
                        hi[a] = hi[a].max(q[a]);
                    }
                }
            }
        }
        (lo, hi)
    }

    /// Fills `map_x` and `map_y` with the frame pixel each canvas pixel samples (through the
    /// lens when it distorts; (−1, −1), outside the frame, where none does).
    fn build_levelling_maps(&mut self, canvas: &LevelCanvas) -> Result<(), DetectError> {
        let (cw, ch) = (canvas.width_px, canvas.height_px);
        let n = (cw * ch) as usize;
        let (mut xs, mut ys) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for v in 0..ch {
            for u in 0..cw {
                let (u, v) = (u as f64, v as f64);
                let m = &canvas.to_ideal;
                let z = m[2][0] * u + m[2][1] * v + m[2][2];
                let (x, y) = if z > 1e-9 {
                    let p = [
                        (m[0][0] * u + m[0][1] * v + m[0][2]) / z,
                        (m[1][0] * u + m[1][1] * v + m[1][2]) / z,
                    ];
                    match &self.lens {
                        None => (p[0] as f32, p[1] as f32),
                        Some(lens) => match lens.image_px_of_ideal(p, self.max_ideal_radius) {
                            Some(d) => (d[0] as f32, d[1] as f32),
                            None => (-1.0, -1.0),
                        },
                    }
                } else {
                    (-1.0, -1.0)
                };
                xs.push(x);
                ys.push(y);
            }
        }
        self.map_x = owned_map(ch, cw, &xs, "building the levelling map")?;
        self.map_y = owned_map(ch, cw, &ys, "building the levelling map")?;
        Ok(())
    }

    /// A search of the level canvas moved into the frame's ideal image through
    /// `canvas_to_ideal`; None when it found no pad.
    fn level_detection_in_frame(
        &self,
        mut found: Detection,
        canvas_to_ideal: &Homography,
        full: Region,
        t_ns: u64,
    ) -> Option<Detection> {
        let h_canvas = found.homography?;
        // Into the frame's ideal image: the checks were passed square-on; only the values are
        // computed here.
        let h_ideal = mul3(canvas_to_ideal, &h_canvas);
        let context = GeometryContext {
            template_px: [self.template_w_px, self.template_h_px],
            frame_px: [full.width as f64, full.height as f64],
            symmetry_deg: self.config.symmetry_deg,
            inliers: 0,
            lens: None,
        };
        let permissive = SanityLimits {
            min_inliers: 0,
            min_side_px: 0.0,
            max_area_fraction: f64::INFINITY,
            max_side_ratio: f64::INFINITY,
            allow_partial: true,
            frame_margin_px: 0.0,
        };
        let g = pad_geometry(&h_ideal, &context, &permissive).ok()?;
        let inliers = found.outcome.as_ref().map_or(0, |o| o.inliers);
        found.outcome = Ok(PadObservation {
            t_ns,
            centre_px: g.centre_px,
            corners_px: g.corners_px,
            width_px: g.width_px,
            height_px: g.height_px,
            theta_deg: g.theta_deg,
            inliers,
        });
        found.homography = Some(h_ideal);
        found.region = full;
        Some(found)
    }

    /// A hint in the ideal image moved into the camera's image: its centre through the lens,
    /// its size scaled as the lens scales there.
    fn hint_in_image(&self, hint: RoiHint) -> RoiHint {
        let Some(lens) = &self.lens else {
            return hint;
        };
        let r = self.max_ideal_radius;
        let [x, y] = hint.centre_px;
        let half = 0.5 * hint.size_px;
        let points = [
            [x - half, y],
            [x + half, y],
            [x, y - half],
            [x, y + half],
            hint.centre_px,
        ]
        .map(|p| lens.image_px_of_ideal(p, r));
        // Beyond what the lens shows the hint means nothing in the image: search it all.
        let [Some(a), Some(b), Some(c), Some(d), Some(centre_px)] = points else {
            return RoiHint {
                centre_px: [f64::NAN, f64::NAN],
                size_px: hint.size_px,
            };
        };
        let size = 0.5 * ((b[0] - a[0]).hypot(b[1] - a[1]) + (d[0] - c[0]).hypot(d[1] - c[1]));
        RoiHint {
            centre_px,
            size_px: if size.is_finite() { size } else { hint.size_px },
        }
    }

    /// The window for a hint and the factor to reduce it by, or None when it would not save
    /// anything or the hint is unusable.
    fn window(&self, hint: RoiHint, full: Region) -> Option<(Region, u32)> {
        let [cx, cy] = hint.centre_px;
        if !(cx.is_finite() && cy.is_finite() && hint.size_px.is_finite() && hint.size_px > 0.0) {
            return None;
        }
        let half = (hint.size_px * self.config.roi.half_window_pad_sizes)
            .max(self.config.roi.min_window_px as f64 / 2.0);
        let x0 = (cx - half).floor().max(0.0);
        let y0 = (cy - half).floor().max(0.0);
        let x1 = (cx + half).ceil().min(full.width as f64);
        let y1 = (cy + half).ceil().min(full.height as f64);
        if x1 - x0 < 16.0 || y1 - y0 < 16.0 {
            return None;
        }
        let region = Region {
            x: x0 as u32,
            y: y0 as u32,
            width: (x1 - x0) as u32,
            height: (y1 - y0) as u32,
        };
        let mut scale = 1u32;
        let max_pad = self.config.roi.max_pad_px;
        while max_pad > 0.0 && hint.size_px / scale as f64 > max_pad && scale < 8 {
            scale *= 2;
        }
        // A window of most of the frame at full resolution costs as much as the frame and
        // sees less; reduced, it is cheap whatever its size.
        (scale > 1 || region.area() * 10 < full.area() * 6).then_some((region, scale))
    }

    /// One search of `region` (reduced by `scale`): its features, their matches to the
    /// template's, RANSAC's homography through them, and the checks of the pad it gives.
    fn search(
        &mut self,
        gray: &Mat,
        region: Region,
        full: Region,
        t_ns: u64,
        scale: u32,
    ) -> Result<Detection, DetectError> {
        let mut result = Detection {
            outcome: Err(Miss::NoFeatures { keypoints: 0 }),
            region,
            used_roi: false,
            fell_back: false,
            keypoints: 0,
            matches: 0,
            homography: None,
            correlation: None,
            scale,
        };
        let keypoints = self.extract_region_features(gray, region, scale)?;
        result.keypoints = keypoints;
        if keypoints < 4 || self.descriptors.empty() {
            result.outcome = Err(Miss::NoFeatures { keypoints });
            return Ok(result);
        }
        let matches = self.ratio_test_matches(region, scale)?;
        result.matches = matches;
        let required = self.config.sanity.min_inliers.max(4);
        if matches < required {
            result.outcome = Err(Miss::TooFewMatches { matches, required });
            return Ok(result);
        }
        let Some(template_to_frame) = self.fit_homography()? else {
            result.outcome = Err(Miss::NoHomography { matches });
            return Ok(result);
        };
        self.check_pad(gray, template_to_frame, full, t_ns, &mut result)?;
        Ok(result)
    }

    /// Takes the features of `region` (first reduced by `scale`) into `keypoints` and
    /// `descriptors`, in the searched image's pixels; returns how many keypoints.
    fn extract_region_features(
        &mut self,
        gray: &Mat,
        region: Region,
        scale: u32,
    ) -> Result<u32, DetectError> {
        let rect = Rect::new(
            region.x as i32,
            region.y as i32,
            region.width as i32,
            region.height as i32,
        );
        let view = Mat::roi(gray, rect).cv("taking the search window")?;
        if scale > 1 {
            let size = core::Size::new(
                (region.width / scale).max(1) as i32,
                (region.height / scale).max(1) as i32,
            );
            imgproc::resize(
                &view,
                &mut self.reduced,
                size,
                0.0,
                0.0,
                imgproc::INTER_AREA,
            )
            .cv("reducing the search window")?;
        }
        self.keypoints.clear();
        let tile_px = match self.config.kind {
            DetectorKind::Sift if self.config.sift.max_features == 0 => self.config.sift.tile_px,
            _ => 0,
        };
        let (input, area) = if scale > 1 {
            let r = &self.reduced;
            (r, Rect::new(0, 0, r.cols(), r.rows()))
        } else {
            (gray, rect)
        };
        extract_features(
            &mut self.features,
            input,
            area,
            tile_px,
            &mut self.keypoints,
            &mut self.descriptors,
            &mut self.tile_keypoints,
            &mut self.tile_descriptors,
        )?;
        Ok(self.keypoints.len() as u32)
    }

    /// Matches the template's features to those of `region` (searched reduced by `scale`)
    /// with Lowe's ratio test, into `src` (template px) and `dst` (frame px, in the ideal
    /// image); returns how many passed.
    fn ratio_test_matches(&mut self, region: Region, scale: u32) -> Result<u32, DetectError> {
        // Template features are the queries: each looks for its two nearest frame features.
        // OpenCV appends to the output vector, so clear it first.
        self.knn.clear();
        self.matcher
            .knn_train_match(
                &self.template_descriptors,
                &self.descriptors,
                &mut self.knn,
                2,
                &core::no_array(),
                false,
            )
            .cv("matching features")?;
        self.src.clear();
        self.dst.clear();
        let k = self.config.kind.keypoint_offset_px();
        // A reduced pixel i covers window pixels [i·s, (i + 1)·s): its centre sits at
        // (i + ½)·s − ½. The factor per axis is the exact ratio of the sizes (the reduced size
        // was rounded down), not the nominal `scale`.
        let (sx, sy) = if scale > 1 {
            (
                region.width as f32 / self.reduced.cols().max(1) as f32,
                region.height as f32 / self.reduced.rows().max(1) as f32,
            )
        } else {
            (1.0, 1.0)
        };
        let (ox, oy) = (
            region.x as f32 + 0.5 * sx - 0.5,
            region.y as f32 + 0.5 * sy - 0.5,
        );
        for pair in self.knn.iter() {
            if pair.len() < 2 {
                continue;
            }
            let (best, second) = (
                pair.get(0).cv("reading a match")?,
                pair.get(1).cv("reading a match")?,
            );
            if (best.distance as f64) >= self.config.ratio * second.distance as f64 {
                continue;
            }
            let t = self
                .template_keypoints
                .get(best.query_idx as usize)
                .cv("reading a template keypoint")?;
            let f = self
                .keypoints
                .get(best.train_idx as usize)
                .cv("reading a frame keypoint")?;
            let tp = t.pt();
            let p = f.pt();
            let image = Point2f::new((p.x + k) * sx + ox, (p.y + k) * sy + oy);
            let point = match &self.lens {
                None => image,
                Some(lens) => match lens.undistort_px([image.x as f64, image.y as f64]) {
                    Some([x, y]) => Point2f::new(x as f32, y as f32),
                    // Validated lenses undistort the whole image; drop anything else.
                    None => continue,
                },
            };
            self.src.push(Point2f::new(tp.x + k, tp.y + k));
            self.dst.push(point);
        }
        Ok(self.src.len() as u32)
    }

    /// RANSAC's homography through the matches (template px → frame px), with its inliers in
    /// `inlier_mask`; None when it finds none.
    fn fit_homography(&mut self) -> Result<Option<Homography>, DetectError> {
        let h = calib3d::find_homography_ext(
            &self.src,
            &self.dst,
            calib3d::RANSAC,
            self.config.ransac_reproj_px,
            &mut self.inlier_mask,
            self.config.ransac_max_iters,
            self.config.ransac_confidence,
        )
        .cv("estimating the homography")?;
        if h.empty() || h.rows() != 3 || h.cols() != 3 {
            return Ok(None);
        }
        let mut hm = [[0.0f64; 3]; 3];
        for (r, row) in hm.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = *h
                    .at_2d::<f64>(r as i32, c as i32)
                    .cv("reading the homography")?;
            }
        }
        Ok(Some(hm))
    }

    /// The search's outcome from RANSAC's homography `hm` (template px → frame px): the pad if
    /// it passes the sanity limits and (when configured) the appearance check, else the miss.
    fn check_pad(
        &mut self,
        gray: &Mat,
        hm: Homography,
        full: Region,
        t_ns: u64,
        result: &mut Detection,
    ) -> Result<(), DetectError> {
        let inliers = core::count_non_zero(&self.inlier_mask).cv("counting inliers")? as u32;
        let context = GeometryContext {
            template_px: [self.template_w_px, self.template_h_px],
            frame_px: [full.width as f64, full.height as f64],
            symmetry_deg: self.config.symmetry_deg,
            inliers,
            lens: self.lens.map(|l| (l, self.max_ideal_radius)),
        };
        let geometry = pad_geometry(&hm, &context, &self.config.sanity);
        let geometry = match geometry {
            Ok(g) if self.config.min_correlation > 0.0 => {
                let correlation = self.correlation(gray, &hm)?;
                result.correlation = Some(correlation);
                if correlation >= self.config.min_correlation {
                    Ok(g)
                } else {
                    result.outcome = Err(Miss::Appearance {
                        correlation,
                        required: self.config.min_correlation,
                    });
                    return Ok(());
                }
            }
            other => other,
        };
        result.outcome = match geometry {
            Ok(g) => {
                result.homography = Some(hm);
                Ok(PadObservation {
                    t_ns,
                    centre_px: g.centre_px,
                    corners_px: g.corners_px,
                    width_px: g.width_px,
                    height_px: g.height_px,
                    theta_deg: g.theta_deg,
                    inliers,
                })
            }
            Err(d) => Err(Miss::Degenerate(d)),
        };
        Ok(())
    }

    /// Normalised cross-correlation between the thumbnail and the frame rectified through `h`.
    fn correlation(&mut self, gray: &Mat, h: &Homography) -> Result<f64, DetectError> {
        let m = mul3(h, &self.thumbnail_to_template);
        let size = self.thumbnail.size().cv("reading the thumbnail size")?;
        if let Some(lens) = &self.lens {
            // Thumbnail → ideal image is the homography; the lens bends it from there.
            let (w, hh) = (size.width, size.height);
            let mut xs = Vec::with_capacity((w * hh) as usize);
            let mut ys = Vec::with_capacity((w * hh) as usize);
            for v in 0..hh {
                for u in 0..w {
                    let (u, v) = (u as f64, v as f64);
                    let z = m[2][0] * u + m[2][1] * v + m[2][2];
                    let ideal = [
                        (m[0][0] * u + m[0][1] * v + m[0][2]) / z,
                        (m[1][0] * u + m[1][1] * v + m[1][2]) / z,
                    ];
                    // Beyond the lens's view: outside the frame (the border is replicated).
                    let [x, y] = lens
                        .image_px_of_ideal(ideal, self.max_ideal_radius)
                        .unwrap_or([-1.0, -1.0]);
                    xs.push(x as f32);
                    ys.push(y as f32);
                }
            }
            self.map_x = owned_map(hh, w, &xs, "building the rectifying map")?;
            self.map_y = owned_map(hh, w, &ys, "building the rectifying map")?;
            imgproc::remap(
                gray,
                &mut self.patch,
                &self.map_x,
                &self.map_y,
                imgproc::INTER_LINEAR,
                core::BORDER_REPLICATE,
                core::Scalar::all(0.0),
            )
            .cv("rectifying the pad through the lens")?;
        } else {
            let m_mat = Mat::from_slice_2d(&m).cv("building the rectifying warp")?;
            imgproc::warp_perspective(
                gray,
                &mut self.patch,
                &m_mat,
                size,
                imgproc::INTER_LINEAR | imgproc::WARP_INVERSE_MAP,
                core::BORDER_REPLICATE,
                core::Scalar::all(0.0),
            )
            .cv("rectifying the pad")?;
        }
        imgproc::match_template_def(
            &self.patch,
            &self.thumbnail,
            &mut self.correlation,
            imgproc::TM_CCOEFF_NORMED,
        )
        .cv("correlating with the template")?;
        let c = *self
            .correlation
            .at_2d::<f32>(0, 0)
            .cv("reading the correlation")? as f64;
        // A flat patch gives NaN (0/0): it does not look like the pad.
        Ok(if c.is_finite() { c } else { -1.0 })
    }
}

/// The level retry's canvas: the frame as a level camera would see it.
#[derive(Debug, Clone, Copy)]
struct LevelCanvas {
    width_px: i32,
    height_px: i32,
    /// Canvas pixel → frame ideal pixel.
    to_ideal: Homography,
}

/// Ideal pixel → the ideal pixel of a level camera (the vehicle's `roll_rad` and `pitch_rad`
/// undone), and back.
fn level_homographies(
    camera: &CameraModel,
    roll_rad: f64,
    pitch_rad: f64,
) -> (Homography, Homography) {
    // Camera → level-camera rotation: into the body, level it, back to camera axes.
    let c2b = camera.camera_to_body();
    let (sr, cr) = roll_rad.sin_cos();
    let (sp, cp) = pitch_rad.sin_cos();
    let level: Homography = [
        [cp, sp * sr, sp * cr],
        [0.0, cr, -sr],
        [-sp, cp * sr, cp * cr],
    ];
    let b2c: Homography = std::array::from_fn(|i| std::array::from_fn(|j| c2b[j][i]));
    let r = mul3(&b2c, &mul3(&level, &c2b));
    let [cx, cy] = camera.principal_point_px();
    let (fx, fy) = (camera.focal_x_px(), camera.focal_y_px());
    let k: Homography = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]];
    let k_inv: Homography = [
        [1.0 / fx, 0.0, -cx / fx],
        [0.0, 1.0 / fy, -cy / fy],
        [0.0, 0.0, 1.0],
    ];
    let to_level = mul3(&k, &mul3(&r, &k_inv));
    let rt: Homography = std::array::from_fn(|i| std::array::from_fn(|j| r[j][i]));
    let from_level = mul3(&k, &mul3(&rt, &k_inv));
    (to_level, from_level)
}

/// A `rows` × `cols` remap coordinate map owning a copy of `values`.
fn owned_map(rows: i32, cols: i32, values: &[f32], what: &'static str) -> Result<Mat, DetectError> {
    Mat::new_rows_cols_with_data(rows, cols, values)
        .cv(what)?
        .try_clone()
        .cv(what)
}

/// The 1st and 99th percentiles of a gray image's levels.
fn percentiles(gray: &Mat) -> Result<(u8, u8), DetectError> {
    let mut histogram = [0u64; 256];
    for r in 0..gray.rows() {
        let row = gray.at_row::<u8>(r).cv("reading the frame")?;
        // Every fourth pixel is plenty for a histogram.
        for &v in row.iter().step_by(4) {
            histogram[v as usize] += 1;
        }
    }
    let total: u64 = histogram.iter().sum();
    let level = |fraction: f64| {
        let target = (fraction * total as f64) as u64;
        let mut seen = 0;
        for (v, &n) in histogram.iter().enumerate() {
            seen += n;
            if seen > target {
                return v as u8;
            }
        }
        255
    };
    Ok((level(0.01), level(0.99)))
}

/// Side of the appearance thumbnail, px. Small enough to cost little, large enough to hold
/// the pad's coarse structure.
const THUMBNAIL_PX: i32 = 40;
/// The thumbnail skips this fraction of the template on each side: the border is the same in
/// a mirror image and would dilute the test.
const THUMBNAIL_INSET: f64 = 0.12;

/// Features of `area` of `image`, whole or (when it is wider or taller than `tile_px` > 0) a
/// tile at a time: each tile is searched with `TILE_MARGIN_PX` of context around its own
/// part, and only the keypoints in its own part are kept, in `area` coordinates.
#[allow(clippy::too_many_arguments)]
fn extract_features(
    features: &mut Ptr<Feature2D>,
    image: &Mat,
    area: Rect,
    tile_px: u32,
    keypoints: &mut Vector<KeyPoint>,
    descriptors: &mut Mat,
    tile_keypoints: &mut Vector<KeyPoint>,
    tile_descriptors: &mut Mat,
) -> Result<(), DetectError> {
    let none = core::no_array();
    let (w, h) = (area.width, area.height);
    let tile = tile_px as i32;
    if tile == 0 || (w <= tile && h <= tile) {
        let view = Mat::roi(image, area).cv("taking the search window")?;
        return features
            .detect_and_compute(&view, &none, keypoints, descriptors, false)
            .cv("taking features from the frame");
    }
    // Equal parts, none larger than `tile`.
    let (nx, ny) = ((w + tile - 1) / tile, (h + tile - 1) / tile);
    let edges = |n: i32, len: i32| -> Vec<i32> { (0..=n).map(|i| i * len / n).collect() };
    let (xs, ys) = (edges(nx, w), edges(ny, h));
    *descriptors = Mat::default();
    for ty in 0..ny as usize {
        for tx in 0..nx as usize {
            let (own_x0, own_x1, own_y0, own_y1) = (xs[tx], xs[tx + 1], ys[ty], ys[ty + 1]);
            let x0 = (own_x0 - TILE_MARGIN_PX).max(0);
            let y0 = (own_y0 - TILE_MARGIN_PX).max(0);
            let x1 = (own_x1 + TILE_MARGIN_PX).min(w);
            let y1 = (own_y1 + TILE_MARGIN_PX).min(h);
            let view = Mat::roi(image, Rect::new(area.x + x0, area.y + y0, x1 - x0, y1 - y0))
                .cv("taking a search tile")?;
            tile_keypoints.clear();
            features
                .detect_and_compute(&view, &none, tile_keypoints, tile_descriptors, false)
                .cv("taking features from the frame")?;
            for (i, mut kp) in tile_keypoints.iter().enumerate() {
                let p = kp.pt();
                let (x, y) = (p.x + x0 as f32, p.y + y0 as f32);
                // A keypoint belongs to the part its pixel is in.
                let (px, py) = (x.floor() as i32, y.floor() as i32);
                if px < own_x0 || px >= own_x1 || py < own_y0 || py >= own_y1 {
                    continue;
                }
                kp.set_pt(Point2f::new(x, y));
                keypoints.push(kp);
                let row = tile_descriptors
                    .row(i as i32)
                    .cv("reading a tile descriptor")?;
                descriptors
                    .push_back(&row)
                    .cv("collecting tile descriptors")?;
            }
        }
    }
    Ok(())
}

fn thumbnail(template_gray: &Mat) -> Result<(Mat, Homography), DetectError> {
    let (w, h) = (template_gray.cols() as f64, template_gray.rows() as f64);
    let (x0, y0) = ((w * THUMBNAIL_INSET).round(), (h * THUMBNAIL_INSET).round());
    let (cw, ch) = (w - 2.0 * x0, h - 2.0 * y0);
    let rect = Rect::new(x0 as i32, y0 as i32, cw as i32, ch as i32);
    let inner = Mat::roi(template_gray, rect).cv("cropping the template")?;
    let n = THUMBNAIL_PX;
    let mut out = Mat::default();
    imgproc::resize(
        &inner,
        &mut out,
        core::Size::new(n, n),
        0.0,
        0.0,
        imgproc::INTER_AREA,
    )
    .cv("making the thumbnail")?;
    // Thumbnail pixel centre (i + ½)·(crop / n) − ½ + offset, in template pixels.
    let (sx, sy) = (cw / n as f64, ch / n as f64);
    let map = [
        [sx, 0.0, 0.5 * sx - 0.5 + x0],
        [0.0, sy, 0.5 * sy - 0.5 + y0],
        [0.0, 0.0, 1.0],
    ];
    Ok((out, map))
}

fn mul3(a: &Homography, b: &Homography) -> Homography {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}
