"""A self-contained report of one run or a campaign: ``python -m touchdown.report LOG...``.

The HTML file has everything inside it (figures as base64 PNG, tables as HTML): the runs and
their summaries, Table III (touchdown errors), Table I (detector vs Kalman against the
ground truth), Table II (controller RMSE per phase), and the figures: top view of the
trajectories, the states over time, altitude and velocities, error violins per detector.
``--pdf`` writes the same as a PDF beside it (matplotlib's PdfPages).

From Python: :func:`write_report`.
"""

from __future__ import annotations

import argparse
import base64
import datetime as _dt
import html
import io
import math
import os
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

from . import analysis
from .analysis import _run_of, _Run  # one read per log, shared by every table and figure

__all__ = ["write_report", "main"]

_RUN_COLUMNS = ("log", "run", "seed", "detector", "landed", "reason", "time_s", "error_m",
                "error_x_m", "error_y_m", "heading_error_deg", "centroid_rmse_px",
                "detection_rmse_px", "detection_rate", "frames")

_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1100px; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; margin-top: 1.8em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f3f3f3; } td.text { text-align: left; }
figure { margin: 1em 0; } figcaption { color: #555; font-size: 0.9em; }
img { max-width: 100%; height: auto; }
p.note { color: #555; font-size: 0.9em; }
"""


def _fmt(v: Any) -> Tuple[str, bool]:
    """(text, is_text) of one cell."""
    if v is None:
        return "", True
    if isinstance(v, bool):
        return ("yes" if v else "no"), True
    if isinstance(v, float):
        if math.isnan(v):
            return "–", False
        return f"{v:.4g}", False
    if isinstance(v, int):
        return str(v), False
    try:
        import numpy as np

        if isinstance(v, np.bool_):
            return ("yes" if bool(v) else "no"), True
        if isinstance(v, np.integer):
            return str(int(v)), False
        if isinstance(v, np.floating):
            return _fmt(float(v))
    except ImportError:  # pragma: no cover
        pass
    return str(v), True


def _records(table: Any) -> Tuple[List[str], List[List[Any]]]:
    """A DataFrame or dict of lists → (columns, rows)."""
    if hasattr(table, "to_dict") and hasattr(table, "columns") and not isinstance(table, dict):
        cols = [str(c) for c in table.columns]
        return cols, [list(r) for r in table.itertuples(index=False, name=None)]
    cols = [c for c in table.keys() if c != "stats"]
    n = len(table[cols[0]]) if cols else 0
    return cols, [[table[c][i] for c in cols] for i in range(n)]


def html_table(table: Any) -> str:
    """A table (DataFrame or dict of lists) as an HTML ``<table>``."""
    cols, rows = _records(table)
    out = ["<table>", "<tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cols) + "</tr>"]
    for row in rows:
        cells = []
        for v in row:
            text, is_text = _fmt(v)
            cls = ' class="text"' if is_text else ""
            cells.append(f"<td{cls}>{html.escape(text)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _detector_of(run: _Run) -> str:
    det = (run.config or {}).get("detector")
    return str(det.get("kind", "?")) if isinstance(det, dict) else "?"


def _runs_table(runs: Sequence[_Run]):
    rows = []
    for run in runs:
        s = run.summary or {}
        row: Dict[str, Any] = {k: s.get(k) for k in _RUN_COLUMNS}
        row["log"] = Path(run.name).name
        row["detector"] = _detector_of(run)
        row["run"] = run.metadata.get("run")
        if row["seed"] is None and run.metadata.get("seed", "").isdigit():
            row["seed"] = int(run.metadata["seed"])
        if not s:
            row["reason"] = "no summary (the run did not finish)"
        rows.append(row)
    return analysis._frame(rows, list(_RUN_COLUMNS))


def _sections(runs: List[_Run]) -> List[Tuple[str, str, Any]]:
    """[(kind, title, payload)] with kind "table" (payload a table), "figure" (a Figure),
    or "note" (text)."""
    sections: List[Tuple[str, str, Any]] = []
    sections.append(("table", "Runs", _runs_table(runs)))
    with_summary = [r for r in runs if r.summary]
    if with_summary:
        t3 = analysis.table_iii(with_summary)
        stats = t3.attrs if hasattr(t3, "attrs") else t3["stats"]
        sections.append(("table", "Table III: touchdown errors (landed episodes)", t3))
        sections.append(("note", "", f"{stats['landed']} of {stats['episodes']} landed "
                                     f"({100 * stats['success_rate']:.1f} %); error p95 "
                                     f"{stats['error_m_p95']:.4g} m."))
    detectors = sorted({_detector_of(r) for r in runs})
    grouped: Any = {d: [r for r in runs if _detector_of(r) == d] for d in detectors} \
        if len(detectors) > 1 else runs
    sections.append(("table", "Table I: detector vs Kalman filter against the ground truth",
                     analysis.table_i(grouped)))
    sections.append(("note", "", "Absolute errors (mean, std), RMSE and mean signed error over "
                                 "the frames with the pad fully in view; w, h and θ of the "
                                 "truth are projected from the logged poses."))
    sections.append(("table", "Table II: controller RMSE per phase", analysis.table_ii(grouped)))
    sections.append(("figure", "Top view of the trajectories", analysis.plot_top_view(runs)))
    shown = runs if len(runs) <= 3 else runs[:1]
    for run in shown:
        name = Path(run.name).name
        sections.append(("figure", f"States over time: {name}", analysis.plot_states(run)))
        sections.append(("figure", f"Altitude and velocities: {name}",
                         analysis.plot_altitude_velocity(run)))
    by_detector = {d: [r for r in runs if _detector_of(r) == d] for d in detectors}
    sections.append(("figure", "Error against the ground truth per detector",
                     analysis.plot_error_violins(by_detector)))
    return sections


def write_report(logs: Sequence[Union[str, os.PathLike, Any]],
                 out: Union[str, os.PathLike] = "report.html", pdf: bool = False,
                 title: Optional[str] = None) -> List[Path]:
    """Writes the HTML report of ``logs`` to ``out`` (and ``out`` with ``.pdf`` when ``pdf``);
    returns the paths written."""
    if not logs:
        raise ValueError("a report needs at least one log")
    # Before reading any log: a report without its figures is not what was asked for.
    analysis.require_matplotlib("the report's figures")
    runs = [_run_of(log, i) for i, log in enumerate(logs)]
    title = title or (f"touchdown report: {Path(runs[0].name).name}" if len(runs) == 1
                      else f"touchdown report: {len(runs)} runs")
    sections = _sections(runs)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    written = [out]
    now = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title>", f"<style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f'<p class="note">{len(runs)} log{"s" if len(runs) != 1 else ""}, written {now}'
        f"{_version_note(runs)}.</p>",
    ]
    for kind, heading, payload in sections:
        if kind == "table":
            parts.append(f"<h2>{html.escape(heading)}</h2>")
            parts.append(html_table(payload))
        elif kind == "note":
            parts.append(f'<p class="note">{html.escape(payload)}</p>')
        else:
            parts.append(f"<h2>{html.escape(heading)}</h2>")
            parts.append(f'<figure><img alt="{html.escape(heading)}" '
                         f'src="data:image/png;base64,{_png(payload)}">'
                         f"<figcaption>{html.escape(heading)}</figcaption></figure>")
    parts.append("</body></html>")
    out.write_text("\n".join(parts), encoding="utf-8")
    if pdf:
        pdf_path = out.with_suffix(".pdf")
        _write_pdf(pdf_path, title, sections)
        written.append(pdf_path)
    return written


def _version_note(runs: Sequence[_Run]) -> str:
    versions = sorted({r.metadata["version"] for r in runs if r.metadata.get("version")})
    return f", touchdown {', '.join(versions)}" if versions else ""


def _write_pdf(path: Path, title: str, sections: Sequence[Tuple[str, str, Any]]) -> None:
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.figure import Figure

    with PdfPages(str(path)) as pdf:
        tables = [(h, p) for k, h, p in sections if k == "table"]
        # Tables: A4-landscape pages drawn as matplotlib tables, at most 30 rows a page.
        first = True
        for heading, table in tables:
            cols, rows = _records(table)
            pages = [rows[i:i + 30] for i in range(0, len(rows), 30)] or [[]]
            for k, page in enumerate(pages):
                fig = Figure(figsize=(11.69, 8.27))
                ax = fig.add_subplot(111)
                ax.axis("off")
                more = f" ({k + 1}/{len(pages)})" if len(pages) > 1 else ""
                ax.set_title((title + "\n\n" if first else "") + heading + more, loc="left")
                first = False
                cells = [[_fmt(v)[0] for v in row] for row in page] or [[""] * len(cols)]
                t = ax.table(cellText=cells, colLabels=cols, loc="upper left", cellLoc="right")
                t.auto_set_font_size(False)
                t.set_fontsize(7 if len(cols) > 8 else 9)
                t.auto_set_column_width(list(range(len(cols))))
                pdf.savefig(fig)
        for kind, heading, fig in sections:
            if kind == "figure":
                fig.suptitle(heading, fontsize=10, y=0.995)
                pdf.savefig(fig)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m touchdown.report",
        description="Write a self-contained HTML (and optionally PDF) report of touchdown logs: "
                    "one run, or several (a campaign), with the paper's tables and figures.")
    parser.add_argument("logs", nargs="+", metavar="LOG", help="MCAP log files")
    parser.add_argument("--out", default="report.html",
                        help="HTML file to write (default: report.html)")
    parser.add_argument("--pdf", action="store_true",
                        help="also write a PDF beside the HTML (same name, .pdf)")
    parser.add_argument("--title", default=None, help="title of the report")
    args = parser.parse_args(argv)
    missing = [p for p in args.logs if not Path(p).is_file()]
    if missing:
        parser.error(f"no such log: {', '.join(missing)}")
    try:
        written = write_report(args.logs, out=args.out, pdf=args.pdf, title=args.title)
    except ModuleNotFoundError as e:  # an optional dependency: the message says how to get it
        print(f"touchdown.report: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # a damaged log: say which and why, no traceback for a CLI user
        print(f"touchdown.report: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
