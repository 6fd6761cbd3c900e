"""python -m touchdown.report: a self-contained HTML (and PDF) report of runs."""

from __future__ import annotations

import base64
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from touchdown import analysis
from touchdown.report import write_report

REPO = Path(__file__).resolve().parents[3]


def touchdown_bin() -> Path:
    path = Path(os.environ.get("TOUCHDOWN_BIN", REPO / "target" / "release" / "touchdown"))
    if not path.is_file():
        pytest.skip(f"the touchdown binary is not at {path}: build it (cargo build --release) "
                    "or set TOUCHDOWN_BIN")
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    out = tmp_path_factory.mktemp("report-logs")
    config = out / "short.toml"
    config.write_text("[scenario]\ntimeout_s = 30.0\n")
    paths = []
    for seed in (5, 6):
        path = out / f"sim-{seed}.mcap"
        done = subprocess.run([str(touchdown_bin()), "sim", "--config", str(config), "--seed",
                               str(seed), "--json", "--log", str(path)],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode in (0, 1), done.stderr
        paths.append((path, json.loads(done.stdout.strip().splitlines()[-1])))
    return paths


def test_html_report_has_the_tables_and_embedded_figures(logs, tmp_path):
    out = tmp_path / "r" / "report.html"
    written = write_report([p for p, _ in logs], out=out)
    assert written == [out]
    text = out.read_text()
    for heading in ("Table I", "Table II", "Table III", "Runs"):
        assert heading in text
    assert text.count("<table>") >= 4
    images = re.findall(r'<img[^>]*src="data:image/png;base64,([^"]+)"', text)
    assert len(images) >= 3
    assert all(base64.b64decode(b)[:8] == b"\x89PNG\r\n\x1a\n" for b in images)
    # Self-contained: nothing is fetched from elsewhere.
    assert not re.search(r'(src|href)="(?!data:)', text)
    # The numbers in it are the run's: the seeds, and Table III's mean error.
    for _, summary in logs:
        assert f"<td>{summary['seed']}</td>" in text
    t3 = analysis.table_iii([p for p, _ in logs]).set_index("key")
    mean = t3.loc["error_m", "mean"]
    if mean == mean:  # something landed
        assert f"<td>{mean:.4g}</td>" in text


def test_command_line_writes_html_and_pdf(logs, tmp_path):
    out = tmp_path / "one.html"
    done = subprocess.run([sys.executable, "-m", "touchdown.report", str(logs[0][0]),
                           "--out", str(out), "--pdf"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert out.is_file() and "<img" in out.read_text()
    pdf = out.with_suffix(".pdf")
    assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 20_000
    assert str(out) in done.stdout and str(pdf) in done.stdout


def test_a_truncated_log_still_makes_a_report(logs, tmp_path):
    # A run killed mid-flight: no summary, no index, the last messages cut.
    data = logs[0][0].read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    out = write_report([cut], out=tmp_path / "killed.html")[0]
    text = out.read_text()
    assert "no summary" in text and "Table I" in text and "<img" in text
    assert "Table III" not in text  # nothing to say about a touchdown that is not logged


def test_command_line_names_a_missing_log(tmp_path):
    done = subprocess.run([sys.executable, "-m", "touchdown.report", str(tmp_path / "gone.mcap"),
                           "--out", str(tmp_path / "x.html")], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2
    assert "gone.mcap" in done.stderr
    assert not (tmp_path / "x.html").exists()


def test_without_matplotlib_the_report_says_how_to_install_it(logs, tmp_path, monkeypatch,
                                                              capsys):
    from touchdown import report

    # As if it were not installed: importing it fails the way a missing module does.
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    out = tmp_path / "x.html"
    assert report.main([str(logs[0][0]), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "matplotlib" in err and "pip install" in err, err
    assert "Traceback" not in err
    assert not out.exists()
    with pytest.raises(ModuleNotFoundError, match="pip install"):
        analysis.plot_top_view([logs[0][0]])
