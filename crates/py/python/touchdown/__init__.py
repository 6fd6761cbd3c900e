"""touchdown: vision-based precision landing for multicopters, from Python.

The native core (Rust, through pyo3) reads logs and flies simulations:

- :func:`read_log` — an MCAP log as a :class:`Log`: one :class:`Table` of numpy columns per
  JSON channel, camera frames as uint8 arrays on demand, the run's metadata and summary.
- :func:`simulate` — one lockstep landing (deterministic for a seed) → :class:`SimResult`
  with the summary and per-frame time series; config overrides as keyword arguments.
- :func:`campaign` — many landings on all cores → a DataFrame-ready table;
  :func:`campaign_stats` — the paper's Table III of it.
- :class:`Detector` and :class:`PadTracker` — the pipeline's first two stages on their own.

The pure-Python layer builds on it: :mod:`touchdown.analysis` (the paper's tables and
figures), :mod:`touchdown.tune` (Optuna), :mod:`touchdown.distributed` (Ray) and
``python -m touchdown.report``. These submodules are imported on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from ._native import (
    Detector,
    Log,
    PadTracker,
    SimResult,
    Table,
    __version__,
    campaign,
    campaign_stats,
    read_log,
    simulate,
)

__all__ = [
    "Detector",
    "Log",
    "PadTracker",
    "SimResult",
    "Table",
    "__version__",
    "campaign",
    "campaign_stats",
    "read_log",
    "simulate",
    "analysis",
    "tune",
    "distributed",
    "report",
]

_SUBMODULES = ("analysis", "tune", "distributed", "report")


def __getattr__(name: str) -> Any:
    # Submodules load lazily: `import touchdown` stays fast and needs neither matplotlib nor
    # optuna nor ray.
    if name in _SUBMODULES:
        module = importlib.import_module(f".{name}", __name__)
        globals()[name] = module
        return module
    raise AttributeError(f"module 'touchdown' has no attribute {name!r}")


def __dir__() -> list:
    return sorted(set(globals()) | set(_SUBMODULES))
