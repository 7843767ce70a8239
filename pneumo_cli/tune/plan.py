"""What is tuned: the request, the gains' search ranges, and the cases (trajectory × plant variant).

A *variant* is a plant the gains must hold on. A plant-only variant (``--payload``, ``--vary``)
changes the simulated plant through the simulator's partial plant profile ``backend.sim.plant``
while the controller keeps the profile's model — the model mismatch of the thesis's 5.2.1, where a
lighter payload than the controller assumes destabilised both controllers. A known-payload variant
(``--known-payload``) changes ``load.moving_mass`` for the controller and the plant alike.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from pneumo_cli.errors import PneumoError
from pneumo_cli.session import OPEN_LOOP

#: Default search window: this factor either side of the start value.
DEFAULT_SPAN = 10.0
#: Gains are rounded to this many significant digits before they are simulated.
SIGNIFICANT_DIGITS = 6
DEFAULT_BUDGET = 150
OBJECTIVES = ("mean", "max", "mean-ratio", "max-ratio")
METHODS = ("nelder-mead", "cma")
#: The parts of a system profile the simulated plant is built from (what ``--vary`` may change).
PLANT_SECTIONS = ("cylinder", "load", "gas", "valves", "friction", "initial")

_SET_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
MAX_SET_NAME = 64  # the overlay's file name, SYSTEM-NAME.yaml, must stay within a file system's 255 bytes
_LABEL_JUNK = re.compile(r"[^A-Za-z0-9_.=+-]")


def round_gain(x: float) -> float:
    return float(f"{x:.{SIGNIFICANT_DIGITS}g}")


@dataclass(frozen=True)
class GainRange:
    """The search range of one gain (SI values), and where it came from."""

    name: str
    lo: float
    hi: float
    log: bool
    source: str

    @property
    def fixed(self) -> bool:
        return self.lo == self.hi

    def value(self, u: float) -> float:
        """The gain at unit coordinate ``u`` (0 = lo, 1 = hi), rounded."""
        u = min(1.0, max(0.0, float(u)))
        if self.fixed:
            return self.lo
        if self.log:
            g = math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        else:
            g = self.lo + u * (self.hi - self.lo)
        return min(self.hi, max(self.lo, round_gain(g)))

    def unit(self, g: float) -> float:
        if self.fixed:
            return 0.0
        g = min(self.hi, max(self.lo, g))
        if self.log:
            return (math.log(g) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return (g - self.lo) / (self.hi - self.lo)

    def as_dict(self) -> dict:
        return {"lo": self.lo, "hi": self.hi, "scale": "fixed" if self.fixed else ("log" if self.log else "linear"),
                "source": self.source}


@dataclass(frozen=True)
class Variant:
    """One plant the gains are tuned on; ``label`` None is the profile's own plant."""

    label: str | None = None
    plant: tuple[tuple[str, Any], ...] = ()      # plant-only overrides (keys of the system profile)
    known: tuple[tuple[str, Any], ...] = ()      # overrides the controller sees too


@dataclass(frozen=True)
class TuneCase:
    """One simulation per candidate: a trajectory on a variant of the plant."""

    trajectory: str              # as given (shipped name or path)
    name: str                    # the trajectory profile's name
    variant: Variant = Variant()
    rise_end_s: float = 0.0
    duration_s: float = 0.0
    planned_ticks: int = 0
    bound_mm: float = math.inf   # the stability criterion's bound on max |e| after the rise
    seed: int | None = None      # its noise and friction draw (the same for every candidate)
    margin: bool = False         # a stability-margin copy: it only counts when unstable

    @property
    def key(self) -> str:
        return self.name if self.variant.label is None else f"{self.name}@{self.variant.label}"


