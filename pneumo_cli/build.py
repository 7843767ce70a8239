"""Resolve a profile's plugin names and blocks into plugin instances.

Each plugin validates its own block of the profile (a valve model's coefficients, a controller's
gains and settings, a backend's settings) with its pydantic schema; errors name the profile file
and the full key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel

from pneumo_cli import registry
from pneumo_cli.errors import PluginError, PneumoError, ProfileError
from pneumo_cli.profiles.loader import dump, validate
from pneumo_cli.profiles.schema import SystemProfile, TrajectoryProfile

VALVE_KEYS = ("dead_zone", "max_flow", "max_voltage", "model")


def _validate(system: SystemProfile, model, data, source: str, prefix: str):
    """A plugin block of ``system``, validated with gauge units relative to its atmosphere."""
    return validate(model, data, source, prefix, context={"atmosphere_Pa": system.gas.atmospheric_pressure_Pa})


def _source(system: SystemProfile, source: str | None) -> str:
    return source or f"{system.name}.yaml"


def _load(kind: str, name: str, source: str, key: str):
    try:
        return registry.load(kind, name)
    except PluginError as err:
        if key.startswith("--"):  # a name given on the command line: the option is the origin, not the file
            raise ProfileError(f"{key} {name}", "", str(err)) from None
        raise ProfileError(source, key, str(err)) from None


def _checked(kind: str, name: str, obj, source: str, key: str):
    """A built plugin, checked for the instance members its contract declares."""
    try:
        return registry.check_instance(kind, name, obj)
    except PluginError as err:
        raise ProfileError(source, key, str(err)) from None


def valve_model_names(system: SystemProfile, override: str | None = None) -> list[str]:
    return [override or valve.model or system.valves.model for valve in system.valves.as_list]


def _valve_key(system: SystemProfile, index: int) -> str:
    valve = system.valves.as_list[index]
    return "valves.model" if valve.model is None else f"valves.v{index + 1}.model"


def build_valves(system: SystemProfile, override: str | None = None, source: str | None = None) -> list:
    """The four valve models, V1 (charge A), V2 (exhaust A), V3 (charge B), V4 (exhaust B)."""
    source = _source(system, source)
    models = []
    for index, (valve, name) in enumerate(zip(system.valves.as_list, valve_model_names(system, override))):
        key = "--valve-model" if override else _valve_key(system, index)
        cls = _load("valve_models", name, source, key)
        block = valve.model_blocks.get(name)
        prefix = f"valves.v{index + 1}.{name}"
        if block is None:
            try:
                params = cls.Params.model_validate({})
            except Exception:
                raise ProfileError(source, prefix, f"missing: the {name!r} valve model needs this block of parameters") from None
        else:
            params = _validate(system, cls.Params, block, source, prefix)
        models.append(_checked("valve_models", name, cls(valve, params, system.gas, index in (0, 2)), source, key))
    return models


def build_friction(system: SystemProfile, source: str | None = None):
    source = _source(system, source)
    name = system.friction.model
    cls = _load("friction_models", name, source, "friction.model")
    params = _validate(system, cls.Params, system.friction.model_blocks.get(name, {}), source, f"friction.{name}")
    return _checked("friction_models", name, cls(system.friction, params), source, "friction.model")


def build_trajectory(profile: TrajectoryProfile, source: str):
    cls = _load("trajectories", profile.kind, source, "kind")
    params = validate(cls.Params, profile.params, source, "")
    return _checked("trajectories", profile.kind, cls(params), source, "kind")


def backend_settings(system: SystemProfile, name: str | None = None, source: str | None = None):
    source = _source(system, source)
    name = name or system.backend.name
    cls = _load("backends", name, source, "backend.name")
    return cls, _validate(system, cls.Settings, system.backend.blocks.get(name, {}), source, f"backend.{name}")


def build_backend(system: SystemProfile, start_position: float | None, name: str | None = None, source: str | None = None):
    cls, settings = backend_settings(system, name, source)
    return _checked("backends", name or system.backend.name, cls(system, settings, start_position=start_position),
                    _source(system, source), "backend.name")


@dataclass
class ControllerChoice:
    name: str
    cls: Any
    gain_set: str | None
    gains: BaseModel
    settings: BaseModel
    gains_dump: dict = field(default_factory=dict)
    settings_dump: dict = field(default_factory=dict)


def choose_controller(
    system: SystemProfile,
    name: str | None = None,
    gain_set: str | None = None,
    gain_overrides: dict[str, Any] | None = None,
    settings_overrides: dict[str, Any] | None = None,
    source: str | None = None,
    option_text: dict[str, str] | None = None,
) -> ControllerChoice:
    """The controller class with its validated gains (a named set, then ``--gain`` overrides) and settings.
    ``option_text`` (gain name → ``--gain K=V`` as typed) makes a bad override an error of that option."""
    source = _source(system, source)
    name = name or system.controller
    cls = _load("controllers", name, source, "--ctrl" if name != system.controller else "controller")
    profile = system.controllers.get(name)
    gains_data: dict[str, Any] = {}
    chosen_set = None
    if profile is not None and profile.gains:
        chosen_set = gain_set or profile.gain_set
        if chosen_set not in profile.gains:
            raise ProfileError(
                source, f"controllers.{name}.gains",
                f"no gain set {chosen_set!r}; the profile has: {', '.join(sorted(profile.gains))}",
            )
        gains_data = dict(profile.gains[chosen_set])
    elif gain_set:
        raise ProfileError(source, f"controllers.{name}.gains", f"no gain sets, so --gains {gain_set} cannot be used")
    key = f"controllers.{name}.gains.{chosen_set}" if chosen_set else f"controllers.{name}.gains"
    if option_text:
        check_gain_overrides(cls, name, gains_data, gain_overrides or {}, option_text)
    gains_data.update(gain_overrides or {})
    gains = _validate(system, cls.Gains, gains_data, source, key)
    settings_data = dict(profile.settings) if profile is not None else {}
    settings_data.update(settings_overrides or {})
    settings = _validate(system, cls.Settings, settings_data, source, f"controllers.{name}.settings")
    return ControllerChoice(name, cls, chosen_set, gains, settings, dump(gains), dump(settings))


def build_controller(system: SystemProfile, choice: ControllerChoice, valve_override: str | None = None, source: str | None = None):
    valves = build_valves(system, valve_override, source)
    friction = build_friction(system, source)
    controller = choice.cls(system, choice.gains, choice.settings, valves, friction, system.loop.period_s)
    return _checked("controllers", choice.name, controller, _source(system, source), "controller")


class _Problems:
    """Collects the ProfileErrors of independent checks, so that a file's problems are reported
    together (on one line, separated by ``; ``) instead of one per attempt."""

    def __init__(self, source: str):
        self.source = source
        self.errors: list[ProfileError] = []

    def check(self, func, *args, **kwargs):
        try:
            return func(*args, **kwargs)
        except ProfileError as err:
            self.errors.append(err)
            return None

    def add(self, key: str, message: str) -> None:
        self.errors.append(ProfileError(self.source, key, message))

    def raise_any(self) -> None:
        if not self.errors:
            return
        first, rest = self.errors[0], self.errors[1:]
        # Still one line: the file once, then each further problem as ``key: message``.
        message = first.message + "".join(
            f"; {err.key}: {err.message}" if err.source == first.source and err.key else f"; {err}" for err in rest
        )
        raise ProfileError(first.source, first.key, message)


def check_system(system: SystemProfile, source: str | None = None) -> None:
    """Validate every plugin name and block a system profile holds (``pneumo profiles validate``);
    every problem found is reported (one line, problems separated by ``; ``)."""
    source = _source(system, source)
    problems = _Problems(source)
    known_valves = registry.names("valve_models")
    for index, valve in enumerate(system.valves.as_list):
        for key in valve.model_blocks:
            if key not in known_valves:
                problems.add(
                    f"valves.v{index + 1}.{key}",
                    f"unknown key; expected {', '.join(VALVE_KEYS)}, or a valve model's block ({', '.join(known_valves)})",
                )
                continue
            cls = problems.check(_load, "valve_models", key, source, f"valves.v{index + 1}.{key}")
            if cls is not None:
                problems.check(_validate, system, cls.Params, valve.model_blocks[key], source, f"valves.v{index + 1}.{key}")
    if not problems.errors:
        problems.check(build_valves, system, None, source)
    known_friction = registry.names("friction_models")
    friction_errors = len(problems.errors)
    for key in system.friction.model_blocks:
        if key not in known_friction:
            problems.add(f"friction.{key}", f"unknown key; expected a friction parameter or a friction model's block ({', '.join(known_friction)})")
            continue
        cls = problems.check(_load, "friction_models", key, source, f"friction.{key}")
        if cls is not None:
            problems.check(_validate, system, cls.Params, system.friction.model_blocks[key], source, f"friction.{key}")
    if len(problems.errors) == friction_errors:
        problems.check(build_friction, system, source)
    known_backends = registry.names("backends")
    for key in system.backend.blocks:
        if key not in known_backends:
            problems.add(f"backend.{key}", f"unknown key; expected name, or a backend's block ({', '.join(known_backends)})")
    if problems.check(_load, "backends", system.backend.name, source, "backend.name") is not None:
        if system.backend.name in system.backend.blocks:
            problems.check(backend_settings, system, None, source)
    for name, profile in system.controllers.items():
        cls = problems.check(_load, "controllers", name, source, f"controllers.{name}")
        if cls is None:
            continue
        for set_name, gains in profile.gains.items():
            problems.check(_validate, system, cls.Gains, gains, source, f"controllers.{name}.gains.{set_name}")
        problems.check(_validate, system, cls.Settings, profile.settings, source, f"controllers.{name}.settings")
    if system.controller not in system.controllers:
        problems.check(_load, "controllers", system.controller, source, "controller")
    problems.raise_any()


def check_default_controller(system: SystemProfile, source: str | None = None) -> None:
    """The profile's default controller with its default gain set is complete and builds (the
    gains a plain ``pneumo sim --ctrl <default>`` would use): ``pneumo profiles validate``."""
    source = _source(system, source)
    choice = choose_controller(system, system.controller, None, None, None, source)
    try:
        build_controller(system, choice, None, source)
    except ProfileError:
        raise
    except PneumoError as err:  # a setting only the built controller can check (it needs the system's numbers)
        raise ProfileError(source, f"controllers.{system.controller}.settings", str(err)) from None


def normalized(system: SystemProfile, source: str | None = None) -> dict[str, Any]:
    """The resolved profile as YAML-ready data, plugin blocks in SI units: loads back to the same result."""
    source = _source(system, source)
    data = dump(system)
    for index, valve in enumerate(system.valves.as_list):
        for key, block in valve.model_blocks.items():
            cls = _load("valve_models", key, source, f"valves.v{index + 1}.{key}")
            data["valves"][f"v{index + 1}"][key] = dump(_validate(system, cls.Params, block, source, f"valves.v{index + 1}.{key}"))
    for key, block in system.friction.model_blocks.items():
        cls = _load("friction_models", key, source, f"friction.{key}")
        data["friction"][key] = dump(_validate(system, cls.Params, block, source, f"friction.{key}"))
    for key, block in system.backend.blocks.items():
        cls = _load("backends", key, source, f"backend.{key}")
        data["backend"][key] = dump(_validate(system, cls.Settings, block, source, f"backend.{key}"))
    for name, profile in system.controllers.items():
        cls = _load("controllers", name, source, f"controllers.{name}")
        entry = data["controllers"][name]
        entry["gains"] = {s: dump(_validate(system, cls.Gains, g, source, f"controllers.{name}.gains.{s}")) for s, g in profile.gains.items()}
        entry["settings"] = dump(_validate(system, cls.Settings, profile.settings, source, f"controllers.{name}.settings"))
    return data


def gain_names(cls) -> list[str]:
    """A controller's gain names as a profile (and ``--gain``) spells them."""
    return [field.alias or name for name, field in cls.Gains.model_fields.items()]


