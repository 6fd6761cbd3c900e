#!/usr/bin/env python3
"""The fidelity table and descent profiles from a `scripts/fidelity` campaign.

usage: .venv/bin/python scripts/fidelity_report.py [DIR] [--png docs/fidelity-descent.png]

Prints a Markdown table (one row per variant: landed, touchdown error mean and worst, heading
error, time from engagement to touchdown and its ratio to the built-in vehicle's on the same
seeds, the speed over the pad at the first contact) and a per-seed table, and draws height
over time from engagement for every run (truth from each run's MCAP log, read with the
touchdown wheel). Runs without a summary count as not landed.
"""
import argparse
import json
import math
import sys
from pathlib import Path

VARIANTS = [
    ("builtin", "built-in vehicle (in process)"),
    ("px4", "PX4 SITL, daemon"),
    ("ardupilot", "ArduPilot SITL, daemon"),
    ("px4-landing-target", "PX4 SITL, its precision landing"),
    ("ardupilot-landing-target", "ArduPilot SITL, its PrecLand"),
]


def load(out: Path):
    runs = {}
    for variant, _ in VARIANTS:
        for path in sorted(out.glob(f"{variant}-seed*.json")):
            stem = path.stem
            if stem.endswith(".daemon"):
                continue
            seed_text = stem[len(variant) + len("-seed"):]
            if not seed_text.isdigit():
                continue
            lines = [l for l in path.read_text().splitlines() if l.startswith("{")]
            summary = json.loads(lines[-1]) if lines else None
            runs.setdefault(variant, {})[int(seed_text)] = summary
    return runs


def mean(xs):
    return sum(xs) / len(xs) if xs else math.nan


def table(runs):
    base = runs.get("builtin", {})
    rows = ["| platform | landed | error mean (cm) | error worst (cm) | heading error mean (°) "
            "| time mean (s) | time / built-in | speed over the pad at contact, mean (m/s) |",
            "|---|---|---|---|---|---|---|---|"]
    for variant, label in VARIANTS:
        seeds = runs.get(variant)
        if not seeds:
            continue
        ok = {s: d for s, d in seeds.items() if d and d["landed"]}
        errors = [d["error_m"] * 100 for d in ok.values()]
        headings = [abs(d["heading_error_deg"]) for d in ok.values()]
        times = [d["time_s"] for d in ok.values()]
        # Older summaries (before it was scored) have no speed over the pad.
        over_pad = [d["touchdown_speed_over_pad_mps"] for d in ok.values()
                    if isinstance(d.get("touchdown_speed_over_pad_mps"), (int, float))]
        both = [s for s in ok if base.get(s) and base[s]["landed"]]
        ratio = (sum(ok[s]["time_s"] for s in both) / sum(base[s]["time_s"] for s in both)
                 if both and variant != "builtin" else math.nan)
        rows.append(
            f"| {label} | {len(ok)}/{len(seeds)} | {mean(errors):.1f} | "
            f"{max(errors) if errors else math.nan:.1f} | {mean(headings):.1f} | "
            f"{mean(times):.1f} | {'—' if math.isnan(ratio) else f'{ratio:.2f}'} | "
            f"{f'{mean(over_pad):.2f}' if over_pad else '—'} |")
    return "\n".join(rows)


def per_seed(runs):
    variants = [v for v, _ in VARIANTS if v in runs]
    seeds = sorted({s for v in variants for s in runs[v]})
    rows = ["| seed | " + " | ".join(variants) + " |", "|---" * (len(variants) + 1) + "|"]
    for s in seeds:
        cells = []
        for v in variants:
            d = runs[v].get(s)
            if d is None:
                cells.append("no summary")
            elif not d["landed"]:
                cells.append(f"**{d['reason'][:40]}**")
            else:
                cells.append(f"{d['error_m'] * 100:.1f} cm, {d['time_s']:.1f} s")
        rows.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def profiles(out: Path, runs, png: Path):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np
        import touchdown
    except ImportError as e:
        print(f"no descent profiles ({e}): build the wheel into .venv (scripts/test does)",
              file=sys.stderr)
        return
    shown = [(v, label) for v, label in VARIANTS if v in runs]
    fig, axes = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 3.6), sharey=True,
                             squeeze=False)
    for ax, (variant, label) in zip(axes[0], shown):
        for seed, d in sorted(runs[variant].items()):
            log_path = out / f"{variant}-seed{seed}.mcap"
            if not d or not log_path.exists():
                continue
            try:
                truth = touchdown.read_log(str(log_path)).tables["/sim/truth"]
            except Exception as e:  # a damaged log is reported, not fatal to the rest
                print(f"{log_path}: {e}", file=sys.stderr)
                continue
            t = np.asarray(truth["t_ns"], dtype=np.float64) * 1e-9
            h = -np.asarray(truth["position_ned_m.2"], dtype=np.float64)
            # Engagement: the touchdown (the first sample within 5 cm of the lowest, after the
            # daemon's first phase change, whose time the summary gives from the run's start,
            # about when its first truth sample came) minus the summary's time from engagement
            # to touchdown.
            if not d["landed"] or not d["phases"]:
                continue
            after = t >= t[0] + d["phases"][0][0]
            low = np.nonzero(after & (h < np.nanmin(h) + 0.05))[0]
            if len(low) == 0:
                continue
            t_touch = t[low[0]]
            t_rel = t - (t_touch - d["time_s"])
            keep = (t_rel > -2) & (t_rel < d["time_s"] + 2)
            ax.plot(t_rel[keep], h[keep], lw=1, alpha=0.7)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("time from engagement (s)")
        ax.grid(True, alpha=0.3)
    axes[0][0].set_ylabel("true height (m)")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=90)
    print(f"descent profiles: {png}", file=sys.stderr)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dir", nargs="?", default="runs/fidelity", type=Path)
    p.add_argument("--png", type=Path, default=Path("docs/fidelity-descent.png"))
    a = p.parse_args()
    if not a.dir.is_dir():
        sys.exit(f"fidelity_report: {a.dir} is not a directory (run scripts/fidelity first)")
    runs = load(a.dir)
    if not runs:
        sys.exit(f"fidelity_report: no runs in {a.dir}")
    print(table(runs))
    print()
    print(per_seed(runs))
    profiles(a.dir, runs, a.png)


if __name__ == "__main__":
    main()
