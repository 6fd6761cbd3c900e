//! `touchdown.simulate`, `touchdown.campaign`, `touchdown.campaign_stats`.

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use config::{Config, LoadedConfig};
use flight::stats::{mean_std, percentile};
use flight::{RunLog, StopToken};
use harness::Summary;
use harness::campaign::EpisodeRow;
use harness::episode::{self, FrameSample};
use harness::pool::{self, Outcome, PoolOptions};
use msgs::{Command, TrackStatus};
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::exceptions::{PyFileNotFoundError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyInt, PyList, PyString};

use crate::convert::{anyhow_error, guard, py_to_toml, to_py, type_name};

/// Where a config comes from: its TOML text, a name for errors, its file.
#[derive(Debug, Clone)]
pub struct ConfigSource {
    pub text: String,
    pub origin: String,
    pub path: Option<PathBuf>,
}

/// `config=` of the Python API: None (the built-in defaults), a path (str or os.PathLike), or
/// TOML text (a str with a newline in it).
pub fn config_source(config: Option<&Bound<'_, PyAny>>) -> PyResult<ConfigSource> {
    let Some(config) = config.filter(|c| !c.is_none()) else {
        let text = Config::default().to_toml().map_err(anyhow_error)?;
        return Ok(ConfigSource {
            text,
            origin: "<built-in defaults>".into(),
            path: None,
        });
    };
    if let Ok(s) = config.cast::<PyString>() {
        let s = s.to_cow()?;
        if s.contains('\n') {
            return Ok(ConfigSource {
                text: s.into_owned(),
                origin: "<config text>".into(),
                path: None,
            });
        }
    }
    let path: PathBuf = config.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "config must be a path (str or os.PathLike), TOML text or None, not {}",
            type_name(config)
        ))
    })?;
    let text = std::fs::read_to_string(&path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            PyFileNotFoundError::new_err(format!("no config file {}", path.display()))
        } else {
            PyValueError::new_err(format!("cannot read config {}: {e}", path.display()))
        }
    })?;
    Ok(ConfigSource {
        text,
        origin: path.display().to_string(),
        path: Some(path),
    })
}

/// `control__pid_x__kp` or `control.pid_x.kp` → `control.pid_x.kp`.
fn dotted(key: &str) -> PyResult<String> {
    let d = key.replace("__", ".");
    if d.split('.').any(str::is_empty) {
        return Err(PyValueError::new_err(format!(
            "override {key:?}: not a dotted config key like control.pid_x.kp (or control__pid_x__kp)"
        )));
    }
    Ok(d)
}

/// Sets (or with None removes) `key` in a TOML document.
fn set_key(doc: &mut toml::Table, key: &str, value: Option<toml::Value>) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    let Some((last, parents)) = parts.split_last() else {
        return Err("empty key".into());
    };
    let mut table = doc;
    for (k, p) in parents.iter().enumerate() {
        let entry = table
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        match entry {
            toml::Value::Table(inner) => table = inner,
            other => {
                return Err(format!(
                    "{} is a {} in the config, not a section",
                    parts[..=k].join("."),
                    other.type_str()
                ));
            }
        }
    }
    match value {
        Some(v) => {
            table.insert(last.to_string(), v);
        }
        None => {
            table.remove(*last);
        }
    }
    Ok(())
}

/// Integers → floats, for a float field given as `1` rather than `1.0`.
fn floated(v: &toml::Value) -> Option<toml::Value> {
    match v {
        toml::Value::Integer(i) => Some(toml::Value::Float(*i as f64)),
        toml::Value::Array(a) => {
            let any = a.iter().any(|x| floated(x).is_some());
            any.then(|| {
                toml::Value::Array(a.iter().map(|x| floated(x).unwrap_or(x.clone())).collect())
            })
        }
        _ => None,
    }
}

