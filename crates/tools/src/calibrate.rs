//! `touchdown calibrate`: a camera's intrinsics and Brown–Conrady distortion from views of a
//! chessboard or a ChArUco board, written as the `[camera]` section of a config.
//!
//! OpenCV does the work (findChessboardCorners, cornerSubPix, or for ChArUco detectMarkers and
//! interpolateCornersCharuco, then calibrateCamera); this module
//! decides which views to trust and says why the others were left out, reports the error per
//! view and how much of the image the views cover (a calibration from views in the centre
//! only extrapolates its distortion to the corners), and checks that the result is a lens the
//! pipeline can invert.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
#[cfg(feature = "marker")]
use opencv::aruco;
use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;
use serde::Serialize;

/// Inner corners of a chessboard: `9x6` is 9 along a row, 6 down a column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct BoardSize {
    pub columns: u32,
    pub rows: u32,
}

impl std::str::FromStr for BoardSize {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (c, r) = s
            .split_once(['x', 'X'])
            .ok_or_else(|| format!("`{s}` is not COLUMNSxROWS of inner corners, like 9x6"))?;
        let parse = |v: &str| {
            v.trim()
                .parse::<u32>()
                .map_err(|_| format!("`{s}`: `{v}` is not a whole number of inner corners"))
        };
        let (columns, rows) = (parse(c)?, parse(r)?);
        if columns < 2 || rows < 2 {
            return Err(format!("`{s}`: a board needs at least 2x2 inner corners"));
        }
        if columns == rows {
            // A square board's corners can be ordered four ways: the views would disagree.
            return Err(format!(
                "`{s}`: use a board with different counts along its sides (like 9x6): a \
                 square one is ambiguous under rotation"
            ));
        }
        Ok(Self { columns, rows })
    }
}

impl std::fmt::Display for BoardSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}", self.columns, self.rows)
    }
}

/// The calibration target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum BoardKind {
    /// A chessboard: [`CalibrateOptions::board`] counts its inner corners, and a view must show
    /// it whole.
    Chessboard,
    /// A ChArUco board (a chessboard with an ArUco marker in each white square, as OpenCV's
    /// CharucoBoard draws it): `board` counts its squares, and a view may show part of it (the
    /// markers say which corners are which), so the image's edges and corners are easy to
    /// cover.
    Charuco {
        dictionary: detect::MarkerDictionary,
        /// Side of one marker, m.
        marker_m: f64,
    },
}

impl BoardKind {
    /// What it is, for the report: "chessboard", "ChArUco board (4x4_50 markers of 0.03 m)".
    pub fn describe(&self) -> String {
        match self {
            Self::Chessboard => "chessboard".into(),
            Self::Charuco {
                dictionary,
                marker_m,
            } => format!(
                "ChArUco board ({} markers of {marker_m} m)",
                dictionary.name()
            ),
        }
    }
}

/// Corners a ChArUco view must show to be used.
#[cfg(feature = "marker")]
const MIN_CHARUCO_CORNERS: usize = 8;

/// What to calibrate from and how strict to be.
#[derive(Debug, Clone)]
pub struct CalibrateOptions {
    /// Inner corners of a chessboard; squares of a ChArUco board.
    pub board: BoardSize,
    /// Side of one square, m (only the extrinsics depend on it).
    pub square_m: f64,
    pub kind: BoardKind,
    /// Views whose black-to-white edges are wider than this (10–90 % rise, px) are rejected
    /// as blurred. OpenCV's guidance is below about 3 px.
    pub max_edge_px: f64,
}

/// A view left out, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RejectedView {
    pub file: String,
    pub reason: String,
}

/// A view used, and how well the calibration explains it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct UsedView {
    pub file: String,
    /// RMS distance between the found corners and the calibration's reprojection, px.
    pub rms_px: f64,
    /// Width of the board's black-to-white edges, px (smaller is sharper).
    pub edge_px: f64,
}