@dataclass
class TuneRequest:
    """A tuning run as asked for (the CLI options of ``pneumo tune gains``, typed).

    ``payloads`` are plant-only masses (kg, or text with a unit); ``known_payloads`` change the
    controller's model too; ``vary`` holds ``KEY=V1,V2,…`` texts (or ``(KEY, [V1, V2])`` pairs) of
    plant values. Every trajectory runs on every combination of those variants.
    """

    profile: str = "3sd-t"
    ctrl: str | None = None
    trajectories: Sequence[str] = ()
    start_gain_set: str | None = None
    start_gains: Mapping[str, Any] = field(default_factory=dict)
    bounds: Sequence[str] | Mapping[str, tuple[Any, Any]] = ()
    payloads: Sequence[Any] = ()
    known_payloads: Sequence[Any] = ()
    vary: Sequence[Any] = ()
    objective: str = "mean"
    max_error_weight: float = 0.0
    method: str = "nelder-mead"
    budget: int = DEFAULT_BUDGET
    seed: int = 0
    executor: str | None = None          # "serial", "local", "local:N", … (default: every core)
    sensors: str | None = None
    valve_model: str | None = None
    sets: Sequence[tuple[str, Any]] = ()
    duration: float | None = None
    save_name: str | None = None
    write_path: Path | str | None = None
    out: Path | str | None = None
    plots: bool = False
    resume: bool = False
    overwrite: bool = False  # --write may replace an existing regular file
    #: "twin": tune on the profile's rig-grade twin (``<profile>-rig``, or the profile itself when it
    #: has rig effects), "model": on the model profile, as it stands.
    plant: str = "twin"
    #: The stability margin a candidate must keep on a twin: this many more ticks of I/O latency...
    margin_latency_ticks: int = 1
    #: ...and the valves this many times slower (0 for no margin cases).
    margin_lag_factor: float = 1.5


@dataclass
class TunePlan:
    """Everything a tuning run needs, resolved and validated; creates no file."""

    request: TuneRequest
    profile_source: str
    system_name: str
    controller: str
    start_set: str | None
    start_gains: dict[str, float]
    ranges: list[GainRange]
    cases: list[TuneCase]
    stroke_m: float
    existing_sets: list[str]
    save_name: str | None = None
    write_path: Path | None = None
    notes: list[str] = field(default_factory=list)
    plant: str = ""      # which plant the candidates run on (twin or model), for the summary
    sensors: str = ""    # and with which sensor chain

    @property
    def profile(self) -> str:
        return self.request.profile

    @property
    def objective(self) -> str:
        return self.request.objective

    @property
    def budget(self) -> int:
        return self.request.budget

    @property
    def seed(self) -> int:
        return self.request.seed

    @property
    def free(self) -> list[GainRange]:
        return [r for r in self.ranges if not r.fixed]

    def gains_at(self, u: Sequence[float]) -> dict[str, float]:
        """The full gain set at unit coordinates ``u`` of the free gains."""
        values = iter(u)
        return {r.name: (r.lo if r.fixed else r.value(next(values))) for r in self.ranges}

    def unit_of(self, gains: Mapping[str, float]) -> list[float]:
        return [r.unit(gains[r.name]) for r in self.free]


# --------------------------------------------------------------------------------------------
# Parsing the options


def parse_bound(text: str) -> tuple[str, str, str]:
    """``K=LO:HI`` → (gain name, LO text, HI text); the values are checked against the gain later."""
    name, sep, rest = str(text).partition("=")
    lo, colon, hi = rest.partition(":")
    name, lo, hi = name.strip(), lo.strip(), hi.strip()
    if not sep or not colon or not name or not lo or not hi or ":" in hi:
        raise PneumoError(f"--bound {text}: expected K=LO:HI, e.g. k1=10:200")
    return name, lo, hi


def parse_payload(value: Any, option: str = "--payload") -> float:
    """A payload in kg (a number, or a string with a mass unit such as ``1106 g``)."""
    from pneumo_cli import units

    try:
        kg = units.parse_quantity(value, units.MASS)
    except units.UnitError as exc:
        raise PneumoError(f"{option} {value}: {exc}") from None
    if not (kg > 0 and math.isfinite(kg)):
        raise PneumoError(f"{option} {value}: must be a positive mass (kg)")
    return kg


