"""The paper's tables and figures from touchdown logs and campaigns.

Tables (pandas DataFrames when pandas is installed, otherwise dicts of lists):

- :func:`table_i`: detection vs Kalman error against the ground truth, per state
  (x, y, w, h, θ) and for the centre as a point, mean and std of the absolute error.
- :func:`table_ii`: the controller's RMSE per axis (centre x, y in px, heading in degrees),
  per phase and overall.
- :func:`table_iii`: touchdown errors (north, east, total, |heading|, time: mean and std over
  the landed episodes), the same numbers as ``touchdown campaign`` prints and as
  :func:`touchdown.campaign_stats` returns.

Figures (matplotlib, Agg backend; each returns the ``Figure`` and saves a PNG when given
``path=``): :func:`plot_states`, :func:`plot_error_violins`, :func:`plot_top_view`,
:func:`plot_altitude_velocity`.

A "log" is a path to an MCAP file, a :class:`touchdown.Log` (from :func:`touchdown.read_log`),
or a plain ``{topic: {column: array}}`` mapping. Several logs are a list of these; where a
function accepts groups (one row set per detector or controller), pass a dict
``{name: [log, ...]}``.

Ground truth of w, h and θ: the ``/sim/truth`` topic logs the pad's centre in the image, the
vehicle's pose and the pad's pose, not the pad's projected size and angle. They are derived
here by projecting the pad's corners through the logged camera model (the run's config:
``camera`` and ``pad.side_m``) exactly as the renderer does (:func:`truth_geometry`); the
projected centre reproduces the logged ``centre_px``. A log without a config gets NaN for
w, h and θ.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

try:  # Python ≥ 3.11
    import tomllib as _toml
except ImportError:  # pragma: no cover - Python 3.9/3.10
    try:
        import tomli as _toml  # type: ignore[no-redef]
    except ImportError:
        _toml = None  # type: ignore[assignment]

__all__ = [
    "table_i",
    "table_ii",
    "table_iii",
    "campaign_stats",
    "truth_geometry",
    "matched_errors",
    "plot_states",
    "plot_error_violins",
    "plot_top_view",
    "plot_altitude_velocity",
    "STATES",
]

#: Topics read here.
TOPIC_OBSERVATION = "/pipeline/observation"
TOPIC_TRACK = "/pipeline/track"
TOPIC_DETECTION = "/pipeline/detection"
TOPIC_COMMAND = "/pipeline/command"
TOPIC_INPUT = "/pipeline/input"
TOPIC_TRUTH = "/sim/truth"

#: The tracked states, in the tracker's order: (name, unit).
STATES: Tuple[Tuple[str, str], ...] = (
    ("x", "px"),
    ("y", "px"),
    ("w", "px"),
    ("h", "px"),
    ("theta", "deg"),
)

#: The paper's camera and pad: used only when a log carries no config.
_DEFAULT_CAMERA = {
    "width_px": 640,
    "height_px": 480,
    "hfov_rad": 2.0,
    "mount_yaw_deg": 0.0,
    "mount_offset_m": [0.0, 0.0],
}

LogLike = Any
Logs = Union[LogLike, Sequence[LogLike], Mapping[str, Sequence[LogLike]]]


# ---------------------------------------------------------------------------------------------
# Reading logs into columns


class _Columns:
    """One topic's columns, whichever way the reader flattened fixed-size arrays."""

    def __init__(self, columns: Mapping[str, Any], log_time_ns: Optional[np.ndarray] = None):
        self.columns = dict(columns)
        self._log_time_ns = log_time_ns

    def __len__(self) -> int:
        for v in self.columns.values():
            return len(v)
        return 0 if self._log_time_ns is None else len(self._log_time_ns)

    def has(self, name: str) -> bool:
        return self._find(name) is not None

    def _find(self, name: str) -> Optional[Any]:
        if name in self.columns:
            return self.columns[name]
        return None

    def num(self, name: str) -> np.ndarray:
        """A numeric column as float64 (NaN where missing); all NaN if absent."""
        v = self._find(name)
        if v is None:
            return np.full(len(self), np.nan)
        return _to_float(v)

    def vec(self, name: str, i: int) -> np.ndarray:
        """Component ``i`` of a fixed-size array field (``centre_px`` → x for ``i = 0``)."""
        v = self._find(name)
        if v is not None:
            a = np.asarray(v)
            if a.ndim >= 2:
                return _to_float(a.reshape(a.shape[0], -1)[:, i])
        for key in (f"{name}.{i}", f"{name}[{i}]", f"{name}_{i}"):
            if key in self.columns:
                return _to_float(self.columns[key])
        return np.full(len(self), np.nan)

    def text(self, name: str) -> List[Optional[str]]:
        v = self._find(name)
        if v is None:
            return [None] * len(self)
        return [None if x is None else str(x) for x in list(v)]

    def flags(self, name: str) -> np.ndarray:
        v = self._find(name)
        if v is None:
            return np.zeros(len(self), dtype=bool)
        a = np.asarray(v)
        if a.dtype == object:
            return np.array([bool(x) if x is not None else False for x in a], dtype=bool)
        if a.dtype.kind == "f":
            return np.nan_to_num(a, nan=0.0) != 0
        return a.astype(bool)

    def t_ns(self) -> np.ndarray:
        v = self._find("t_ns")
        if v is not None:
            return np.asarray(v).astype(np.int64)
        if self._log_time_ns is not None:
            return np.asarray(self._log_time_ns).astype(np.int64)
        return np.zeros(len(self), dtype=np.int64)