/// Corners closer than this to the image's edge mean a board that may be cut off, px.
const EDGE_MARGIN_PX: f32 = 6.0;
/// A view whose reprojection error is this many times the median (and above
/// `OUTLIER_MIN_PX`) was found wrongly: it is dropped and the rest calibrated again.
const OUTLIER_RATIO: f64 = 3.0;
const OUTLIER_MIN_PX: f64 = 1.0;

/// Side of the coverage grid: columns (rows follow the image's aspect).
const COVERAGE_COLUMNS: usize = 8;

/// The result: intrinsics, distortion, and how far to trust them.
#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    pub width_px: u32,
    pub height_px: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// k1, k2, p1, p2, k3 (OpenCV's order).
    pub distortion: [f64; 5],
    /// RMS reprojection error over every corner of every used view, px.
    pub rms_px: f64,
    pub views_used: usize,
    pub views_rejected: usize,
    pub used: Vec<UsedView>,
    pub rejected: Vec<RejectedView>,
    /// Fraction of the coverage grid's cells with a board corner in them.
    pub coverage: f64,
    /// The coverage grid, one string per row: `#` a cell with corners, `.` one without.
    pub coverage_map: Vec<String>,
    pub board: BoardSize,
    pub square_m: f64,
    pub kind: BoardKind,
}

/// The views found so far: the board's corners in each, and where each is on the board, for
/// calibrating.
struct Views {
    size: Option<(Size, String)>,
    corners: Vector<Vector<Point2f>>,
    objects: Vector<Vector<Point3f>>,
    used: Vec<UsedView>,
    rejected: Vec<RejectedView>,
}

/// Expands the arguments: a file as given, a pattern with `*`, `?` or `[` to the files it
/// matches (so a quoted glob works without a shell), in name order.
pub fn expand_inputs(inputs: &[String]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for input in inputs {
        if input.contains(['*', '?', '[']) {
            let mut matched: Vec<PathBuf> = glob::glob(input)
                .with_context(|| format!("`{input}` is not a valid file pattern"))?
                .filter_map(|entry| entry.ok())
                .filter(|p| p.is_file())
                .collect();
            if matched.is_empty() {
                bail!("`{input}` matches no files");
            }
            matched.sort();
            files.extend(matched);
        } else {
            files.push(PathBuf::from(input));
        }
    }
    if files.is_empty() {
        bail!("no calibration images given");
    }
    Ok(files)
}

/// A board found in a view: its corners in the image, the same corners on the board's plane
/// (m, z = 0), and the width of its edges (px; NaN when not measured).
struct FoundBoard {
    corners: Vector<Point2f>,
    objects: Vector<Point3f>,
    edge_px: f64,
}

/// Searches views for the board the options describe. Made once per calibration: what it
/// holds (the chessboard's corners on its plane; a ChArUco board's marker search and board)
/// is the same for every view, and `--device` looks at every frame.
enum BoardFinder {
    Chessboard {
        objects: Vector<Point3f>,
    },
    #[cfg(feature = "marker")]
    Charuco {
        dictionary: detect::MarkerDictionary,
        markers: detect::MarkerSearch,
        board: core::Ptr<aruco::CharucoBoard>,
    },
}

impl BoardFinder {
    fn new(options: &CalibrateOptions) -> Result<Self> {
        match options.kind {
            BoardKind::Chessboard => Ok(Self::Chessboard {
                objects: chessboard_points(options),
            }),
            #[cfg(feature = "marker")]
            BoardKind::Charuco {
                dictionary,
                marker_m,
            } => {
                // The corners are refined between the markers (interpolateCornersCharuco),
                // not on them.
                let markers = detect::MarkerSearch::new(dictionary, false)?;
                let board = charuco_board(options, &markers, marker_m)?;
                Ok(Self::Charuco {
                    dictionary,
                    markers,
                    board,
                })
            }
            #[cfg(not(feature = "marker"))]
            BoardKind::Charuco { .. } => bail!(NO_CHARUCO),
        }
    }

