"""The thesis's rig experiments as data: the shipped ``pneumo_profiles/experiments/thesis.yaml``.

One file serves ``pneumo identify twin`` (its ``experiments:`` cells, read by
:func:`pneumo_cli.identify.twin.load_experiments`) and ``pneumo report thesis`` and the studies
(this module's :class:`Thesis` view of it): every test of Tables 4.5.2, 5.2.1, 5.2.3, 5.3.4 and 5.3.5
as printed, with the printed mean and standard deviation, Table 4.5.3's PVA means, the cells the
thesis reports unstable, the trajectories' positions 1-4, Table 4.5.1's steady-state errors and the
changes the text states. Nothing in the file is computed, so a test can check that the tests give
the printed means.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import Field

from pneumo_cli.profiles.schema import Strict

NAME = "thesis"


class SteadyStateCell(Strict):
    """Table 4.5.1: a step's steady-state error, ± mm per test, and the range the thesis states."""

    table: str = Field(alias="table")
    system: str = Field(alias="system")
    controller: str = Field(alias="controller")
    trajectory: str = Field(alias="trajectory")
    scenario: str = Field("nominal", alias="scenario")
    sse_mm: list[float] = Field(alias="sse_mm", min_length=1)
    range_mm: float = Field(alias="range_mm", gt=0)


class StatedChange(Strict):
    """A change the thesis's text states: the RMSE averaged over ``trajectories`` (positions 1-4)
    against the nominal scenario, in %."""

    section: str = Field(alias="section")
    scenario: str = Field(alias="scenario")
    controller: str = Field(alias="controller")
    trajectories: list[int] = Field(alias="trajectories", min_length=1)
    percent: float = Field(alias="percent")


@dataclass(frozen=True)
class RmseCell:
    """One cell of an RMSE table, with its trajectory's position; ``tests`` None where the thesis
    prints a mean only, ``mean`` and ``sd`` None where the rig was unstable."""

    id: str
    table: str
    system: str
    scenario: str
    controller: str
    gains: str
    trajectory: int
    trajectory_name: str
    tests: tuple[float, ...] | None
    mean: float | None
    sd: float | None
    status: Literal["ok", "unstable"]
    plant: tuple[tuple[str, Any], ...]
    set: tuple[tuple[str, Any], ...]


@dataclass(frozen=True)
class SseCell:
    table: str
    system: str
    scenario: str
    controller: str
    trajectory: int
    trajectory_name: str
    tests: tuple[float, ...]
    range: float


@dataclass(frozen=True)
class Thesis:
    """The thesis's experiments, looked up the way its tables print them."""

    sensors: str
    trajectories: dict[str, tuple[str, ...]]
    rmse_mm: tuple[RmseCell, ...]
    sse_mm: tuple[SseCell, ...]
    changes_pct: tuple[StatedChange, ...]

    def rmse(self, system: str, scenario: str, controller: str, trajectory: int) -> RmseCell | None:
        """The RMSE cell, in the file's order (Table 4.5.2 before 4.5.3)."""
        for cell in self.rmse_mm:
            if (cell.system, cell.scenario, cell.controller, cell.trajectory) == (system, scenario, controller, trajectory):
                return cell
        return None

    def trajectory(self, system: str, index: int) -> str:
        """The shipped trajectory at position ``index`` (1-4) of ``system``."""
        return self.trajectories[system][index - 1]

    def stated_change(self, scenario: str, controller: str) -> StatedChange | None:
        return next((c for c in self.changes_pct if (c.scenario, c.controller) == (scenario, controller)), None)


def _position(trajectories: dict[str, tuple[str, ...]], system: str, name: str, where: str) -> int:
    from pneumo_cli.errors import ProfileError

    names = trajectories.get(system)
    if not names or name not in names:
        raise ProfileError(f"experiments/{NAME}.yaml", where,
                           f"trajectory {name!r} of {system} is not in trajectories.{system}: {', '.join(names or ())}")
    return names.index(name) + 1


@functools.lru_cache(maxsize=1)
def load() -> Thesis:
    """The shipped experiments (read once per process)."""
    from pneumo_cli.identify.twin import load_experiments

    data, _ = load_experiments(NAME)
    trajectories = {system: tuple(names) for system, names in data.trajectories.items()}
    cells = []
    for i, c in enumerate(data.experiments):
        system = c.system or data.system or ""
        cells.append(RmseCell(
            id=c.id, table=c.table, system=system, scenario=c.scenario, controller=c.controller, gains=c.gains,
            trajectory=_position(trajectories, system, c.trajectory, f"experiments[{i}].trajectory"),
            trajectory_name=c.trajectory, tests=tuple(c.rmse_mm) if c.rmse_mm else None,
            mean=c.rmse_mean_mm, sd=c.rmse_sd_mm, status=c.status, plant=tuple(c.plant.items()), set=tuple(c.set.items()),
        ))
    sse = tuple(SseCell(s.table, s.system, s.scenario, s.controller,
                        _position(trajectories, s.system, s.trajectory, f"steady_state[{i}].trajectory"), s.trajectory,
                        tuple(s.sse_mm), s.range_mm) for i, s in enumerate(data.steady_state))
    return Thesis(data.sensors, trajectories, tuple(cells), sse, tuple(data.stated_changes))