def _to_float(v: Any) -> np.ndarray:
    a = np.asarray(v)
    if a.dtype == object:
        return np.array([np.nan if x is None else float(x) for x in a], dtype=np.float64)
    return a.astype(np.float64)


class _Run:
    """One log reduced to what the analysis reads: its tables, config and summary."""

    def __init__(self, name: str, tables: Dict[str, _Columns], config: Optional[dict],
                 summary: Optional[dict], metadata: Optional[Dict[str, str]] = None):
        self.name = name
        self.tables = tables
        self.config = config
        self.summary = summary
        #: The log's metadata, flattened: ``run``, ``seed``, ``version``, … (strings).
        self.metadata: Dict[str, str] = dict(metadata or {})

    def table(self, topic: str) -> _Columns:
        return self.tables.get(topic, _Columns({}))


def _is_single(obj: Any) -> bool:
    return isinstance(obj, (str, os.PathLike)) or hasattr(obj, "tables") or (
        isinstance(obj, Mapping) and any(str(k).startswith("/") for k in obj.keys())
    )


def _read(log: LogLike) -> Any:
    if isinstance(log, (str, os.PathLike)):
        path = Path(log)
        if not path.exists():
            raise FileNotFoundError(f"log {path} does not exist")
        import touchdown

        return touchdown.read_log(str(path))
    return log


def _run_of(log: LogLike, index: int = 0) -> _Run:
    if isinstance(log, _Run):
        return log
    name = str(log) if isinstance(log, (str, os.PathLike)) else f"log {index}"
    obj = _read(log)
    if isinstance(obj, Mapping):
        raw_tables = obj
        config_text = obj.get("config") if isinstance(obj.get("config"), str) else None
        summary = obj.get("summary") if isinstance(obj.get("summary"), Mapping) else None
    else:
        raw_tables = getattr(obj, "tables", {})
        config_text = getattr(obj, "config", None)
        summary = getattr(obj, "summary", None)
        path = getattr(obj, "path", None)
        if isinstance(path, (str, os.PathLike)):
            name = str(path)
    metadata = _flat_metadata(obj.get("metadata") if isinstance(obj, Mapping)
                              else getattr(obj, "metadata", None))
    tables: Dict[str, _Columns] = {}
    for topic, t in raw_tables.items():
        if not str(topic).startswith("/"):
            continue
        if isinstance(t, Mapping):
            tables[topic] = _Columns(t)
        else:
            tables[topic] = _Columns(getattr(t, "columns", {}), getattr(t, "log_time_ns", None))
    config = None
    if isinstance(config_text, Mapping):
        config = dict(config_text)
    elif isinstance(config_text, str) and config_text.strip() and _toml is not None:
        try:
            config = _toml.loads(config_text)
        except Exception:  # a damaged config leaves the derived truth as NaN, nothing more
            config = None
    if isinstance(summary, str):
        import json

        summary = json.loads(summary)
    return _Run(name, tables, config, dict(summary) if summary else None, metadata)


def _flat_metadata(meta: Any) -> Dict[str, str]:
    """``{"touchdown": {"seed": "3"}}`` or ``{"touchdown.seed": "3"}`` → ``{"seed": "3"}``."""
    flat: Dict[str, str] = {}
    if not isinstance(meta, Mapping):
        return flat
    for k, v in meta.items():
        if isinstance(v, Mapping):
            for k2, v2 in v.items():
                flat.setdefault(str(k2), v2 if isinstance(v2, str) else str(v2))
        else:
            flat.setdefault(str(k).split(".")[-1], v if isinstance(v, str) else str(v))
    return flat


def _runs(logs: Logs) -> List[_Run]:
    if _is_single(logs) or isinstance(logs, _Run):
        return [_run_of(logs)]
    return [_run_of(log, i) for i, log in enumerate(logs)]


def _groups(logs: Logs) -> List[Tuple[Optional[str], List[_Run]]]:
    """``[(group name or None, runs)]``: a dict of lists is groups, anything else one group."""
    if isinstance(logs, Mapping) and not _is_single(logs):
        return [(str(k), _runs(v)) for k, v in logs.items()]
    return [(None, _runs(logs))]


# ---------------------------------------------------------------------------------------------
# Ground truth in the image


def _wrap_deg(angle: np.ndarray, symmetry_deg: float) -> np.ndarray:
    """``msgs::wrap_angle_deg``: into ``[-symmetry/2, symmetry/2)``."""
    a = np.asarray(angle, dtype=np.float64)
    if not (math.isfinite(symmetry_deg) and symmetry_deg > 0):
        return a
    half = 0.5 * symmetry_deg
    inside = (a >= -half) & (a < half)
    wrapped = np.mod(a + half, symmetry_deg) - half
    wrapped = np.where(wrapped >= half, wrapped - symmetry_deg, wrapped)
    wrapped = np.where(wrapped < -half, wrapped + symmetry_deg, wrapped)
    return np.where(inside | ~np.isfinite(a), a, wrapped)


