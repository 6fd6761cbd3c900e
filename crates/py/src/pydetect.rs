//! `touchdown.Detector` and `touchdown.PadTracker`: the pipeline's first two stages on their own.

use std::path::PathBuf;
use std::sync::Mutex;

use detect::{Detector, DetectorConfig, DetectorKind, Frame, PadTemplate};
use msgs::{PadObservation, PixelFormat};
use numpy::prelude::*;
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods, dtype};
use pyo3::exceptions::{PyFileNotFoundError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use track::{PadTracker, TrackerConfig};

use crate::convert::{guard, py_to_json, to_py, type_name, value_error};

/// Finds the landing pad in camera frames: template features, matching and a RANSAC
/// homography, as the pipeline does.
///
/// ``template``: an image of the pad (its edges are the image's edges), or None for the
/// built-in pad (``touchdown pad`` prints it). ``kind``: ``sift`` (default), ``orb``,
/// ``brisk`` or ``akaze``. ``side_m``: the printed pad's side, metres.
#[pyclass(module = "touchdown._native", name = "Detector", frozen)]
#[derive(Debug)]
pub struct PyDetector {
    detector: Mutex<Detector>,
    last_miss: Mutex<Option<(String, String)>>,
    kind: DetectorKind,
}

/// A frame from a numpy array: uint8 (H, W) gray or (H, W, 3) RGB, copied tightly packed.
fn frame_of(frame: &Bound<'_, PyAny>) -> PyResult<(Vec<u8>, u32, u32, PixelFormat)> {
    let array = frame.cast::<PyUntypedArray>().map_err(|_| {
        PyTypeError::new_err(format!(
            "frame must be a numpy.ndarray of uint8, not {}",
            type_name(frame)
        ))
    })?;
    let py = frame.py();
    if !array.dtype().is_equiv_to(&dtype::<u8>(py)) {
        return Err(PyTypeError::new_err(format!(
            "frame dtype must be uint8, got {} (convert with frame.astype(numpy.uint8))",
            array.dtype()
        )));
    }
    let shape = array.shape().to_vec();
    let format = match shape.as_slice() {
        [_, _] => PixelFormat::Gray8,
        [_, _, 1] => PixelFormat::Gray8,
        [_, _, 3] => PixelFormat::Rgb8,
        _ => {
            return Err(PyValueError::new_err(format!(
                "frame shape {shape:?}: expected (H, W) gray or (H, W, 3) RGB"
            )));
        }
    };
    let (h, w) = (shape[0], shape[1]);
    if h < 16 || w < 16 || h > 16384 || w > 16384 {
        return Err(PyValueError::new_err(format!(
            "frame of {w}×{h} px: width and height must be within 16..=16384"
        )));
    }
    let typed = array.cast::<PyArrayDyn<u8>>()?;
    let ro = typed.readonly();
    let view = ro.as_array();
    // ndarray's slice exists only for C order; anything else (a crop, a transposed or
    // Fortran-ordered array) is gathered in C order.
    let pixels: Vec<u8> = match view.as_slice() {
        Some(s) => s.to_vec(),
        None => view.iter().copied().collect(),
    };
    Ok((pixels, w as u32, h as u32, format))
}

#[pymethods]
impl PyDetector {
    #[new]
    #[pyo3(signature = (template = None, kind = "sift", side_m = 0.9))]
    fn new(py: Python<'_>, template: Option<PathBuf>, kind: &str, side_m: f64) -> PyResult<Self> {
        guard(|| {
            let kind: DetectorKind = kind.parse().map_err(PyValueError::new_err)?;
            if !(side_m.is_finite() && side_m > 0.0) {
                return Err(PyValueError::new_err(format!(
                    "side_m = {side_m} must be a positive length"
                )));
            }
            let template = match template {
                Some(path) => {
                    if !path.is_file() {
                        return Err(PyFileNotFoundError::new_err(format!(
                            "no pad template {}",
                            path.display()
                        )));
                    }
                    PadTemplate::from_file(&path, side_m).map_err(value_error)?
                }
                None => PadTemplate::generated(config::GENERATED_TEMPLATE_PX, side_m)
                    .map_err(value_error)?,
            };
            let config = DetectorConfig {
                kind,
                ..DetectorConfig::default()
            };
            let detector = py
                .detach(|| Detector::new(&template, config))
                .map_err(value_error)?;
            Ok(Self {
                detector: Mutex::new(detector),
                last_miss: Mutex::new(None),
                kind,
            })
        })
    }

    /// Searches ``frame`` (numpy uint8, (H, W) gray or (H, W, 3) RGB) for the pad. Returns a
    /// dict (``centre_px``, ``corners_px`` TL/TR/BR/BL of the template, ``width_px``,
    /// ``height_px``, ``theta_deg``, ``inliers``, ``t_ns``) or None, and then
    /// :attr:`last_miss` says why. Raises TypeError for a wrong dtype or type, ValueError for
    /// a wrong shape.
    #[pyo3(signature = (frame, t_ns = 0))]
    fn detect<'py>(
        &self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        t_ns: u64,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        guard(|| {
            let (pixels, w, h, format) = frame_of(frame)?;
            let outcome = py.detach(|| {
                let frame = Frame::packed(&pixels, w, h, format).map_err(|e| e.to_string())?;
                let mut detector = self
                    .detector
                    .lock()
                    .map_err(|_| "the detector failed earlier".to_string())?;
                detector
                    .detect(&frame, t_ns)
                    .map(|d| d.outcome)
                    .map_err(|e| e.to_string())
            });
            let outcome = outcome.map_err(PyValueError::new_err)?;
            let mut last = self
                .last_miss
                .lock()
                .map_err(|_| PyRuntimeError::new_err("detector state poisoned"))?;
            match outcome {
                Ok(o) => {
                    *last = None;
                    Ok(Some(to_py(py, &o)?.cast_into::<PyDict>()?))
                }
                Err(miss) => {
                    *last = Some((miss.code().to_string(), miss.to_string()));
                    Ok(None)
                }
            }
        })
    }

    /// Why the last :meth:`detect` found nothing (a short code such as ``no_features``,
    /// ``too_few_matches``, ``appearance``), or None after a detection.
    #[getter]
    fn last_miss(&self) -> Option<String> {
        self.last_miss
            .lock()
            .ok()
            .and_then(|m| m.as_ref().map(|(code, _)| code.clone()))
    }

    /// The last miss in words, with its numbers (None after a detection).
    #[getter]
    fn last_miss_detail(&self) -> Option<String> {
        self.last_miss
            .lock()
            .ok()
            .and_then(|m| m.as_ref().map(|(_, text)| text.clone()))
    }

    /// The feature detector: ``sift``, ``orb``, ``brisk`` or ``akaze``.
    #[getter]
    fn kind(&self) -> &'static str {
        self.kind.name()
    }

    /// Features found in the template.
    #[getter]
    fn template_keypoints(&self) -> usize {
        self.detector
            .lock()
            .map(|d| d.template_keypoints())
            .unwrap_or(0)
    }

    fn __repr__(&self) -> String {
        format!(
            "Detector(kind={:?}, template_keypoints={})",
            self.kind.name(),
            self.template_keypoints()
        )
    }
}

