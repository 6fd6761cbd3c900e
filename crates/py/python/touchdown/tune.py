"""Gain and threshold search over simulated campaigns, with Optuna.

>>> from touchdown.tune import tune
>>> result = tune({"control.pid_x.kp": (0.002, 0.01), "control.pid_y.kp": (0.002, 0.01)},
...               objective="time_s", trials=20, episodes=10)
>>> result.table            # one row per trial: parameters, metrics, feasibility
>>> result.best_params, result.best_value
>>> result.write_config("tuned.toml")   # loads with `touchdown sim --config tuned.toml`

Every trial runs one campaign (``touchdown.campaign``, episodes ``seed … seed + episodes − 1``,
the same seeds for every trial so that trials compare on equal footing) with the trial's
overrides on top of ``base_config``. The metrics of a campaign (:func:`campaign_metrics`) are
what ``objective`` and ``constraints`` name.

Optuna is an optional dependency (``pip install optuna``).
"""

from __future__ import annotations

import math
import os
import re
import warnings
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from .analysis import campaign_stats

try:  # Python ≥ 3.11
    import tomllib as _toml
except ImportError:  # pragma: no cover - Python 3.9/3.10
    try:
        import tomli as _toml  # type: ignore[no-redef]
    except ImportError:
        _toml = None  # type: ignore[assignment]

__all__ = ["tune", "TuneResult", "campaign_metrics", "write_config", "config_with",
           "resolved_config", "dumps_toml", "DEFAULT_CONSTRAINTS"]

#: Land nearly always, and within 5 cm at the 95th percentile.
DEFAULT_CONSTRAINTS: Dict[str, Tuple[str, float]] = {
    "success_rate": (">=", 0.99),
    "p95_error_m": ("<=", 0.05),
}

#: Metrics where smaller is better (the direction of an objective named without one).
_MAXIMISE = {"success_rate", "landed", "detection_rate"}

Runner = Callable[..., Mapping[str, Any]]
ParamSpec = Union[Tuple[float, float], Tuple[float, float, str], Sequence[Any]]


def _optuna():
    try:
        import optuna
    except ImportError as e:
        raise ImportError(
            "touchdown.tune needs Optuna, an optional dependency: pip install optuna"
        ) from e
    return optuna


def campaign_metrics(table: Mapping[str, Any]) -> Dict[str, float]:
    """The numbers a trial is judged by, from one campaign table.

    Everything :func:`touchdown.analysis.campaign_stats` gives (``success_rate``,
    ``error_m_mean``, ``time_s_mean``, …) plus the short names ``time_s`` (mean landing time),
    ``error_m`` (mean touchdown error), ``p95_error_m``, ``heading_error_deg`` (mean absolute),
    ``centroid_rmse_px`` and ``detection_rmse_px`` (means over all episodes),
    ``detection_rate`` (mean).
    """
    stats = campaign_stats(table)
    m: Dict[str, float] = {k: float(v) for k, v in stats.items()}
    m["time_s"] = stats["time_s_mean"]
    m["error_m"] = stats["error_m_mean"]
    m["p95_error_m"] = stats["error_m_p95"]
    m["heading_error_deg"] = stats["heading_error_deg_mean"]
    for key in ("centroid_rmse_px", "detection_rmse_px", "detection_rate"):
        if key in table:
            v = np.asarray(table[key], dtype=np.float64)
            v = v[np.isfinite(v)]
            m[key] = float(np.mean(v)) if len(v) else math.nan
    return m


def _satisfied(value: float, op: str, bound: float) -> Tuple[bool, float]:
    """(ok, violation ≥ 0) of ``value op bound``; NaN never satisfies."""
    if not math.isfinite(value):
        return False, math.inf
    if op in (">=", ">"):
        return (value >= bound if op == ">=" else value > bound), max(0.0, bound - value)
    if op in ("<=", "<"):
        return (value <= bound if op == "<=" else value < bound), max(0.0, value - bound)
    if op == "==":
        return value == bound, abs(value - bound)
    raise ValueError(f"constraint operator {op!r} is not one of >=, >, <=, <, ==")


def _check_constraints(constraints: Mapping[str, Tuple[str, float]]) -> None:
    for name, spec in constraints.items():
        if not (isinstance(spec, (tuple, list)) and len(spec) == 2):
            raise ValueError(f"constraint {name!r} must be (operator, bound), got {spec!r}")
        _satisfied(0.0, spec[0], float(spec[1]))


