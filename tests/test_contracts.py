"""A third-party plugin of every kind, written only from ``pneumo_cli/interfaces.py``, runs through
``pneumo sim``.

Each plugin below implements exactly the members its kind's Protocol requires (the first test
checks that against the declarations, so a new requirement cannot be added without these
plugins noticing) and none of the optional ones, whose defaults live in the kind's base class.
They are installed the way pip installs a distribution: a ``*.dist-info`` folder with an
``entry_points.txt`` on ``sys.path`` (``PYTHONPATH`` of the ``pneumo`` subprocess).
"""

from __future__ import annotations

import csv
import inspect
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pneumo_cli import interfaces, registry

PLUGIN_MODULE = '''
"""Plugins of every kind that use nothing but what pneumo_cli.interfaces declares."""

import math

from pydantic import BaseModel

from pneumo_cli.interfaces import RawSample, Reference, ValveCommand


class Nothing(BaseModel):
    pass


class LinearValve:
    """A valve whose flow is proportional to the opening above 1 V, zero where the pressures allow none."""

    api_version = 1
    Params = Nothing

    def __init__(self, valve, params, gas, charging):
        self.max_voltage = valve.max_voltage_V
        self.charging = charging
        self.supply = gas.supply_pressure_Pa
        self.atmosphere = gas.atmospheric_pressure_Pa
        self.gain = valve.max_flow_kg_per_s / (self.max_voltage - 1.0)

    def _blocked(self, p):
        return p >= self.supply if self.charging else p <= self.atmosphere

    def flow(self, u, p):
        if u <= 1.0 or self._blocked(p):
            return 0.0
        return self.gain * (min(u, self.max_voltage) - 1.0)

    def voltage_for(self, flow, p):
        if flow <= 0.0 or self._blocked(p):
            return 1.0
        return min(1.0 + flow / self.gain, self.max_voltage)


class CoulombFriction:
    """Coulomb plus viscous friction, no Stribeck dip."""

    api_version = 1
    Params = Nothing
    dynamic = False

    def __init__(self, friction, params):
        self.coulomb = friction.coulomb_N
        self.viscous = friction.viscous_N_s_per_m
        self.breakaway_force = friction.static_N

    def steady_force(self, v):
        return (self.coulomb if v > 0.0 else -self.coulomb if v < 0.0 else 0.0) + self.viscous * v

    def sliding_force(self, v, direction):
        return direction * self.coulomb + self.viscous * v


class SpringFriction:
    """A bristle model: dz/dt = v - |v| z / z_max, F = k z + c v."""

    api_version = 1
    Params = Nothing
    dynamic = True

    def __init__(self, friction, params):
        self.breakaway_force = friction.static_N
        self.viscous = friction.viscous_N_s_per_m
        self.stiffness = 1.0e5
        self.deflection = friction.coulomb_N / self.stiffness

    def steady_force(self, v):
        return (self.stiffness * self.deflection if v > 0.0 else -self.stiffness * self.deflection if v < 0.0 else 0.0) + self.viscous * v

    def bristle_rate(self, z, v):
        return v - abs(v) * z / self.deflection

    def force(self, z, dz, v):
        return self.stiffness * z + self.viscous * v


class ChamberFill:
    """Open loop: fill chamber A, empty chamber B, at a voltage set in the settings."""

    api_version = 1
    Gains = Nothing

    class Settings(BaseModel):
        voltage: float = 3.0

    def __init__(self, system, gains, settings, valves, friction, dt):
        self.command = ValveCommand(settings.voltage, 0.0, 0.0, settings.voltage)

    def reset(self):
        pass

    def step(self, t, reference, estimate):
        return self.command


class Glide:
    """A constant-speed move from 5 mm, then a hold."""

    api_version = 1

    class Params(BaseModel):
        speed: float = 0.01
        time: float = 1.0

    def __init__(self, params):
        self.speed = params.speed
        self.move = params.time
        self.duration_s = params.time + 0.5
        self.rise_end_s = params.time
        self.ends_at_rest = True

    def at(self, t):
        if t <= 0.0:
            return Reference(0.005)
        if t >= self.move:
            return Reference(0.005 + self.speed * self.move)
        return Reference(0.005 + self.speed * t, self.speed)


class Syringe:
    """A massless piston whose speed is proportional to u1 - u2, read through the profile's calibration."""

    api_version = 1
    Settings = Nothing

    def __init__(self, system, settings, start_position=None):
        self.realtime_clock = False
        self.period = system.loop.period_s
        self.stroke = system.cylinder.stroke_m
        sensors = system.sensors
        self.y_gain, self.y_offset = sensors.position.gain_m_per_V, sensors.position.offset_m
        self.p_gain, self.p_offset = sensors.pressure_a.gain_Pa_per_V, sensors.pressure_a.offset_Pa
        self.y = start_position or 0.0
        self.u = 0.0
        self.sample = RawSample()
        self.safe_calls = 0

    def open(self):
        self.sample.pa_V = self.sample.pb_V = (2.0e5 - self.p_offset) / self.p_gain

    def read(self):
        self.sample.y_V = (self.y - self.y_offset) / self.y_gain
        return self.sample

    def write(self, command):
        self.y = min(max(self.y + 0.01 * (command.u1 - command.u2) * self.period, 0.0), self.stroke)

    def safe(self):
        self.safe_calls += 1

    def close(self):
        pass
'''

