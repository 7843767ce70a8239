"""A trajectory from a table (issue 22, item 12): ``t [s], y [mm]`` through a clamped cubic spline."""

from __future__ import annotations

import json

import pytest

from pneumo_cli.errors import PneumoError
from pneumo_cli.profiles.loader import load_trajectory
from pneumo_cli.build import build_trajectory
from pneumo_cli.cli.app import main


def cubic(t):
    # 3 mm + a rise that starts and ends at rest: y' = 20t − 20t² (mm/s), zero at t = 0 and 1 s
    return 3 + 10 * t**2 - 20 / 3 * t**3, 20 * t - 20 * t**2, 20 - 40 * t, -40.0


def write_table(path, times, unit="mm"):
    path.write_text("# a motion\n" + f"t [s], y [{unit}]\n" + "".join(f"{t!r}, {cubic(t)[0]!r}\n" for t in times))
    return path


def test_a_table_of_a_cubic_gives_the_cubic_and_its_derivatives(tmp_path):
    # A clamped spline whose end slopes are the true ones (zero) reproduces a cubic exactly, on any knots.
    table = write_table(tmp_path / "rise.csv", [0.0, 0.13, 0.4, 0.55, 0.8, 1.0])
    profile, source = load_trajectory(str(table))
    trajectory = build_trajectory(profile, source)
    assert trajectory.duration_s == 1.0
    for t in (0.05, 0.2, 0.47, 0.61, 0.93):
        ref = trajectory.at(t)
        y, v, a, j = cubic(t)
        assert (ref.y, ref.v, ref.a, ref.j) == pytest.approx((y * 1e-3, v * 1e-3, a * 1e-3, j * 1e-3), rel=1e-9, abs=1e-12)
    before, after = trajectory.at(-1.0), trajectory.at(5.0)
    assert (before.y, before.v) == (pytest.approx(3e-3), 0.0) and after.y == pytest.approx(cubic(1.0)[0] * 1e-3) and after.v == 0.0


def test_a_trajectory_profile_names_its_table_relative_to_itself(tmp_path):
    write_table(tmp_path / "rise.csv", [0.0, 0.5, 1.0], unit="mm")
    (tmp_path / "my-rise.yaml").write_text("name: my-rise\nkind: table\nfile: rise.csv\nduration: 2 s\n")
    profile, source = load_trajectory(str(tmp_path / "my-rise.yaml"))
    trajectory = build_trajectory(profile, source)
    assert trajectory.duration_s == 2.0 and trajectory.at(0.5).y == pytest.approx(cubic(0.5)[0] * 1e-3)


@pytest.mark.parametrize("text, fragment", [
    ("t [s], y [mm]\n0, 1\n0.5, 2\n0.5, 3\n", "rise.csv:4: t = 0.5 s does not follow 0.5 s"),
    ("time, y [mm]\n0, 1\n1, 2\n", "no column 't [unit]'"),
    ("t [s], y [kg]\n0, 1\n1, 2\n", "y [kg] is mass (kg), expected length (m)"),
    ("t [s], y [mm]\n0, 1\n", "expected at least two"),
    ("t [s], y [mm]\n0, 1\n1, x\n", "rise.csv:3: '1, x'; expected numbers"),
])
def test_a_bad_table_is_one_line_naming_the_file_and_line(tmp_path, text, fragment):
    (tmp_path / "rise.csv").write_text(text)
    profile, source = load_trajectory(str(tmp_path / "rise.csv"))
    with pytest.raises(PneumoError, match="rise.csv") as err:
        build_trajectory(profile, source)
    assert fragment in str(err.value)


def test_sim_tracks_a_table(capsys, tmp_path):
    table = write_table(tmp_path / "rise.csv", [0.0, 0.25, 0.5, 0.75, 1.0])
    try:
        main(["sim", "--traj", str(table), "--duration", "1.5", "--no-plots", "--json", "--out", str(tmp_path / "run")])
    except SystemExit as exc:
        assert exc.code in (0, None)
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["trajectory"] == "rise" and metrics["rmse_mm"] < 0.1