def parse_vary(item: Any) -> tuple[str, list[Any]]:
    """``KEY=V1,V2,…`` (or a ``(KEY, values)`` pair) → (key, values), each value YAML-typed as in ``--set``."""
    import yaml

    from pneumo_cli.profiles.loader import load_value

    if isinstance(item, str):
        key, sep, raw = item.partition("=")
        key = key.strip()
        texts = [v.strip() for v in raw.split(",")]
        if not sep or not key or not all(texts):
            raise PneumoError(f"--vary {item}: expected KEY=V1,V2,…, e.g. load.orientation=horizontal,vertical")
        values = []
        for text in texts:
            try:
                values.append(load_value(text, f"--vary {item}"))
            except yaml.YAMLError:
                values.append(text)
    else:
        try:
            key, values = item
            values = list(values)
        except (TypeError, ValueError):
            raise PneumoError(f"--vary {item!r}: expected KEY=V1,V2,… or a (KEY, values) pair") from None
        item = f"{key}={','.join(map(str, values))}"
    if key.split(".")[0] not in PLANT_SECTIONS:
        raise PneumoError(f"--vary {item}: {key} is not a plant value; expected a key under {', '.join(PLANT_SECTIONS)}")
    if not values or len({repr(v) for v in values}) != len(values):
        raise PneumoError(f"--vary {item}: give each value once")
    return key, values


def _label(key: str, value: Any) -> str:
    parts = key.split(".")
    short = ".".join(parts[-2:]) if parts[-1] in ("model", "mode", "name") and len(parts) > 1 else parts[-1]
    return _LABEL_JUNK.sub("", f"{short}={value}")


def variants(request: TuneRequest) -> list[tuple[Variant, str]]:
    """Every combination of the variant axes, each with the option text that made it (for errors)."""
    axes: list[list[tuple[str, tuple, tuple, str]]] = []
    payloads = [parse_payload(p) for p in request.payloads]
    known = [parse_payload(p, "--known-payload") for p in request.known_payloads]
    for what, values in (("--payload", payloads), ("--known-payload", known)):
        if len(set(values)) != len(values):
            raise PneumoError(f"{what}: a mass is given twice")
    # One axis of masses: each either carried by the plant alone or known to the controller too.
    masses: list[tuple[str, tuple, tuple, str]] = [(f"{m:g}kg", (("load.moving_mass", m),), (), f"--payload {m:g}") for m in payloads]
    masses += [(f"known-{m:g}kg", (), (("load.moving_mass", m),), f"--known-payload {m:g}") for m in known]
    if masses:
        axes.append(masses)
    seen: set[str] = set()
    for item in request.vary:
        key, values = parse_vary(item)
        if key in seen or (key == "load.moving_mass" and (payloads or known)):
            raise PneumoError(f"--vary {key}: that plant value is varied twice")
        seen.add(key)
        axes.append([(_label(key, v), ((key, v),), (), f"--vary {key}={v}") for v in values])
    if not axes:
        return [(Variant(), "")]
    out = []
    for combo in itertools.product(*axes):
        label = ",".join(c[0] for c in combo)
        plant = tuple(kv for c in combo for kv in c[1])
        known_sets = tuple(kv for c in combo for kv in c[2])
        out.append((Variant(label, plant, known_sets), " ".join(c[3] for c in combo)))
    return out


# --------------------------------------------------------------------------------------------
# Gains and their ranges


def _model_limits(info) -> tuple[float, bool, float, bool]:
    """(lower, lower inclusive, upper, upper inclusive) of a pydantic field's gt/ge/lt/le."""
    lo, lo_incl, hi, hi_incl = -math.inf, True, math.inf, True
    for m in info.metadata:
        if getattr(m, "gt", None) is not None:
            lo, lo_incl = float(m.gt), False
        if getattr(m, "ge", None) is not None:
            lo, lo_incl = float(m.ge), True
        if getattr(m, "lt", None) is not None:
            hi, hi_incl = float(m.lt), False
        if getattr(m, "le", None) is not None:
            hi, hi_incl = float(m.le), True
    return lo, lo_incl, hi, hi_incl