/// The config of `source` with `overrides` (given key, value) applied, each checked as it is
/// applied so that an error names the override that caused it.
pub fn build_config(
    source: &ConfigSource,
    overrides: &[(String, Bound<'_, PyAny>)],
) -> PyResult<LoadedConfig> {
    let parse = |text: &str| Config::from_toml(text, &source.origin);
    let mut config = parse(&source.text).map_err(anyhow_error)?;
    if !overrides.is_empty() {
        let mut doc: toml::Table = toml::from_str(&source.text)
            .map_err(|e| PyValueError::new_err(format!("config {}: {e}", source.origin)))?;
        for (given, value) in overrides {
            let key = dotted(given)?;
            let value = if value.is_none() {
                None
            } else {
                Some(py_to_toml(value, &format!("override {given}"))?)
            };
            let shown = value
                .as_ref()
                .map(|v| v.to_string())
                .unwrap_or_else(|| "None (the default)".into());
            let attempt =
                |doc: &mut toml::Table, v: Option<toml::Value>| -> Result<Config, String> {
                    set_key(doc, &key, v)?;
                    let text = toml::to_string(doc).map_err(|e| e.to_string())?;
                    parse(&text).map_err(|e| format!("{e:#}").trim_end().to_string())
                };
            let mut trial = doc.clone();
            match attempt(&mut trial, value.clone()) {
                Ok(c) => {
                    config = c;
                    doc = trial;
                }
                Err(first) => {
                    // `kp = 1` where a float is wanted: TOML is strict, Python is not.
                    let mut retry = doc.clone();
                    match value.as_ref().and_then(floated) {
                        Some(f) if attempt(&mut retry, Some(f.clone())).is_ok() => {
                            config = parse(
                                &toml::to_string(&retry)
                                    .map_err(|e| PyValueError::new_err(e.to_string()))?,
                            )
                            .map_err(anyhow_error)?;
                            doc = retry;
                        }
                        _ => {
                            return Err(PyValueError::new_err(format!(
                                "override {key} = {shown} (given as {given:?}): {first}"
                            )));
                        }
                    }
                }
            }
        }
    }
    Ok(LoadedConfig {
        config,
        path: source.path.clone(),
    })
}

/// Per-frame time series of a simulated landing.
#[derive(Debug, Default)]
pub struct Series {
    t_s: Vec<f64>,
    phase: Vec<String>,
    north_m: Vec<f64>,
    east_m: Vec<f64>,
    down_m: Vec<f64>,
    height_m: Vec<f64>,
    height_fcu_m: Vec<f64>,
    yaw_rad: Vec<f64>,
    roll_rad: Vec<f64>,
    pitch_rad: Vec<f64>,
    vn_mps: Vec<f64>,
    ve_mps: Vec<f64>,
    vd_mps: Vec<f64>,
    pad_north_m: Vec<f64>,
    pad_east_m: Vec<f64>,
    in_view: Vec<bool>,
    true_x_px: Vec<f64>,
    true_y_px: Vec<f64>,
    detected: Vec<bool>,
    marker_seen: Vec<bool>,
    detect_x_px: Vec<f64>,
    detect_y_px: Vec<f64>,
    track_status: Vec<String>,
    track_x_px: Vec<f64>,
    track_y_px: Vec<f64>,
    command: Vec<String>,
    cmd_vx_mps: Vec<f64>,
    cmd_vy_mps: Vec<f64>,
    cmd_vz_mps: Vec<f64>,
    cmd_yaw_rate_radps: Vec<f64>,
}

/// serde's name of an enum value (`descend`, `locked`).
fn serde_name<T: serde::Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        _ => String::new(),
    }
}

