//! A fiducial marker nested in the pad, for the last metre: an ArUco or AprilTag marker at the
//! pad's centre, found by OpenCV's aruco module when the camera is too close to see the pad
//! whole. Its four corners fix a homography of the whole pad (the marker's place in the pad is
//! known), so a sighting is a [`PadObservation`] like the feature detector's, which the tracker
//! fuses with it.
//!
//! OpenCV's aruco lives in its contrib libraries (libopencv-contrib406, which pulls Qt and
//! tesseract in): the `marker` feature builds it in. Without it the types are here (configs
//! with a `[pad.marker]` still load), and making a marker's pattern or detector is an error that
//! says how to get one.

use msgs::{CameraModel, PadObservation, PointPx};
#[cfg(feature = "marker")]
use opencv::aruco;
#[cfg(feature = "marker")]
use opencv::core::Ptr;
use opencv::core::{Mat, Point2f, Vector};
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{CvContext, DetectError};
use crate::frame::Frame;
use crate::geometry::{Degenerate, GeometryContext, SanityLimits, pad_geometry};

/// The marker families touchdown knows: OpenCV's predefined dictionaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum MarkerDictionary {
    #[serde(rename = "4x4_50")]
    Aruco4x4_50,
    #[serde(rename = "4x4_100")]
    Aruco4x4_100,
    #[serde(rename = "5x5_50")]
    Aruco5x5_50,
    #[serde(rename = "5x5_100")]
    Aruco5x5_100,
    #[serde(rename = "6x6_50")]
    Aruco6x6_50,
    #[serde(rename = "6x6_100")]
    Aruco6x6_100,
    #[serde(rename = "aruco_original")]
    ArucoOriginal,
    #[serde(rename = "apriltag_16h5")]
    AprilTag16h5,
    #[serde(rename = "apriltag_25h9")]
    AprilTag25h9,
    #[serde(rename = "apriltag_36h11")]
    AprilTag36h11,
}

impl std::str::FromStr for MarkerDictionary {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|d| d.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|d| d.name()).collect();
                format!(
                    "unknown marker dictionary {s:?}; one of {}",
                    names.join(", ")
                )
            })
    }
}

impl MarkerDictionary {
    pub const ALL: [MarkerDictionary; 10] = [
        Self::Aruco4x4_50,
        Self::Aruco4x4_100,
        Self::Aruco5x5_50,
        Self::Aruco5x5_100,
        Self::Aruco6x6_50,
        Self::Aruco6x6_100,
        Self::ArucoOriginal,
        Self::AprilTag16h5,
        Self::AprilTag25h9,
        Self::AprilTag36h11,
    ];

    /// The config's name for it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Aruco4x4_50 => "4x4_50",
            Self::Aruco4x4_100 => "4x4_100",
            Self::Aruco5x5_50 => "5x5_50",
            Self::Aruco5x5_100 => "5x5_100",
            Self::Aruco6x6_50 => "6x6_50",
            Self::Aruco6x6_100 => "6x6_100",
            Self::ArucoOriginal => "aruco_original",
            Self::AprilTag16h5 => "apriltag_16h5",
            Self::AprilTag25h9 => "apriltag_25h9",
            Self::AprilTag36h11 => "apriltag_36h11",
        }
    }

    /// How many markers it has: valid ids are 0 to this minus one.
    pub fn markers(self) -> u32 {
        match self {
            Self::Aruco4x4_50 | Self::Aruco5x5_50 | Self::Aruco6x6_50 => 50,
            Self::Aruco4x4_100 | Self::Aruco5x5_100 | Self::Aruco6x6_100 => 100,
            Self::ArucoOriginal => 1024,
            Self::AprilTag16h5 => 30,
            Self::AprilTag25h9 => 35,
            Self::AprilTag36h11 => 587,
        }
    }

    #[cfg(feature = "marker")]
    fn opencv(self) -> aruco::PREDEFINED_DICTIONARY_NAME {
        use aruco::PREDEFINED_DICTIONARY_NAME as D;
        match self {
            Self::Aruco4x4_50 => D::DICT_4X4_50,
            Self::Aruco4x4_100 => D::DICT_4X4_100,
            Self::Aruco5x5_50 => D::DICT_5X5_50,
            Self::Aruco5x5_100 => D::DICT_5X5_100,
            Self::Aruco6x6_50 => D::DICT_6X6_50,
            Self::Aruco6x6_100 => D::DICT_6X6_100,
            Self::ArucoOriginal => D::DICT_ARUCO_ORIGINAL,
            Self::AprilTag16h5 => D::DICT_APRILTAG_16h5,
            Self::AprilTag25h9 => D::DICT_APRILTAG_25h9,
            Self::AprilTag36h11 => D::DICT_APRILTAG_36h11,
        }
    }

    #[cfg(feature = "marker")]
    fn load(self) -> Result<Ptr<aruco::Dictionary>, DetectError> {
        aruco::get_predefined_dictionary(self.opencv()).cv("loading the marker dictionary")
    }
}