def blame_option(err: ProfileError, origins: dict[str, str], source: str) -> ProfileError:
    """``err`` re-worded as the command-line option that caused it, when it concerns a key that an
    option set (``origins``: dotted key → the option as typed, e.g. ``--set cylinder.bore=abc``);
    otherwise ``err`` itself, which names the file."""
    if err.source != source or not err.key:
        return err
    for key, option in origins.items():
        if err.key == key or err.key.startswith(key + ".") or key.startswith(err.key + "."):
            return ProfileError(option, "", err.message if err.key == key else f"{err.key}: {err.message}")
    return err


def check_gain_overrides(cls, name: str, gains_data: dict, overrides: dict, option_text: dict[str, str]) -> None:
    """Each ``--gain`` on its own: a name the controller does not have, or a value its schema
    refuses, is reported as that option."""
    from pydantic import ValidationError

    from pneumo_cli.profiles.loader import format_validation_error

    known = gain_names(cls)
    for key in overrides:
        if key not in option_text:
            continue
        if key not in known:
            raise ProfileError(option_text[key], "", f"{name} has no gain {key} (its gains: {', '.join(known)})")
    try:
        cls.Gains.model_validate({**gains_data, **overrides})
    except ValidationError as exc:
        loc, message = format_validation_error(exc)
        top = loc.split(".")[0]
        if top in option_text:
            raise ProfileError(option_text[top], "", message) from None