impl Series {
    fn push(&mut self, s: &FrameSample<'_>) {
        let t = s.truth;
        let r = s.result;
        self.t_s.push(s.progress.t_s);
        self.phase.push(serde_name(&r.phase));
        self.north_m.push(t.position_ned_m[0]);
        self.east_m.push(t.position_ned_m[1]);
        self.down_m.push(t.position_ned_m[2]);
        self.height_m.push(s.progress.height_m);
        self.height_fcu_m
            .push(s.input.telemetry.height_m.unwrap_or(f64::NAN));
        self.yaw_rad.push(t.yaw_rad);
        self.roll_rad.push(t.roll_rad);
        self.pitch_rad.push(t.pitch_rad);
        self.vn_mps.push(t.velocity_ned_mps[0]);
        self.ve_mps.push(t.velocity_ned_mps[1]);
        self.vd_mps.push(t.velocity_ned_mps[2]);
        self.pad_north_m.push(t.pad_centre_ned_m[0]);
        self.pad_east_m.push(t.pad_centre_ned_m[1]);
        self.in_view.push(t.in_view);
        self.true_x_px.push(t.centre_px[0]);
        self.true_y_px.push(t.centre_px[1]);
        let detected = r.observation.map(|o| o.centre_px);
        self.detected.push(detected.is_some());
        self.marker_seen
            .push(r.marker.as_ref().is_some_and(|m| m.observation.is_some()));
        self.detect_x_px
            .push(detected.map(|c| c[0]).unwrap_or(f64::NAN));
        self.detect_y_px
            .push(detected.map(|c| c[1]).unwrap_or(f64::NAN));
        self.track_status.push(serde_name(&r.track.status));
        let tracked = matches!(r.track.status, TrackStatus::Locked | TrackStatus::Coasting);
        self.track_x_px.push(if tracked {
            r.track.centre_px[0]
        } else {
            f64::NAN
        });
        self.track_y_px.push(if tracked {
            r.track.centre_px[1]
        } else {
            f64::NAN
        });
        let kind = match r.command {
            Command::None => "none",
            Command::Velocity(_) => "velocity",
            Command::Land => "land",
            Command::Hold => "hold",
            Command::ReturnToLaunch => "return_to_launch",
        };
        self.command.push(kind.into());
        let v = match r.command {
            Command::Velocity(v) => [v.vx_mps, v.vy_mps, v.vz_mps, v.yaw_rate_radps],
            _ => [f64::NAN; 4],
        };
        self.cmd_vx_mps.push(v[0]);
        self.cmd_vy_mps.push(v[1]);
        self.cmd_vz_mps.push(v[2]);
        self.cmd_yaw_rate_radps.push(v[3]);
    }

    fn into_py<'py>(self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        macro_rules! arrays {
            ($($name:ident),*) => {$(
                d.set_item(stringify!($name), PyArray1::from_vec(py, self.$name))?;
            )*};
        }
        macro_rules! strings {
            ($($name:ident),*) => {$(
                d.set_item(stringify!($name), PyList::new(py, self.$name)?)?;
            )*};
        }
        arrays!(t_s);
        strings!(phase);
        arrays!(
            north_m,
            east_m,
            down_m,
            height_m,
            height_fcu_m,
            yaw_rad,
            roll_rad,
            pitch_rad,
            vn_mps,
            ve_mps,
            vd_mps,
            pad_north_m,
            pad_east_m
        );
        arrays!(in_view);
        arrays!(
            true_x_px,
            true_y_px,
            detected,
            marker_seen,
            detect_x_px,
            detect_y_px
        );
        strings!(track_status);
        arrays!(track_x_px, track_y_px);
        strings!(command);
        arrays!(cmd_vx_mps, cmd_vy_mps, cmd_vz_mps, cmd_yaw_rate_radps);
        Ok(d)
    }
}