def _limits_text(limits) -> str:
    lo, lo_incl, hi, hi_incl = limits
    parts = []
    if lo > -math.inf:
        parts.append(f"{'≥' if lo_incl else '>'} {lo:g}")
    if hi < math.inf:
        parts.append(f"{'≤' if hi_incl else '<'} {hi:g}")
    return " and ".join(parts) or "any value"


def _gain_value(gains_cls, start: dict[str, float], name: str, raw: Any, what: str) -> float:
    """``raw`` (number or quantity text) as the SI value of gain ``name``, checked by the Gains model."""
    from pydantic import ValidationError

    from pneumo_cli.profiles.loader import format_validation_error

    try:
        model = gains_cls.model_validate({**start, name: raw})
    except ValidationError as exc:
        _, message = format_validation_error(exc)
        raise PneumoError(f"{what}: {message}") from None
    field_name = next(n for n, f in gains_cls.model_fields.items() if (f.alias or n) == name)
    return float(getattr(model, field_name))


def _bound_map(bounds) -> tuple[dict[str, tuple[Any, Any]], dict[str, str]]:
    """``"K=LO:HI"`` strings or a mapping name → (lo, hi), with the text each came from."""
    bound_map: dict[str, tuple[Any, Any]] = {}
    bound_text: dict[str, str] = {}
    if isinstance(bounds, Mapping):
        for name, pair in bounds.items():
            try:
                lo, hi = pair
            except (TypeError, ValueError):
                raise PneumoError(f"bound {name}: expected a pair (LO, HI)") from None
            bound_map[name] = (lo, hi)
            bound_text[name] = f"{name}={lo}:{hi}"
        return bound_map, bound_text
    for text in bounds or ():
        name, lo, hi = parse_bound(text)
        if name in bound_map:
            raise PneumoError(f"--bound {text}: {name} is bounded twice")
        bound_map[name] = (lo, hi)
        bound_text[name] = str(text)
    return bound_map, bound_text


def _ranges(gains_cls, start: dict[str, float], bounds: Mapping[str, tuple[Any, Any]], texts: Mapping[str, str], controller: str):
    fields = {(f.alias or n): f for n, f in gains_cls.model_fields.items()}
    for name in bounds:
        if name not in fields:
            raise PneumoError(f"--bound {texts[name]}: unknown gain {name!r}; {controller}'s gains: {', '.join(fields)}")
    ranges: list[GainRange] = []
    notes: list[str] = []
    for name, info in fields.items():
        limits = _model_limits(info)
        m_lo, m_lo_incl, m_hi, m_hi_incl = limits
        if name in bounds:
            what = f"--bound {texts[name]}"
            raw_lo, raw_hi = bounds[name]
            lo = _gain_value(gains_cls, start, name, raw_lo, f"{what}: LO")
            hi = _gain_value(gains_cls, start, name, raw_hi, f"{what}: HI")
            if lo > hi:
                raise PneumoError(f"{what}: LO must not exceed HI")
            source = "--bound" if lo < hi else "--bound (fixed)"
            ranges.append(GainRange(name, lo, hi, lo > 0, source))
            s = start.get(name)
            if s is not None and not (lo <= s <= hi):
                notes.append(f"the start value {name}={s:g} lies outside --bound {lo:g}:{hi:g}; the search starts from the nearest bound")
            continue
        s = float(start[name])
        if s <= 0:
            ranges.append(GainRange(name, s, s, False, "fixed (not positive in the start set; give --bound to tune it)"))
            continue
        lo, hi = round_gain(s / DEFAULT_SPAN), round_gain(s * DEFAULT_SPAN)
        if lo < m_lo or (lo == m_lo and not m_lo_incl):
            lo = m_lo if m_lo_incl else math.nextafter(m_lo, math.inf)
        if hi > m_hi or (hi == m_hi and not m_hi_incl):
            hi = m_hi if m_hi_incl else math.nextafter(m_hi, -math.inf)
        ranges.append(GainRange(name, lo, hi, lo > 0, f"default: start ÷/× {DEFAULT_SPAN:g}, model limit {_limits_text(limits)}"))
    return ranges, notes


