"""Shared fixtures: the shipped 3sd-t profile and plant builders."""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Callable

import pytest

from pneumo_cli.build import build_friction, build_valves
from pneumo_cli.physics import PlantConstants
from pneumo_cli.plant import Plant
from pneumo_cli.profiles.loader import load_system

# A shell starts its background jobs with SIGINT ignored, and an ignored signal stays ignored across
# exec: the subprocesses of the Ctrl-C tests would then never see their SIGINT. A handler of ours
# resets to the default in every child, whoever started the test run.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session")
def system():
    return load_system("3sd-t")[0]


@pytest.fixture
def make_plant(system):
    def make(valve_model=None, friction=None, substep=1e-4, integrator="rk4", overrides=()):
        sys_ = system
        if friction or overrides:
            sets = list(overrides) + ([("friction.model", friction)] if friction else [])
            sys_ = load_system("3sd-t", sets)[0]
        constants = PlantConstants(sys_)
        return Plant(constants, build_valves(sys_, valve_model), build_friction(sys_), substep, integrator)

    return make


UPDATE_GOLDEN = os.environ.get("PNEUMO_UPDATE_GOLDEN") == "1"


def golden_file(path: Path, write: Callable[[Path], None]) -> None:
    """Make updating a golden file an explicit act: with PNEUMO_UPDATE_GOLDEN=1 the file is written
    by ``write(path)`` and the test fails saying so (review the diff, rerun without it); without,
    a missing file fails the test (it is never silently created and passed)."""
    if UPDATE_GOLDEN:
        path.parent.mkdir(parents=True, exist_ok=True)
        write(path)
        pytest.fail(f"golden file {path.name} written (PNEUMO_UPDATE_GOLDEN=1); review `git diff {path}` and rerun without it")
    if not path.is_file():
        pytest.fail(f"golden file {path} is missing; create it deliberately with PNEUMO_UPDATE_GOLDEN=1")