    /// The board in one gray image: its corners refined to sub-pixel, and the width of its
    /// edges; or why the view is no use.
    fn find(
        &self,
        gray: &Mat,
        options: &CalibrateOptions,
    ) -> Result<std::result::Result<FoundBoard, String>> {
        match self {
            Self::Chessboard { objects } => Ok(find_chessboard(gray, options)?.map(
                |(corners, edge_px)| FoundBoard {
                    corners,
                    objects: objects.clone(),
                    edge_px,
                },
            )),
            #[cfg(feature = "marker")]
            Self::Charuco {
                dictionary,
                markers,
                board,
            } => find_charuco(gray, options, *dictionary, markers, board),
        }
    }
}

/// A chessboard's inner corners on its own plane, z = 0, in metres: row by row as OpenCV
/// orders what it finds.
fn chessboard_points(options: &CalibrateOptions) -> Vector<Point3f> {
    (0..options.board.rows)
        .flat_map(|r| {
            (0..options.board.columns).map(move |c| {
                Point3f::new(
                    (c as f64 * options.square_m) as f32,
                    (r as f64 * options.square_m) as f32,
                    0.0,
                )
            })
        })
        .collect()
}

/// The ChArUco board the options describe.
#[cfg(feature = "marker")]
fn charuco_board(
    options: &CalibrateOptions,
    markers: &detect::MarkerSearch,
    marker_m: f64,
) -> Result<core::Ptr<aruco::CharucoBoard>> {
    aruco::CharucoBoard::create(
        options.board.columns as i32,
        options.board.rows as i32,
        options.square_m as f32,
        marker_m as f32,
        markers.dictionary(),
    )
    .context("building the ChArUco board")
}

/// What a build without the `marker` feature says to `--charuco`.
#[cfg(not(feature = "marker"))]
const NO_CHARUCO: &str = "--charuco: this build has no ChArUco support (OpenCV's aruco): build \
                          touchdown with `--features marker`, which needs libopencv-contrib406";

#[cfg(feature = "marker")]
fn find_charuco(
    gray: &Mat,
    options: &CalibrateOptions,
    dictionary: detect::MarkerDictionary,
    markers: &detect::MarkerSearch,
    board: &core::Ptr<aruco::CharucoBoard>,
) -> Result<std::result::Result<FoundBoard, String>> {
    let (marker_corners, ids) = markers
        .find(gray)
        .context("searching for the board's markers")?;
    if ids.is_empty() {
        return Ok(Err(format!(
            "no {} ChArUco board found (no {} markers)",
            options.board,
            dictionary.name()
        )));
    }
    let (mut corners, mut corner_ids) = (Vector::<Point2f>::new(), Vector::<i32>::new());
    aruco::interpolate_corners_charuco(
        &marker_corners,
        &ids,
        gray,
        board,
        &mut corners,
        &mut corner_ids,
        &core::no_array(),
        &core::no_array(),
        2,
    )
    .context("finding the board's corners between its markers")?;
    // Corners at the image's very edge may be cut: leave them out (the rest still count).
    let (w, h) = (gray.cols() as f32, gray.rows() as f32);
    let all = board.chessboard_corners();
    let (mut kept, mut objects) = (Vector::<Point2f>::new(), Vector::<Point3f>::new());
    for (p, id) in corners.iter().zip(corner_ids.iter()) {
        let inside = p.x.min(p.y).min(w - 1.0 - p.x).min(h - 1.0 - p.y) >= EDGE_MARGIN_PX;
        if inside && let Ok(on_board) = all.get(id.max(0) as usize) {
            kept.push(p);
            objects.push(on_board);
        }
    }
    if kept.len() < MIN_CHARUCO_CORNERS {
        return Ok(Err(format!(
            "{} markers but only {} of the board's corners ({MIN_CHARUCO_CORNERS} needed)",
            ids.len(),
            kept.len()
        )));
    }
    Ok(Ok(FoundBoard {
        corners: kept,
        objects,
        edge_px: f64::NAN,
    }))
}

