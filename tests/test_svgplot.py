"""The overview figure every run draws (pneumo_cli/svgplot.py): valid SVG, every panel, every
trace inside its frame, nothing lost by the per-pixel envelope, NaN breaks a line."""

from __future__ import annotations

import math
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from pneumo_cli import svgplot
from pneumo_cli.recorder import COLUMNS

SVG = "{http://www.w3.org/2000/svg}"


def synthetic_log(n: int = 20_000) -> dict:
    t = np.arange(n) * 1e-3
    log = {name: np.full(n, np.nan) for name in COLUMNS}
    log["t"] = t
    log["y_ref"] = 0.0125 + 0.0075 * np.sin(2 * np.pi * t)
    y = log["y_ref"] - 1e-4 * np.cos(2 * np.pi * t)
    y[(n * 617) // 1000] += 0.002  # a one-tick spike of 2 mm in the error
    log["y"] = log["y_true"] = y
    log["pa"] = 4e5 + 5e4 * np.sin(3 * t)
    log["pb"] = 3.5e5 + 4e4 * np.cos(3 * t)
    log["pa"][5000:5100] = np.nan  # a gap: the line breaks there
    for i in range(1, 5):
        log[f"u{i}"] = np.clip(1.6 + i * np.sin(t * i), 0.0, 5.0)
    return log


def parse(text: str):
    root = ET.fromstring(text)
    panels = root.findall(f"{SVG}g[@class='panel']")
    return root, panels


def points_of(line) -> np.ndarray:
    values = np.array([float(v) for v in line.get("points").split()])
    return values.reshape(-1, 2)


def frame_of(panel):
    frame = panel.find(f"{SVG}rect[@fill='none']")  # the panel's frame (the legend's box is filled white)
    x, y, w, h = (float(frame.get(k)) for k in ("x", "y", "width", "height"))
    return x, y, w, h


def test_the_overview_has_every_panel_and_trace_inside_its_frame():
    root, panels = parse(svgplot.render_overview(synthetic_log(), title="3sd-t · backstepping · sine-1hz"))
    assert [p.get("data-ylabel") for p in panels] == ["position [mm]", "tracking error [mm]", "pressure [MPa]", "valve voltage [V]"]
    labels = {line.get("data-label") for p in panels for line in p.iter(f"{SVG}polyline")}
    assert {"desired", "actual", "Pa", "Pb", "u1", "u2", "u3", "u4"} <= labels
    assert "3sd-t · backstepping · sine-1hz" in "".join(root.itertext())
    for panel in panels:
        x, y, w, h = frame_of(panel)
        lines = list(panel.iter(f"{SVG}polyline"))
        assert lines
        for line in lines:
            pts = points_of(line)
            assert np.all(pts[:, 0] >= x - 0.06) and np.all(pts[:, 0] <= x + w + 0.06)
            if panel.get("data-ylabel") != "valve voltage [V]":  # the others are scaled to their data
                assert np.all(pts[:, 1] >= y - 0.06) and np.all(pts[:, 1] <= y + h + 0.06)


def test_a_one_tick_spike_survives_the_envelope():
    log = synthetic_log()
    _, panels = parse(svgplot.render_overview(log))
    error = panels[1]
    x, y, w, h = frame_of(error)
    pts = np.concatenate([points_of(line) for line in error.iter(f"{SVG}polyline")])
    e = (log["y_ref"] - log["y"]) * 1e3
    low, high = svgplot._range(svgplot.Panel("", [svgplot.Trace(e, "", "")]))
    spike_y = y + h - (e.min() - low) * h / (high - low)
    assert e.argmin() == (len(e) * 617) // 1000
    assert np.isclose(pts[:, 1].max(), spike_y, atol=0.06)  # SVG y grows downwards: the lowest error is the largest y
    assert len(pts) <= 4 * w + 4


def test_a_gap_in_a_trace_breaks_its_line():
    _, panels = parse(svgplot.render_overview(synthetic_log()))
    pa = [line for line in panels[2].iter(f"{SVG}polyline") if line.get("data-label") == "Pa"]
    pb = [line for line in panels[2].iter(f"{SVG}polyline") if line.get("data-label") == "Pb"]
    assert len(pa) == 2 and len(pb) == 1


@pytest.mark.parametrize("seed", range(5))
def test_the_envelope_keeps_each_columns_extremes_in_time_order(seed):
    rng = np.random.default_rng(seed)
    n, columns = int(rng.integers(3000, 200_000)), int(rng.integers(50, 800))
    t = np.sort(rng.uniform(0, 10, n))
    v = rng.standard_normal(n).cumsum()
    tt, vv = svgplot.envelope(t, v, columns)
    assert len(vv) <= 4 * columns and np.all(np.diff(tt) >= 0)
    assert vv.max() == v.max() and vv.min() == v.min() and vv[0] == v[0] and vv[-1] == v[-1]
    edges = np.linspace(0, n, columns + 1).astype(int)
    for a, b in zip(edges[:-1], edges[1:]):  # every column's own min and max are among the kept samples
        assert v[a:b].max() in vv and v[a:b].min() in vv


@pytest.mark.parametrize("low, high", [(0.0, 1.0), (-0.27, 0.31), (4.95, 5.05), (3.2e5, 4.6e5), (-1e-5, 2e-5), (0.0, 4.999)])
def test_ticks_are_round_and_inside_the_range(low, high):
    ticks = svgplot.nice_ticks(low, high, 5)
    assert 3 <= len(ticks) <= 11
    assert all(low - 1e-12 <= t <= high + 1e-12 for t in ticks)
    steps = np.diff(ticks)
    assert np.allclose(steps, steps[0])
    mantissa = steps[0] / 10 ** math.floor(math.log10(steps[0]))
    assert any(math.isclose(mantissa, m) for m in (1.0, 2.0, 5.0))


def test_an_open_loop_run_has_no_reference_panels():
    _, panels = parse(svgplot.render_overview(synthetic_log(2000), reference=False))
    assert [p.get("data-ylabel") for p in panels] == ["position [mm]", "pressure [MPa]", "valve voltage [V]"]
    assert "desired" not in {line.get("data-label") for p in panels for line in p.iter(f"{SVG}polyline")}


def test_pneumo_sim_draws_the_svg_without_importing_matplotlib(tmp_path):
    out = tmp_path / "r"
    code = ("import sys\nfrom pneumo_cli.cli.app import main\nsys.argv = ['pneumo', 'sim', '--ctrl', 'pva', '--traj', "
            f"'step-20mm', '--duration', '0.4', '--json', '--out', {str(out)!r}]\n"
            "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            "assert 'matplotlib' not in sys.modules and 'scipy.io' not in sys.modules\nprint('ok')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr
    _, panels = parse((out / "overview.svg").read_text(encoding="utf-8"))
    assert len(panels) == 4 and not (out / "overview.png").exists()


def test_non_finite_data_never_reaches_the_svg():
    log = synthetic_log(3000)
    log["pa"][:] = np.nan  # a sensor that never read
    log["pb"][100] = np.inf
    log["y"] = log["y_true"] = log["y"].copy()
    log["y"][2000:] = -np.inf
    log["y_true"] = log["y"]
    text = svgplot.render_overview(log, title='a <title> & "quotes"')
    root, panels = parse(text)  # still valid XML, the title escaped
    assert 'a <title> & "quotes"' in "".join(root.itertext())
    for value in ("nan", "inf"):
        assert value not in text.lower().replace("data-label", "")
    assert not [line for line in panels[2].iter(f"{SVG}polyline") if line.get("data-label") == "Pa"]


def test_a_decade_panel_with_marks_and_a_step_line():
    costs = np.array([0.05, 0.2, 0.03, 1500.0, 0.025, 0.04, 0.02])
    penalised = costs > 1000
    x = np.arange(len(costs), dtype=float)
    best = np.minimum.accumulate(costs)
    panel = svgplot.Panel("cost [mm]", [svgplot.Trace(np.where(penalised, np.nan, costs), "candidate", "#1f77b4", style="dots"),
                                        svgplot.Trace(np.where(penalised, costs, np.nan), "penalised", "#d62728", style="crosses"),
                                        svgplot.Trace(best, "best so far", "#000000", style="step")], log_y=True)
    root, (drawn,) = parse(svgplot.render_figure([panel], x, "t", "evaluation"))
    dots = drawn.findall(f".//{SVG}circle[@data-label='candidate']")
    crosses = drawn.findall(f".//{SVG}path[@data-label='penalised']")
    assert len(dots) == 6 and len(crosses) == 1
    ys = sorted(float(d.get("cy")) for d in dots)
    assert ys == sorted(ys) and float(crosses[0].get("d").split()[1].split("L")[0]) < ys[0]  # 1500 mm is highest
    (step,) = drawn.findall(f".//{SVG}polyline[@data-label='best so far']")
    pts = points_of(step)
    assert len(pts) == 2 * len(costs) - 1 and np.all(np.diff(pts[:, 1]) >= 0)  # held, then only down the page
    labels = [t.text for t in root.iter(f"{SVG}text")]
    assert "0.1" in labels and "1e+03" in labels and "evaluation" in labels


def test_decade_ticks_fill_in_two_and_five_over_a_short_range():
    assert [round(10 ** t, 6) for t in svgplot._decade_ticks(math.log10(0.015), math.log10(0.2))] == [0.02, 0.05, 0.1, 0.2]
    assert [round(10 ** t, 6) for t in svgplot._decade_ticks(-3.2, 2.1)] == [0.001, 0.01, 0.1, 1.0, 10.0, 100.0]
