"""touchdown.tune: the TOML writer, constraint handling, and a short Optuna study."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

import touchdown
from touchdown import tune as tune_mod
from touchdown.tune import TuneResult, campaign_metrics, dumps_toml, tune, write_config

try:
    import tomllib
except ImportError:  # Python < 3.11
    import tomli as tomllib  # type: ignore[no-redef]

REPO = Path(__file__).resolve().parents[3]


def touchdown_bin() -> Path:
    path = Path(os.environ.get("TOUCHDOWN_BIN", REPO / "target" / "release" / "touchdown"))
    if not path.is_file():
        pytest.skip(f"the touchdown binary is not at {path}: build it (cargo build --release) "
                    "or set TOUCHDOWN_BIN")
    return path


def binary_defaults() -> dict:
    done = subprocess.run([str(touchdown_bin()), "config"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    return tomllib.loads(done.stdout)


def test_baseline_values_are_the_defaults_under_the_base_file(tmp_path):
    params = {"control.pid_x.kp": (0.0, 1.0), "control.pid_yaw.kd": (0.0, 1.0)}
    defaults = binary_defaults()
    # Written out, the resolved defaults are the defaults.
    written = write_config(tmp_path / "defaults.toml", {}, tree=tune_mod.resolved_config(None))
    done = subprocess.run([str(touchdown_bin()), "config", "--config", str(written)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert tomllib.loads(done.stdout) == defaults
    assert tune_mod._baseline_values(list(params), params, tune_mod.resolved_config()) == {
        "control.pid_x.kp": defaults["control"]["pid_x"]["kp"],
        "control.pid_yaw.kd": defaults["control"]["pid_yaw"]["kd"]}
    base = tmp_path / "base.toml"
    base.write_text("[control.pid_x]\nkp = 0.25\n")
    tree = tune_mod.resolved_config(base)
    assert tune_mod._baseline_values(list(params), params, tree) == {
        "control.pid_x.kp": 0.25, "control.pid_yaw.kd": defaults["control"]["pid_yaw"]["kd"]}
    # A base value outside the range searched is no baseline.
    assert tune_mod._baseline_values(["control.pid_x.kp"], {"control.pid_x.kp": (0.5, 1.0)},
                                     tree) is None


def test_toml_writer_round_trips():
    tree = {
        "title": 'quotes " and \\ backslash\nnewline',
        "n": 3,
        "x": 0.1,
        "tiny": 1.2345678901234567e-05,
        "whole": 2.0,
        "flag": False,
        "list": [1.0, 2.5, -3.0],
        "a": {"b": {"c": 1, "d": [0.0, 0.0]}, "e": "f"},
        "only_tables": {"inner": {"k": True}},
        "key with space": 1,
    }
    text = dumps_toml(tree)
    back = tomllib.loads(text)
    assert back == tree
    assert isinstance(back["whole"], float)  # 2.0 stays a float, not the integer 2


def test_written_config_is_what_the_binary_loads(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text('[pad]\nside_m = 1.2\n\n[control.pid_x]\nkp = 0.004\n')
    out = write_config(tmp_path / "sub" / "tuned.toml",
                       {"control.pid_x.kp": 0.0061, "control.pid_yaw.kd": 0.002,
                        "scenario.timeout_s": 25.0}, base_config=base)
    done = subprocess.run([str(touchdown_bin()), "config", "--config", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    effective = tomllib.loads(done.stdout)
    assert effective["control"]["pid_x"]["kp"] == 0.0061
    assert effective["control"]["pid_yaw"]["kd"] == 0.002
    assert effective["scenario"]["timeout_s"] == 25.0
    assert effective["pad"]["side_m"] == 1.2  # the base config's own value is kept
    # Keys not overridden keep their defaults, also beside an override in the same section
    # (the file holds every key: the loader's defaults for a partly given section differ).
    defaults = binary_defaults()
    assert effective["control"]["pid_yaw"]["kp"] == defaults["control"]["pid_yaw"]["kp"]
    assert effective["control"]["pid_yaw"]["output_limit"] == \
        defaults["control"]["pid_yaw"]["output_limit"]


def test_relative_template_of_the_base_stays_pointing_at_the_same_file(tmp_path):
    (tmp_path / "pads").mkdir()
    done = subprocess.run([str(touchdown_bin()), "pad", "--out", str(tmp_path / "pads" / "p.png"),
                           "--pixels", "256"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    base = tmp_path / "pads" / "base.toml"
    base.write_text('[pad]\ntemplate = "p.png"\nside_m = 0.5\n')
    out = write_config(tmp_path / "elsewhere" / "tuned.toml", {"scenario.timeout_s": 0.5},
                       base_config=base)
    tree = tomllib.loads(out.read_text())
    assert tree["pad"]["template"] == str((tmp_path / "pads" / "p.png").resolve())
    assert tree["pad"]["side_m"] == 0.5
    # It flies from anywhere.
    summary = touchdown.simulate(config=str(out), seed=1).summary
    assert summary["frames"] >= 1


def test_bad_override_keys_and_constraints_are_refused():
    with pytest.raises(ValueError, match="dotted"):
        tune_mod.config_with({"control..kp": 1.0}, tree={})
    with pytest.raises(ValueError, match="is a value"):
        tune_mod.config_with({"a": 1, "a.b": 2}, tree={})
    with pytest.raises(ValueError, match="operator"):
        tune({"control.pid_x.kp": (0.001, 0.01)}, constraints={"success_rate": ("=>", 1.0)})


def test_best_trial_is_feasible_first_then_closest_to_feasible():
    rows = [
        {"trial": 0, "p": 1.0, "value": 5.0, "feasible": True, "violation": 0.0},
        {"trial": 1, "p": 2.0, "value": 3.0, "feasible": False, "violation": 0.2},
        {"trial": 2, "p": 3.0, "value": 4.0, "feasible": True, "violation": 0.0},
    ]
    r = TuneResult(rows, ["p"], "time_s", "minimize", None, None)
    assert (r.best_trial, r.best_value, r.feasible) == (2, 4.0, True)
    r = TuneResult(rows, ["p"], "time_s", "maximize", None, None)
    assert r.best_trial == 0
    infeasible = [dict(row, feasible=False, violation=0.5 + row["trial"]) for row in rows]
    r = TuneResult(infeasible, ["p"], "time_s", "minimize", None, None)
    assert (r.best_trial, r.feasible) == (0, False)


def test_missing_optuna_is_a_clear_import_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "optuna", None)
    with pytest.raises(ImportError, match="pip install optuna"):
        tune({"control.pid_x.kp": (0.001, 0.01)}, trials=1, episodes=1)


def test_campaign_metrics_from_a_table():
    table = {"seed": [1, 2, 3, 4], "landed": [True, True, True, False],
             "time_s": [10.0, 20.0, 30.0, 90.0], "error_x_m": [0.0, 0.0, 0.0, 1.0],
             "error_y_m": [0.0, 0.0, 0.0, 1.0], "error_m": [0.01, 0.02, 0.03, 2.0],
             "heading_error_deg": [1.0, -1.0, 1.0, 0.0],
             "detection_rate": [1.0, 1.0, 0.5, 0.5]}
    m = campaign_metrics(table)
    assert m["success_rate"] == 0.75
    assert m["time_s"] == pytest.approx(20.0)  # landed only
    assert m["p95_error_m"] == 0.03
    assert m["heading_error_deg"] == pytest.approx(1.0)  # absolute
    assert m["detection_rate"] == pytest.approx(0.75)  # every episode


def test_a_short_study_keeps_or_improves_and_writes_a_config_that_loads(tmp_path):
    pytest.importorskip("optuna", reason="optuna is not installed (pip install optuna)")
    base = tmp_path / "base.toml"
    base.write_text("[scenario]\ntimeout_s = 30.0\n\n[control.pid_x]\nkp = 0.005\n")
    params = {"control.pid_x.kp": (0.003, 0.008), "control.pid_y.kp": (0.004, 0.008)}
    episodes, seed = 2, 11
    result = tune(params, objective="time_s", trials=3, episodes=episodes, seed=seed,
                  base_config=base, constraints={"success_rate": (">=", 1.0)})
    table = result.table
    assert len(table) == 3 and set(params) <= set(table.columns)
    # Trial 0 is the base config itself: the same campaign run directly gives the same value.
    direct = campaign_metrics(touchdown.campaign(episodes, seed=seed, config=str(base)))
    assert table.loc[0, "control.pid_x.kp"] == 0.005
    assert table.loc[0, "control.pid_y.kp"] == binary_defaults()["control"]["pid_y"]["kp"]
    assert table.loc[0, "value"] == pytest.approx(direct["time_s"], rel=1e-12)
    if direct["success_rate"] >= 1.0:
        assert result.feasible and result.best_value <= direct["time_s"]
    for name, (low, high) in params.items():
        assert all(low <= v <= high for v in table[name])
    # The config written holds the best parameters: run from it, the campaign reproduces the
    # best trial's objective, and simulate() accepts it.
    path = result.write_config(tmp_path / "tuned.toml")
    again = campaign_metrics(touchdown.campaign(episodes, seed=seed, config=str(path)))
    assert again["time_s"] == pytest.approx(result.best_value, rel=1e-12) or (
        math.isnan(again["time_s"]) and math.isnan(result.best_value))
    summary = touchdown.simulate(config=str(path), seed=seed).summary
    assert summary["seed"] == seed and "landed" in summary