class TuneResult:
    """What a study came to.

    ``table``: one row per trial (DataFrame when pandas is installed, else a dict of lists)
    with ``trial``, the parameters, ``value`` (the objective), ``feasible``, ``violation``
    and every metric (``metric.<name>``). ``best_params`` / ``best_value``: of the best
    feasible trial (if no trial is feasible: the one closest to feasible, and ``feasible`` is
    False). ``base_config``: the config the overrides apply to, ``base_tree`` every key of
    it as the trials ran it; ``fixed``: the overrides of every trial. ``study``: the Optuna
    study.
    """

    def __init__(self, rows: List[Dict[str, Any]], params: Sequence[str], objective: str,
                 direction: str, base_config: Optional[str], study: Any,
                 fixed: Optional[Mapping[str, Any]] = None,
                 base_tree: Optional[Mapping[str, Any]] = None):
        self.rows = rows
        self.fixed: Dict[str, Any] = dict(fixed or {})
        self.base_tree: Optional[Dict[str, Any]] = None if base_tree is None else dict(base_tree)
        self.params = list(params)
        self.objective = objective
        self.direction = direction
        self.base_config = base_config
        self.study = study
        best = _best_row(rows, direction)
        self.best_trial: Optional[int] = best["trial"] if best else None
        self.best_params: Dict[str, Any] = {p: best[p] for p in self.params} if best else {}
        self.best_value: float = best["value"] if best else math.nan
        self.feasible: bool = bool(best and best["feasible"])
        self.best_metrics: Dict[str, float] = (
            {k[len("metric."):]: v for k, v in best.items() if k.startswith("metric.")}
            if best else {})

    @property
    def table(self):
        columns = ["trial"] + self.params + ["value", "feasible", "violation"]
        metric_cols = sorted({k for r in self.rows for k in r if k.startswith("metric.")})
        columns += metric_cols
        try:
            import pandas as pd
        except ImportError:
            return {c: [r.get(c) for r in self.rows] for c in columns}
        return pd.DataFrame([{c: r.get(c) for c in columns} for r in self.rows],
                            columns=columns)

    def write_config(self, path: Union[str, os.PathLike],
                     params: Optional[Mapping[str, Any]] = None) -> Path:
        """Writes a TOML config: the base config with the fixed overrides and the best (or the
        given) parameters. It loads with ``touchdown sim --config FILE`` and
        ``touchdown.simulate(config=FILE)``.
        """
        chosen = dict(self.fixed)
        chosen.update(self.best_params if params is None else params)
        return write_config(path, chosen, base_config=self.base_config, tree=self.base_tree,
                            comment=f"tuned by touchdown.tune: {self.objective} = "
                                    f"{self.best_value:.6g} (trial {self.best_trial}, "
                                    f"{'feasible' if self.feasible else 'NOT feasible'})")

    def __repr__(self) -> str:
        return (f"TuneResult({len(self.rows)} trials, best {self.objective} = "
                f"{self.best_value:.6g} at {self.best_params}, feasible={self.feasible})")


def _best_row(rows: List[Dict[str, Any]], direction: str) -> Optional[Dict[str, Any]]:
    sign = 1.0 if direction == "minimize" else -1.0
    feasible = [r for r in rows if r["feasible"] and math.isfinite(r["value"])]
    if feasible:
        return min(feasible, key=lambda r: (sign * r["value"], r["trial"]))
    finite = [r for r in rows if math.isfinite(r["violation"])]
    if finite:
        return min(finite, key=lambda r: (r["violation"],
                                          sign * r["value"] if math.isfinite(r["value"])
                                          else math.inf, r["trial"]))
    return None


def _suggest(trial: Any, name: str, spec: ParamSpec) -> Any:
    if isinstance(spec, (tuple, list)) and len(spec) in (2, 3) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in spec[:2]):
        low, high = spec[0], spec[1]
        log = len(spec) == 3 and spec[2] == "log"
        if len(spec) == 3 and spec[2] not in ("log", "linear"):
            raise ValueError(f"parameter {name!r}: third element must be 'log' or 'linear'")
        if low > high:
            raise ValueError(f"parameter {name!r}: low {low} is above high {high}")
        if isinstance(low, int) and isinstance(high, int):
            return trial.suggest_int(name, low, high, log=log)
        return trial.suggest_float(name, float(low), float(high), log=log)
    if isinstance(spec, (tuple, list)) and len(spec) > 0:
        return trial.suggest_categorical(name, list(spec))
    raise ValueError(f"parameter {name!r}: expected (low, high), (low, high, 'log') or a list "
                     f"of choices, got {spec!r}")