ENTRY_POINTS = """
[pneumo.valve_models]
contract-linear = contract_plugins:LinearValve

[pneumo.friction_models]
contract-coulomb = contract_plugins:CoulombFriction
contract-spring = contract_plugins:SpringFriction

[pneumo.controllers]
contract-fill = contract_plugins:ChamberFill

[pneumo.trajectories]
contract-glide = contract_plugins:Glide

[pneumo.backends]
contract-syringe = contract_plugins:Syringe
"""

PLUGINS = {  # kind → (class name, the contract's Protocol)
    "valve_models": ("LinearValve", interfaces.ValveModel),
    "friction_models": ("CoulombFriction", interfaces.StaticFriction),
    "controllers": ("ChamberFill", interfaces.Controller),
    "trajectories": ("Glide", interfaces.Trajectory),
    "backends": ("Syringe", interfaces.Backend),
}


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """A folder that holds the plugin module and its distribution's metadata, as pip would leave it."""
    root = tmp_path_factory.mktemp("site")
    (root / "contract_plugins.py").write_text(textwrap.dedent(PLUGIN_MODULE))
    info = root / "contract_plugins-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: contract-plugins\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
    return root


@pytest.fixture
def plugin_module(site, monkeypatch):
    monkeypatch.syspath_prepend(str(site))
    registry.clear_cache()
    import contract_plugins

    yield contract_plugins
    sys.modules.pop("contract_plugins", None)
    registry.clear_cache()


def _members_of(cls) -> set[str]:
    """Public names a class defines itself, and the attributes its __init__ assigns."""
    own = {name for name in vars(cls) if not name.startswith("_")}
    source = inspect.getsource(cls.__init__) if "__init__" in vars(cls) else ""
    assigned = {line.split("self.", 1)[1].split("=")[0].split(",")[0].strip() for line in source.splitlines() if "self." in line and "=" in line}
    return own | {name.split(".")[0] for name in assigned}


@pytest.mark.parametrize("kind", sorted(PLUGINS))
def test_each_plugin_implements_the_declared_contract_and_no_optional_member(plugin_module, kind):
    class_name, protocol = PLUGINS[kind]
    cls = getattr(plugin_module, class_name)
    needs = registry.requirements(protocol)
    required = set(needs.schemas) | set(needs.class_attributes) | set(needs.instance_attributes) | set(needs.methods)
    members = _members_of(cls)
    assert required <= members, f"{class_name} lacks {sorted(required - members)}"
    optional = set(interfaces.CONTRACTS[kind][1].optional_members())
    assert not members & optional, f"{class_name} defines optional {sorted(members & optional)}: it should rely on the defaults"
    assert registry.load(kind, _name_of(kind, class_name)) is cls


def _name_of(kind: str, class_name: str) -> str:
    for plugin in registry.find(kind):
        if plugin.value.endswith(f":{class_name}"):
            return plugin.name
    raise AssertionError(f"no entry point for {class_name}")


def test_the_dynamic_friction_plugin_satisfies_the_dynamic_variant(plugin_module):
    cls = registry.load("friction_models", "contract-spring")
    assert interfaces.contract_for("friction_models", cls) is interfaces.DynamicFriction
    needs = registry.requirements(interfaces.DynamicFriction)
    assert set(needs.methods) == {"steady_force", "bristle_rate", "force"}
    assert not _members_of(cls) & set(interfaces.FrictionModelBase.optional_members())