/// The paper's 10-state Kalman tracker of the pad in the image: predict every frame, correct
/// on a detection.
///
/// ``preset``: ``paper`` (the original P0, Q, R) or ``responsive`` (noise matched to this
/// detector).
#[pyclass(module = "touchdown._native", name = "PadTracker", frozen)]
#[derive(Debug)]
pub struct PyPadTracker {
    tracker: Mutex<PadTracker>,
}

/// An observation from a dict: ``centre_px``, ``width_px``, ``height_px``, ``theta_deg``
/// required; ``corners_px``, ``inliers``, ``t_ns`` optional.
fn observation_of(obj: &Bound<'_, PyAny>, t_ns: u64) -> PyResult<PadObservation> {
    let mut value = py_to_json(obj, "observation")?;
    let Some(map) = value.as_object_mut() else {
        return Err(PyTypeError::new_err(format!(
            "observation must be a dict (as Detector.detect returns) or None, not {}",
            type_name(obj)
        )));
    };
    map.entry("t_ns").or_insert(serde_json::Value::from(t_ns));
    map.entry("inliers").or_insert(serde_json::Value::from(0));
    map.entry("corners_px").or_insert(serde_json::json!([
        [0.0, 0.0],
        [0.0, 0.0],
        [0.0, 0.0],
        [0.0, 0.0]
    ]));
    serde_json::from_value(value).map_err(|e| PyValueError::new_err(format!("observation: {e}")))
}

#[pymethods]
impl PyPadTracker {
    #[new]
    #[pyo3(signature = (preset = "paper"))]
    fn new(preset: &str) -> PyResult<Self> {
        guard(|| {
            let preset: track::Preset = serde_json::from_value(serde_json::Value::String(
                preset.to_string(),
            ))
            .map_err(|_| {
                PyValueError::new_err(format!(
                    "unknown tracker preset {preset:?}; expected paper or responsive"
                ))
            })?;
            let tracker = PadTracker::new(TrackerConfig {
                preset,
                ..TrackerConfig::default()
            })
            .map_err(value_error)?;
            Ok(Self {
                tracker: Mutex::new(tracker),
            })
        })
    }

    /// One frame taken at ``t_ns`` with its detection (a dict as :meth:`Detector.detect`
    /// returns, or None). Returns the estimate: ``status`` (uninitialised, locked, coasting,
    /// lost), ``centre_px``, ``width_px``, ``height_px``, ``theta_deg``, ``velocity``,
    /// ``covariance_diag``, ``since_detection_ns``, ``nis``, ``t_ns``.
    #[pyo3(signature = (t_ns, observation = None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        t_ns: i128,
        observation: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        guard(|| {
            let t_ns = u64::try_from(t_ns).map_err(|_| {
                PyValueError::new_err(format!("t_ns must be within 0..2**64, got {t_ns}"))
            })?;
            let observation = match observation.filter(|o| !o.is_none()) {
                Some(o) => Some(observation_of(o, t_ns)?),
                None => None,
            };
            let state = self
                .tracker
                .lock()
                .map_err(|_| PyRuntimeError::new_err("tracker state poisoned"))?
                .step(t_ns, observation.as_ref());
            to_py(py, &state)?.cast_into::<PyDict>().map_err(Into::into)
        })
    }

    /// Forgets the track, as if new.
    fn reset(&self) -> PyResult<()> {
        self.tracker
            .lock()
            .map_err(|_| PyRuntimeError::new_err("tracker state poisoned"))?
            .reset();
        Ok(())
    }

    fn __repr__(&self) -> String {
        let preset = self
            .tracker
            .lock()
            .map(|t| format!("{:?}", t.config().preset).to_lowercase())
            .unwrap_or_default();
        format!("PadTracker(preset={preset:?})")
    }
}
