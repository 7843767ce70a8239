"""`pneumo log compare` overlays runs in one figure; `pneumo log list` finds them."""

from __future__ import annotations

import json

import matplotlib.image
import pytest
from typer.testing import CliRunner

from pneumo_cli.cli.app import app
from pneumo_cli.recorder import read_csv
from pneumo_cli.study.plots import overlay_figure

runner = CliRunner()


@pytest.fixture(scope="module")
def three_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    folders = []
    for ctrl in ("backstepping", "inverse-dynamics", "pva"):
        folder = root / ctrl
        result = runner.invoke(app, ["sim", "--ctrl", ctrl, "--traj", "sine-1hz", "--duration", "0.3", "--no-plots", "--json", "--out", str(folder)])
        assert result.exit_code == 0, result.output
        folders.append(folder)
    return root, folders


def test_compare_writes_one_png_with_the_three_runs_overlaid(three_runs, tmp_path):
    root, folders = three_runs
    out = tmp_path / "cmp.png"
    result = runner.invoke(app, ["log", "compare", *map(str, folders), "--out", str(out), "--signal", "y", "--signal", "e", "--signal", "pa", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["figure"] == str(out)
    assert list(tmp_path.iterdir()) == [out]
    image = matplotlib.image.imread(out)
    assert image.ndim == 3 and image.shape[0] > 400
    assert [r["controller"] for r in summary["runs"]] == ["backstepping", "inverse-dynamics", "pva"]
    assert all(float(r["RMSE mm"]) > 0 for r in summary["runs"])
    # The same figure, in memory: three lines per panel (plus the reference on the position panel).
    logs = [(f.name, read_csv(f / "log.csv")) for f in folders]
    fig = overlay_figure(logs, "t", ["y", "e", "pa"])
    position, error, pressure = fig.axes[:3]
    assert [line.get_label() for line in position.get_lines()] == ["desired", "backstepping", "inverse-dynamics", "pva"]
    assert len(error.get_lines()) == 3 + 1  # three errors and the zero line
    assert len(pressure.get_lines()) == 3
    # Each line is that run's data, not a copy of another's.
    ys = [line.get_ydata() for line in position.get_lines()[1:]]
    assert not (ys[0] == ys[1]).all() and not (ys[1] == ys[2]).all()


def test_compare_refuses_an_unknown_signal_and_a_missing_run_in_one_line(three_runs, tmp_path):
    _, folders = three_runs
    bad = runner.invoke(app, ["log", "compare", str(folders[0]), "--signal", "zz", "--out", str(tmp_path / "x.png")])
    assert bad.exit_code == 1 and "zz" in bad.output and len(bad.output.strip().splitlines()) == 1
    missing = runner.invoke(app, ["log", "compare", str(folders[0]), str(tmp_path / "nope"), "--out", str(tmp_path / "x.png")])
    assert missing.exit_code == 1 and "nope" in missing.output
    assert not (tmp_path / "x.png").exists()


def test_list_finds_every_run_with_its_profile_controller_trajectory_and_rmse(three_runs):
    root, folders = three_runs
    result = runner.invoke(app, ["log", "list", str(root), "--json"])
    assert result.exit_code == 0, result.output
    runs = json.loads(result.stdout)["runs"]
    assert sorted(r["controller"] for r in runs) == ["backstepping", "inverse-dynamics", "pva"]
    for r in runs:
        metrics = json.loads((root / r["controller"] / "metrics.json").read_text())
        assert (r["profile"], r["trajectory"], r["rmse_mm"]) == ("3sd-t", "sine-1hz", metrics["rmse_mm"])
        assert r["date"][:2] == "20"
    table = runner.invoke(app, ["log", "list", str(root)])
    assert table.exit_code == 0 and "3 runs" in table.output


def test_compare_html_is_one_self_contained_page_with_every_run(three_runs, tmp_path):
    pytest.importorskip("plotly")
    _, folders = three_runs
    page = tmp_path / "cmp.html"
    result = runner.invoke(app, ["log", "compare", *map(str, folders), "--out", str(tmp_path / "cmp.png"), "--html", str(page)])
    assert result.exit_code == 0, result.output
    text = page.read_text()
    assert text.startswith("<!DOCTYPE html>")
    assert '<script src="http' not in text and len(text) > 1_000_000  # plotly.js embedded: works offline
    for name in ("backstepping", "inverse-dynamics", "pva"):
        assert text.count(f'"name":"{name}"') == 2  # one trace per panel (position, error)
    assert "RMSE mm" in text