fn find_chessboard(
    gray: &Mat,
    options: &CalibrateOptions,
) -> Result<std::result::Result<(Vector<Point2f>, f64), String>> {
    let pattern = Size::new(options.board.columns as i32, options.board.rows as i32);
    let mut corners = Vector::<Point2f>::new();
    let found = calib3d::find_chessboard_corners(
        gray,
        pattern,
        &mut corners,
        calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE,
    )
    .context("searching for the chessboard")?;
    if !found || corners.len() != (options.board.columns * options.board.rows) as usize {
        return Ok(Err(format!(
            "no {} chessboard found (count the inner corners: where four squares meet)",
            options.board
        )));
    }
    // A board cut off by the image's edge is sometimes "found" with its last row of corners
    // moved along the cut: such a view has errors of pixels, not tenths.
    let (w, h) = (gray.cols() as f32, gray.rows() as f32);
    let edge = corners
        .iter()
        .map(|p| p.x.min(p.y).min(w - 1.0 - p.x).min(h - 1.0 - p.y))
        .fold(f32::INFINITY, f32::min);
    if edge < EDGE_MARGIN_PX {
        return Ok(Err(format!(
            "the board runs off the image (a corner {edge:.0} px from the edge): keep it whole \
             in view"
        )));
    }
    imgproc::corner_sub_pix(
        gray,
        &mut corners,
        Size::new(5, 5),
        Size::new(-1, -1),
        TermCriteria::new(core::TermCriteria_EPS + core::TermCriteria_COUNT, 40, 0.001)
            .context("building the refinement's stopping rule")?,
    )
    .context("refining the chessboard corners")?;
    let sharpness = calib3d::estimate_chessboard_sharpness_def(gray, pattern, &corners)
        .context("measuring the board's sharpness")?;
    let edge_px = sharpness[0];
    if !(edge_px.is_finite() && edge_px <= options.max_edge_px) {
        return Ok(Err(format!(
            "blurred: its edges are {edge_px:.1} px wide (at most {:.1}, --max-edge-px)",
            options.max_edge_px
        )));
    }
    Ok(Ok((corners, edge_px)))
}

impl Views {
    fn new() -> Self {
        Self {
            size: None,
            corners: Vector::new(),
            objects: Vector::new(),
            used: Vec::new(),
            rejected: Vec::new(),
        }
    }

    /// Looks at one view; a view from a camera of another size is an error (a calibration
    /// holds for one resolution).
    fn add(
        &mut self,
        name: &str,
        gray: &Mat,
        finder: &BoardFinder,
        options: &CalibrateOptions,
    ) -> Result<bool> {
        self.check_size(name, gray)?;
        let found = finder.find(gray, options)?;
        Ok(self.record(name, found))
    }

    /// Refuses a view of another size than the first.
    fn check_size(&mut self, name: &str, gray: &Mat) -> Result<()> {
        let size = gray.size().context("reading the image size")?;
        match &self.size {
            None => self.size = Some((size, name.to_string())),
            Some((first, first_name)) if *first != size => bail!(
                "{name} is {}x{} but {first_name} is {}x{}: calibrate each resolution on its own",
                size.width,
                size.height,
                first.width,
                first.height
            ),
            Some(_) => {}
        }
        Ok(())
    }

    /// Keeps a view's board, or why it has none; true when kept.
    fn record(&mut self, name: &str, found: Result<FoundBoard, String>) -> bool {
        match found {
            Ok(found) => {
                self.corners.push(found.corners);
                self.objects.push(found.objects);
                self.used.push(UsedView {
                    file: name.to_string(),
                    rms_px: f64::NAN,
                    edge_px: found.edge_px,
                });
                true
            }
            Err(reason) => {
                self.rejected.push(RejectedView {
                    file: name.to_string(),
                    reason,
                });
                false
            }
        }
    }