def _default_runner(episodes: int, seed: int, overrides: Mapping[str, Any],
                    workers: Optional[int], config: Optional[str]) -> Mapping[str, Any]:
    import touchdown

    return touchdown.campaign(episodes, seed=seed, overrides=dict(overrides), workers=workers,
                              config=config)


def tune(params: Mapping[str, ParamSpec], objective: str = "time_s",
         constraints: Optional[Mapping[str, Tuple[str, float]]] = None, trials: int = 20,
         episodes: int = 10, seed: int = 1, workers: Optional[int] = None,
         base_config: Optional[Union[str, os.PathLike]] = None, direction: Optional[str] = None,
         fixed: Optional[Mapping[str, Any]] = None, include_baseline: bool = True,
         sampler_seed: Optional[int] = 0, runner: Optional[Runner] = None,
         study: Any = None, show_progress: bool = False) -> TuneResult:
    """Searches ``params`` for the best ``objective`` subject to ``constraints``.

    Args:
        params: ``{config key: (low, high)}`` (floats → uniform, ints → integers; a third
            element ``"log"`` samples on a log scale) or ``{key: [choices]}``. Keys are dotted
            config paths as in overrides, e.g. ``"control.pid_x.kp"``.
        objective: a metric of :func:`campaign_metrics` (``time_s``, ``error_m``,
            ``p95_error_m``, ``success_rate``, …).
        constraints: ``{metric: (op, bound)}`` with op one of ``>=``, ``>``, ``<=``, ``<``,
            ``==``; default :data:`DEFAULT_CONSTRAINTS`. ``{}`` for none. Passed to Optuna's
            sampler as constraints (TPE) and used to pick the best trial.
        trials: how many campaigns to run (including the baseline).
        episodes, seed, workers: of each campaign (the same seeds in every trial).
        base_config: a TOML file the overrides apply to (None: the built-in defaults).
        direction: ``"minimize"`` or ``"maximize"``; default: maximise success/detection
            rates, minimise anything else.
        fixed: overrides applied in every trial (e.g. ``{"scenario.timeout_s": 30}``); they
            are written by :meth:`TuneResult.write_config` too.
        include_baseline: the first trial evaluates the base config's own values of
            ``params`` (when they are known and inside the ranges), so the result is never
            worse than what you started from.
        sampler_seed: seed of the TPE sampler (None: random).
        runner: ``runner(episodes, seed, overrides, workers, config) -> campaign table``
            (``config``: the whole base config as TOML text); default
            :func:`touchdown.campaign` (see :mod:`touchdown.distributed` for Ray).
        study: an existing Optuna study to continue (its sampler and direction are used).
    """
    if not params:
        raise ValueError("tune needs at least one parameter to search")
    if trials < 1 or episodes < 1:
        raise ValueError(f"trials ({trials}) and episodes ({episodes}) must be at least 1")
    constraints = dict(DEFAULT_CONSTRAINTS if constraints is None else constraints)
    _check_constraints(constraints)
    if direction is None:
        direction = "maximize" if objective in _MAXIMISE else "minimize"
    if direction not in ("minimize", "maximize"):
        raise ValueError(f"direction must be 'minimize' or 'maximize', got {direction!r}")
    config = None if base_config is None else str(base_config)
    if config is not None and not Path(config).is_file():
        raise FileNotFoundError(f"base config {config} does not exist")
    fixed = dict(fixed or {})
    optuna = _optuna()
    runner = runner or _default_runner
    rows: List[Dict[str, Any]] = []
    names = list(params)

    def constraint_values(trial: Any) -> Sequence[float]:
        return trial.user_attrs.get("violations", [0.0])

    # Optuna ≥ 5 takes constraints from the trial (set_constraint); older ones from the sampler.
    per_trial_constraints = hasattr(optuna.trial.Trial, "set_constraint")
    if study is None:
        sampler_kwargs: Dict[str, Any] = {"seed": sampler_seed}
        if constraints and not per_trial_constraints:
            sampler_kwargs["constraints_func"] = constraint_values
        sampler = optuna.samplers.TPESampler(**sampler_kwargs)
        study = optuna.create_study(direction=direction, sampler=sampler)
    else:
        direction = "maximize" if study.direction == optuna.study.StudyDirection.MAXIMIZE \
            else "minimize"

    # Every trial runs the whole effective config (as TOML text) with its overrides: the same
    # config that write_config writes, and no file needed where the campaign runs (Ray).
    base_tree = resolved_config(config)
    trial_config = dumps_toml(base_tree)
    if include_baseline:
        baseline = _baseline_values(names, params, base_tree)
        if baseline is not None:
            study.enqueue_trial(baseline, skip_if_exists=True)

    def run_trial(trial: Any) -> float:
        values = {name: _suggest(trial, name, params[name]) for name in names}
        overrides = dict(fixed)
        overrides.update(values)
        table = runner(episodes, seed, overrides, workers, trial_config)
        metrics = campaign_metrics(table)
        if objective not in metrics:
            raise KeyError(f"objective {objective!r} is not a campaign metric; "
                           f"known: {', '.join(sorted(metrics))}")
        violations = []
        feasible = True
        for name, (op, bound) in constraints.items():
            if name not in metrics:
                raise KeyError(f"constraint {name!r} is not a campaign metric; "
                               f"known: {', '.join(sorted(metrics))}")
            ok, violation = _satisfied(metrics[name], op, float(bound))
            feasible &= ok
            # Optuna wants ≤ 0 for feasible; a strict bound met with equality is a tiny > 0.
            violations.append(violation if not ok and violation > 0 else (0.0 if ok else 1e-12))
        trial.set_user_attr("violations", [min(v, 1e12) for v in violations])
        if per_trial_constraints:
            for name, v in zip(constraints, violations):
                trial.set_constraint(name, min(v, 1e12))
        value = metrics[objective]
        row: Dict[str, Any] = {"trial": trial.number, **values, "value": value,
                               "feasible": feasible, "violation": float(sum(violations))}
        row.update({f"metric.{k}": v for k, v in metrics.items()})
        rows.append(row)
        # A NaN objective (nothing landed) must not be the best: report the worst value.
        if not math.isfinite(value):
            return math.inf if direction == "minimize" else -math.inf
        return value

    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", category=optuna.exceptions.ExperimentalWarning)
            study.optimize(run_trial, n_trials=trials, show_progress_bar=show_progress,
                           catch=())
    finally:
        optuna.logging.set_verbosity(verbosity)
    return TuneResult(rows, names, objective, direction, config, study, fixed, base_tree)