/// One landing, as `touchdown sim` runs it (same episode, same log), with an optional series
/// and a `stop` that is asked after every frame.
pub fn run_episode(
    loaded: &LoadedConfig,
    seed: u64,
    log_path: Option<&Path>,
    mut series: Option<&mut Series>,
    stop: &mut dyn FnMut() -> bool,
) -> anyhow::Result<Summary> {
    let episode = loaded.config.scenario.sample(seed);
    let start = Instant::now();
    let mut log = match log_path {
        Some(path) => Some(RunLog::create(
            path,
            &loaded.config,
            "sim",
            Some(seed),
            None,
        )?),
        None => None,
    };
    let mut summary = episode::run_observed(
        &loaded.config,
        &loaded.base_dir(),
        &episode,
        log.as_mut(),
        &StopToken::new(),
        |sample| {
            if let Some(s) = series.as_deref_mut() {
                s.push(sample);
            }
            if stop() {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        },
    )?;
    summary.wall_s = start.elapsed().as_secs_f64();
    if let Some(log) = log {
        summary.log = Some(log.finish(&summary)?);
    }
    Ok(summary)
}

/// The result of :func:`simulate`.
#[pyclass(module = "touchdown._native", name = "SimResult", frozen)]
#[derive(Debug)]
pub struct PySimResult {
    summary: Py<PyDict>,
    series: Py<PyDict>,
    log_path: Option<PathBuf>,
}

#[pymethods]
impl PySimResult {
    /// The episode's summary, as ``touchdown sim --json`` prints it (``landed``, ``reason``,
    /// ``time_s``, ``error_m``, …, ``phases``, ``wall_s``); non-finite numbers are None.
    #[getter]
    fn summary(&self, py: Python<'_>) -> Py<PyDict> {
        self.summary.clone_ref(py)
    }

    /// Per-frame time series, one value per camera frame: numpy float64 arrays (NaN where a
    /// value does not exist, e.g. ``detect_x_px`` without a detection) and lists of str
    /// (``phase``, ``track_status``, ``command``).
    #[getter]
    fn series(&self, py: Python<'_>) -> Py<PyDict> {
        self.series.clone_ref(py)
    }

    /// The MCAP log written (when ``log=`` was given).
    #[getter]
    fn log_path(&self) -> Option<PathBuf> {
        self.log_path.clone()
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        let s = self.summary.bind(py);
        let get = |k: &str| {
            s.get_item(k)
                .ok()
                .flatten()
                .and_then(|v| v.repr().ok().map(|r| r.to_string()))
                .unwrap_or_default()
        };
        format!(
            "SimResult(seed={}, landed={}, time_s={}, error_m={})",
            get("seed"),
            get("landed"),
            get("time_s"),
            get("error_m")
        )
    }
}

fn seed_of(seed: i128, what: &str) -> PyResult<u64> {
    u64::try_from(seed)
        .map_err(|_| PyValueError::new_err(format!("{what} must be within 0..2**64, got {seed}")))
}

fn overrides_of<'py>(d: Option<&Bound<'py, PyDict>>) -> PyResult<Vec<(String, Bound<'py, PyAny>)>> {
    let mut out = Vec::new();
    if let Some(d) = d {
        for (k, v) in d.iter() {
            let key: String = k.extract().map_err(|_| {
                PyTypeError::new_err(format!("override keys must be str, got {}", type_name(&k)))
            })?;
            out.push((key, v));
        }
    }
    Ok(out)
}

/// Flies one simulated landing in lockstep (deterministic for a seed) and returns its summary
/// and per-frame time series.
///
/// ``config``: a TOML file (str or os.PathLike), TOML text, or None for the built-in defaults.
/// ``overrides``: config keys with dots or double underscores, e.g.
/// ``simulate(seed=3, control__pid_x__kp=0.5)`` or
/// ``simulate(seed=3, **{"control.pid_x.kp": 0.5})``; None restores a key's default. Each is
/// applied to the TOML document and checked: an unknown key or a bad value raises ValueError
/// naming it. ``log``: write the run's MCAP log there.
///
/// Releases the GIL while it runs; Ctrl-C stops it within a frame (KeyboardInterrupt).
#[pyfunction]
#[pyo3(signature = (config = None, seed = 0, *, log = None, **overrides))]
pub fn simulate(
    py: Python<'_>,
    config: Option<&Bound<'_, PyAny>>,
    seed: i128,
    log: Option<PathBuf>,
    overrides: Option<&Bound<'_, PyDict>>,
) -> PyResult<PySimResult> {
    guard(|| {
        let seed = seed_of(seed, "seed")?;
        let source = config_source(config)?;
        let loaded = build_config(&source, &overrides_of(overrides)?)?;
        let mut series = Series::default();
        let mut interrupted: Option<PyErr> = None;
        let result = py.detach(|| {
            run_episode(
                &loaded,
                seed,
                log.as_deref(),
                Some(&mut series),
                &mut || match Python::attach(|py| py.check_signals()) {
                    Ok(()) => false,
                    Err(e) => {
                        interrupted = Some(e);
                        true
                    }
                },
            )
        });
        if let Some(e) = interrupted {
            return Err(e);
        }
        let summary = result.map_err(anyhow_error)?;
        let log_path = summary.log.clone();
        let summary_py = to_py(py, &summary)?.cast_into::<PyDict>()?;
        Ok(PySimResult {
            summary: summary_py.unbind(),
            series: series.into_py(py)?.unbind(),
            log_path,
        })
    })
}