def _sim(site: Path, tmp_path: Path, *args: str) -> tuple[dict, list[dict]]:
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p)}
    ran = subprocess.run(
        [sys.executable, "-m", "pneumo_cli", "sim", *args, "--no-plots", "--json", "--out", str(out)],
        capture_output=True, text=True, env=env, timeout=180,
    )
    assert ran.returncode == 0, ran.stderr
    with open(out / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return json.loads(ran.stdout), rows


def test_contract_valve_friction_and_trajectory_run_a_closed_loop(site, tmp_path):
    """Backstepping back-solves the contract valve's voltage_for, the plant integrates its flow
    (default flow_at), the contract friction (default stick velocity and slope) and the contract
    trajectory: the piston follows the 10 mm glide."""
    traj = tmp_path / "glide.yaml"
    traj.write_text("name: glide\nkind: contract-glide\nspeed: 0.01\ntime: 1.0\n")
    metrics, rows = _sim(site, tmp_path, "--ctrl", "backstepping", "--valve-model", "contract-linear",
                         "--set", "friction.model=contract-coulomb", "--traj", str(traj))
    assert metrics["ticks"] == 1500 and metrics["stop_reason"] is None
    assert metrics["valve_model"] == "contract-linear"
    assert metrics["rmse_mm"] < 1.0, metrics
    final = rows[-1]
    assert float(final["y_ref"]) == pytest.approx(0.015)
    assert abs(float(final["y_true"]) - 0.015) < 1e-3
    # The controller's commands stay within the contract valve's declared max_voltage.
    assert max(max(float(r[k]) for k in ("u1", "u2", "u3", "u4")) for r in rows) <= 5.0 + 1e-12


def test_contract_dynamic_friction_runs_with_inverse_dynamics(site, tmp_path):
    metrics, rows = _sim(site, tmp_path, "--ctrl", "inverse-dynamics", "--set", "friction.model=contract-spring", "--duration", "1")
    assert metrics["ticks"] == 1000 and metrics["stop_reason"] is None
    assert all(math.isfinite(float(r["y_true"])) for r in rows)
    assert max(float(r["y_true"]) for r in rows) - min(float(r["y_true"]) for r in rows) > 1e-3  # it moved


def test_contract_controller_drives_the_contract_backend(site, tmp_path):
    """No simulator at all: the contract backend integrates y' = 0.01·(u1 − u2) and reports it in
    volts through the profile's calibration; the observer chain turns them back into metres."""
    metrics, rows = _sim(site, tmp_path, "--ctrl", "contract-fill", "--backend", "contract-syringe",
                         "--sensors", "observer", "--duration", "0.5")
    assert metrics["ticks"] == 500 and metrics["stop_reason"] is None
    assert all(float(r["u1"]) == 3.0 and float(r["u2"]) == 0.0 for r in rows)
    y = [float(r["y"]) for r in rows]
    speed = (y[-1] - y[1]) / (float(rows[-1]["t"]) - float(rows[1]["t"]))
    assert speed == pytest.approx(0.03, rel=1e-6)  # 0.01 · (3 V − 0 V)


def test_the_stribeck_law_has_one_home_in_scalar_and_array_form():
    """Plugins, controllers and the plant call physics.stribeck_friction; identification fits with
    its array form. Both are the same law."""
    import numpy as np

    from pneumo_cli import physics
    from pneumo_cli.build import build_friction
    from pneumo_cli.profiles.loader import load_system

    system, _ = load_system("3sd-t")
    f = system.friction
    model = build_friction(system)
    velocities = np.linspace(-0.3, 0.3, 601)
    array = physics.stribeck_friction_array(velocities, f.coulomb_N, f.static_N, f.viscous_N_s_per_m, f.stribeck_velocity_m_per_s)
    for v, expected in zip(velocities, array):
        assert model.steady_force(float(v)) == pytest.approx(float(expected), rel=1e-12, abs=1e-12)
        if v != 0.0:
            direction = 1.0 if v > 0 else -1.0
            assert model.sliding_force(float(v), direction) == physics.stribeck_friction(
                float(v), direction, f.coulomb_N, f.static_N - f.coulomb_N, 1.0 / f.stribeck_velocity_m_per_s, f.viscous_N_s_per_m)
    # the slope is the derivative of the same law
    h = 1e-7
    for v in (-0.2, -0.01, 0.004, 0.05, 0.25):
        numeric = (model.steady_force(v + h) - model.steady_force(v - h)) / (2 * h)
        assert model.steady_slope(v) == pytest.approx(numeric, rel=1e-5)
