"""The core reaches a backend only through the contract of ``pneumo_cli/interfaces.py``.

Two third-party backends, neither inheriting from ``BackendBase``, note every public name the core
asks them for: ``Bare`` has only the members the ``Backend`` Protocol requires and runs
``pneumo sim``; ``Tally`` sets every optional member ``BackendBase`` declares, and each is asked
for and acted on. Both are installed the way pip installs a distribution (a ``*.dist-info``
folder with an ``entry_points.txt`` on ``sys.path``).
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pneumo_cli import interfaces, registry, session
from pneumo_cli.errors import ProfileError

BACKENDS = '''
"""Backends that record the public names asked of them (private state is underscored)."""

import json
import os

from pydantic import BaseModel

from pneumo_cli.interfaces import Estimate, RawSample

ASKED = {}  # class name -> public names asked of its instances


class Nothing(BaseModel):
    pass


class _Asked:
    def __getattribute__(self, name):
        if not name.startswith("_"):
            ASKED.setdefault(type(self).__name__, set()).add(name)
        return object.__getattribute__(self, name)


class Bare(_Asked):
    """A massless piston whose speed is 0.01 m/s per volt of u1 - u2; the Protocol's members only."""

    api_version = 1
    Settings = Nothing

    def __init__(self, system, settings, start_position=None):
        self.realtime_clock = False
        self._period = system.loop.period_s
        self._stroke = system.cylinder.stroke_m
        sensors = system.sensors
        self._y_gain, self._y_offset = sensors.position.gain_m_per_V, sensors.position.offset_m
        self._p_gain, self._p_offset = sensors.pressure_a.gain_Pa_per_V, sensors.pressure_a.offset_Pa
        self._y = start_position or 0.0
        self._sample = RawSample()

    def open(self):
        self._sample.pa_V = self._sample.pb_V = (2.0e5 - self._p_offset) / self._p_gain

    def read(self):
        self._sample.y_V = (self._y - self._y_offset) / self._y_gain
        return self._sample

    def write(self, command):
        self._y = min(max(self._y + 0.01 * (command.u1 - command.u2) * self._period, 0.0), self._stroke)

    def safe(self):
        pass

    def close(self):
        path = os.environ.get("ASKED_FILE")
        if path:
            with open(path, "w") as f:
                json.dump(sorted(ASKED.get(type(self).__name__, ())), f)


class Tally(Bare):
    """Bare with every optional member of BackendBase set, and a record of how each was used."""

    provides_truth = True
    drives_hardware = True
    fallback_reason = "the stand-in board refused hardware timing"
    run_info = {"name": "tally", "timing": "stand-in sample clock"}
    input_range_V = 10.0
    settles_at_rest = True

    def __init__(self, system, settings, start_position=None):
        super().__init__(system, settings, start_position)
        self.realtime_clock = True
        self._waits = 0
        self._skipped = []
        self._truth = Estimate()
        self._sample.truth = self._truth

    def read(self):
        self._truth.y = self._y
        self._truth.pa = self._truth.pb = 2.0e5
        return super().read()

    def wait_for_sample_clock(self):
        self._waits += 1
        return 2 if self._waits == 10 else 0  # one late edge: two clocks passed unseen

    def skip(self, ticks):
        self._skipped.append(ticks)