def _body_to_ned(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles → body-to-NED rotations, shape (n, 3, 3)."""
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    sy, cy = np.sin(yaw), np.cos(yaw)
    r = np.empty(roll.shape + (3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def _camera_of(config: Optional[Mapping[str, Any]]) -> Dict[str, Any]:
    cam = dict(_DEFAULT_CAMERA)
    if config and isinstance(config.get("camera"), Mapping):
        cam.update(config["camera"])
    return cam


def _setpoint_px(config: Optional[Mapping[str, Any]]) -> Tuple[float, float]:
    """The controller's centre setpoint: the principal point (pixel-centre convention)."""
    cam = _camera_of(config)
    return (float(cam["width_px"]) - 1.0) / 2.0, (float(cam["height_px"]) - 1.0) / 2.0


def _symmetry_deg(config: Optional[Mapping[str, Any]]) -> float:
    if config and isinstance(config.get("detector"), Mapping):
        return float(config["detector"].get("symmetry_deg", 90.0))
    return 90.0


def truth_geometry(log: LogLike) -> Dict[str, np.ndarray]:
    """The pad as the camera truly saw it, per ``/sim/truth`` frame.

    Returns ``t_ns``, ``in_view``, the logged centre (``x``, ``y``) and, projected from the
    logged vehicle and pad poses through the run's camera model as the renderer does, the
    corners (``corners_px``, shape (n, 4, 2), template order TL, TR, BR, BL), ``w``, ``h``,
    ``theta`` (wrapped to ±45° as the renderer's truth is) and the projected centre
    (``x_projected``, ``y_projected``). Without a config in the log, the projected values
    are NaN.
    """
    run = _run_of(log)
    t = run.table(TOPIC_TRUTH)
    n = len(t)
    out: Dict[str, np.ndarray] = {
        "t_ns": t.t_ns(),
        "in_view": t.flags("in_view"),
        "x": t.vec("centre_px", 0),
        "y": t.vec("centre_px", 1),
    }
    nan = np.full(n, np.nan)
    if run.config is None or n == 0:
        out.update(w=nan, h=nan.copy(), theta=nan.copy(), x_projected=nan.copy(),
                   y_projected=nan.copy(), corners_px=np.full((n, 4, 2), np.nan))
        return out
    cam = _camera_of(run.config)
    pad = run.config.get("pad", {}) if isinstance(run.config.get("pad"), Mapping) else {}
    side_m = float(pad.get("side_m", 0.9))
    width_px, height_px = float(cam["width_px"]), float(cam["height_px"])
    focal = (width_px / 2.0) / math.tan(float(cam["hfov_rad"]) / 2.0)
    cx, cy = (width_px - 1.0) / 2.0, (height_px - 1.0) / 2.0
    s, c = math.sin(math.radians(float(cam["mount_yaw_deg"]))), math.cos(
        math.radians(float(cam["mount_yaw_deg"])))
    camera_to_body = np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 1.0]])
    offset = np.array([float(cam["mount_offset_m"][0]), float(cam["mount_offset_m"][1]), 0.0])

    r = _body_to_ned(t.num("roll_rad"), t.num("pitch_rad"), t.num("yaw_rad"))
    position = np.stack([t.vec("position_ned_m", i) for i in range(3)], axis=1)
    camera_position = position + r @ offset
    ned_to_camera = np.transpose(r @ camera_to_body, (0, 2, 1))
    pad_n, pad_e = t.vec("pad_centre_ned_m", 0), t.vec("pad_centre_ned_m", 1)
    pad_yaw = t.num("pad_yaw_rad")
    up = np.stack([np.cos(pad_yaw), np.sin(pad_yaw)], axis=1)
    right = np.stack([-np.sin(pad_yaw), np.cos(pad_yaw)], axis=1)
    centre = np.stack([pad_n, pad_e], axis=1)
    half = 0.5 * side_m

    def project(ne: np.ndarray) -> np.ndarray:
        p = np.concatenate([ne, np.zeros((n, 1))], axis=1) - camera_position
        cam_p = np.einsum("nij,nj->ni", ned_to_camera, p)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.stack([focal * cam_p[:, 0] / cam_p[:, 2] + cx,
                             focal * cam_p[:, 1] / cam_p[:, 2] + cy], axis=1)

    corners = np.stack(
        [project(centre + half * (a * up + b * right))
         for a, b in ((1.0, -1.0), (1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0))],
        axis=1,
    )
    tl, tr, br, bl = corners[:, 0], corners[:, 1], corners[:, 2], corners[:, 3]
    dist = lambda a, b: np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])  # noqa: E731
    projected_centre = project(centre)
    out.update(
        corners_px=corners,
        w=0.5 * (dist(tl, tr) + dist(bl, br)),
        h=0.5 * (dist(tl, bl) + dist(tr, br)),
        theta=_wrap_deg(np.degrees(np.arctan2(br[:, 1] - bl[:, 1], br[:, 0] - bl[:, 0])), 90.0),
        x_projected=projected_centre[:, 0],
        y_projected=projected_centre[:, 1],
    )
    return out


