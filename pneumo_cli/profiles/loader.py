"""Find, read, override and validate profiles. Every failure is a one-line :class:`ProfileError`."""

from __future__ import annotations

import copy
import os
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from pneumo_cli import units
from pneumo_cli.errors import ProfileError
from pneumo_cli.profiles.schema import SystemProfile, TrajectoryProfile

M = TypeVar("M", bound=BaseModel)

SYSTEMS = "systems"
TRAJECTORIES = "trajectories"
EXPERIMENTS = "experiments"  # a rig's tabulated closed-loop experiments (pneumo identify twin)


def shipped_dir(kind: str):
    return resources.files("pneumo_profiles") / kind


def shipped_names(kind: str) -> list[str]:
    return sorted(p.name[: -len(".yaml")] for p in shipped_dir(kind).iterdir() if p.name.endswith(".yaml"))


#: Environment variable: folders (separated like PATH) searched for profiles before the user
#: folder and the shipped ones; each holds ``systems/`` and ``trajectories/`` like the shipped set.
PROFILE_PATH_VARIABLE = "PNEUMO_PROFILE_PATH"


def user_dir() -> Path:
    """The user's own profile folder: ``$XDG_CONFIG_HOME/pneumo/profiles`` (``~/.config/...``)."""
    config = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(config) / "pneumo" / "profiles"


def search_dirs() -> list[Path]:
    """Where profile names are looked up, first match wins: ``$PNEUMO_PROFILE_PATH``, the user
    folder, then (not listed here) the shipped profiles."""
    listed = [Path(part).expanduser() for part in os.environ.get(PROFILE_PATH_VARIABLE, "").split(os.pathsep) if part]
    return [*listed, user_dir()]


def _user_file(ref: str, kind: str) -> str | None:
    for folder in search_dirs():
        candidate = folder / kind / f"{ref}.yaml"
        if candidate.is_file():
            return str(candidate)
    return None


def available(kind: str) -> dict[str, str]:
    """Every profile name of ``kind`` → where it comes from (a folder of the search path, or
    ``shipped``); a name found earlier on the path hides the later ones."""
    found: dict[str, str] = {}
    for folder in search_dirs():
        directory = folder / kind
        if directory.is_dir():
            for path in sorted(directory.glob("*.yaml")):
                found.setdefault(path.stem, str(directory))
    for name in shipped_names(kind):
        found.setdefault(name, "shipped")
    return dict(sorted(found.items()))


def _looks_like_path(ref: str) -> bool:
    return ref.endswith((".yaml", ".yml")) or "/" in ref or "\\" in ref


def read_yaml(ref: str, kind: str) -> tuple[dict[str, Any], str]:
    """The raw mapping of a profile given by path or by name (the search path, then the shipped
    profiles: :func:`search_dirs`), and its display name."""
    file_ref = ref if (_looks_like_path(ref) or Path(ref).is_file()) else _user_file(ref, kind)
    if file_ref is not None:
        path = Path(file_ref)
        source = str(path)
        if not path.is_file():
            raise ProfileError(source, "", "not a regular file" if path.exists() else "no such file")
        size = path.stat().st_size
        if size > MAX_YAML_BYTES:
            raise ProfileError(source, "", f"{size / 1e3:.0f} kB, larger than the {MAX_YAML_BYTES // 1000} kB a profile may be")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ProfileError(source, "", f"cannot read: {exc}") from exc
    else:
        resource = shipped_dir(kind) / f"{ref}.yaml"
        source = f"{ref}.yaml"
        if not resource.is_file():
            known = ", ".join(available(kind))
            noun = {SYSTEMS: "system", TRAJECTORIES: "trajectory", EXPERIMENTS: "experiments"}[kind]
            raise ProfileError(
                ref, "", f"unknown {noun} profile; known: {known}; or give a path to a .yaml file "
                f"(names are looked up in ${PROFILE_PATH_VARIABLE}, {user_dir()}, then the shipped profiles)",
            )
        text = resource.read_text(encoding="utf-8")
    return parse_yaml(text, source), source


_SafeDumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml's emitter: the same documents, 10x faster