# --------------------------------------------------------------------------------------------
# The plan


def _check_scalars(request: TuneRequest) -> None:
    if request.objective not in OBJECTIVES:
        raise PneumoError(f"--objective {request.objective}: expected one of {', '.join(OBJECTIVES)}")
    if request.method not in METHODS:
        raise PneumoError(f"--method {request.method}: expected one of {', '.join(METHODS)}")
    budget = request.budget
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise PneumoError(f"--budget {budget}: must be a positive whole number of evaluations")
    seed = request.seed
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise PneumoError(f"--seed {seed}: must be a whole number ≥ 0")
    if request.duration is not None and not (request.duration > 0 and math.isfinite(request.duration)):
        raise PneumoError(f"--duration {request.duration}: must be a positive number of seconds")
    w = request.max_error_weight
    if not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0):
        raise PneumoError(f"--max-error-weight {w}: must be a number ≥ 0")


def _check_executor(text: str | None) -> None:
    """Refuse a bad ``--executor`` now, without starting any worker."""
    from pneumo_cli.batch import make_executor

    if text is None:
        return
    scheme, _, arg = text.strip().partition(":")
    if (scheme == "serial" and not arg) or (scheme == "local" and (not arg or (arg.isdigit() and int(arg) >= 1))):
        if scheme == "local" and arg:
            from pneumo_cli.batch import check_workers

            check_workers(int(arg), f"--executor {text}")
        return
    make_executor(text).close()  # raises the engine's own message for anything else


def _check_outputs(request: TuneRequest, save_name: str | None, write: Path | None, existing: list[str], source: str, controller: str) -> None:
    if save_name is None:
        return
    if not _SET_NAME.match(save_name):
        raise PneumoError(f"--save {save_name!r}: a gain-set name is letters, digits, '_', '-', '.'")
    if len(save_name) > MAX_SET_NAME:
        raise PneumoError(f"--save: a {len(save_name)}-character name; a gain-set name has at most {MAX_SET_NAME}")
    if save_name in existing:
        raise PneumoError(f"--save {save_name}: {source} already has a gain set {save_name!r} for {controller}; choose a new name")
    if write is not None:
        if write.suffix not in (".yaml", ".yml"):
            raise PneumoError(f"--write {write}: must be a .yaml or .yml file")
        if write.is_dir():
            raise PneumoError(f"--write {write}: is a folder")
        src_path = Path(source)
        if src_path.is_file() and write.exists() and write.resolve() == src_path.resolve():
            raise PneumoError(f"--write {write}: would overwrite the source profile; write to a new file")
        from pneumo_cli import runfolder

        runfolder.check_output(write, "--write", overwrite=request.overwrite)


def rig_effects(system) -> dict[str, Any]:
    """The profile's plant-only rig block (``backend.sim.rig``) with every effect that is on."""
    from pneumo_cli.profiles import loader

    backend = loader.dump(system).get("backend", {})
    rig = (backend.get("sim") or {}).get("rig") or {} if backend.get("name", "sim") == "sim" else {}
    on = {}
    dynamics = rig.get("valve_dynamics") or {}
    if dynamics.get("order"):
        on["valve_dynamics"] = dynamics
    if rig.get("latency_ticks"):
        on["latency_ticks"] = int(rig["latency_ticks"])
    if (rig.get("dac") or {}).get("bits"):
        on["dac"] = rig["dac"]
    if any((rig.get("leak") or {}).values()):
        on["leak"] = rig["leak"]
    friction = rig.get("friction") or {}
    if friction.get("spread") or friction.get("scale", 1.0) != 1.0:
        on["friction"] = friction
    return on