    /// Calibrates from the views found.
    fn calibrate(mut self, options: &CalibrateOptions) -> Result<Calibration> {
        /// Fewer views than this leave the five distortion terms poorly constrained.
        const MIN_VIEWS: usize = 3;
        if self.used.len() < MIN_VIEWS {
            let why: Vec<String> = self
                .rejected
                .iter()
                .map(|r| format!("  {}: {}", r.file, r.reason))
                .collect();
            bail!(
                "a {} board was usable in {} view(s), {MIN_VIEWS} at least are needed (10–20 \
                 from all over the image are better):\n{}",
                options.board,
                self.used.len(),
                why.join("\n")
            );
        }
        let Some((size, _)) = self.size else {
            bail!("no calibration images were read");
        };
        let (camera_matrix, distortion, rms_px) = loop {
            let (camera_matrix, distortion, rms_px, per_view) =
                solve(&self.objects, &self.corners, size)?;
            for (view, e) in self.used.iter_mut().zip(&per_view) {
                view.rms_px = *e;
            }
            let mut sorted = per_view.clone();
            sorted.sort_by(f64::total_cmp);
            let median = sorted[sorted.len() / 2];
            let limit = (OUTLIER_RATIO * median).max(OUTLIER_MIN_PX);
            let worst = per_view
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map(|(i, e)| (i, *e));
            match worst {
                Some((i, e)) if e > limit && self.used.len() > MIN_VIEWS => {
                    let view = self.used.remove(i);
                    self.corners.remove(i).context("dropping a view")?;
                    self.objects.remove(i).context("dropping a view")?;
                    self.rejected.push(RejectedView {
                        file: view.file,
                        reason: format!(
                            "reprojection error {e:.2} px, {:.0}× the views' median: the board \
                             was found wrongly",
                            e / median
                        ),
                    });
                }
                _ => break (camera_matrix, distortion, rms_px),
            }
        };
        let k = |r: usize, c: usize| camera_matrix[r][c];
        let (width_px, height_px) = (size.width as u32, size.height as u32);
        let (coverage, coverage_map) = coverage(&self.corners, width_px, height_px);
        let calibration = Calibration {
            width_px,
            height_px,
            fx: k(0, 0),
            fy: k(1, 1),
            cx: k(0, 2),
            cy: k(1, 2),
            distortion,
            rms_px,
            views_used: self.used.len(),
            views_rejected: self.rejected.len(),
            used: self.used,
            rejected: self.rejected,
            coverage,
            coverage_map,
            board: options.board,
            square_m: options.square_m,
            kind: options.kind,
        };
        // The pipeline inverts the lens over the whole image: say so now, not in flight.
        calibration
            .camera_model(&msgs::CameraModel::default())
            .validate()
            .map_err(|e| {
                anyhow::anyhow!(
                    "the calibration gives a lens touchdown cannot use (camera.{e}); the views \
                     probably miss the image's corners: add views with the board there"
                )
            })?;
        Ok(calibration)
    }
}

/// One calibration of `views` (the corners in each, where `objects` places them on the
/// board): the camera matrix, the distortion, the overall RMS and each view's RMS
/// reprojection error, px.
#[allow(clippy::type_complexity)]
fn solve(
    objects: &Vector<Vector<Point3f>>,
    views: &Vector<Vector<Point2f>>,
    size: Size,
) -> Result<([[f64; 3]; 3], [f64; 5], f64, Vec<f64>)> {
    let mut camera_matrix = Mat::default();
    let mut dist = Mat::default();
    let mut rvecs = Vector::<Mat>::new();
    let mut tvecs = Vector::<Mat>::new();
    let (mut sd_intrinsic, mut sd_extrinsic, mut per_view) =
        (Mat::default(), Mat::default(), Mat::default());
    let rms_px = calib3d::calibrate_camera_extended(
        objects,
        views,
        size,
        &mut camera_matrix,
        &mut dist,
        &mut rvecs,
        &mut tvecs,
        &mut sd_intrinsic,
        &mut sd_extrinsic,
        &mut per_view,
        0,
        TermCriteria::new(core::TermCriteria_EPS + core::TermCriteria_COUNT, 100, 1e-9)
            .context("building the solver's stopping rule")?,
    )
    .context("calibrating the camera")?;
    let mut k = [[0.0; 3]; 3];
    for (r, row) in k.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = *camera_matrix
                .at_2d::<f64>(r as i32, c as i32)
                .context("reading the camera matrix")?;
        }
    }
    let mut distortion = [0.0; 5];
    for (i, d) in distortion.iter_mut().enumerate() {
        *d = *dist
            .at::<f64>(i as i32)
            .context("reading the distortion coefficients")?;
    }
    let errors = (0..views.len())
        .map(|i| {
            per_view
                .at::<f64>(i as i32)
                .copied()
                .context("reading the per-view errors")
        })
        .collect::<Result<Vec<f64>>>()?;
    Ok((k, distortion, rms_px, errors))
}