/// The marker nested in the pad (`[pad.marker]`): which one, and how large. It sits at the
/// pad's centre, upright (its top edge along the pad's top edge), in a white quiet zone one
/// cell wide.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MarkerSpec {
    /// The marker family.
    pub dictionary: MarkerDictionary,
    /// The pad's marker; any other id in view is ignored.
    pub id: u32,
    /// The marker's side (its black border included) as a fraction of the pad's side.
    pub side_frac: f64,
    /// Search for the marker once the tracked pad makes it at least this large in the image
    /// (or whenever the pad itself is missed), px; a smaller sighting is not used.
    pub min_side_px: f64,
}

impl Default for MarkerSpec {
    fn default() -> Self {
        Self {
            dictionary: MarkerDictionary::Aruco4x4_50,
            id: 0,
            // Fills the white space at the built-in pad's centre, between its four figures.
            side_frac: 0.1,
            min_side_px: 16.0,
        }
    }
}

impl MarkerSpec {
    /// Checks the values; the error names the key.
    pub fn validate(&self) -> Result<(), DetectError> {
        let bad =
            |key: &str, why: String| Err(DetectError::Config(format!("pad.marker.{key} {why}")));
        if self.id >= self.dictionary.markers() {
            return bad(
                "id",
                format!(
                    "{}: dictionary {} has ids 0 to {}",
                    self.id,
                    self.dictionary.name(),
                    self.dictionary.markers() - 1
                ),
            );
        }
        if !(self.side_frac.is_finite() && (0.04..=0.6).contains(&self.side_frac)) {
            return bad(
                "side_frac",
                format!("{}: choose 0.04 to 0.6", self.side_frac),
            );
        }
        if !(self.min_side_px.is_finite() && (6.0..=400.0).contains(&self.min_side_px)) {
            return bad(
                "min_side_px",
                format!("{}: choose 6 to 400", self.min_side_px),
            );
        }
        Ok(())
    }

    /// The marker's corners TL, TR, BR, BL in pad units (the pad spans 0 to 1, v down).
    pub fn corners_uv(&self) -> [[f64; 2]; 4] {
        let (a, b) = (0.5 - self.side_frac / 2.0, 0.5 + self.side_frac / 2.0);
        [[a, a], [b, a], [b, b], [a, b]]
    }
}

/// The marker's cells, as printed: `cells` × `cells` (its border included), row major.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerPattern {
    spec: MarkerSpec,
    cells: usize,
    white: Vec<bool>,
}

impl MarkerPattern {
    /// The pattern OpenCV's dictionary gives for `spec` (so the print and the detector agree).
    pub fn new(spec: &MarkerSpec) -> Result<Self, DetectError> {
        spec.validate()?;
        let (cells, white) = draw_cells(spec)?;
        if white.len() != cells * cells {
            return Err(DetectError::Config(format!(
                "marker {} of {} drew {} cells, not {cells}²",
                spec.id,
                spec.dictionary.name(),
                white.len()
            )));
        }
        Ok(Self {
            spec: *spec,
            cells,
            white,
        })
    }

    pub fn spec(&self) -> &MarkerSpec {
        &self.spec
    }

    /// Cells a side, border included.
    pub fn cells(&self) -> usize {
        self.cells
    }

