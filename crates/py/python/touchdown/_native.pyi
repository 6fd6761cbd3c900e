"""Type stubs of touchdown's native module (Rust, pyo3)."""

import os
from typing import Any, Dict, Iterator, List, Mapping, Optional, Union

import numpy as np
import numpy.typing as npt

__version__: str

StrPath = Union[str, "os.PathLike[str]"]
#: A column of a :class:`Table`: int64, float64 or bool array, or a list of str (None where a
#: message lacks the field).
Column = Union[npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.bool_],
               List[Optional[str]]]

class Table:
    """One JSON channel of a log as columns: ``table["telemetry.roll_rad"]`` is a numpy array
    with one value per message. Names are the JSON fields flattened with dots
    (``centre_px.0``, ``command.vx_mps``). Integer-only fields present in every message are
    int64, booleans present in every message bool, other numbers float64 with NaN where a
    message lacks the field or it is null; strings are lists of str (None where absent)."""

    @property
    def topic(self) -> str:
        """The channel's topic, e.g. ``/pipeline/track``."""
    @property
    def schema_name(self) -> str:
        """The channel's schema name, e.g. ``touchdown.TrackState``."""
    @property
    def columns(self) -> Dict[str, Column]:
        """Column name → column."""
    @property
    def log_time_ns(self) -> npt.NDArray[np.int64]:
        """Each message's log time, ns."""
    def keys(self) -> List[str]:
        """Column names, in the order they first appear."""
    def __len__(self) -> int: ...
    def __contains__(self, name: str) -> bool: ...
    def __iter__(self) -> Iterator[str]: ...
    def __getitem__(self, name: str) -> Column:
        """The column ``name``; KeyError naming the fields there are."""
    def to_pandas(self) -> Any:
        """A pandas DataFrame indexed by ``log_time_ns`` (ImportError without pandas)."""

class Log:
    """A log read by :func:`read_log`."""

    @property
    def path(self) -> str:
        """The file it was read from."""
    @property
    def tables(self) -> Dict[str, Table]:
        """Topic → :class:`Table`, one per JSON channel."""
    @property
    def topics(self) -> List[str]:
        """Every channel's topic, in file order."""
    @property
    def channels(self) -> List[Dict[str, Any]]:
        """Every channel: ``topic``, ``schema_name``, ``message_encoding``, ``count``."""
    @property
    def metadata(self) -> Dict[str, Dict[str, str]]:
        """Metadata records: ``touchdown`` (config, seed, version, command_line, run) and
        ``summary`` (json)."""
    @property
    def config(self) -> str:
        """The run's full config as TOML ("" if the log has none)."""
    @property
    def seed(self) -> Optional[int]:
        """The run's seed, if logged."""
    @property
    def summary(self) -> Optional[Dict[str, Any]]:
        """The run's summary (as ``touchdown sim --json`` prints it, without ``log``), or None
        if the run did not finish writing it."""
    @property
    def complete(self) -> bool:
        """The file was read to its footer and no chunk was skipped: nothing was lost (the
        chunks of frames are checked when their frames are decoded)."""
    @property
    def skipped_chunks(self) -> List[Dict[str, Any]]:
        """Damaged chunks that were skipped (the rest was still read): ``offset``, ``length``
        (bytes), ``start_time_ns``, ``end_time_ns``, ``reason``."""
    @property
    def recovered_messages(self) -> int:
        """Messages recovered, all channels."""
    @property
    def error(self) -> Optional[str]:
        """Why reading stopped before the end of the file (None when it read to the end)."""
    def image_count(self, topic: str = "/camera/image") -> int:
        """Frames on ``topic`` (0 without such a channel)."""
    def image_times(self, topic: str = "/camera/image") -> npt.NDArray[np.int64]:
        """Log times of the frames, ns."""
    def image(self, i: int, topic: str = "/camera/image") -> npt.NDArray[np.uint8]:
        """Frame ``i`` (negative from the end): (H, W) gray or (H, W, 3) RGB."""
    def images(self, topic: str = "/camera/image") -> npt.NDArray[np.uint8]:
        """Every frame: (N, H, W) or (N, H, W, 3); they must share one size."""

def read_log(path: StrPath) -> Log:
    """Reads an MCAP log: JSON channels to numpy tables, frames on demand, metadata, summary.
    Truncated logs read up to their last whole chunk (:attr:`Log.complete`); a damaged chunk
    is skipped with a RuntimeWarning (:attr:`Log.skipped_chunks`). Chunks of frames are
    decompressed only when frames are decoded; a damaged one is a ValueError then. Raises
    FileNotFoundError, or ValueError for a file that is not MCAP."""

