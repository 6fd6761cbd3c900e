"""Fixtures shared by the touchdown wheel's tests: the `touchdown` binary and a log it wrote."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]


def _binary() -> Path:
    """The `touchdown` binary: $TOUCHDOWN_BIN, or built (or found up to date) by cargo."""
    given = os.environ.get("TOUCHDOWN_BIN")
    if given:
        path = Path(given)
        if not path.is_file():
            pytest.fail(f"TOUCHDOWN_BIN={given} is not a file")
        return path
    cargo = shutil.which("cargo")
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    path = target / "release" / "touchdown"
    if cargo is None:
        if path.is_file():
            return path
        pytest.fail("no touchdown binary: build it (cargo build --release) or set TOUCHDOWN_BIN")
    # A no-op when it is up to date; keeps the binary and the wheel from the same sources.
    done = subprocess.run([cargo, "build", "--release", "--quiet", "-p", "touchdown", "--bin",
                           "touchdown"], cwd=REPO, capture_output=True, text=True)
    if done.returncode != 0:
        pytest.fail(f"cargo build of the touchdown binary failed:\n{done.stderr[-3000:]}")
    return path


@pytest.fixture(scope="session")
def touchdown_bin() -> Path:
    return _binary()


def run_json(args, cwd: Path) -> dict:
    """Runs the binary, returns the JSON object on its last stdout line."""
    done = subprocess.run([str(a) for a in args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)
    lines = done.stdout.strip().splitlines()
    if not lines:
        raise AssertionError(f"{args} printed nothing (exit {done.returncode}):\n{done.stderr}")
    return json.loads(lines[-1])


@pytest.fixture(scope="session")
def sim_log(touchdown_bin, tmp_path_factory):
    """`touchdown sim --seed 3 --log FILE --json`: (log path, the printed summary)."""
    d = tmp_path_factory.mktemp("sim")
    path = d / "sim-seed3.mcap"
    summary = run_json([touchdown_bin, "sim", "--seed", "3", "--log", path, "--json"], d)
    assert path.is_file(), summary
    return path, summary