    /// Whether pad point (`u`, `v`) is white, if it is on the marker or its quiet zone (one
    /// cell of white around it); `None` elsewhere.
    pub fn is_white(&self, u: f64, v: f64) -> Option<bool> {
        let side = self.spec.side_frac;
        let cell = side / self.cells as f64;
        let (du, dv) = (u - 0.5, v - 0.5);
        let reach = side / 2.0 + cell;
        if du.abs() >= reach || dv.abs() >= reach {
            return None;
        }
        let (x, y) = ((du + side / 2.0) / cell, (dv + side / 2.0) / cell);
        if !(0.0..self.cells as f64).contains(&x) || !(0.0..self.cells as f64).contains(&y) {
            return Some(true);
        }
        Some(self.white[y as usize * self.cells + x as usize])
    }
}

/// The marker's cells (a side, and row by row whether each is white), as OpenCV draws it.
#[cfg(feature = "marker")]
fn draw_cells(spec: &MarkerSpec) -> Result<(usize, Vec<bool>), DetectError> {
    let dictionary = spec.dictionary.load()?;
    let cells = dictionary.marker_size() as usize + 2;
    let mut image = Mat::default();
    // One pixel per cell: the cells exactly.
    aruco::draw_marker(&dictionary, spec.id as i32, cells as i32, &mut image, 1)
        .cv("drawing the marker")?;
    let mut white = Vec::with_capacity(cells * cells);
    for row in 0..cells as i32 {
        let line = image.at_row::<u8>(row).cv("reading the marker")?;
        white.extend(line.iter().take(cells).map(|&p| p > 127));
    }
    Ok((cells, white))
}

#[cfg(not(feature = "marker"))]
fn draw_cells(_spec: &MarkerSpec) -> Result<(usize, Vec<bool>), DetectError> {
    Err(not_built())
}

/// Why there is no marker in a build without the `marker` feature.
#[cfg(not(feature = "marker"))]
fn not_built() -> DetectError {
    DetectError::Config(
        "pad.marker: this build has no marker support (OpenCV's aruco): build touchdown with \
         `--features marker`, which needs OpenCV's contrib libraries (libopencv-contrib406)"
            .into(),
    )
}

/// A sighting of the pad's marker.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarkerSighting {
    /// The whole pad as the marker places it (its corners may lie outside the frame).
    pub observation: PadObservation,
    /// The marker's corners TL, TR, BR, BL in the ideal image, px.
    pub marker_corners_px: [PointPx; 4],
    /// The marker's shortest side in the image, px.
    pub marker_side_px: f64,
}

/// Why no sighting of the pad's marker came from a frame.
#[derive(Debug, Clone, PartialEq)]
pub enum MarkerMiss {
    /// No marker of the dictionary in view.
    NotFound,
    /// Only markers with other ids: not the pad's, ignored.
    OtherIds { ids: Vec<u32> },
    /// The pad's id more than once: no way to tell which is the pad.
    Ambiguous { count: usize },
    /// Seen, but smaller than `min_side_px`.
    TooSmall { side_px: f64, required_px: f64 },
    /// Its corners do not make a plausible pad.
    Degenerate(Degenerate),
}

impl MarkerMiss {
    /// A short stable name, for logs and tables.
    pub fn code(&self) -> &'static str {
        match self {
            Self::NotFound => "marker_not_found",
            Self::OtherIds { .. } => "marker_other_id",
            Self::Ambiguous { .. } => "marker_ambiguous",
            Self::TooSmall { .. } => "marker_too_small",
            Self::Degenerate(_) => "marker_degenerate",
        }
    }
}

impl std::fmt::Display for MarkerMiss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NotFound => write!(f, "no marker"),
            Self::OtherIds { ids } => write!(f, "only other markers ({ids:?}): ignored"),
            Self::Ambiguous { count } => write!(f, "the pad's marker {count} times"),
            Self::TooSmall {
                side_px,
                required_px,
            } => write!(f, "marker {side_px:.1} px, {required_px} px required"),
            Self::Degenerate(d) => write!(f, "marker corners: {d}"),
        }
    }
}

/// What one marker search gave.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerDetection {
    pub outcome: Result<MarkerSighting, MarkerMiss>,
    /// Ids of the other markers in view (ignored).
    pub other_ids: Vec<u32>,
}

/// OpenCV's search for the markers of one dictionary. In a build without the `marker` feature
/// making one is the error that says how to get it.
pub struct MarkerSearch {
    #[cfg(feature = "marker")]
    dictionary: Ptr<aruco::Dictionary>,
    #[cfg(feature = "marker")]
    parameters: Ptr<aruco::DetectorParameters>,
}

