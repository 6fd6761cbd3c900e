"""touchdown.distributed: Ray and the local runner give the same campaign table."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

import touchdown
from touchdown import distributed
from touchdown.distributed import TABLE_COLUMNS, run_campaign

SHORT = {"scenario.timeout_s": 30.0}


def same_table(a, b) -> None:
    for key in TABLE_COLUMNS:
        x, y = list(np.asarray(a[key]).tolist()), list(np.asarray(b[key]).tolist())
        assert len(x) == len(y), key
        for i, (u, v) in enumerate(zip(x, y)):
            if isinstance(u, float) and isinstance(v, float) and math.isnan(u):
                assert math.isnan(v), f"{key}[{i}]: NaN vs {v}"
            else:
                assert u == v, f"{key}[{i}]: {u!r} vs {v!r}"


@pytest.fixture(scope="module")
def ray_local():
    try:
        import ray
    except ImportError as e:  # the one reason to skip: Ray does not install here
        pytest.skip(f"ray is not importable ({e}); pip install ray to run this test")
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    if started:
        ray.shutdown()


def test_without_ray_it_is_the_local_campaign():
    local = run_campaign(1, seed=5, overrides=SHORT, use_ray=False)
    same_table(local, touchdown.campaign(1, seed=5, overrides=SHORT))


def test_ray_gives_the_local_table_for_the_same_seeds(ray_local):
    episodes, seed = 3, 21
    on_ray = run_campaign(episodes, seed=seed, overrides=SHORT, use_ray=True)
    local = run_campaign(episodes, seed=seed, overrides=SHORT, use_ray=False)
    assert list(np.asarray(on_ray["seed"])) == [seed, seed + 1, seed + 2]
    same_table(on_ray, local)
    # Ray initialised: the default is Ray.
    assert distributed._ray_available()


def test_a_bad_override_on_ray_is_an_error_not_a_table(ray_local):
    with pytest.raises(RuntimeError, match="no_such_key"):
        run_campaign(2, seed=1, overrides={"control.no_such_key": 1.0}, use_ray=True)


def test_a_study_on_ray(ray_local, tmp_path):
    pytest.importorskip("optuna", reason="optuna is not installed (pip install optuna)")
    result = distributed.run_study({"control.pid_x.kp": (0.004, 0.006)}, use_ray=True,
                                   trials=2, episodes=2, seed=3, fixed=SHORT,
                                   constraints={})
    assert len(result.table) == 2
    assert math.isfinite(result.best_value) or not result.feasible
    path = result.write_config(tmp_path / "study.toml")
    assert "pid_x" in path.read_text()


def test_use_ray_without_ray_installed_says_how_to_get_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(ImportError, match="pip install ray"):
        run_campaign(1, use_ray=True)
