"""A study definition: what to vary, what to run, what to compare.

A study is a YAML mapping (a shipped one by name, or a file by path), validated here. Every
failure is one :class:`~pneumo_cli.errors.ProfileError` naming the file, the dotted key and what
was expected. The keys, with their meaning:

``scenarios``
    Named plant/profile variants: ``set`` (profile values seen by the controller *and* the plant),
    ``plant`` (values of the simulated plant only, the controller keeps the profile's model: a
    robustness question), ``profile``, ``valve_model``, ``trajectories``, ``controllers``,
    ``gain_sets`` (each overriding the study's).
``grid``
    ``KEY: {values: [...], applies: plant|both}``: every combination, on top of every scenario.
``random``
    ``{samples: N, seed: S, parameters: {KEY: {uniform|normal|choice: ..., unit, applies}}}``: N
    seeded draws, on top of every scenario (the same seed draws the same values everywhere).
``controllers``, ``gain_sets``, ``trajectories``, ``sensors``
    The other dimensions; a trajectory is a name, or ``{label, profile, set}`` (e.g. a frequency).
``repetitions``, ``seed``
    Each cell runs ``repetitions`` times with noise seeds ``seed, seed+1, ...``
    (``sensors.noise.seed``; only ``sensors: full`` has noise).
``nominal``
    The scenario other scenarios are compared against (change in %).
``thesis``
    ``{source, rmse_mm: {SCENARIO: {CONTROLLER: [per trajectory]}}, sd_mm: (the same shape),
    change_pct: {SCENARIO: {CONTROLLER: percent}}}``: the published numbers (``sd_mm`` and
    ``change_pct`` optional).
``average_trajectories``
    Which trajectories (1-based positions in each scenario's list) enter the normalised average.
"""

from __future__ import annotations

import math

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from pneumo_cli.errors import ProfileError
from pneumo_cli.profiles import loader

Applies = Literal["plant", "both"]
#: ``run_folders: auto`` keeps a folder per run up to this many runs (beyond, the rows only).
AUTO_FOLDERS_UP_TO = 100


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TrajectoryEntry(_Strict):
    """One trajectory of a study: a shipped name or file, optionally with overrides and its own label."""

    profile: str
    label: str | None = None
    set: dict[str, Any] = Field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.label or self.profile


def _trajectory_list(value: Any) -> Any:
    if value is None:
        return value
    if isinstance(value, (str, dict)):
        value = [value]
    if not isinstance(value, list):
        raise ValueError("expected a list of trajectory names or {profile, label, set} mappings")
    return [{"profile": v} if isinstance(v, str) else v for v in value]


def _name_list(value: Any) -> Any:
    if isinstance(value, str):
        return [value]
    return value


class Scenario(_Strict):
    name: str
    profile: str | None = None
    set: dict[str, Any] = Field(default_factory=dict)
    plant: dict[str, Any] = Field(default_factory=dict)
    valve_model: str | None = None
    controllers: list[str] | None = None
    gain_sets: list[str | None] | None = None
    trajectories: list[TrajectoryEntry] | None = None

    _trajectories = field_validator("trajectories", mode="before")(_trajectory_list)
    _names = field_validator("controllers", "gain_sets", mode="before")(_name_list)


class GridAxis(_Strict):
    values: list[Any] = Field(min_length=1)
    applies: Applies = "both"


