"""The thesis's rig experiments as data: the shipped ``pneumo_profiles/experiments/thesis.yaml``.

Every test of Tables 4.5.1, 4.5.2, 4.5.3, 5.2.1–5.2.4, 5.3.4 and 5.3.5 as printed, with the printed
mean and standard deviation, the cells the thesis reports unstable, and the changes its text states.
``pneumo report thesis`` (the experiment tables) and the studies read it; nothing is computed into
the file, so a test can check that the tests give the printed means.
"""

from __future__ import annotations

import functools
from typing import Any, Literal

from pydantic import Field, model_validator

from pneumo_cli.profiles import loader
from pneumo_cli.profiles.schema import Strict

KIND = "experiments"
NAME = "thesis"
SOURCE = f"{KIND}/{NAME}.yaml"

Status = Literal["ok", "unstable"]


class Scenario(Strict):
    """What a scenario changes: ``plant`` in the simulated plant only, ``set`` for plant and controller."""

    plant: dict[str, Any] = Field(default_factory=dict)
    set: dict[str, Any] = Field(default_factory=dict)


class RmseCell(Strict):
    """One cell of an RMSE table: five tests, their mean and sd (mm); or ``status: unstable``."""

    table: str
    system: str
    scenario: str
    controller: str
    trajectory: int = Field(ge=1, le=4)
    tests: list[float] | None = None
    mean: float | None = Field(None, gt=0)
    sd: float | None = Field(None, ge=0)
    status: Status = "ok"

    @model_validator(mode="after")
    def _numbers_or_unstable(self):
        if self.status == "unstable" and (self.tests or self.mean is not None or self.sd is not None):
            raise ValueError("an unstable cell has no numbers")
        if self.status == "ok" and self.mean is None:
            raise ValueError("a cell that tracked needs its mean")
        return self


class SseCell(Strict):
    """Table 4.5.1: the steady-state error of the step, ± mm per test, and the stated range."""

    table: str
    system: str
    scenario: str
    controller: str
    trajectory: int = Field(ge=1, le=4)
    tests: list[float] = Field(min_length=1)
    range: float = Field(gt=0)


class StatedChange(Strict):
    """A change the text states: the RMSE averaged over ``trajectories`` against nominal, in %."""

    section: str
    scenario: str
    controller: str
    trajectories: list[int] = Field(min_length=1)
    percent: float


class Experiments(Strict):
    gains: str
    trajectories: dict[str, list[str]]
    scenarios: dict[str, Scenario]
    rmse_mm: list[RmseCell]
    sse_mm: list[SseCell]
    changes_pct: list[StatedChange]

    @model_validator(mode="after")
    def _known_names(self):
        scenarios = [c.scenario for c in self.rmse_mm] + [c.scenario for c in self.sse_mm] + [c.scenario for c in self.changes_pct]
        for scenario in scenarios:
            if scenario not in self.scenarios:
                raise ValueError(f"scenario {scenario!r} is not one of {', '.join(self.scenarios)}")
        for system in [c.system for c in self.rmse_mm] + [c.system for c in self.sse_mm]:
            if system not in self.trajectories:
                raise ValueError(f"system {system!r} has no trajectories; known: {', '.join(self.trajectories)}")
        return self

    def rmse(self, system: str, scenario: str, controller: str, trajectory: int) -> RmseCell | None:
        """The RMSE cell, looked up in the tables' own order (Table 4.5.2 before 4.5.3)."""
        for cell in self.rmse_mm:
            if (cell.system, cell.scenario, cell.controller, cell.trajectory) == (system, scenario, controller, trajectory):
                return cell
        return None

    def trajectory(self, system: str, index: int) -> str:
        """The shipped trajectory at position ``index`` (1-4) of ``system``."""
        return self.trajectories[system][index - 1]

    def stated_change(self, scenario: str, controller: str) -> StatedChange | None:
        return next((c for c in self.changes_pct if (c.scenario, c.controller) == (scenario, controller)), None)


@functools.lru_cache(maxsize=1)
def load() -> Experiments:
    """The shipped experiments (read once per process)."""
    text = (loader.shipped_dir(KIND) / f"{NAME}.yaml").read_text(encoding="utf-8")
    return loader.validate(Experiments, loader.parse_yaml(text, SOURCE), SOURCE)
