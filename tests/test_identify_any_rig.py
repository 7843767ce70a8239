"""The identification experiments on rigs that are not the 3sd-t (issue 22): the valve
experiment keeps the piston at its end stop on any plausible rig (bore 6–32 mm, stroke 10–100 mm,
payload 0.1–10 kg, supply 3–8 bar gauge), through the run loop as on a board."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from pneumo_cli import identify
from pneumo_cli.build import build_valves
from pneumo_cli.errors import PneumoError
from pneumo_cli.physics import PlantConstants
from pneumo_cli.profiles.loader import load_system
from pneumo_plugins.controllers.valve_experiment import hold_plan

# (bore, rod, stroke, payload, supply): three rigs unlike the 3sd-t (9.525/3.175/25.4 mm, 1.532 kg,
# 0.65 MPa absolute), at the corners and the middle of the plausible range.
RIGS = {
    "small": ("6 mm", "2 mm", "10 mm", "0.1 kg", "3 barg"),
    "bench": ("16 mm", "5 mm", "50 mm", "0.8 kg", "6 barg"),
    "large": ("32 mm", "10 mm", "100 mm", "10 kg", "8 barg"),
}


def rig_sets(name: str) -> list[tuple[str, str]]:
    bore, rod, stroke, mass, supply = RIGS[name]
    return [("cylinder.bore", bore), ("cylinder.rod", rod), ("cylinder.stroke", stroke), ("load.moving_mass", mass),
            ("gas.supply_pressure", supply), ("loop.pressure_limit", 1.0e6)]


def constants(name: str, *more) -> PlantConstants:
    return PlantConstants(load_system("3sd-t", [*rig_sets(name), *more])[0])


@pytest.mark.parametrize("rig", RIGS)
@pytest.mark.parametrize("valve", [1, 2, 3, 4])
def test_hold_plan_pushes_into_the_stop_over_the_whole_test(rig, valve):
    c = constants(rig)
    stop, other, margin = hold_plan(c, valve)
    # Horizontal: the thesis's stops, the other chamber vented; the measured chamber at P0 then
    # pushes with exactly nothing (F_ext = P0·(A_a − A_b − A_rod) = 0), and more as it rises.
    assert (stop, other) == (("extended", "vent") if valve in (1, 2) else ("retracted", "vent"))
    assert margin == pytest.approx(0.0, abs=1e-9)
    direction = 1.0 if stop == "extended" else -1.0
    for fraction in (0.0, 0.25, 0.5, 0.75, 1.0):
        p = c.atmosphere + fraction * (c.supply - c.atmosphere)
        force = c.external_force(p, c.atmosphere) if valve in (1, 2) else c.external_force(c.atmosphere, p)
        assert direction * force >= -1e-9
        # closed form: the measured chamber's gauge pressure times its area
        area = c.area_a if valve in (1, 2) else c.area_b
        assert direction * force == pytest.approx((p - c.atmosphere) * area, rel=1e-9, abs=1e-9)


def test_hold_plan_under_a_vertical_load_changes_the_plan_or_says_it_cannot():
    # Lifting 10 kg: chamber A at the extended stop needs its own pressure; at P0 the load pulls
    # the piston off (the margin is −M·g). The plan that charges B and holds the retracted stop
    # has the load on its side.
    c = constants("large", ("load.orientation", "vertical"))
    stop, other, margin = hold_plan(c, 1)
    assert margin >= 0
    assert (stop, other) != ("extended", "vent")
    stop, other, margin = hold_plan(c, 1, stop="extended", other="vent")
    assert margin == pytest.approx(-c.load_force, rel=1e-9)


def test_an_impossible_hold_is_refused_before_the_run(tmp_path):
    sets = [*rig_sets("large"), ("load.orientation", "vertical"),
            ("controllers.valve-experiment.settings", {"valve": 1, "stop": "extended", "hold": "vent"})]
    with pytest.raises(PneumoError, match="no way to hold the piston"):
        from pneumo_cli.session import RunRequest, prepare
        prepare(RunRequest(profile="3sd-t", ctrl="valve-experiment", traj="hold", set=sets, duration=0.1, out=tmp_path / "r", plots=False))


def _held_motion(folder: Path, after: float) -> float:
    with open(folder / "log.csv", newline="") as f:
        rows = [row for row in csv.DictReader(f) if float(row["t"]) >= after]
    y = [float(row["y_true"]) for row in rows]
    return max(y) - min(y)


@pytest.mark.slow
@pytest.mark.parametrize("rig, valve", [("bench", 1), ("bench", 2), ("bench", 3), ("bench", 4), ("small", 2), ("large", 1)])
def test_valve_identification_runs_on_any_rig(rig, valve, tmp_path):
    sets = rig_sets(rig)
    system = load_system("3sd-t", sets)[0]
    folders = identify.simulate_valve_experiment(identify.ValveExperiment(tmp_path, "3sd-t", sets, sensors="ideal", valve=valve,
                                                                          voltages=(3.0, 4.0, 5.0)))
    for folder in folders:
        # The piston stayed at its stop from the step on (3.4.2 takes the chamber's volume as fixed).
        assert _held_motion(folder, 1.0 if rig != "large" else 20.0) < 1e-5
    result = identify.identify_valve(identify.ValveRequest(folders, system, valve))
    assert not any("moved" in note for note in result.notes)
    # The flow measured by 3.4.2 is the plant's valve law (the profile's bipolynomial, made physical)
    # over the measured mesh, whatever the rig's chamber sizes and supply.
    law = build_valves(system)[valve - 1]
    mesh = result.mesh
    true = np.array([law.flow(u, p) for u, p in zip(mesh.u, mesh.p)])
    assert np.max(np.abs(mesh.flow - true)) < 0.05 * true.max()
    # The maximum is the peak of the smoothed mesh; the small rig's chamber A (0.28 cm³ swept, 5.5 cm³
    # dead) empties through the fully open valve in a few hundred samples, so its peak is rounded most.
    assert result.max_flow == pytest.approx(true.max(), rel=0.1)


@pytest.mark.slow
@pytest.mark.parametrize("rig, friction", [
    ("bench", ()),
    # A 6 mm bore at 3 barg pushes at most 8.5 N: the 3sd-t's 5.7 N of stiction would hold it
    # nearly still; a cylinder that small has a friction to match.
    ("small", (("friction.coulomb", "0.8 N"), ("friction.static", "1.4 N"), ("friction.viscous", "2 N*s/m"), ("friction.stribeck_velocity", "0.03 m/s"))),
])
def test_friction_identification_runs_on_another_rig(rig, friction, tmp_path):
    sets = [*rig_sets(rig), *friction]
    system = load_system("3sd-t", sets)[0]
    folders = identify.simulate_friction_experiment(identify.FrictionExperiment(tmp_path, "3sd-t", sets, sensors="ideal"))
    result = identify.identify_friction(identify.FrictionRequest(folders, system))
    truth = system.friction  # the plant's own Stribeck curve
    assert not result.degenerate
    assert result.static == pytest.approx(truth.static_N, rel=0.1)
    assert result.coulomb == pytest.approx(truth.coulomb_N, rel=0.15)