class SimResult:
    """The result of :func:`simulate`."""

    @property
    def summary(self) -> Dict[str, Any]:
        """The episode's summary (``seed``, ``landed``, ``reason``, ``time_s``,
        ``error_x_m``, ``error_y_m``, ``error_m``, ``heading_error_deg``,
        ``centroid_rmse_px``, ``detection_rmse_px``, ``detection_rate``, ``frames``,
        ``touchdown_speed_over_pad_mps``, ``frames_hash``, ``phases``, ``wall_s``, ``frame_ms``, ``fcu_events``, ``log``);
        non-finite numbers are None."""
    @property
    def series(self) -> Dict[str, Union[npt.NDArray[Any], List[str]]]:
        """Per-frame series (one value per camera frame): ``t_s``; ``phase`` (str);
        true pose ``north_m``, ``east_m``, ``down_m``, ``height_m`` (= −down),
        ``height_fcu_m``, ``roll_rad``, ``pitch_rad``, ``yaw_rad``, velocity ``vn_mps``,
        ``ve_mps``, ``vd_mps``; the pad ``pad_north_m``, ``pad_east_m``; in the image
        ``in_view`` (bool), ``true_x_px``, ``true_y_px``, ``detected`` (bool),
        ``marker_seen`` (bool: the pad's nested marker, when it has one), ``detect_x_px``, ``detect_y_px`` (NaN without a detection), ``track_status`` (str),
        ``track_x_px``, ``track_y_px`` (NaN unless locked or coasting); the command
        ``command`` (str: velocity, land, hold, …), ``cmd_vx_mps``, ``cmd_vy_mps``,
        ``cmd_vz_mps``, ``cmd_yaw_rate_radps`` (body frame FRD; NaN unless a velocity)."""
    @property
    def log_path(self) -> Optional[str]:
        """The MCAP log written, if ``log=`` was given."""

def simulate(config: Union[StrPath, None] = None, seed: int = 0, *, log: Optional[StrPath] = None,
             **overrides: Any) -> SimResult:
    """One lockstep landing, deterministic for a seed. ``config``: a TOML file, TOML text (a
    str with a newline) or None (defaults). ``overrides``: dotted keys with ``.`` or ``__``
    (``control__pid_x__kp=0.5``); None restores a default; unknown keys and bad values raise
    ValueError naming the key. Releases the GIL; Ctrl-C raises KeyboardInterrupt."""

def campaign(episodes: int, seed: int = 1, overrides: Optional[Mapping[str, Any]] = None,
             workers: Optional[int] = None,
             config: Union[StrPath, None] = None) -> Dict[str, Any]:
    """``episodes`` landings with seeds ``seed``, ``seed + 1``, … on ``workers`` threads →
    columns seed (int64), landed (bool), reason (list of str), time_s, error_x_m, error_y_m,
    error_m, heading_error_deg, centroid_rmse_px, detection_rmse_px, detection_rate
    (float64), touchdown_speed_over_pad_mps (float64: the horizontal speed over the pad's
    deck at the first contact, NaN when not landed), frames (int64). At most 10,000,000 episodes (ValueError beyond: the table is
    held in memory; ``touchdown campaign`` streams to a CSV for more). Releases the GIL;
    Ctrl-C raises KeyboardInterrupt within a frame."""

def campaign_stats(table: Any) -> Dict[str, Any]:
    """Table III as ``touchdown campaign`` computes it: over the landed episodes, mean and
    population std of error_x_m, error_y_m, error_m, |heading_error_deg|, time_s, and
    error_m_p95; plus episodes, landed, success_rate."""

class Detector:
    """Finds the pad in frames (features, matching, RANSAC homography)."""

    def __init__(self, template: Union[StrPath, None] = None, kind: str = "sift",
                 side_m: float = 0.9) -> None: ...
    def detect(self, frame: npt.NDArray[np.uint8], t_ns: int = 0) -> Optional[Dict[str, Any]]:
        """uint8 (H, W) gray or (H, W, 3) RGB → ``centre_px``, ``corners_px``, ``width_px``,
        ``height_px``, ``theta_deg``, ``inliers``, ``t_ns``; or None (see
        :attr:`last_miss`). TypeError for a wrong type or dtype, ValueError for a wrong
        shape."""
    @property
    def last_miss(self) -> Optional[str]:
        """Why the last detect found nothing (``no_features``, ``too_few_matches``, …)."""
    @property
    def last_miss_detail(self) -> Optional[str]:
        """The last miss in words."""
    @property
    def kind(self) -> str: ...
    @property
    def template_keypoints(self) -> int: ...

class PadTracker:
    """The 10-state Kalman tracker of the pad in the image."""

    def __init__(self, preset: str = "paper") -> None: ...
    def step(self, t_ns: int, observation: Optional[Mapping[str, Any]] = None) -> Dict[str, Any]:
        """One frame with its detection (as :meth:`Detector.detect` returns, or None) → the
        estimate: ``status``, ``centre_px``, ``width_px``, ``height_px``, ``theta_deg``,
        ``velocity``, ``covariance_diag``, ``since_detection_ns``, ``nis``, ``t_ns``."""
    def reset(self) -> None:
        """Forgets the track."""