def twin_profile(request: TuneRequest) -> tuple[str, str | None]:
    """(the profile the candidates run on, a note) for ``request.plant``: the profile's rig-grade
    twin by default — the profile itself if it has rig effects, else ``<profile>-rig`` when such a
    profile exists — or, with plant "model", the profile as it stands."""
    from pneumo_cli.profiles import loader

    if request.plant not in ("twin", "model"):
        raise PneumoError(f"--plant {request.plant}: expected twin (the rig-grade twin, the default) or model")
    if request.plant == "model" or loader.run_settings(request.profile):
        return request.profile, None
    system, _ = loader.load_system(request.profile)
    if rig_effects(system):
        return request.profile, None
    candidate = f"{request.profile}-rig"
    names = loader.available(loader.SYSTEMS)  # a path is no name: its twin is not looked up
    if request.profile in names and candidate in names:
        return candidate, None
    return request.profile, (f"{request.profile} has no rig-grade twin ({candidate} is not a profile): tuned on the model; "
                             f"fit one with `pneumo identify twin` (docs/rig-twin.md)")


def _plant_text(system) -> str:
    on = rig_effects(system)
    return f"{system.name} (rig-grade twin: {', '.join(on)})" if on else f"{system.name} (the model: no rig effects)"


def _margin_sets(system, request: TuneRequest) -> tuple[tuple[str, Any], ...]:
    """The overrides of the stability-margin cases on a twin: more latency, slower valves."""
    on = rig_effects(system)
    if not on or (request.margin_latency_ticks == 0 and request.margin_lag_factor in (0.0, 1.0)):
        return ()
    sets: list[tuple[str, Any]] = []
    if request.margin_latency_ticks:
        sets.append(("backend.sim.rig.latency_ticks", int(on.get("latency_ticks", 0)) + request.margin_latency_ticks))
    dynamics = on.get("valve_dynamics")
    factor = request.margin_lag_factor
    if dynamics and factor and factor != 1.0:
        from pneumo_cli import units

        if int(dynamics["order"]) == 1:
            tau = units.parse_quantity(dynamics["time_constant"], units.TIME)
            sets.append(("backend.sim.rig.valve_dynamics.time_constant", tau * factor))
        else:
            bandwidth = units.parse_quantity(dynamics["bandwidth"], units.FREQUENCY)
            sets.append(("backend.sim.rig.valve_dynamics.bandwidth", bandwidth / factor))
    return tuple(sets)