impl std::fmt::Debug for MarkerSearch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MarkerSearch").finish_non_exhaustive()
    }
}

impl MarkerSearch {
    /// `subpixel`: refine each marker's corners (when they are the measurement).
    #[cfg(feature = "marker")]
    pub fn new(dictionary: MarkerDictionary, subpixel: bool) -> Result<Self, DetectError> {
        let mut parameters =
            aruco::DetectorParameters::create().cv("creating the marker detector")?;
        if subpixel {
            parameters.set_corner_refinement_method(
                aruco::CornerRefineMethod::CORNER_REFINE_SUBPIX as i32,
            );
        }
        Ok(Self {
            dictionary: dictionary.load()?,
            parameters,
        })
    }

    #[cfg(not(feature = "marker"))]
    pub fn new(_dictionary: MarkerDictionary, _subpixel: bool) -> Result<Self, DetectError> {
        Err(not_built())
    }

    /// OpenCV's dictionary (a ChArUco board is built on it).
    #[cfg(feature = "marker")]
    pub fn dictionary(&self) -> &Ptr<aruco::Dictionary> {
        &self.dictionary
    }

    /// Every marker of the dictionary in `gray`: corners and ids.
    #[cfg(feature = "marker")]
    pub fn find(&self, gray: &Mat) -> Result<(Vector<Vector<Point2f>>, Vector<i32>), DetectError> {
        let mut corners: Vector<Vector<Point2f>> = Vector::new();
        let mut ids: Vector<i32> = Vector::new();
        let mut rejected: Vector<Vector<Point2f>> = Vector::new();
        aruco::detect_markers(
            gray,
            &self.dictionary,
            &mut corners,
            &mut ids,
            &self.parameters,
            &mut rejected,
        )
        .cv("searching for markers")?;
        Ok((corners, ids))
    }

    #[cfg(not(feature = "marker"))]
    pub fn find(&self, _gray: &Mat) -> Result<(Vector<Vector<Point2f>>, Vector<i32>), DetectError> {
        Err(not_built())
    }
}

/// Finds the pad's marker in frames.
pub struct MarkerDetector {
    spec: MarkerSpec,
    search: MarkerSearch,
    /// The camera, when its lens distorts (the corners are then undistorted).
    lens: Option<CameraModel>,
    template_px: [f64; 2],
    symmetry_deg: f64,
    gray: Mat,
}

impl std::fmt::Debug for MarkerDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MarkerDetector")
            .field("spec", &self.spec)
            .field("lens", &self.lens)
            .field("template_px", &self.template_px)
            .finish_non_exhaustive()
    }
}

impl MarkerDetector {
    /// A detector for `spec`'s marker in a pad whose template is `template_px` (width,
    /// height), seen through `camera` (its distortion is taken out of the marker's corners).
    pub fn new(
        spec: &MarkerSpec,
        camera: &CameraModel,
        template_px: [f64; 2],
        symmetry_deg: f64,
    ) -> Result<Self, DetectError> {
        spec.validate()?;
        camera
            .validate()
            .map_err(|e| DetectError::Camera(format!("camera.{e}")))?;
        Ok(Self {
            spec: *spec,
            // Sub-pixel corners: the marker's corners are the measurement.
            search: MarkerSearch::new(spec.dictionary, true)?,
            lens: camera.is_distorted().then_some(*camera),
            template_px,
            symmetry_deg,
            gray: Mat::default(),
        })
    }

    pub fn spec(&self) -> &MarkerSpec {
        &self.spec
    }

    /// Searches `frame` (taken at `t_ns`) for the pad's marker.
    pub fn detect(&mut self, frame: &Frame<'_>, t_ns: u64) -> Result<MarkerDetection, DetectError> {
        frame.check_lens(self.lens.as_ref())?;
        let mut buffer = std::mem::take(&mut self.gray);
        let found = frame
            .gray(&mut buffer)
            .and_then(|gray| self.search.find(gray.mat()));
        self.gray = buffer;
        let (corners, ids) = found?;
        let mut other_ids = Vec::new();
        let mut ours = Vec::new();
        for (i, id) in ids.iter().enumerate() {
            if id >= 0 && id as u32 == self.spec.id {
                ours.push(corners.get(i).cv("reading marker corners")?);
            } else {
                other_ids.push(id.max(0) as u32);
            }
        }
        let outcome = match ours.as_slice() {
            [] if other_ids.is_empty() => Err(MarkerMiss::NotFound),
            [] => Err(MarkerMiss::OtherIds {
                ids: other_ids.clone(),
            }),
            [one] => self.sighting(one, frame, t_ns),
            many => Err(MarkerMiss::Ambiguous { count: many.len() }),
        };
        Ok(MarkerDetection { outcome, other_ids })
    }