/// Which cells of a grid over the image hold a board corner: the fraction, and the map.
fn coverage(
    corners: &Vector<Vector<Point2f>>,
    width_px: u32,
    height_px: u32,
) -> (f64, Vec<String>) {
    let columns = COVERAGE_COLUMNS;
    let rows = ((COVERAGE_COLUMNS as f64 * height_px as f64 / width_px.max(1) as f64).round()
        as usize)
        .max(1);
    let mut hit = vec![false; columns * rows];
    for view in corners.iter() {
        for p in view.iter() {
            let c = ((p.x as f64 / width_px as f64) * columns as f64).floor();
            let r = ((p.y as f64 / height_px as f64) * rows as f64).floor();
            if (0.0..columns as f64).contains(&c) && (0.0..rows as f64).contains(&r) {
                hit[r as usize * columns + c as usize] = true;
            }
        }
    }
    let fraction = hit.iter().filter(|h| **h).count() as f64 / hit.len() as f64;
    let map = hit
        .chunks(columns)
        .map(|row| row.iter().map(|&h| if h { '#' } else { '.' }).collect())
        .collect();
    (fraction, map)
}

/// Calibrates from image files.
pub fn calibrate_files(files: &[PathBuf], options: &CalibrateOptions) -> Result<Calibration> {
    validate_options(options)?;
    let finder = BoardFinder::new(options)?;
    let mut views = Views::new();
    for file in files {
        let name = file.display().to_string();
        let gray = read_gray(file)?;
        views.add(&name, &gray, &finder, options)?;
    }
    views.calibrate(options)
}

fn validate_options(options: &CalibrateOptions) -> Result<()> {
    if !(options.square_m.is_finite() && options.square_m > 0.0 && options.square_m < 10.0) {
        bail!(
            "--square-m {} must be the side of one square in metres (like 0.025)",
            options.square_m
        );
    }
    if !(options.max_edge_px.is_finite() && options.max_edge_px > 0.0) {
        bail!("--max-edge-px {} must be positive", options.max_edge_px);
    }
    if let BoardKind::Charuco { marker_m, .. } = options.kind
        && !(marker_m.is_finite() && marker_m > 0.0 && marker_m < options.square_m)
    {
        bail!(
            "--marker-m {marker_m} must be the side of one marker in metres, smaller than \
             --square-m {}",
            options.square_m
        );
    }
    Ok(())
}

/// Reads an image file as gray, naming the file when it cannot.
fn read_gray(file: &Path) -> Result<Mat> {
    let bytes = std::fs::read(file).with_context(|| format!("cannot read {}", file.display()))?;
    let buffer = Vector::<u8>::from_slice(&bytes);
    let gray = imgcodecs::imdecode(&buffer, imgcodecs::IMREAD_GRAYSCALE)
        .with_context(|| format!("{} cannot be decoded as an image", file.display()))?;
    if gray.empty() {
        bail!(
            "{} is not an image OpenCV can read (PNG, JPEG, BMP, TIFF, ...)",
            file.display()
        );
    }
    Ok(gray)
}

