"""The built wheel, installed into a fresh virtual environment with only its declared
dependencies: it imports from there (not from the source tree), flies a landing, and reads the
landing's log back. Run by scripts/test with that environment's python, from outside the repo."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import touchdown
from touchdown import _native

prefix = Path(sys.prefix).resolve()
for module in (touchdown, _native):
    where = Path(module.__file__).resolve()
    if prefix not in where.parents:
        sys.exit(f"wheel-check: {module.__name__} imported from {where}, not from {prefix}")

with tempfile.TemporaryDirectory() as tmp:
    log_path = Path(tmp) / "landing.mcap"
    run = touchdown.simulate(seed=3, log=log_path)
    if not run.summary["landed"]:
        sys.exit(f"wheel-check: the landing failed: {run.summary}")
    log = touchdown.read_log(log_path)
    track = log.tables["/pipeline/track"]
    frames = log.images()
    if not log.complete or len(track.log_time_ns) < 10 or frames.ndim != 3:
        sys.exit(f"wheel-check: the log read back wrong: complete={log.complete}, "
                 f"{len(track.log_time_ns)} track rows, frames {frames.shape}")
    if not np.all(np.diff(track.log_time_ns) >= 0):
        sys.exit("wheel-check: the track's times go backwards")
    print(f"wheel-check: {_native.__file__}: landed {run.summary['error_m'] * 100:.1f} cm off; "
          f"log {len(track.log_time_ns)} track rows, {frames.shape[0]} frames")