def _match(t_ref: np.ndarray, t: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Index pairs (into t_ref, into t) of equal timestamps."""
    order = np.argsort(t, kind="stable")
    ts = t[order]
    pos = np.searchsorted(ts, t_ref)
    pos_c = np.clip(pos, 0, max(len(ts) - 1, 0))
    ok = (pos < len(ts)) & (ts[pos_c] == t_ref) if len(ts) else np.zeros(len(t_ref), bool)
    return np.nonzero(ok)[0], order[pos_c[ok]]


def matched_errors(log: LogLike) -> Dict[str, Dict[str, np.ndarray]]:
    """Per-frame errors against the ground truth, frames matched by ``t_ns``.

    Returns ``{"detector": {...}, "kalman": {...}}``, each with ``t_ns`` and the signed error
    of every state (``x``, ``y``, ``w``, ``h``, ``theta``; θ wrapped by the detector's
    symmetry) and ``centre`` (the distance of the centres). As the Rust scorer counts them:
    only frames with the pad fully in view that the pipeline searched; the detector's where it
    found the pad, the tracker's where its status is neither uninitialised nor lost.
    """
    run = _run_of(log)
    truth = truth_geometry(run)
    symmetry = _symmetry_deg(run.config)
    det = run.table(TOPIC_DETECTION)
    searched_t = det.t_ns()[det.flags("searched")] if len(det) else None

    def scored(t_rows: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        i_truth, i_rows = _match(truth["t_ns"], t_rows)
        keep = truth["in_view"][i_truth]
        if searched_t is not None:
            keep &= np.isin(truth["t_ns"][i_truth], searched_t)
        return i_truth[keep], i_rows[keep]

    def errors(table: _Columns, mask: np.ndarray) -> Dict[str, np.ndarray]:
        t_rows = table.t_ns()
        rows = np.nonzero(mask)[0]
        i_truth, i_sel = scored(t_rows[rows])
        i_rows = rows[i_sel]
        est = {
            "x": table.vec("centre_px", 0)[i_rows],
            "y": table.vec("centre_px", 1)[i_rows],
            "w": table.num("width_px")[i_rows],
            "h": table.num("height_px")[i_rows],
            "theta": table.num("theta_deg")[i_rows],
        }
        out = {"t_ns": t_rows[i_rows]}
        for name, _unit in STATES:
            e = est[name] - truth[name][i_truth]
            out[name] = _wrap_deg(e, symmetry) if name == "theta" else e
        out["centre"] = np.hypot(out["x"], out["y"])
        return out

    obs = run.table(TOPIC_OBSERVATION)
    track = run.table(TOPIC_TRACK)
    status = np.array([s or "" for s in track.text("status")], dtype=object)
    usable = ~np.isin(status, ["uninitialised", "lost", ""]) if len(track) else np.zeros(0, bool)
    return {
        "detector": errors(obs, np.ones(len(obs), dtype=bool)),
        "kalman": errors(track, usable),
    }


# ---------------------------------------------------------------------------------------------
# Tables


def _frame(rows: List[Dict[str, Any]], columns: Sequence[str], attrs: Optional[dict] = None):
    """A DataFrame (pandas installed) or a dict of lists, with ``columns`` in order."""
    try:
        import pandas as pd
    except ImportError:
        return {c: [r.get(c) for r in rows] for c in columns}
    df = pd.DataFrame([{c: r.get(c) for c in columns} for r in rows], columns=list(columns))
    if attrs:
        df.attrs.update(attrs)
    return df


def _mean_std(v: np.ndarray) -> Tuple[float, float]:
    """Mean and population std (ddof 0, as the Rust side computes them); NaN when empty."""
    v = np.asarray(v, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return math.nan, math.nan
    return float(np.mean(v)), float(np.std(v))


def _rmse(v: np.ndarray) -> float:
    v = np.asarray(v, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v * v))) if len(v) else math.nan


def table_i(logs: Logs):
    """Table I: detector alone vs the Kalman filter, error against the ground truth.

    One row per state (``x``, ``y``, ``w``, ``h``, ``theta``) and ``centre`` (distance of the
    centres, the paper's centroid error), errors pooled over all frames of all logs (see
    :func:`matched_errors` for which frames count). Columns: ``state``, ``unit``, then for
    ``detector`` and ``kalman``: ``*_mean`` and ``*_std`` of the absolute error, ``*_rmse``,
    ``*_bias`` (mean signed error) and ``*_frames``. With ``logs`` a dict ``{group: [logs]}``
    (e.g. per detector kind) the rows repeat per group under a ``group`` column. The ``centre``
    row's RMSE over one log is the run summary's ``centroid_rmse_px`` (Kalman) and
    ``detection_rmse_px`` (detector).
    """
    rows = []
    grouped = _groups(logs)
    for group, runs in grouped:
        per_run = [matched_errors(r) for r in runs]
        for name, unit in STATES + (("centre", "px"),):
            row: Dict[str, Any] = {"group": group, "state": name, "unit": unit}
            for source in ("detector", "kalman"):
                e = np.concatenate([m[source][name] for m in per_run]) if per_run else np.zeros(0)
                finite = e[np.isfinite(e)]
                mean, std = _mean_std(np.abs(finite))
                row[f"{source}_mean"] = mean
                row[f"{source}_std"] = std
                row[f"{source}_rmse"] = _rmse(finite)
                row[f"{source}_bias"] = float(np.mean(finite)) if len(finite) else math.nan
                row[f"{source}_frames"] = int(len(finite))
            rows.append(row)
    columns = ["state", "unit"] + [
        f"{s}_{q}" for s in ("detector", "kalman") for q in ("mean", "std", "rmse", "bias", "frames")
    ]
    if any(g is not None for g, _ in grouped):
        columns = ["group"] + columns
    return _frame(rows, columns)


def table_ii(logs: Logs):
    """Table II: the controller's RMSE per axis, per phase and overall.

    From ``/pipeline/command`` diagnostics: ``centre_error_px`` (x, y: the pad centre minus the
    setpoint after attitude compensation) and ``heading_error_deg``, over the steps where the
    controller had them. Rows: each phase in the order it first appears, then ``all``.
    Columns: ``phase``, ``steps``, ``rmse_x_px``, ``rmse_y_px``, ``rmse_centre_px`` (of the
    distance), ``rmse_heading_deg``. With a dict ``{group: [logs]}`` (e.g. P, PD, PID) the rows
    repeat per group under a ``group`` column.
    """
    rows = []
    grouped = _groups(logs)
    for group, runs in grouped:
        ex, ey, eh, phases = [], [], [], []
        for run in runs:
            cmd = run.table(TOPIC_COMMAND)
            ex.append(cmd.vec("diagnostics.centre_error_px", 0))
            ey.append(cmd.vec("diagnostics.centre_error_px", 1))
            eh.append(cmd.num("diagnostics.heading_error_deg"))
            phases.extend(p or "" for p in cmd.text("phase"))
        x = np.concatenate(ex) if ex else np.zeros(0)
        y = np.concatenate(ey) if ey else np.zeros(0)
        hd = np.concatenate(eh) if eh else np.zeros(0)
        phase_arr = np.array(phases, dtype=object)
        order: List[str] = []
        for p in phases:
            if p not in order:
                order.append(p)
        for label in order + ["all"]:
            sel = np.ones(len(phase_arr), bool) if label == "all" else phase_arr == label
            has = sel & (np.isfinite(x) | np.isfinite(hd))
            if label != "all" and not has.any():
                continue
            rows.append({
                "group": group,
                "phase": label,
                "steps": int(has.sum()),
                "rmse_x_px": _rmse(x[sel]),
                "rmse_y_px": _rmse(y[sel]),
                "rmse_centre_px": _rmse(np.hypot(x[sel], y[sel])),
                "rmse_heading_deg": _rmse(hd[sel]),
            })
    columns = ["phase", "steps", "rmse_x_px", "rmse_y_px", "rmse_centre_px", "rmse_heading_deg"]
    if any(g is not None for g, _ in grouped):
        columns = ["group"] + columns
    return _frame(rows, columns)


_SUMMARY_COLUMNS = ("seed", "landed", "reason", "time_s", "error_x_m", "error_y_m", "error_m",
                    "heading_error_deg", "centroid_rmse_px", "detection_rmse_px",
                    "detection_rate", "touchdown_speed_over_pad_mps", "frames")


def _campaign_columns(table: Any) -> Dict[str, List[Any]]:
    """A campaign as columns, from a ``touchdown.campaign`` table, a DataFrame, summaries,
    logs or :class:`touchdown.SimResult` objects (their summaries)."""
    if hasattr(table, "to_dict") and hasattr(table, "columns") and not isinstance(table, Mapping):
        return {str(k): list(v) for k, v in table.to_dict(orient="list").items()}
    if isinstance(table, Mapping) and "landed" in table:
        return {str(k): list(np.asarray(v).tolist()) if not isinstance(v, list) else list(v)
                for k, v in table.items()}
    items = [table] if _is_single(table) else list(table)
    summaries = []
    for i, item in enumerate(items):
        if isinstance(item, Mapping) and "landed" in item:
            summaries.append(item)
            continue
        run = _run_of(item, i)
        if run.summary is None:
            raise ValueError(f"{run.name} has no summary (a run that did not finish)")
        summaries.append(run.summary)
    return {c: [s.get(c) for s in summaries] for c in _SUMMARY_COLUMNS}


def _percentile(v: np.ndarray, p: float) -> float:
    """The Rust side's percentile: the sorted value at ``round(p/100 · (n − 1))``."""
    if len(v) == 0:
        return math.nan
    s = np.sort(v)
    idx = int(math.floor(p / 100.0 * (len(s) - 1) + 0.5))  # Rust rounds half away from zero
    return float(s[min(idx, len(s) - 1)])


def campaign_stats(table: Any) -> Dict[str, Any]:
    """The campaign's numbers as ``touchdown campaign --json`` gives them (without the wall
    time and output files): ``episodes``, ``landed``, ``success_rate``, ``error_x_m_mean``,
    ``error_x_m_std``, ``error_y_m_*``, ``error_m_*``, ``error_m_p95``,
    ``heading_error_deg_*`` (of the absolute heading error), ``time_s_*``. Means and
    (population) stds over the landed episodes only.

    ``table``: a ``touchdown.campaign`` result, a DataFrame of it, a list of summaries, or
    logs (paths or Log objects) whose summaries are used.
    """
    cols = _campaign_columns(table)
    landed = np.array([bool(x) for x in cols.get("landed", [])], dtype=bool)
    episodes = int(len(landed))

    def col(name: str) -> np.ndarray:
        v = np.array([math.nan if x is None else float(x) for x in cols.get(name, [])],
                     dtype=np.float64)
        return v[landed] if len(v) == episodes else np.zeros(0)

    stats: Dict[str, Any] = {
        "episodes": episodes,
        "landed": int(landed.sum()),
        "success_rate": float(landed.sum()) / max(episodes, 1),
    }
    for key, values in (("error_x_m", col("error_x_m")), ("error_y_m", col("error_y_m")),
                        ("error_m", col("error_m")),
                        ("heading_error_deg", np.abs(col("heading_error_deg"))),
                        ("time_s", col("time_s"))):
        mean, std = _plain_mean_std(values)
        stats[f"{key}_mean"] = mean
        stats[f"{key}_std"] = std
        if key == "error_m":
            stats["error_m_p95"] = _percentile(values, 95.0)
    return stats


def _plain_mean_std(v: np.ndarray) -> Tuple[float, float]:
    # Like the Rust side: NaN in, NaN out (a landed episode always has finite numbers).
    if len(v) == 0:
        return math.nan, math.nan
    return float(np.mean(v)), float(np.std(v))


#: Table III's rows: (label, stats key).
_TABLE_III_ROWS = (
    ("error north (m)", "error_x_m"),
    ("error east (m)", "error_y_m"),
    ("error (m)", "error_m"),
    ("|heading error| (deg)", "heading_error_deg"),
    ("time (s)", "time_s"),
)


def table_iii(campaign: Any):
    """Table III: touchdown errors of the landed episodes, mean and std.

    ``campaign``: a ``touchdown.campaign`` table (dict of columns or DataFrame), a list of run
    summaries, or logs. Rows ``error north (m)``, ``error east (m)``, ``error (m)``,
    ``|heading error| (deg)``, ``time (s)``; columns ``quantity``, ``key`` (the
    :func:`campaign_stats` prefix), ``mean``, ``std``. The DataFrame's ``attrs`` (or the dict's
    ``"stats"`` entry) hold the whole :func:`campaign_stats`, with ``episodes``, ``landed``,
    ``success_rate`` and ``error_m_p95``.
    """
    stats = campaign_stats(campaign)
    rows = [{"quantity": label, "key": key, "mean": stats[f"{key}_mean"],
             "std": stats[f"{key}_std"]} for label, key in _TABLE_III_ROWS]
    out = _frame(rows, ["quantity", "key", "mean", "std"], attrs=stats)
    if isinstance(out, dict):
        out["stats"] = stats
    return out


# ---------------------------------------------------------------------------------------------
# Figures


def require_matplotlib(what: str = "touchdown's figures") -> None:
    """Raises ModuleNotFoundError saying how to install matplotlib when it is missing (it is an
    optional dependency: ``pip install 'touchdown[matplotlib]'``)."""
    try:
        import matplotlib  # noqa: F401
    except ModuleNotFoundError as e:
        if e.name != "matplotlib":
            raise
        import sys

        raise ModuleNotFoundError(
            f"{what} need matplotlib, which this Python ({sys.executable}) does not have: "
            f"install it with `{sys.executable} -m pip install matplotlib` "
            "(or `pip install 'touchdown[matplotlib]'`)", name="matplotlib") from None


def _new_figure(figsize: Tuple[float, float], dpi: int, nrows: int = 1, ncols: int = 1,
                **kw: Any):
    require_matplotlib()
    # A Figure not registered with pyplot: no global state, nothing to close, thread-safe, and
    # it renders with Agg whatever backend the user has chosen.
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def _finish(fig, path: Optional[Union[str, os.PathLike]]):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tight_layout's "not compatible" notes
        fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(str(path), dpi=fig.dpi, format="png")
    return fig


def plot_states(log: LogLike, path: Optional[Union[str, os.PathLike]] = None,
                figsize: Tuple[float, float] = (10.0, 11.0), dpi: int = 100):
    """The five states over time: detection (dots), Kalman estimate (line), ground truth
    (dashed, where in view) and the controller's setpoint (x, y: the principal point; θ: 0).
    """
    run = _run_of(log)
    fig, axes = _new_figure(figsize, dpi, len(STATES), 1, sharex=True)
    obs, track = run.table(TOPIC_OBSERVATION), run.table(TOPIC_TRACK)
    truth = truth_geometry(run)
    t0 = _t0(run)
    est_t = (track.t_ns() - t0) * 1e-9
    obs_t = (obs.t_ns() - t0) * 1e-9
    truth_t = (truth["t_ns"] - t0) * 1e-9
    status = np.array([s or "" for s in track.text("status")], dtype=object)
    usable = ~np.isin(status, ["uninitialised", "lost", ""])
    sx, sy = _setpoint_px(run.config)
    values = {
        "x": (obs.vec("centre_px", 0), track.vec("centre_px", 0), sx),
        "y": (obs.vec("centre_px", 1), track.vec("centre_px", 1), sy),
        "w": (obs.num("width_px"), track.num("width_px"), None),
        "h": (obs.num("height_px"), track.num("height_px"), None),
        "theta": (obs.num("theta_deg"), track.num("theta_deg"), 0.0),
    }
    labels = {"x": "x_c (px)", "y": "y_c (px)", "w": "w (px)", "h": "h (px)", "theta": "θ (deg)"}
    in_view = truth["in_view"]
    for ax, (name, _unit) in zip(axes[:, 0], STATES):
        detected, estimated, setpoint = values[name]
        tv = np.where(in_view, truth[name], np.nan)
        if np.isfinite(tv).any():
            ax.plot(truth_t, tv, "k--", lw=1.0, label="truth")
        ax.plot(est_t, np.where(usable, estimated, np.nan), "C0-", lw=1.5, label="Kalman")
        ax.plot(obs_t, detected, "C1.", ms=3, label="detector")
        if setpoint is not None:
            ax.axhline(setpoint, color="C2", lw=1.0, ls=":", label="setpoint")
        ax.set_ylabel(labels[name])
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=4)
    axes[-1, 0].set_xlabel("time (s)")
    axes[0, 0].set_title(f"pad states over time: {_short(run.name)}")
    return _finish(fig, path)