/// Calibrates from a live camera (OpenCV's videoio): looks at every frame, keeps a view when
/// the board is found, sharp, and somewhere new in the image, and shows the count as it goes.
/// Accepted views are saved to `save_dir` when given, to calibrate again from files.
#[cfg(feature = "video-file")]
pub fn calibrate_device(
    device: &str,
    wanted_views: usize,
    save_dir: Option<&Path>,
    options: &CalibrateOptions,
    progress: &mut dyn std::io::Write,
) -> Result<Calibration> {
    use opencv::videoio;
    validate_options(options)?;
    let finder = BoardFinder::new(options)?;
    let mut capture = videoio::VideoCapture::from_file(device, videoio::CAP_ANY)
        .with_context(|| format!("cannot open camera {device}"))?;
    if !capture
        .is_opened()
        .context("asking whether the camera opened")?
    {
        bail!("cannot open camera {device} (is it plugged in, and is it yours to read?)");
    }
    if let Some(dir) = save_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let mut views = Views::new();
    let (mut frame, mut gray) = (Mat::default(), Mat::default());
    let mut centres: Vec<(f32, f32)> = Vec::new();
    let mut frames = 0u64;
    /// Frames with nothing new before giving up.
    const MAX_IDLE_FRAMES: u64 = 20_000;
    let mut idle = 0u64;
    while views.used.len() < wanted_views {
        if !capture.read(&mut frame).context("reading a camera frame")? || frame.empty() {
            bail!(
                "camera {device} stopped after {frames} frames with {} of {wanted_views} views",
                views.used.len()
            );
        }
        frames += 1;
        idle += 1;
        if idle > MAX_IDLE_FRAMES {
            bail!("no new view of the board in {MAX_IDLE_FRAMES} frames: move it around the image");
        }
        if frame.channels() == 1 {
            gray = frame.clone();
        } else {
            imgproc::cvt_color_def(&frame, &mut gray, imgproc::COLOR_BGR2GRAY)
                .context("converting the frame to gray")?;
        }
        // Searched once: a board that is somewhere new is kept as found.
        let Ok(found) = finder.find(&gray, options)? else {
            continue;
        };
        // Somewhere new: the board's centre at least a tenth of the width from every view so far.
        let n = found.corners.len().max(1) as f32;
        let centre = found
            .corners
            .iter()
            .fold((0.0, 0.0), |(x, y), p| (x + p.x / n, y + p.y / n));
        let min_move = gray.cols() as f32 / 10.0;
        if centres
            .iter()
            .any(|c| (c.0 - centre.0).hypot(c.1 - centre.1) < min_move)
        {
            continue;
        }
        let name = format!("frame{frames:06}");
        if let Some(dir) = save_dir {
            let path = dir.join(format!("{name}.png"));
            let ok = imgcodecs::imwrite_def(&path, &gray)
                .with_context(|| format!("cannot write {}", path.display()))?;
            if !ok {
                bail!("cannot write {}", path.display());
            }
        }
        views.check_size(&name, &gray)?;
        if views.record(&name, Ok(found)) {
            centres.push(centre);
            idle = 0;
            write!(
                progress,
                "\raccepted {}/{wanted_views} views ({frames} frames); move the board somewhere new",
                views.used.len()
            )?;
            progress.flush()?;
        }
    }
    writeln!(progress)?;
    views.calibrate(options)
}

impl Calibration {
    /// `base` with this calibration's size, intrinsics and distortion (and an hfov_rad that
    /// agrees with fx, for readers that look only at it).
    pub fn camera_model(&self, base: &msgs::CameraModel) -> msgs::CameraModel {
        msgs::CameraModel {
            width_px: self.width_px,
            height_px: self.height_px,
            hfov_rad: 2.0 * (self.width_px as f64 / 2.0 / self.fx).atan(),
            fx_px: Some(self.fx),
            fy_px: Some(self.fy),
            cx_px: Some(self.cx),
            cy_px: Some(self.cy),
            distortion: self.distortion,
            ..*base
        }
    }

