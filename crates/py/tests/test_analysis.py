"""touchdown.analysis: the paper's tables against the Rust side's numbers, and the figures."""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

import touchdown
from touchdown import analysis

REPO = Path(__file__).resolve().parents[3]


def touchdown_bin() -> Path:
    path = Path(os.environ.get("TOUCHDOWN_BIN", REPO / "target" / "release" / "touchdown"))
    if not path.is_file():
        pytest.skip(f"the touchdown binary is not at {path}: build it (cargo build --release) "
                    "or set TOUCHDOWN_BIN")
    return path


@pytest.fixture(scope="module")
def short_config(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("config") / "short.toml"
    path.write_text("[scenario]\ntimeout_s = 30.0\n")
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory, short_config):
    """Two simulated landings logged by the binary: [(path, summary printed by the binary)]."""
    out = tmp_path_factory.mktemp("logs")
    runs = []
    for seed in (3, 4):
        path = out / f"sim-{seed}.mcap"
        done = subprocess.run(
            [str(touchdown_bin()), "sim", "--config", str(short_config), "--seed", str(seed),
             "--json", "--log", str(path)],
            capture_output=True, text=True, timeout=120)
        assert done.returncode in (0, 1), done.stderr
        runs.append((path, json.loads(done.stdout.strip().splitlines()[-1])))
    return runs


def close(a: float, b: float, rel: float = 1e-9, abs_: float = 1e-12) -> bool:
    if a is None or b is None:
        return a is None and b is None
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return math.isclose(a, b, rel_tol=rel, abs_tol=abs_)


def png_size(path: Path):
    with open(path, "rb") as f:
        head = f.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


# --- ground truth ----------------------------------------------------------------------------


def test_projected_truth_reproduces_the_logged_centre(logs):
    g = analysis.truth_geometry(logs[0][0])
    assert len(g["t_ns"]) > 20
    np.testing.assert_allclose(g["x_projected"], g["x"], atol=1e-6)
    np.testing.assert_allclose(g["y_projected"], g["y"], atol=1e-6)
    # The pad grows in the image as the vehicle descends.
    seen = g["in_view"]
    assert g["w"][seen][-1] > 2 * g["w"][seen][0]


def level_log(height_m: float, offsets: dict, symmetry_deg: float = 90.0) -> dict:
    """A synthetic log: a level camera straight over the pad, and an observation and a track
    that are the truth plus ``offsets`` (per state)."""
    n = 4
    t = np.arange(n, dtype=np.int64) * 100_000_000
    f = 320.0 / math.tan(1.0)
    truth_w = f * 0.9 / height_m
    truth = {
        "t_ns": t, "sequence": np.arange(n), "in_view": np.ones(n, bool),
        "centre_px.0": np.full(n, 319.5), "centre_px.1": np.full(n, 239.5),
        "position_ned_m.0": np.zeros(n), "position_ned_m.1": np.zeros(n),
        "position_ned_m.2": np.full(n, -height_m),
        "roll_rad": np.zeros(n), "pitch_rad": np.zeros(n), "yaw_rad": np.zeros(n),
        "pad_centre_ned_m.0": np.zeros(n), "pad_centre_ned_m.1": np.zeros(n),
        "pad_yaw_rad": np.zeros(n),
    }

    def estimate(status=None):
        cols = {
            "t_ns": t,
            "centre_px": np.stack([np.full(n, 319.5 + offsets.get("x", 0.0)),
                                   np.full(n, 239.5 + offsets.get("y", 0.0))], axis=1),
            "width_px": np.full(n, truth_w + offsets.get("w", 0.0)),
            "height_px": np.full(n, truth_w + offsets.get("h", 0.0)),
            "theta_deg": np.full(n, offsets.get("theta", 0.0)),
        }
        if status is not None:
            cols["status"] = status
        return cols

    config = ("[pad]\nside_m = 0.9\n[camera]\nwidth_px = 640\nheight_px = 480\nhfov_rad = 2.0\n"
              f"[detector]\nsymmetry_deg = {symmetry_deg}\n")
    return {
        "/sim/truth": truth,
        "/pipeline/detection": {"t_ns": t, "searched": np.ones(n, bool)},
        "/pipeline/observation": estimate(),
        # The first frame's track is uninitialised: it must not count.
        "/pipeline/track": estimate(["uninitialised", "locked", "locked", "coasting"]),
        "config": config,
    }