def plot_error_violins(logs_by_detector: Mapping[str, Sequence[LogLike]],
                       path: Optional[Union[str, os.PathLike]] = None,
                       states: Sequence[str] = ("centre", "w", "h", "theta"),
                       figsize: Optional[Tuple[float, float]] = None, dpi: int = 100):
    """Violins of the absolute error against the truth, per detector: the detector alone and
    the Kalman estimate side by side, one panel per state (``centre`` is the distance of the
    centres).
    """
    if not isinstance(logs_by_detector, Mapping) or _is_single(logs_by_detector):
        logs_by_detector = {"run": logs_by_detector}  # type: ignore[assignment]
    names = list(logs_by_detector.keys())
    errors = {name: [matched_errors(r) for r in _runs(logs_by_detector[name])] for name in names}
    ncols = 2 if len(states) > 1 else 1
    nrows = (len(states) + ncols - 1) // ncols
    size = figsize or (ncols * max(4.0, 1.4 * len(names) + 2.0), 3.2 * nrows)
    fig, axes = _new_figure(size, dpi, nrows, ncols)
    for ax in axes.flat[len(states):]:
        ax.set_visible(False)
    units = dict(STATES + (("centre", "px"),))
    for ax, state in zip(axes.flat, states):
        data, positions, colours = [], [], []
        for i, name in enumerate(names):
            for j, source in enumerate(("detector", "kalman")):
                e = np.concatenate([m[source][state] for m in errors[name]]) if errors[name] \
                    else np.zeros(0)
                e = np.abs(e[np.isfinite(e)])
                # A violin needs two distinct values; one (or none) is drawn as a point.
                data.append(e if len(e) > 1 else np.array([e[0] if len(e) else 0.0] * 2))
                positions.append(3 * i + j)
                colours.append("C1" if source == "detector" else "C0")
        parts = ax.violinplot(data, positions=positions, showmedians=True, widths=0.9)
        for body, colour in zip(parts["bodies"], colours):
            body.set_facecolor(colour)
            body.set_alpha(0.6)
        ax.set_xticks([3 * i + 0.5 for i in range(len(names))])
        ax.set_xticklabels(names)
        ax.set_ylabel(f"|error {state}| ({units.get(state, '')})")
        ax.grid(True, axis="y", alpha=0.3)
    from matplotlib.patches import Patch

    axes[0, 0].legend(handles=[Patch(color="C1", alpha=0.6, label="detector"),
                               Patch(color="C0", alpha=0.6, label="Kalman")],
                      loc="upper right", fontsize=8)
    fig.suptitle("absolute error against the ground truth, per detector")
    return _finish(fig, path)