def _baseline_values(names: Sequence[str], params: Mapping[str, ParamSpec],
                     tree: Mapping[str, Any]) -> Optional[Dict[str, Any]]:
    """The values of ``names`` in the config ``tree`` if all are there and inside their
    ranges."""
    values: Dict[str, Any] = {}
    for name in names:
        node: Any = tree
        for part in name.split("."):
            if not isinstance(node, Mapping) or part not in node:
                return None
            node = node[part]
        spec = params[name]
        if isinstance(spec, (tuple, list)) and len(spec) in (2, 3) and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in spec[:2]):
            if not (isinstance(node, (int, float)) and spec[0] <= node <= spec[1]):
                return None
            node = int(node) if isinstance(spec[0], int) and isinstance(spec[1], int) \
                else float(node)
        elif node not in list(spec):
            return None
        values[name] = node
    return values


def resolved_config(base_config: Optional[Union[str, os.PathLike]] = None) -> Dict[str, Any]:
    """Every key of the effective config: the defaults with ``base_config``'s values over them,
    as a nested dict, a relative ``pad.template`` made absolute (so that the tree points at the
    same image wherever it is written).

    Written out whole, the config means the same to the Rust loader whatever its defaults for a
    partly given section are (a ``[control.pid_y]`` with only ``kp`` takes the other gains from
    the PID's own defaults, not pid_y's). If the native module cannot resolve it (a config that
    only flies SITL), the file's own keys, with a warning.
    """
    config = None if base_config is None else os.fspath(base_config)
    text, probe = _resolved_config_text(config)
    if text is not None and _toml is not None:
        tree = _toml.loads(text)
        if probe:
            # The probe flew one frame: its timeout is not the config's. The file's own value,
            # or none (the loader's default; a plain number, so leaving it out is safe).
            own = _load_toml(Path(config)).get("scenario", {}) if config is not None else {}
            scenario = tree.get("scenario", {})
            if isinstance(own, dict) and "timeout_s" in own:
                scenario["timeout_s"] = own["timeout_s"]
            else:
                scenario.pop("timeout_s", None)
    else:
        warnings.warn(f"cannot resolve the config {config or '<defaults>'} through touchdown; "
                      "using its own keys only", RuntimeWarning, stacklevel=2)
        tree = _load_toml(Path(config)) if config is not None else {}
    if config is not None:
        pad = tree.get("pad")
        if isinstance(pad, dict) and isinstance(pad.get("template"), str):
            template = Path(pad["template"])
            if not template.is_absolute():
                pad["template"] = str((Path(config).parent / template).resolve())
    return tree


