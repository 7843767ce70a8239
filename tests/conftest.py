"""Shared fixtures: the shipped 3sd-t profile and plant builders."""

from __future__ import annotations

import pytest

from pneumo_cli.build import build_friction, build_valves
from pneumo_cli.physics import PlantConstants
from pneumo_cli.plant import Plant
from pneumo_cli.profiles.loader import load_system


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