def _pad_outline(centre_ne: Tuple[float, float], yaw_rad: float, side_m: float) -> np.ndarray:
    """The pad's corners (east, north) for drawing, closed."""
    up = np.array([math.cos(yaw_rad), math.sin(yaw_rad)])
    right = np.array([-math.sin(yaw_rad), math.cos(yaw_rad)])
    c = np.array(centre_ne)
    pts = [c + 0.5 * side_m * (a * up + b * right)
           for a, b in ((1, -1), (1, 1), (-1, 1), (-1, -1), (1, -1))]
    return np.array([[p[1], p[0]] for p in pts])


def plot_top_view(logs: Logs, path: Optional[Union[str, os.PathLike]] = None,
                  figsize: Tuple[float, float] = (7.0, 7.0), dpi: int = 100):
    """Trajectories seen from above (east right, north up) from the ground truth, each from
    its start (circle) to its end (cross), with the pad drawn to scale where it was at the end
    of each run, its top edge marked.
    """
    runs = _runs(logs) if not isinstance(logs, Mapping) or _is_single(logs) else \
        [r for _, rs in _groups(logs) for r in rs]
    fig, axes = _new_figure(figsize, dpi)
    ax = axes[0, 0]
    drawn_pads = set()
    for k, run in enumerate(runs):
        t = run.table(TOPIC_TRUTH)
        if len(t) == 0:
            continue
        n_, e_ = t.vec("position_ned_m", 0), t.vec("position_ned_m", 1)
        colour = f"C{k % 10}"
        label = _short(run.name) if len(runs) <= 8 else None
        ax.plot(e_, n_, "-", color=colour, lw=1.2, label=label)
        ax.plot(e_[0], n_[0], "o", color=colour, ms=5)
        ax.plot(e_[-1], n_[-1], "x", color=colour, ms=7)
        side = 0.9
        if run.config and isinstance(run.config.get("pad"), Mapping):
            side = float(run.config["pad"].get("side_m", side))
        pn, pe = t.vec("pad_centre_ned_m", 0)[-1], t.vec("pad_centre_ned_m", 1)[-1]
        yaw = t.num("pad_yaw_rad")[-1]
        key = (round(pn, 4), round(pe, 4), round(yaw, 4), side)
        if key not in drawn_pads and np.isfinite([pn, pe, yaw]).all():
            drawn_pads.add(key)
            outline = _pad_outline((pn, pe), yaw, side)
            ax.fill(outline[:, 0], outline[:, 1], color="0.3", alpha=0.25, zorder=0)
            ax.plot(outline[:2, 0], outline[:2, 1], color="k", lw=2)  # the pad's top edge
            ax.plot(outline[:, 0], outline[:, 1], color="k", lw=0.8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"top view, {len(runs)} run{'s' if len(runs) != 1 else ''}")
    if 0 < len(runs) <= 8:
        ax.legend(fontsize=7, loc="best")
    return _finish(fig, path)