def test_level_camera_sees_the_pad_at_focal_times_side_over_height():
    g = analysis.truth_geometry(level_log(3.0, {}))
    expected = (320.0 / math.tan(1.0)) * 0.9 / 3.0
    np.testing.assert_allclose(g["w"], expected, rtol=1e-12)
    np.testing.assert_allclose(g["h"], expected, rtol=1e-12)
    np.testing.assert_allclose(g["theta"], 0.0, atol=1e-9)


def test_table_i_errors_per_state_and_theta_wraps_by_symmetry():
    log = level_log(2.0, {"x": 3.0, "y": -4.0, "w": 2.0, "h": -1.0, "theta": 89.0})
    t = analysis.table_i(log).set_index("state")
    assert t.loc["x", "detector_bias"] == pytest.approx(3.0)
    assert t.loc["y", "detector_bias"] == pytest.approx(-4.0)
    assert t.loc["y", "detector_mean"] == pytest.approx(4.0)  # mean of the absolute error
    assert t.loc["w", "kalman_bias"] == pytest.approx(2.0)
    assert t.loc["h", "kalman_rmse"] == pytest.approx(1.0)
    # θ = 89° on a square pad is −1° from 0°, not 89° away.
    assert t.loc["theta", "detector_bias"] == pytest.approx(-1.0)
    assert t.loc["centre", "detector_rmse"] == pytest.approx(5.0)
    assert t.loc["x", "detector_frames"] == 4
    assert t.loc["x", "kalman_frames"] == 3  # not the uninitialised frame


def test_table_i_centre_rmse_is_the_run_summary(logs):
    for path, printed in logs:
        log = touchdown.read_log(str(path))
        t = analysis.table_i(log).set_index("state")
        assert close(t.loc["centre", "kalman_rmse"], printed["centroid_rmse_px"]), path
        assert close(t.loc["centre", "detector_rmse"], printed["detection_rmse_px"]), path
        assert t.loc["centre", "detector_frames"] > 10


def test_table_i_groups_and_pools(logs):
    paths = [p for p, _ in logs]
    pooled = analysis.table_i(paths).set_index("state")
    single = [analysis.table_i(p).set_index("state") for p in paths]
    assert pooled.loc["x", "detector_frames"] == sum(s.loc["x", "detector_frames"] for s in single)
    grouped = analysis.table_i({"a": paths[:1], "b": paths[1:]})
    assert list(grouped["group"].unique()) == ["a", "b"]
    assert len(grouped) == 2 * len(single[0])


def test_table_ii_rmse_per_phase_on_synthetic_commands():
    nan = float("nan")
    log = {"/pipeline/command": {
        "t_ns": np.arange(5, dtype=np.int64),
        "phase": ["idle", "acquire", "acquire", "descend", "descend"],
        "diagnostics.centre_error_px.0": np.array([nan, 3.0, 4.0, 1.0, -1.0]),
        "diagnostics.centre_error_px.1": np.array([nan, 0.0, 0.0, 2.0, 2.0]),
        "diagnostics.heading_error_deg": np.array([nan, 10.0, -10.0, 0.0, 0.0]),
    }}
    t = analysis.table_ii(log).set_index("phase")
    assert list(t.index) == ["acquire", "descend", "all"]  # idle had no errors
    assert t.loc["acquire", "rmse_x_px"] == pytest.approx(math.sqrt(12.5))
    assert t.loc["acquire", "rmse_heading_deg"] == pytest.approx(10.0)
    assert t.loc["descend", "rmse_centre_px"] == pytest.approx(math.sqrt(5.0))
    assert t.loc["all", "steps"] == 4
    assert t.loc["all", "rmse_y_px"] == pytest.approx(math.sqrt(8.0 / 4))