/// The campaign table's columns.
const FLOAT_COLUMNS: [&str; 9] = [
    "time_s",
    "error_x_m",
    "error_y_m",
    "error_m",
    "heading_error_deg",
    "centroid_rmse_px",
    "detection_rmse_px",
    "detection_rate",
    "touchdown_speed_over_pad_mps",
];

fn table<'py>(py: Python<'py>, rows: &[EpisodeRow]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let ints = |f: fn(&EpisodeRow) -> u64| rows.iter().map(|s| f(s) as i64).collect::<Vec<_>>();
    let floats = |f: fn(&EpisodeRow) -> f64| rows.iter().map(f).collect::<Vec<_>>();
    d.set_item("seed", PyArray1::from_vec(py, ints(|s| s.seed)))?;
    d.set_item(
        "landed",
        PyArray1::from_vec(py, rows.iter().map(|s| s.landed).collect::<Vec<_>>()),
    )?;
    // Reasons repeat ("landed", "timed out"): one str object each, not one per row.
    let mut interned: HashMap<&str, Bound<'py, PyString>> = HashMap::new();
    let reasons = PyList::empty(py);
    for row in rows {
        let reason = interned
            .entry(row.reason.as_str())
            .or_insert_with(|| PyString::new(py, &row.reason));
        reasons.append(reason.clone())?;
    }
    d.set_item("reason", reasons)?;
    let getters: [fn(&EpisodeRow) -> f64; 9] = [
        |s| s.time_s,
        |s| s.error_x_m,
        |s| s.error_y_m,
        |s| s.error_m,
        |s| s.heading_error_deg,
        |s| s.centroid_rmse_px,
        |s| s.detection_rmse_px,
        |s| s.detection_rate,
        |s| s.touchdown_speed_over_pad_mps,
    ];
    for (name, f) in FLOAT_COLUMNS.iter().zip(getters) {
        d.set_item(*name, PyArray1::from_vec(py, floats(f)))?;
    }
    d.set_item("frames", PyArray1::from_vec(py, ints(|s| s.frames)))?;
    Ok(d)
}

/// The most episodes :func:`campaign` runs in one call. It returns every row in memory (about
/// 150 bytes an episode in Rust while it runs, then about 100 in numpy: some 2.5 GB at the
/// limit); `touchdown campaign` streams rows to a CSV in bounded memory for more.
pub const MAX_CAMPAIGN_EPISODES: usize = 10_000_000;