def plot_altitude_velocity(log: LogLike, path: Optional[Union[str, os.PathLike]] = None,
                           figsize: Tuple[float, float] = (10.0, 8.0), dpi: int = 100):
    """Height over time (truth, the FCU's, the vision estimate) and velocities: the vehicle's
    true NED velocity beside the commanded body-frame velocity, and the yaw-rate command.
    """
    run = _run_of(log)
    fig, axes = _new_figure(figsize, dpi, 3, 1, sharex=True)
    t0 = _t0(run)
    truth, inp, cmd = run.table(TOPIC_TRUTH), run.table(TOPIC_INPUT), run.table(TOPIC_COMMAND)
    ax = axes[0, 0]
    if len(truth):
        ax.plot((truth.t_ns() - t0) * 1e-9, -truth.vec("position_ned_m", 2), "k-", lw=1.5,
                label="truth")
    if len(inp):
        ax.plot((inp.t_ns() - t0) * 1e-9, inp.num("telemetry.height_m"), "C0--", lw=1.0,
                label="FCU")
    if len(cmd):
        tc = (cmd.t_ns() - t0) * 1e-9
        ax.plot(tc, cmd.num("diagnostics.height_vision_m"), "C1.", ms=2, label="vision")
        ax.plot(tc, cmd.num("diagnostics.height_used_m"), "C2:", lw=1.0, label="used")
    ax.set_ylabel("height (m)")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(True, alpha=0.3)
    ax = axes[1, 0]
    if len(truth):
        tt = (truth.t_ns() - t0) * 1e-9
        for i, (name, style) in enumerate((("v north", "C0-"), ("v east", "C1-"),
                                           ("v down", "C2-"))):
            ax.plot(tt, truth.vec("velocity_ned_mps", i), style, lw=1.2, label=f"{name} (truth)")
    if len(cmd):
        tc = (cmd.t_ns() - t0) * 1e-9
        for key, style, name in (("command.vx_mps", "C0:", "vx cmd (fwd)"),
                                 ("command.vy_mps", "C1:", "vy cmd (right)"),
                                 ("command.vz_mps", "C2:", "vz cmd (down)")):
            if cmd.has(key):
                ax.plot(tc, cmd.num(key), style, lw=1.2, label=name)
    ax.set_ylabel("velocity (m/s)")
    ax.legend(fontsize=7, loc="upper right", ncol=2)
    ax.grid(True, alpha=0.3)
    ax = axes[2, 0]
    if len(cmd) and cmd.has("command.yaw_rate_radps"):
        ax.plot((cmd.t_ns() - t0) * 1e-9, cmd.num("command.yaw_rate_radps"), "C3-", lw=1.2,
                label="yaw rate cmd")
    ax.set_ylabel("yaw rate (rad/s)")
    ax.set_xlabel("time (s)")
    ax.grid(True, alpha=0.3)
    axes[0, 0].set_title(f"altitude and velocities: {_short(run.name)}")
    return _finish(fig, path)


def _t0(run: _Run) -> int:
    starts = [int(t.t_ns().min()) for t in run.tables.values() if len(t)]
    return min(starts) if starts else 0


def _short(name: str) -> str:
    return Path(name).name if ("/" in name or name.endswith(".mcap")) else name
