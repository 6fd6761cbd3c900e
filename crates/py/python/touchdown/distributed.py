"""Campaigns and tuning studies on a Ray cluster, or on all local cores without Ray.

>>> from touchdown.distributed import run_campaign, run_study
>>> table = run_campaign(1000, seed=1)                 # Ray if initialised, else local cores
>>> table = run_campaign(1000, seed=1, use_ray=True)   # ray.init() if needed, one task per episode
>>> result = run_study({"control.pid_x.kp": (0.002, 0.01)}, trials=30, episodes=50, use_ray=True)

On Ray every episode is one task that calls :func:`touchdown.simulate` with the episode's seed
(``seed + i`` for episode ``i``, as :func:`touchdown.campaign` numbers them), so both runners
give the same table for the same seeds. Each node needs the touchdown wheel installed and,
when ``config`` is a path, that file at the same path. Ray is an optional dependency
(``pip install ray``).
"""

from __future__ import annotations

import math
import os
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

import numpy as np

__all__ = ["run_campaign", "run_study", "ray_runner", "TABLE_COLUMNS"]

#: The columns of a campaign table, as :func:`touchdown.campaign` returns them.
TABLE_COLUMNS = ("seed", "landed", "reason", "time_s", "error_x_m", "error_y_m", "error_m",
                 "heading_error_deg", "centroid_rmse_px", "detection_rmse_px",
                 "detection_rate", "touchdown_speed_over_pad_mps", "frames")

_INT_COLUMNS = ("seed", "frames")
_FLOAT_COLUMNS = ("time_s", "error_x_m", "error_y_m", "error_m", "heading_error_deg",
                  "centroid_rmse_px", "detection_rmse_px", "detection_rate",
                  "touchdown_speed_over_pad_mps")


def _ray():
    try:
        import ray
    except ImportError as e:
        raise ImportError(
            "touchdown.distributed needs Ray for use_ray=True, an optional dependency: "
            "pip install ray"
        ) from e
    return ray


def _ray_available() -> bool:
    try:
        import ray
    except ImportError:
        return False
    return bool(ray.is_initialized())


def _episode(seed: int, config: Optional[str], overrides: Mapping[str, Any]) -> Dict[str, Any]:
    """One episode on a worker: its summary's table columns (an error is an error row, as the
    Rust campaign records it)."""
    import touchdown

    try:
        summary = touchdown.simulate(config=config, seed=seed, **dict(overrides)).summary
    except Exception as e:  # noqa: BLE001 - any failure of one episode is that episode's row
        return _error_row(seed, f"{type(e).__name__}: {e}")
    return {k: summary.get(k) for k in TABLE_COLUMNS}


def _error_row(seed: int, message: str) -> Dict[str, Any]:
    row: Dict[str, Any] = {k: math.nan for k in _FLOAT_COLUMNS}
    row.update(seed=seed, landed=False, reason=f"error: {message}", detection_rate=0.0,
               frames=0)
    return row


def _columns(rows: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """Rows → a campaign table: numpy arrays for numbers and flags, a list for the reasons."""
    out: Dict[str, Any] = {}
    for k in TABLE_COLUMNS:
        values = [r.get(k) for r in rows]
        if k in _INT_COLUMNS:
            out[k] = np.array([int(v) for v in values], dtype=np.int64)
        elif k == "landed":
            out[k] = np.array([bool(v) for v in values], dtype=bool)
        elif k == "reason":
            out[k] = [str(v) for v in values]
        else:
            out[k] = np.array([math.nan if v is None else float(v) for v in values],
                              dtype=np.float64)
    return out


_remote_episode = None


def _remote():
    global _remote_episode
    if _remote_episode is None:
        ray = _ray()
        # One CPU per episode: each simulation is single threaded.
        _remote_episode = ray.remote(num_cpus=1)(_episode)
    return _remote_episode


def _ensure_ray(workers: Optional[int], address: Optional[str]) -> Any:
    ray = _ray()
    if not ray.is_initialized():
        kwargs: Dict[str, Any] = {"ignore_reinit_error": True, "log_to_driver": False}
        if address is not None:
            kwargs["address"] = address
        elif workers is not None:
            kwargs["num_cpus"] = int(workers)
        ray.init(**kwargs)
    return ray


def run_campaign(episodes: int, seed: int = 1, overrides: Optional[Mapping[str, Any]] = None,
                 config: Optional[Union[str, os.PathLike]] = None,
                 use_ray: Optional[bool] = None, workers: Optional[int] = None,
                 address: Optional[str] = None) -> Dict[str, Any]:
    """Runs ``episodes`` landings with seeds ``seed``, ``seed + 1``, … and returns the campaign
    table (the columns of :data:`TABLE_COLUMNS`, one row per episode in seed order).

    Args:
        use_ray: True: on Ray (``ray.init`` first if it is not initialised: the local machine,
            or ``address``); False: locally on ``workers`` threads (default all cores) through
            :func:`touchdown.campaign`; None: Ray if it is installed and initialised, else
            local.
        workers: local threads, or the CPUs of a Ray instance this call starts.
        overrides: dotted config keys → values, as for :func:`touchdown.campaign`.
        config: a TOML file (on Ray: readable at that path on every node) or TOML text.
    """
    if episodes < 0:
        raise ValueError(f"episodes must be ≥ 0, got {episodes}")
    overrides = dict(overrides or {})
    config_path = None if config is None else os.fspath(config)
    if use_ray is None:
        use_ray = _ray_available()
    if not use_ray:
        import touchdown

        return touchdown.campaign(episodes, seed=seed, overrides=overrides, workers=workers,
                                  config=config_path)
    ray = _ensure_ray(workers, address)
    task = _remote()
    overrides_ref = ray.put(overrides)
    futures = [task.remote(seed + i, config_path, overrides_ref) for i in range(episodes)]
    rows: List[Dict[str, Any]] = ray.get(futures)
    errors = [r["reason"] for r in rows if str(r.get("reason", "")).startswith("error: ")]
    if rows and len(errors) == len(rows):
        # Nothing ran at all: a bad config or override, not bad luck. Say it, do not tabulate it.
        raise RuntimeError(f"every episode failed on Ray; the first: {errors[0]}")
    return _columns(rows)


def ray_runner(address: Optional[str] = None):
    """A :func:`touchdown.tune.tune` runner that spreads each trial's episodes over Ray."""

    def runner(episodes: int, seed: int, overrides: Mapping[str, Any], workers: Optional[int],
               config: Optional[str]) -> Dict[str, Any]:
        return run_campaign(episodes, seed=seed, overrides=overrides, config=config,
                            use_ray=True, workers=workers, address=address)

    return runner


def run_study(params: Mapping[str, Any], use_ray: Optional[bool] = None,
              address: Optional[str] = None, **tune_kwargs: Any):
    """A tuning study (:func:`touchdown.tune.tune`, same arguments and result) whose campaigns
    run on Ray: the trials one after the other (Optuna's TPE learns from each), the episodes
    of a trial in parallel over the cluster. ``use_ray`` as in :func:`run_campaign`.
    """
    from .tune import tune

    if use_ray is None:
        use_ray = _ray_available()
    if use_ray:
        tune_kwargs.setdefault("runner", ray_runner(address))
    return tune(params, **tune_kwargs)