    /// The `[camera]` section of a config file, with a comment saying where it came from.
    pub fn camera_toml(&self) -> String {
        let d = self.distortion;
        format!(
            "# touchdown calibrate: {} views of a {} {} ({} m squares), RMS {:.3} px,\n\
             # {:.0} % of the image covered. Merge into your config; keep rate_hz and the mount.\n\
             [camera]\n\
             width_px = {}\n\
             height_px = {}\n\
             hfov_rad = {:.6}\n\
             fx_px = {:.4}\n\
             fy_px = {:.4}\n\
             cx_px = {:.4}\n\
             cy_px = {:.4}\n\
             distortion = [{:.8}, {:.8}, {:.8}, {:.8}, {:.8}]\n",
            self.views_used,
            self.board,
            self.kind.describe(),
            self.square_m,
            self.rms_px,
            100.0 * self.coverage,
            self.width_px,
            self.height_px,
            2.0 * (self.width_px as f64 / 2.0 / self.fx).atan(),
            self.fx,
            self.fy,
            self.cx,
            self.cy,
            d[0],
            d[1],
            d[2],
            d[3],
            d[4],
        )
    }

    /// The human report: per view, rejections, coverage.
    pub fn write_report(&self, out: &mut dyn std::io::Write) -> std::io::Result<()> {
        writeln!(
            out,
            "{} views used, {} rejected; RMS reprojection error {:.3} px",
            self.views_used, self.views_rejected, self.rms_px
        )?;
        for v in &self.used {
            writeln!(
                out,
                "  used      {}: {:.3} px RMS, edges {:.1} px",
                v.file, v.rms_px, v.edge_px
            )?;
        }
        for r in &self.rejected {
            writeln!(out, "  rejected  {}: {}", r.file, r.reason)?;
        }
        writeln!(
            out,
            "coverage: {:.0} % of the image has board corners in it",
            100.0 * self.coverage
        )?;
        for row in &self.coverage_map {
            writeln!(out, "  {row}")?;
        }
        if self.coverage < 0.6 {
            writeln!(
                out,
                "warning: the views leave much of the image uncovered ('.'); the distortion is \
                 extrapolated there. Add views with the board in those parts."
            )?;
        }
        Ok(())
    }

    /// The `--json` line.
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "distortion": self.distortion,
            "rms_px": self.rms_px,
            "views_used": self.views_used,
            "views_rejected": self.views_rejected,
            "width_px": self.width_px,
            "height_px": self.height_px,
            "coverage": self.coverage,
            "used": self.used,
            "rejected": self.rejected,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn board_sizes_parse_and_refuse_what_cannot_work() {
        assert_eq!(
            "9x6".parse::<BoardSize>(),
            Ok(BoardSize {
                columns: 9,
                rows: 6
            })
        );
        assert!(
            "9".parse::<BoardSize>()
                .unwrap_err()
                .contains("COLUMNSxROWS")
        );
        assert!("7x7".parse::<BoardSize>().unwrap_err().contains("square"));
        assert!("1x6".parse::<BoardSize>().unwrap_err().contains("2x2"));
        assert!(
            "9xa"
                .parse::<BoardSize>()
                .unwrap_err()
                .contains("whole number")
        );
    }

    #[test]
    fn coverage_counts_the_cells_with_corners() {
        let mut views = Vector::<Vector<Point2f>>::new();
        // One corner in the top-left cell, one in the bottom-right: 2 of 8 × 6 cells.
        views.push(Vector::from_iter([
            Point2f::new(5.0, 5.0),
            Point2f::new(635.0, 475.0),
        ]));
        let (fraction, map) = coverage(&views, 640, 480);
        assert_eq!(map.len(), 6);
        assert_eq!(map[0], "#.......");
        assert_eq!(map[5], ".......#");
        assert!((fraction - 2.0 / 48.0).abs() < 1e-12);
    }

    #[test]
    fn globs_expand_in_order_and_an_empty_one_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["b.png", "a.png", "c.txt"] {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        let pattern = format!("{}/*.png", dir.path().display());
        let files = expand_inputs(&[pattern]).unwrap();
        let names: Vec<_> = files
            .iter()
            .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["a.png", "b.png"]);
        let none = format!("{}/*.jpg", dir.path().display());
        assert!(format!("{:#}", expand_inputs(&[none]).unwrap_err()).contains("matches no files"));
    }
}