def test_table_ii_phases_of_a_real_run(logs):
    path, printed = logs[0]
    t = analysis.table_ii(path)
    phases = list(t["phase"])
    assert phases[-1] == "all"
    # Every phase the run went through with the pad in sight is there, in order.
    for phase in ("acquire", "descend"):
        assert phase in phases
    assert phases.index("acquire") < phases.index("descend")
    row = t.set_index("phase").loc["all"]
    assert 0 < row["rmse_centre_px"] < 400 and row["steps"] > 10


def test_table_iii_matches_the_rust_campaign(tmp_path, short_config):
    episodes, seed = 3, 1
    done = subprocess.run(
        [str(touchdown_bin()), "campaign", "--config", str(short_config), "--episodes",
         str(episodes), "--seed", str(seed), "--json", "--no-log", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rust = json.loads(done.stdout.strip().splitlines()[-1])
    table = touchdown.campaign(episodes, seed=seed, config=str(short_config))
    mine = analysis.campaign_stats(table)
    native = touchdown.campaign_stats(table)
    for key, value in mine.items():
        expected = rust[key]
        expected = float("nan") if expected is None else expected
        assert close(value, expected), f"{key}: {value} vs the binary's {expected}"
        if key in native:
            assert close(value, native[key]), f"{key}: {value} vs campaign_stats {native[key]}"
    t3 = analysis.table_iii(table).set_index("key")
    assert close(t3.loc["error_m", "mean"], rust["error_m_mean"])
    assert close(t3.loc["time_s", "std"], rust["time_s_std"])
    assert t3.attrs["episodes"] == episodes
    # From the episodes' summaries (as logs carry them) the same numbers come out.
    rows = [{k: table[k][i] for k in table} for i in range(episodes)]
    assert close(analysis.campaign_stats(rows)["error_m_mean"], rust["error_m_mean"])


def test_table_iii_from_logs_uses_their_summaries(logs):
    t3 = analysis.table_iii([p for p, _ in logs])
    landed = [s for _, s in logs if s["landed"]]
    assert t3.attrs["landed"] == len(landed)
    if landed:
        expected = float(np.mean([s["error_m"] for s in landed]))
        assert close(t3.set_index("key").loc["error_m", "mean"], expected)


def test_percentile_rounds_like_rust():
    # The sorted value at index round(p/100 · (n − 1)): round(8.55) = 9, round(1.9) = 2.
    assert analysis._percentile(np.arange(10.0), 95.0) == 9.0
    assert analysis._percentile(np.array([3.0, 1.0, 2.0]), 95.0) == 3.0
    # Half rounds away from zero as in Rust: 0.25 · 2 = 0.5 → 1 (Python's round() gives 0).
    assert analysis._percentile(np.array([1.0, 2.0, 3.0]), 25.0) == 2.0


def test_a_missing_log_is_named():
    with pytest.raises(FileNotFoundError, match="nope.mcap"):
        analysis.table_i("nope.mcap")


# --- figures ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["plot_states", "plot_altitude_velocity", "plot_top_view"])
def test_figures_render_to_png(logs, tmp_path, name):
    path = tmp_path / f"{name}.png"
    log = touchdown.read_log(str(logs[0][0]))
    fig = getattr(analysis, name)(log, path=path, figsize=(8.0, 6.0), dpi=50)
    assert png_size(path) == (400, 300)
    assert path.stat().st_size > 10_000  # lines and labels, not an empty canvas
    assert sum(len(ax.lines) for ax in fig.axes) >= 3


def test_violins_per_detector_and_top_view_of_many(logs, tmp_path):
    paths = [p for p, _ in logs]
    path = tmp_path / "violins.png"
    fig = analysis.plot_error_violins({"sift": paths, "sift again": paths[:1]}, path=path,
                                      dpi=40)
    w, h = png_size(path)
    assert (w, h) == (round(fig.get_figwidth() * 40), round(fig.get_figheight() * 40))
    # Two detectors × (detector, Kalman) violins per visible panel.
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == 4 and all(len(ax.collections) >= 4 for ax in visible)
    top = analysis.plot_top_view(paths, path=tmp_path / "top.png")
    assert len(top.axes[0].lines) >= 3 * len(paths)