class RandomParameter(_Strict):
    uniform: tuple[float, float] | None = None
    normal: tuple[float, float] | None = None
    choice: list[Any] | None = None
    unit: str | None = None
    applies: Applies = "both"

    @model_validator(mode="after")
    def _one_distribution(self):
        given = [k for k in ("uniform", "normal", "choice") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of uniform: [low, high], normal: [mean, sd], choice: [values]")
        if self.uniform is not None and not self.uniform[0] <= self.uniform[1]:
            raise ValueError(f"uniform: low must not exceed high, got {list(self.uniform)}")
        if self.normal is not None and self.normal[1] < 0:
            raise ValueError(f"normal: the standard deviation must be >= 0, got {self.normal[1]}")
        if self.choice is not None and not self.choice:
            raise ValueError("choice: expected at least one value")
        return self


class RandomSample(_Strict):
    samples: int = Field(gt=0)
    seed: int = Field(0, ge=0)
    parameters: dict[str, RandomParameter] = Field(min_length=1)


class ThesisNumbers(_Strict):
    """The thesis's mean RMSE [mm] per scenario and controller, one value per trajectory position
    ("unstable" where the thesis says so, null where it gives none), printed beside ours; optionally
    the standard deviations of its tests in the same shape, and the changes against the nominal
    scenario its text states (% per scenario and controller)."""

    source: str
    rmse_mm: dict[str, dict[str, list[float | Literal["unstable"] | None]]]
    sd_mm: dict[str, dict[str, list[float | None]]] = Field(default_factory=dict)
    change_pct: dict[str, dict[str, float]] = Field(default_factory=dict)


SensorMode = Literal["ideal", "observer", "full"]


def _profile_gain_set() -> list[str | None]:
    """The default ``gain_sets``: the profile's own gain set only."""
    return [None]


def _observer_sensors() -> list[SensorMode]:
    return ["observer"]


#: The most runs one study may plan: a 10^6-cell grid or 10^9 draws is refused with its size, up front.
MAX_RUNS = 100_000


class StudyDefinition(_Strict):
    name: str
    description: str = ""
    profile: str = "3sd-t"
    controllers: list[str] = Field(default_factory=lambda: ["inverse-dynamics", "backstepping"], min_length=1)
    gain_sets: list[str | None] = Field(default_factory=_profile_gain_set, min_length=1)
    trajectories: list[TrajectoryEntry] | None = None
    sensors: list[SensorMode] = Field(default_factory=_observer_sensors, min_length=1)
    valve_model: str | None = None
    set: dict[str, Any] = Field(default_factory=dict)
    plant: dict[str, Any] = Field(default_factory=dict)
    scenarios: list[Scenario] = Field(default_factory=lambda: [Scenario(name="nominal")], min_length=1)
    grid: dict[str, GridAxis] = Field(default_factory=dict)
    random: RandomSample | None = None
    repetitions: int = Field(1, gt=0)
    seed: int = Field(0, ge=0)  # noise seeds seed, seed+1, ...: a negative one would repeat a positive one's noise
    #: A folder per run (log.csv, log.mat, profile.yaml) or none (each row still names what repeats
    #: it); auto: folders for a study of at most :data:`AUTO_FOLDERS_UP_TO` runs.
    run_folders: Literal["auto", "all", "none"] = "auto"
    duration: float | None = Field(None, gt=0)
    nominal: str | None = None
    average_trajectories: list[int] | None = None
    thesis: ThesisNumbers | None = None

    _trajectories = field_validator("trajectories", mode="before")(_trajectory_list)
    _names = field_validator("controllers", "gain_sets", "sensors", mode="before")(_name_list)

    @model_validator(mode="after")
    def _consistent(self):
        names = [s.name for s in self.scenarios]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"scenario names must be unique; repeated: {', '.join(duplicates)}")
        if self.nominal is not None and self.nominal not in names:
            raise ValueError(f"nominal {self.nominal!r} is not one of the scenarios: {', '.join(names)}")
        if self.thesis is not None and not self.grid and self.random is None:
            unknown = sorted(set(self.thesis.rmse_mm) - set(names))
            if unknown:
                raise ValueError(f"thesis.rmse_mm: {', '.join(map(repr, unknown))} is not one of the scenarios: {', '.join(names)}")
        if self.average_trajectories is not None and any(i < 1 for i in self.average_trajectories):
            raise ValueError("average_trajectories: positions start at 1")
        self._plant_keys_are_plant_values()
        runs = self.planned_runs()
        if runs > MAX_RUNS:
            raise ValueError(f"{runs:.4g} runs planned (scenarios × grid × draws × controllers × gain sets × trajectories × "
                             f"sensors × repetitions); a study may plan at most {MAX_RUNS}: make the grid coarser or the samples fewer")
        return self

    def _plant_keys_are_plant_values(self) -> None:
        """A plant-only value must be one the simulated plant is built from: a controller's gains
        or the loop rate given as plant-only would be silently ignored (identical "different" runs)."""
        from pneumo_cli.tune.plan import PLANT_SECTIONS  # the one list, shared with tune --vary

        keys = [("plant", k) for k in self.plant]
        keys += [(f"scenarios.{s.name}.plant", k) for s in self.scenarios for k in s.plant]
        keys += [("grid", k) for k, axis in self.grid.items() if axis.applies == "plant"]
        if self.random is not None:
            keys += [("random.parameters", k) for k, p in self.random.parameters.items() if p.applies == "plant"]
        for where, key in keys:
            if key.split(".")[0] not in PLANT_SECTIONS:
                raise ValueError(f"{where}: {key} is not a plant value (applies: plant); expected a key under "
                                 f"{', '.join(PLANT_SECTIONS)}, or applies: both")

    def planned_runs(self) -> int:
        """How many runs the study plans, counted without planning them."""
        grid = math.prod(len(axis.values) for axis in self.grid.values())
        draws = self.random.samples if self.random is not None else 1
        per_scenario = sum(len(s.controllers or self.controllers) * len(s.gain_sets or self.gain_sets)
                           * max(1, len(s.trajectories or self.trajectories or [])) for s in self.scenarios)
        return per_scenario * grid * draws * len(self.sensors) * self.repetitions


def parse(data: Any, source: str) -> StudyDefinition:
    """Validate a study mapping; a failure is one line naming ``source`` and the key."""
    if not isinstance(data, dict):
        raise ProfileError(source, "", f"expected a mapping of study keys, got {type(data).__name__}")
    return loader.validate(StudyDefinition, data, source)