/// Runs ``episodes`` simulated landings with seeds ``seed``, ``seed + 1``, … on ``workers``
/// threads (default: all cores) and returns the campaign table: column name → numpy array
/// (``reason``: list of str), one row per episode in seed order, ready for
/// ``pandas.DataFrame(table)``. Columns: seed, landed, reason, time_s, error_x_m, error_y_m,
/// error_m, heading_error_deg, centroid_rmse_px, detection_rmse_px, detection_rate,
/// touchdown_speed_over_pad_mps (the horizontal speed over the pad's deck at the first contact;
/// NaN when not landed), frames.
///
/// Each episode equals ``simulate(config, seed, **overrides).summary``. An episode that fails
/// to run is a row with reason ``error: …`` and NaN numbers, as ``touchdown campaign`` records
/// it. At most 10,000,000 episodes (ValueError beyond: the table is held in memory; use
/// ``touchdown campaign`` for more). Releases the GIL; Ctrl-C stops every worker within a
/// frame (KeyboardInterrupt).
#[pyfunction]
#[pyo3(signature = (episodes, seed = 1, overrides = None, workers = None, config = None))]
pub fn campaign<'py>(
    py: Python<'py>,
    episodes: &Bound<'py, PyAny>,
    seed: i128,
    overrides: Option<&Bound<'py, PyDict>>,
    workers: Option<i64>,
    config: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    guard(|| {
        let given = episodes.str().map(|s| s.to_string()).unwrap_or_default();
        let episodes: i128 = match episodes.extract::<i128>() {
            Ok(n) => n,
            // An int beyond 128 bits is only too large (or too small): say which, below.
            Err(_) if episodes.is_instance_of::<PyInt>() => {
                if episodes.lt(0)? {
                    -1
                } else {
                    i128::MAX
                }
            }
            Err(_) => {
                return Err(PyTypeError::new_err(format!(
                    "episodes must be an int, not {}",
                    type_name(episodes)
                )));
            }
        };
        let episodes = usize::try_from(episodes)
            .ok()
            .filter(|n| *n <= MAX_CAMPAIGN_EPISODES)
            .ok_or_else(|| {
                if episodes < 0 {
                    PyValueError::new_err(format!("episodes must be ≥ 0, got {given}"))
                } else {
                    PyValueError::new_err(format!(
                        "episodes = {given} is more than campaign() runs at once \
                         ({MAX_CAMPAIGN_EPISODES}): it returns every episode's row in memory \
                         (about 250 bytes each, 2.5 GB at the limit). Split it into several \
                         calls with other seeds, or run `touchdown campaign --episodes N`, \
                         which streams rows to a CSV in bounded memory"
                    ))
                }
            })?;
        let seed = seed_of(seed, "seed")?;
        let workers = match workers {
            None => std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
            Some(w) if w >= 1 => usize::try_from(w).unwrap_or(usize::MAX),
            Some(w) => {
                return Err(PyValueError::new_err(format!(
                    "workers must be ≥ 1, got {w}"
                )));
            }
        };
        let source = config_source(config)?;
        let loaded = build_config(&source, &overrides_of(overrides)?)?;
        let rows = run_campaign(py, &loaded, episodes, seed, workers)?;
        table(py, &rows)
    })
}

/// The campaign on the harness's worker pool; this thread watches for Ctrl-C meanwhile.
fn run_campaign(
    py: Python<'_>,
    loaded: &LoadedConfig,
    episodes: usize,
    seed: u64,
    workers: usize,
) -> PyResult<Vec<EpisodeRow>> {
    let stop = StopToken::new();
    let workers = workers.clamp(1, episodes.max(1));
    let mut rows: Vec<EpisodeRow> = Vec::new();
    let mut interrupted: Option<PyErr> = None;
    // Each worker runs its own pipeline; OpenCV's own threads would only fight them (as
    // `touchdown campaign` does). Restored afterwards.
    let threads_before = opencv::core::get_num_threads().unwrap_or(-1);
    if workers > 1 {
        let _ = opencv::core::set_num_threads(1);
    }
    let job = {
        let (loaded, stop) = (loaded.clone(), stop.clone());
        move |i: usize| {
            let episode_seed = seed.wrapping_add(i as u64);
            let ran = run_episode(&loaded, episode_seed, None, None, &mut || stop.is_stopped());
            match ran {
                Ok(s) => s,
                Err(e) => Summary::failed(episode_seed, &format!("{e:#}")),
            }
        }
    };
    let options = PoolOptions {
        workers,
        jobs: episodes,
        reorder_window: episodes.max(1),
        abandon_after: None,
    };
    let ran = py.detach(|| {
        pool::run(
            options,
            &stop,
            job,
            |i, outcome| {
                // A panic is that episode's failure: it must not cross into Python.
                let s = match outcome {
                    Outcome::Done(s) => s,
                    Outcome::Panicked(what) => {
                        Summary::failed(seed.wrapping_add(i as u64), &format!("panicked: {what}"))
                    }
                };
                if !stop.is_stopped() {
                    rows.push(EpisodeRow::from(&s));
                }
            },
            || {
                if interrupted.is_none()
                    && let Err(e) = Python::attach(|py| py.check_signals())
                {
                    interrupted = Some(e);
                    stop.stop();
                }
            },
        )
    });
    if threads_before >= 0 && workers > 1 {
        let _ = opencv::core::set_num_threads(threads_before);
    }
    if let Some(e) = interrupted {
        return Err(e);
    }
    let end =
        ran.map_err(|e| PyValueError::new_err(format!("cannot start a campaign worker: {e}")))?;
    if rows.len() < episodes {
        return Err(PyValueError::new_err(format!(
            "episode {} did not run ({} of {episodes} finished)",
            rows.len(),
            end.finished
        )));
    }
    Ok(rows)
}