class _StrictLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]  # libyaml's parser where present: 10x faster
    """safe_load that refuses a key given twice in one mapping (the second would silently win)."""


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"key {key!r} appears twice in one mapping", key_node.start_mark
            )
        seen.add(key)
    return yaml.SafeLoader.construct_mapping(loader, node, deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


MAX_YAML_BYTES = 100_000  # a profile is a few kB; this bounds the time and memory of reading one
MAX_YAML_DEPTH = 32  # a profile nests 5 deep; deeper input would exhaust the parser's recursion
MAX_YAML_ALIASES = 1_000  # a profile uses a handful of aliases (``*name``), if any
#: Nodes of the document once every alias is expanded: a 100 kB profile without aliases holds
#: at most ~50 000, so more than this is an expansion bomb ("billion laughs"), not a profile.
MAX_YAML_EXPANDED_NODES = 200_000


def _check_structure(text: str, source: str) -> None:
    """Refuse deep nesting and alias expansion from the event stream (read iteratively, with the
    size of every anchored node counted once), before composing recurses or expands anything."""
    starts = (yaml.MappingStartEvent, yaml.SequenceStartEvent)
    ends = (yaml.MappingEndEvent, yaml.SequenceEndEvent)
    open_nodes: list[list[Any]] = [[None, 0]]  # [anchor, expanded nodes so far] per open collection
    anchored: dict[str, int] = {}  # anchor → expanded nodes of the node it names
    aliases = 0

    def line_of(event: yaml.Event) -> int | str:
        return event.start_mark.line + 1 if event.start_mark is not None else "?"

    def add(size: int, event: yaml.Event) -> None:
        open_nodes[-1][1] += size
        if open_nodes[-1][1] > MAX_YAML_EXPANDED_NODES or size > MAX_YAML_EXPANDED_NODES:
            raise ProfileError(source, "", f"line {line_of(event)}: its aliases expand to more than {MAX_YAML_EXPANDED_NODES} "
                               "values (an expansion bomb); a profile holds a few hundred")

    for event in yaml.parse(text, Loader=_StrictLoader):
        if isinstance(event, starts):
            if len(open_nodes) > MAX_YAML_DEPTH:
                raise ProfileError(source, "", f"line {line_of(event)}: nested more than {MAX_YAML_DEPTH} levels deep; a profile nests a few")
            open_nodes.append([event.anchor, 1])
        elif isinstance(event, ends):
            anchor, size = open_nodes.pop()
            if anchor is not None:
                anchored[anchor] = size
            add(size, event)
        elif isinstance(event, yaml.ScalarEvent):
            if event.anchor is not None:
                anchored[event.anchor] = 1
            add(1, event)
        elif isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_YAML_ALIASES:
                raise ProfileError(source, "", f"line {line_of(event)}: more than {MAX_YAML_ALIASES} aliases; a profile uses a few")
            if any(anchor == event.anchor for anchor, _ in open_nodes):
                raise ProfileError(source, "", f"line {line_of(event)}: alias *{event.anchor} refers to a node that contains it")
            add(anchored.get(event.anchor or "", 1), event)  # an unknown anchor: the composer names it below
        elif isinstance(event, yaml.DocumentStartEvent):
            open_nodes = [[None, 0]]
            anchored.clear()


#: Parsed documents by (source, text): a batch prepares hundreds of runs from the same few files.
#: Keyed on the text itself, so an edited file is parsed again; callers get their own copy.
_PARSED: dict[tuple[str, str], dict[str, Any]] = {}


def _copy_tree(value):
    if isinstance(value, dict):
        return {k: _copy_tree(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy_tree(v) for v in value]
    return value  # YAML scalars are immutable


def parse_yaml(text: str, source: str) -> dict[str, Any]:
    key = (source, text)
    if key not in _PARSED:
        if len(_PARSED) >= 64:
            _PARSED.clear()
        _PARSED[key] = _parse_yaml(text, source)
    return _copy_tree(_PARSED[key])


def _parse_yaml(text: str, source: str) -> dict[str, Any]:
    if len(text) > MAX_YAML_BYTES:
        raise ProfileError(source, "", f"{len(text.encode('utf-8', 'replace')) / 1e3:.0f} kB, larger than the {MAX_YAML_BYTES // 1000} kB a profile may be")
    try:
        _check_structure(text, source)
        data = yaml.load(text, Loader=_StrictLoader)  # a SafeLoader: no arbitrary objects
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ProfileError(source, "", f"malformed YAML: {where}{problem}") from exc
    if data is None:
        raise ProfileError(source, "", "the file is empty; expected a mapping of keys")
    if not isinstance(data, dict):
        raise ProfileError(source, "", f"expected a mapping of keys at the top level, got {type(data).__name__}")
    return data


def load_value(text: str, source: str) -> Any:
    """One YAML value from a command line (``--set``, ``--vary``): checked for nesting and alias
    expansion like a profile; raises :class:`yaml.YAMLError` on malformed text."""
    _check_structure(text, source)
    return yaml.load(text, Loader=_StrictLoader)


def parse_assignment(text: str, option: str = "--set") -> tuple[str, Any]:
    """``key.path=value`` → (key path, YAML-typed value)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ProfileError(option, text, "expected KEY=VALUE, e.g. load.orientation=vertical")
    try:
        value = load_value(raw, f"{option} {text}") if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key, value


def apply_overrides(data: dict[str, Any], assignments: Iterable[tuple[str, Any]], source: str) -> dict[str, Any]:
    """A copy of ``data`` with each dotted key set; intermediate mappings are created."""
    result = copy.deepcopy(data)
    for key, value in assignments:
        node = result
        parts = key.split(".")
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                raise ProfileError(source, ".".join(parts[: i + 1]), f"--set {key}: is a {type(child).__name__}, not a mapping")
            node = child
        node[parts[-1]] = value
    return result


def format_validation_error(exc: ValidationError) -> tuple[str, str]:
    """(dotted key, message) of the first error, worded for a profile author."""
    return _format_error(exc.errors(include_url=False)[0])


def format_validation_errors(exc: ValidationError) -> list[tuple[str, str]]:
    """(dotted key, message) of every error, in the order pydantic found them; the missing items
    of one too-short list count as one problem."""
    problems: list[tuple[str, str]] = []
    missing_items: dict[tuple, list[int]] = {}
    for err in exc.errors(include_url=False):
        loc = err["loc"]
        if err["type"] == "missing" and loc and isinstance(loc[-1], int):
            parent = tuple(loc[:-1])
            if parent not in missing_items:
                missing_items[parent] = []
                problems.append((".".join(str(part) for part in parent), ""))  # filled in below
            missing_items[parent].append(loc[-1])
            continue
        problems.append(_format_error(err))
    for parent, indices in missing_items.items():
        key = ".".join(str(part) for part in parent)
        first = indices[0]
        message = f"too few items: {first} given, more expected (items {first}–{indices[-1]} are missing)"
        problems = [(k, message) if (k, m) == (key, "") else (k, m) for k, m in problems]
    return problems


def combined_error(source: str, problems: list[tuple[str, str]]) -> ProfileError:
    """One :class:`ProfileError` for every problem of a file, still one line: the file once, then
    ``key: what was expected`` for each problem, separated by ``; ``."""
    (key, message), rest = problems[0], problems[1:]
    message += "".join(f"; {k}: {m}" if k else f"; {m}" for k, m in rest)
    return ProfileError(source, key, message)


def _format_error(err: Any) -> tuple[str, str]:
    loc = ".".join(str(part) for part in err["loc"])
    kind = err["type"]
    if kind == "extra_forbidden":
        return loc, "unknown key (check its spelling; unknown keys are not ignored)"
    if kind == "missing":
        return loc, "missing; this key is required"
    message = err["msg"]
    for prefix in ("Value error, ", "Assertion failed, "):
        if message.startswith(prefix):
            message = message[len(prefix):]
    value = err.get("input")
    if kind not in ("value_error",) and not isinstance(value, (dict, list)):
        message = f"{message}, got {value!r}"
    return loc, message


def validate(model: type[M], data: Any, source: str, prefix: str = "", context: dict[str, Any] | None = None) -> M:
    """``model`` validated from ``data``; ``context`` reaches the field parsers (the atmospheric
    pressure of gauge units: :func:`unit_context`)."""
    try:
        return model.model_validate(data, context=context)
    except ValidationError as exc:
        problems = [(".".join(part for part in (prefix, loc) if part), message) for loc, message in format_validation_errors(exc)]
        raise combined_error(source, problems) from None


def is_run_file(data: dict[str, Any]) -> bool:
    """A run folder's ``profile.yaml``: the system, the trajectory and the run's own settings."""
    return isinstance(data.get("system"), dict) and isinstance(data.get("run"), dict)


def run_settings(ref: str) -> dict[str, Any] | None:
    """The ``run`` block when ``ref`` is a run folder's profile.yaml (or the folder), else None."""
    if not (_looks_like_path(ref) or Path(ref).is_file() or Path(ref).is_dir()):
        return None
    ref = _run_file(ref)
    data, _ = read_yaml(ref, SYSTEMS)
    return data["run"] if is_run_file(data) else None


def _run_file(ref: str) -> str:
    path = Path(ref)
    return str(path / "profile.yaml") if path.is_dir() else ref


EXTENDS = "extends"
MAX_EXTENDS_DEPTH = 16


def merge_overlay(base: dict[str, Any], overlay: dict[str, Any]) -> dict[str, Any]:
    """``overlay`` on ``base``: mappings merge key by key, recursively; any other value (a number, a
    string, a list) replaces the base's. Neither argument is changed."""
    merged = copy.deepcopy(base)
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = merge_overlay(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _base_ref(base: Any, source: str) -> str:
    if not isinstance(base, str) or not base.strip():
        raise ProfileError(source, EXTENDS, f"expected the name of a profile or a path to a .yaml file, got {base!r}")
    base = base.strip()
    if _looks_like_path(base) and not Path(base).is_absolute() and Path(source).is_file():
        return str(Path(source).parent / base)  # relative to the overlay's own folder, not the working directory
    return base


def resolve_extends(data: dict[str, Any], source: str, kind: str, seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """The full profile of a file that may say ``extends: NAME|PATH``: the base (itself resolved the
    same way) with this file's keys merged over it (:func:`merge_overlay`)."""
    if EXTENDS not in data:
        return data
    overlay = {k: v for k, v in data.items() if k != EXTENDS}
    ref = _base_ref(data[EXTENDS], source)
    key = str(Path(ref).resolve()) if _looks_like_path(ref) else ref
    if key in seen:
        raise ProfileError(source, EXTENDS, f"{data[EXTENDS]!r} extends itself (through {' -> '.join(seen)})")
    if len(seen) >= MAX_EXTENDS_DEPTH:
        raise ProfileError(source, EXTENDS, f"more than {MAX_EXTENDS_DEPTH} profiles deep")
    try:
        base, base_source = read_yaml(_run_file(ref), kind)
    except ProfileError as exc:
        if exc.source != ref:  # the base itself is malformed: its own file and key say it best
            raise
        raise ProfileError(source, EXTENDS, f"{data[EXTENDS]!r}: {exc.message}") from None
    if is_run_file(base):
        base = base["system"] if kind == SYSTEMS else base.get("trajectory", {})
    base = resolve_extends(base, base_source, kind, (*seen, key))
    merged = merge_overlay(base, overlay)
    if kind == SYSTEMS:
        _forget_base_identity(merged, base, overlay)
    return merged


#: Cylinder keys that make it another cylinder: the base's model name no longer describes it.
CYLINDER_GEOMETRY = ("bore", "rod", "stroke", "dead_volume_a", "dead_volume_b")


def _forget_base_identity(merged: dict[str, Any], base: dict[str, Any], overlay: dict[str, Any]) -> None:
    """An overlay that changes the cylinder's geometry without naming its model is not the base's
    cylinder: ``cylinder.model`` is cleared rather than left saying the base's (a 16 mm bore is no
    Clippard 3SD-T); an overlay without a description of its own says what it changes."""
    cylinder, base_cylinder = overlay.get("cylinder"), base.get("cylinder")
    if isinstance(cylinder, dict) and isinstance(base_cylinder, dict) and "model" not in cylinder and base_cylinder.get("model"):
        if any(k in cylinder and cylinder[k] != base_cylinder.get(k) for k in CYLINDER_GEOMETRY):
            merged["cylinder"]["model"] = ""
    if "description" not in overlay and base.get("name"):
        changed = sorted(k for k in overlay if k not in ("name", "description"))
        merged["description"] = f"{base['name']} with its {', '.join(changed)} changed" if changed else f"{base['name']}"


def read_profile(ref: str, kind: str) -> tuple[dict[str, Any], str]:
    """The raw mapping of a profile, with a run folder's own block taken out and ``extends`` resolved."""
    data, source = read_yaml(_run_file(ref), kind)
    if is_run_file(data):
        block = data.get("system") if kind == SYSTEMS else data.get("trajectory")
        if isinstance(block, dict):
            data = block
    is_file = Path(source).is_file()
    if EXTENDS in data and "name" not in data and is_file:
        # An overlay is a different system or trajectory: its runs must not carry the base's name.
        data = {**data, "name": Path(source).stem}
    key = str(Path(source).resolve()) if is_file else source
    return resolve_extends(data, source, kind, (key,)), source


def unit_context(data: Any) -> dict[str, Any]:
    """The validation context of a system profile's raw data: its own atmospheric pressure, the
    reference of gauge units (``psig``, ``barg``); the standard atmosphere if it gives none."""
    gas = data.get("gas") if isinstance(data, dict) else None
    value = gas.get("atmospheric_pressure") if isinstance(gas, dict) else None
    try:
        atmosphere = units.parse_quantity(value, units.PRESSURE) if value is not None else units.STANDARD_ATMOSPHERE_PA
    except units.UnitError:
        atmosphere = units.STANDARD_ATMOSPHERE_PA  # the profile's own validation reports it
    return {"atmosphere_Pa": atmosphere}


def load_system(ref: str, overrides: Iterable[tuple[str, Any]] = ()) -> tuple[SystemProfile, str]:
    """A validated system profile (plugin blocks not yet checked: see :mod:`pneumo_cli.build`).
    A run folder (or its profile.yaml) gives the system it ran; ``extends: BASE`` merges the file over
    the profile BASE."""
    data, source = read_profile(ref, SYSTEMS)
    overrides = list(overrides)
    if overrides:
        data = apply_overrides(data, overrides, source)
    return validate(SystemProfile, data, source, context=unit_context(data)), source


def load_trajectory(ref: str, overrides: Iterable[tuple[str, Any]] = ()) -> tuple[TrajectoryProfile, str]:
    """A trajectory profile by name or path; a ``.csv`` table (``t [s], y [mm]``) is the ``table``
    kind over that file, and a profile's relative ``file:`` is relative to the profile's folder."""
    if str(ref).lower().endswith(".csv"):
        data: dict[str, Any] = {"name": Path(ref).stem, "kind": "table", "file": str(Path(ref).resolve())}
        source = str(ref)
    else:
        data, source = read_profile(ref, TRAJECTORIES)
        table = data.get("file")
        if isinstance(table, str) and table and not Path(table).is_absolute() and Path(source).is_file():
            data = {**data, "file": str((Path(source).parent / table).resolve())}
    data.setdefault("name", Path(ref).stem if _looks_like_path(ref) else ref)
    overrides = list(overrides)
    if overrides:
        data = apply_overrides(data, overrides, source)
    return validate(TrajectoryProfile, data, source), source


def dump(model: BaseModel) -> dict[str, Any]:
    """The profile as plain YAML-ready data (SI numbers), which loads back to an equal profile."""
    return model.model_dump(by_alias=True, mode="json", exclude_none=True)


def to_yaml(data: dict[str, Any]) -> str:
    return yaml.dump(data, Dumper=_SafeDumper, sort_keys=False, default_flow_style=None, width=120, allow_unicode=False)