def plan_tuning(request: TuneRequest) -> TunePlan:
    """Resolve and validate a tuning request (profiles, plugins, gains, bounds, variants, outputs); no file is made."""
    from pneumo_cli import build
    from pneumo_cli.profiles import loader

    _check_scalars(request)
    if request.margin_latency_ticks < 0 or not (request.margin_lag_factor == 0 or 1.0 <= request.margin_lag_factor <= 10):
        raise PneumoError("--margin: expected extra latency ticks ≥ 0 and a lag factor of 0 (none) or 1 to 10")
    profile, twin_note = twin_profile(request)
    if profile != request.profile:
        request = dataclasses.replace(request, profile=profile)
    bound_map, bound_text = _bound_map(request.bounds)
    variant_list = variants(request)
    _check_executor(request.executor)

    # The system as the runs will see it (also checks --sensors, --valve-model and --set).
    sets = list(request.sets)
    system_sets = [(k, v) for k, v in sets if not str(k).startswith("trajectory.")]
    if request.sensors:
        system_sets.append(("sensors.mode", request.sensors))
    if request.valve_model:
        system_sets.append(("valves.model", request.valve_model))
    system, source = loader.load_system(request.profile, system_sets)
    previous = loader.run_settings(request.profile) or {}
    controller = request.ctrl or previous.get("controller") or system.controller
    if controller == OPEN_LOOP:
        raise PneumoError("--ctrl open-loop: has no tracking error to tune; choose a closed-loop controller")
    traj_list = list(request.trajectories) or [request.profile if previous else system.trajectory]
    if len(set(traj_list)) != len(traj_list):
        raise PneumoError(f"--traj {next(t for t in traj_list if traj_list.count(t) > 1)}: given twice")
    overrides = dict(request.start_gains)
    gain_set = request.start_gain_set
    if previous and controller == previous.get("controller") and not gain_set:
        overrides = {**previous.get("gains", {}), **overrides}
        gain_set = previous.get("gain_set")
    choice = build.choose_controller(system, controller, gain_set, overrides, None, source)
    start = {k: float(v) for k, v in choice.gains_dump.items()}
    if not start:
        raise PneumoError(f"--ctrl {controller}: has no gains to tune")
    ranges, notes = _ranges(choice.cls.Gains, start, bound_map, bound_text, controller)
    if not any(not r.fixed for r in ranges):
        raise PneumoError("--bound: every gain is fixed; nothing to tune")

    write = Path(request.write_path) if request.write_path is not None else None
    save_name = request.save_name if request.save_name is not None or write is None else "tuned"
    existing = sorted(system.controllers[controller].gains) if controller in system.controllers else []
    _check_outputs(request, save_name, write, existing, source, controller)

    plan = TunePlan(
        request=request, profile_source=source, system_name=system.name, controller=controller,
        start_set=choice.gain_set, start_gains=start, ranges=ranges, cases=[], stroke_m=system.cylinder.stroke_m,
        existing_sets=existing, save_name=save_name, write_path=write, notes=notes,
        plant=_plant_text(system), sensors=system.sensors.mode,
    )
    cases = [_prepare_case(plan, traj, variant, text) for traj in traj_list for variant, text in variant_list]
    margin = _margin_sets(system, request)
    if margin:
        cases += [dataclasses.replace(c, variant=Variant(f"{c.variant.label + ',' if c.variant.label else ''}margin",
                                                         c.variant.plant, c.variant.known + margin), margin=True)
                  for c in cases]
    plan.cases = [dataclasses.replace(c, seed=request.seed + i % len(traj_list * len(variant_list)))
                  for i, c in enumerate(cases)]
    keys = [c.key for c in plan.cases]
    dupes = sorted({k for k in keys if keys.count(k) > 1})
    if dupes:
        raise PneumoError(f"--traj: two trajectories are both named {dupes[0]!r}")
    if any(v.known for v, _ in variant_list):
        plan.notes.append("--known-payload changes load.moving_mass for the model-based controllers too (a known payload)")
    if twin_note:
        plan.notes.append(twin_note)
    if margin:
        plan.notes.append("stability margin: every case also runs with " + ", ".join(f"{k.rsplit('.', 2)[-2]}.{k.rsplit('.', 1)[-1]}={v:g}"
                          for k, v in margin) + "; a candidate unstable there is penalised (its RMSE there does not count)")
    return plan


def _prepare_case(plan: TunePlan, traj: str, variant: Variant, text: str) -> TuneCase:
    """Prepare the case once with the start gains: checks the trajectory, the variant, the overrides
    and the duration; measures the criterion's bound from the reference."""
    import numpy as np

    from pneumo_cli.metrics import DIVERGED_FRACTION
    from pneumo_cli.session import prepare
    from pneumo_cli.tune.evaluation import run_request

    try:
        prepared = prepare(run_request(plan, TuneCase(traj, traj, variant), plan.start_gains, None, False))
    except PneumoError as exc:
        if text:
            raise PneumoError(f"{text}: {exc}") from None
        raise
    if prepared.choice.name == OPEN_LOOP:  # a run folder of an open-loop run
        raise PneumoError("--ctrl: open-loop has no tracking error to tune; choose a closed-loop controller")
    trajectory, duration = prepared.trajectory, prepared.duration_s
    t = np.linspace(0.0, duration, max(2, int(duration * 1000) + 1))
    y_ref = np.array([trajectory.at(float(x)).y for x in t])
    after = t >= trajectory.rise_end_s
    amplitude = 0.5 * float(np.ptp(y_ref))
    bound_mm = DIVERGED_FRACTION * amplitude * 1e3 if after.any() and amplitude > 0 else math.inf
    ticks = int(round(duration * prepared.system.loop.rate_Hz))
    return TuneCase(traj, prepared.trajectory_profile.name, variant, float(trajectory.rise_end_s), float(duration), ticks, bound_mm)