fn column<'py, T: numpy::Element + Clone>(
    table: &Bound<'py, PyAny>,
    name: &str,
    dtype: &str,
) -> PyResult<Vec<T>> {
    let py = table.py();
    let value = table
        .get_item(name)
        .map_err(|_| PyValueError::new_err(format!("campaign table has no column {name:?}")))?;
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", dtype)?;
    let array = np.call_method("ascontiguousarray", (value,), Some(&kwargs))?;
    let array: PyReadonlyArray1<'py, T> = array
        .extract()
        .map_err(|e| PyValueError::new_err(format!("campaign table column {name:?}: {e}")))?;
    Ok(array.as_array().to_vec())
}

/// Table III of the paper for a campaign table (from :func:`campaign`, a dict of columns or a
/// pandas DataFrame), computed exactly as ``touchdown campaign`` does: means and population
/// standard deviations over the episodes that landed, of the touchdown error (north, east,
/// total), the absolute heading error and the landing time, and the 95th percentile of the
/// total error (nearest rank). Keys: episodes, landed, success_rate, error_x_m_mean,
/// error_x_m_std, error_y_m_mean, error_y_m_std, error_m_mean, error_m_std, error_m_p95,
/// heading_error_deg_mean, heading_error_deg_std, time_s_mean, time_s_std.
#[pyfunction]
pub fn campaign_stats<'py>(table: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
    guard(|| {
        let py = table.py();
        let landed: Vec<bool> = column(table, "landed", "bool")?;
        let n = landed.len();
        let get = |name: &str| -> PyResult<Vec<f64>> {
            let v: Vec<f64> = column(table, name, "float64")?;
            if v.len() != n {
                return Err(PyValueError::new_err(format!(
                    "campaign table column {name:?} has {} rows, landed has {n}",
                    v.len()
                )));
            }
            Ok(v.into_iter()
                .zip(&landed)
                .filter(|(_, l)| **l)
                .map(|(x, _)| x)
                .collect())
        };
        let ex = get("error_x_m")?;
        let ey = get("error_y_m")?;
        let e = get("error_m")?;
        let h: Vec<f64> = get("heading_error_deg")?.iter().map(|x| x.abs()).collect();
        let t = get("time_s")?;
        let ok = landed.iter().filter(|l| **l).count();
        let d = PyDict::new(py);
        d.set_item("episodes", n)?;
        d.set_item("landed", ok)?;
        d.set_item("success_rate", ok as f64 / n.max(1) as f64)?;
        for (name, v) in [("error_x_m", &ex), ("error_y_m", &ey), ("error_m", &e)] {
            let (m, s) = mean_std(v);
            d.set_item(format!("{name}_mean"), m)?;
            d.set_item(format!("{name}_std"), s)?;
        }
        d.set_item("error_m_p95", percentile(&e, 95.0))?;
        let (hm, hs) = mean_std(&h);
        d.set_item("heading_error_deg_mean", hm)?;
        d.set_item("heading_error_deg_std", hs)?;
        let (tm, ts) = mean_std(&t);
        d.set_item("time_s_mean", tm)?;
        d.set_item("time_s_std", ts)?;
        Ok(d)
    })
}