def _resolved_config_text(config: Optional[str]) -> Tuple[Optional[str], bool]:
    """(the effective config as TOML or None, whether it came from a probe flight).

    From ``touchdown.default_config`` when the native module has it; otherwise from the log of a
    one-frame simulation (``scenario.timeout_s`` = 0.1), whose metadata records the full config
    (about half a second).
    """
    try:
        import touchdown
    except ImportError:
        return None, False
    f = getattr(touchdown, "default_config", None)
    if callable(f):
        try:
            text = f(config) if config is not None else f()
            if isinstance(text, str):
                return text, False
        except Exception:  # noqa: BLE001 - an older signature: fall through to the probe
            pass
    import tempfile

    try:
        with tempfile.TemporaryDirectory(prefix="touchdown-config-") as d:
            path = os.path.join(d, "config.mcap")
            touchdown.simulate(config=config, seed=0, log=path, **{"scenario.timeout_s": 0.1})
            text = touchdown.read_log(path).config
        return (text, True) if isinstance(text, str) and text.strip() else (None, False)
    except Exception:  # noqa: BLE001 - e.g. a config that only flies SITL: no resolution
        return None, False


# ---------------------------------------------------------------------------------------------
# Writing configs


def _load_toml(path: Path) -> Dict[str, Any]:
    if _toml is None:
        raise ImportError("reading TOML needs tomli on Python < 3.11: pip install tomli")
    with open(path, "rb") as f:
        return _toml.load(f)


def config_with(overrides: Mapping[str, Any],
                base_config: Optional[Union[str, os.PathLike]] = None,
                tree: Optional[Mapping[str, Any]] = None) -> Dict[str, Any]:
    """The config (``tree``, else :func:`resolved_config` of ``base_config``) with the dotted
    ``overrides`` set, as a new nested dict."""
    import copy

    out: Dict[str, Any] = copy.deepcopy(dict(tree)) if tree is not None \
        else resolved_config(base_config)
    for key, value in overrides.items():
        parts = str(key).replace("__", ".").split(".")
        if not all(parts):
            raise ValueError(f"override key {key!r} is not a dotted config path")
        node = out
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ValueError(f"override {key!r}: {part!r} is a value, not a table")
            node = child
        node[parts[-1]] = _plain(value)
    return out


def _plain(value: Any) -> Any:
    """numpy scalars and arrays → Python values TOML can hold."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def write_config(path: Union[str, os.PathLike], overrides: Mapping[str, Any],
                 base_config: Optional[Union[str, os.PathLike]] = None,
                 comment: Optional[str] = None,
                 tree: Optional[Mapping[str, Any]] = None) -> Path:
    """Writes the whole effective config (``tree``, else :func:`resolved_config` of
    ``base_config``) with ``overrides`` applied as a TOML file; returns its path. It loads with
    ``touchdown sim --config FILE`` and ``touchdown.simulate(config=FILE)``."""
    header = "# touchdown configuration"
    if base_config is not None:
        header += f": {base_config} with overrides"
    header += " (every key; `touchdown config --config FILE` prints what it resolves to)\n"
    if comment:
        header += "".join(f"# {line}\n" for line in comment.splitlines())
    text = header + dumps_toml(config_with(overrides, base_config, tree))
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return out


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else _string(k)


def _string(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ch == "\r":
            out.append("\\r")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _value(v: Any) -> str:
    v = _plain(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        text = repr(v)  # shortest round-trip representation
        return text if any(c in text for c in ".eE") else text + ".0"
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_key(str(k))} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} ({type(v).__name__}) to TOML")


def dumps_toml(tree: Mapping[str, Any]) -> str:
    """A nested dict as TOML: scalars and arrays first, then one ``[table]`` per sub-dict."""
    lines: List[str] = []

    def emit(node: Mapping[str, Any], prefix: List[str]) -> None:
        scalars = [(k, v) for k, v in node.items() if not isinstance(v, Mapping)]
        tables = [(k, v) for k, v in node.items() if isinstance(v, Mapping)]
        if prefix and (scalars or not tables):
            lines.append("")
            lines.append("[" + ".".join(_key(p) for p in prefix) + "]")
        for k, v in scalars:
            lines.append(f"{_key(str(k))} = {_value(v)}")
        for k, v in tables:
            emit(v, prefix + [str(k)])

    emit(tree, [])
    return "\n".join(lines).lstrip("\n") + "\n"