'''

ENTRY_POINTS = """
[pneumo.backends]
contract-bare = contract_backends:Bare
contract-tally = contract_backends:Tally
"""


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("site")
    (root / "contract_backends.py").write_text(textwrap.dedent(BACKENDS))
    info = root / "contract_backends-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: contract-backends\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
    return root


@pytest.fixture
def backends(site, monkeypatch):
    monkeypatch.syspath_prepend(str(site))
    registry.clear_cache()
    import contract_backends

    contract_backends.ASKED.clear()
    yield contract_backends
    sys.modules.pop("contract_backends", None)
    registry.clear_cache()


REQUIRED = registry.requirements(interfaces.Backend)
REQUIRED_NAMES = set(REQUIRED.instance_attributes) | set(REQUIRED.methods)
OPTIONAL = set(interfaces.BackendBase.optional_members())


def test_the_two_backends_are_what_they_claim(backends):
    def own(cls):
        return {name for klass in cls.__mro__[:-2] for name in vars(klass) if not name.startswith("_")}

    assert not own(backends.Bare) & OPTIONAL  # nothing optional: every default applies
    assert set(OPTIONAL) <= own(backends.Tally)  # every optional member set
    assert not issubclass(backends.Tally, interfaces.BackendBase)
    assert OPTIONAL == {"provides_truth", "drives_hardware", "wait_for_sample_clock", "input_range_V",
                        "fallback_reason", "run_info", "skip", "settles_at_rest"}


def _sim(site: Path, tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p),
           "ASKED_FILE": str(tmp_path / "asked.json")}
    return subprocess.run([sys.executable, "-m", "pneumo_cli", "sim", *args, "--no-plots", "--json"],
                          capture_output=True, text=True, env=env, timeout=180)


def test_a_backend_with_only_the_required_members_runs_pneumo_sim(site, tmp_path):
    out = tmp_path / "run"
    ran = _sim(site, tmp_path, "--ctrl", "valve-step", "--backend", "contract-bare", "--sensors", "observer",
               "--duration", "0.4", "--out", str(out))
    assert ran.returncode == 0, ran.stderr
    metrics = json.loads(ran.stdout)
    assert metrics["ticks"] == 400 and metrics["stop_reason"] is None and metrics["missed_ticks"] == 0
    assert metrics["backend"] == {"name": "contract-bare"}  # run_info's default: just the name
    with open(out / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 400
    assert all(r["y_true"] == "nan" for r in rows)  # no truth: provides_truth's default (False) is right
    asked = set(json.loads((tmp_path / "asked.json").read_text()))
    assert REQUIRED_NAMES - {"close", "safe"} <= asked  # close runs the dump; safe only after a fault
    undeclared = asked - REQUIRED_NAMES - OPTIONAL
    assert not undeclared, f"the core probed the backend for undeclared members {sorted(undeclared)}"


def test_the_default_of_provides_truth_refuses_the_ideal_sensors(site, tmp_path):
    ran = _sim(site, tmp_path, "--ctrl", "valve-step", "--backend", "contract-bare", "--sensors", "ideal",
               "--duration", "0.1", "--out", str(tmp_path / "run"))
    assert ran.returncode != 0
    assert "'ideal' needs a backend that knows the true state" in ran.stderr and "Traceback" not in ran.stderr
    assert not (tmp_path / "run").exists()


def test_every_optional_member_is_asked_for_and_acted_on(backends, tmp_path):
    request = dict(profile="3sd-t", ctrl="valve-step", backend="contract-tally", sensors="ideal", duration=0.3, plots=False)
    with pytest.raises(ProfileError, match="drives hardware; pneumo sim runs simulators only"):
        session.prepare(session.RunRequest(**request, allow_hardware=False))  # drives_hardware
    prepared = session.prepare(session.RunRequest(**request, out=tmp_path / "run"))  # provides_truth: ideal allowed
    tally = prepared.backend
    warnings: list[str] = []
    outcome = session.execute(prepared, tmp_path / "run", realtime=True, plots=False, on_warning=warnings.append)
    metrics = outcome.metrics
    assert metrics["stop_reason"] is None and metrics["clock"] == "hardware"
    # Ticks 0-9 wait; the 10th wait reports two clocks missed: ticks 9 and 10 are skipped, tick 11
    # runs on the edge that ended the late wait, ticks 12-299 wait again.
    assert metrics["missed_ticks"] == 2 and metrics["ticks"] == 298
    assert tally._waits == 10 + 288  # wait_for_sample_clock
    assert tally._skipped == [2]  # skip: the two missed clocks, once
    assert metrics["backend"] == {"name": "tally", "timing": "stand-in sample clock"}  # run_info
    assert "backend contract-tally: software timing, since the stand-in board refused hardware timing" in warnings
    with open(tmp_path / "run" / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert all(float(r["y_true"]) == float(r["y"]) for r in rows)  # the ideal chain read the truth read() filled
    asked = backends.ASKED["Tally"]
    # drives_hardware is asked of the class, before any instance exists: the refusal above shows it.
    assert OPTIONAL - {"drives_hardware"} <= asked, f"never asked for {sorted(OPTIONAL - asked)}"
    assert not asked - REQUIRED_NAMES - OPTIONAL, sorted(asked - REQUIRED_NAMES - OPTIONAL)


def test_input_range_sets_the_rail_that_stops_a_run_on_a_pinned_input(backends, tmp_path):
    """input_range_V: every reading of the stand-in is above a 1 mV rail, so the plausibility
    guard stops the run after ``loop.plausibility.rail_ticks`` ticks."""
    backends.Tally.input_range_V = 1e-3
    prepared = session.prepare(session.RunRequest(profile="3sd-t", ctrl="valve-step", backend="contract-tally",
                                                  sensors="ideal", duration=0.3, plots=False, out=tmp_path / "run"))
    outcome = session.execute(prepared, tmp_path / "run", plots=False)
    rail_ticks = prepared.system.loop.plausibility.rail_ticks
    assert outcome.metrics["stop_reason"] == f"sensor fault: an input pinned at the ADC rail (±{1e-3 * (1 - 1e-6):g} V) for {rail_ticks} ticks"
    assert outcome.metrics["ticks"] == rail_ticks  # the tick that finds the input pinned the Nth time ends the run
    assert "input_range_V" in backends.ASKED["Tally"]