    /// The pad that the marker's corners place.
    fn sighting(
        &self,
        found: &Vector<Point2f>,
        frame: &Frame<'_>,
        t_ns: u64,
    ) -> Result<MarkerSighting, MarkerMiss> {
        let degenerate = |d| MarkerMiss::Degenerate(d);
        if found.len() != 4 {
            return Err(degenerate(Degenerate::NonFinite));
        }
        let mut image = [[0.0f64; 2]; 4];
        for (out, p) in image.iter_mut().zip(found.iter()) {
            let raw = [f64::from(p.x), f64::from(p.y)];
            *out = match &self.lens {
                None => raw,
                Some(lens) => lens
                    .undistort_px(raw)
                    .ok_or(degenerate(Degenerate::NonFinite))?,
            };
        }
        let side = |a: PointPx, b: PointPx| (a[0] - b[0]).hypot(a[1] - b[1]);
        let marker_side_px = (0..4)
            .map(|i| side(image[i], image[(i + 1) % 4]))
            .fold(f64::INFINITY, f64::min);
        if !marker_side_px.is_finite() {
            return Err(degenerate(Degenerate::NonFinite));
        }
        if marker_side_px < self.spec.min_side_px {
            return Err(MarkerMiss::TooSmall {
                side_px: marker_side_px,
                required_px: self.spec.min_side_px,
            });
        }
        // The marker's corners in template pixels (OpenCV's pixel-centre convention, as
        // `geometry::template_corners`): pad point (u, v) is template (u·W − ½, v·H − ½).
        let [w, h] = self.template_px;
        let template = self
            .spec
            .corners_uv()
            .map(|[u, v]| Point2f::new((u * w - 0.5) as f32, (v * h - 0.5) as f32));
        let homography =
            homography_of(&template, &image).ok_or(degenerate(Degenerate::NonFinite))?;
        // The pad may be larger than the frame (that is when the marker matters): only the
        // geometry's own consistency is checked, and the marker's side above.
        let limits = SanityLimits {
            min_inliers: 0,
            min_side_px: 0.0,
            max_area_fraction: f64::INFINITY,
            allow_partial: true,
            ..SanityLimits::default()
        };
        let context = GeometryContext {
            template_px: self.template_px,
            frame_px: [f64::from(frame.width_px()), f64::from(frame.height_px())],
            symmetry_deg: self.symmetry_deg,
            inliers: 4,
            lens: None,
        };
        let geometry = pad_geometry(&homography, &context, &limits).map_err(degenerate)?;
        Ok(MarkerSighting {
            observation: PadObservation {
                t_ns,
                centre_px: geometry.centre_px,
                corners_px: geometry.corners_px,
                width_px: geometry.width_px,
                height_px: geometry.height_px,
                theta_deg: geometry.theta_deg,
                inliers: 4,
            },
            marker_corners_px: image,
            marker_side_px,
        })
    }
}

/// The homography taking the four `from` points to `to` (None if three are collinear).
fn homography_of(from: &[Point2f; 4], to: &[PointPx; 4]) -> Option<crate::geometry::Homography> {
    let src = Vector::<Point2f>::from_slice(from);
    let dst: Vector<Point2f> = to
        .iter()
        .map(|p| Point2f::new(p[0] as f32, p[1] as f32))
        .collect();
    let m = opencv::imgproc::get_perspective_transform(&src, &dst, opencv::core::DECOMP_LU).ok()?;
    let mut h = [[0.0; 3]; 3];
    for (r, row) in h.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = *m.at_2d::<f64>(r as i32, c as i32).ok()?;
        }
    }
    h.iter().flatten().all(|v| v.is_finite()).then_some(h)
}
