"""Plugins through entry points, in three stages: find (metadata only), load (import one), validate.

Groups are ``pneumo.<kind>``. Finding reads ``importlib.metadata`` once and sorts for determinism;
only the plugins a profile names are imported, through their entry point's own ``load()``. Two
distributions registering the same name are reported, never silently resolved. A plugin that
fails to import or does not honour its contract is reported as ``dist[name]: what went wrong``.

What a contract requires is read from the Protocols of :mod:`pneumo_cli.interfaces` (see
:func:`requirements`): the checks below have no table of their own.
"""

from __future__ import annotations

import inspect
import logging
import typing
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import metadata
from typing import Any, ClassVar

from pydantic import BaseModel

from pneumo_cli import interfaces
from pneumo_cli.errors import PluginError
from pneumo_cli.interfaces import API_VERSIONS, CONTRACTS, contract_for

KINDS: tuple[str, ...] = tuple(API_VERSIONS)

_log = logging.getLogger("pneumo.registry")

SINGULAR = {
    "controllers": "controller",
    "valve_models": "valve model",
    "friction_models": "friction model",
    "backends": "backend",
    "trajectories": "trajectory kind",
}


@dataclass(frozen=True)
class Requirements:
    """What a Protocol asks of a plugin class: its members sorted by where they are checked."""

    schemas: tuple[str, ...]  # ClassVar[type[BaseModel]]: a pydantic model class
    class_attributes: tuple[str, ...]  # other ClassVars: present on the class
    instance_attributes: tuple[str, ...]  # plain annotations: present on the built instance
    methods: dict[str, int] = field(default_factory=dict)  # name → positional arguments after self


def _protocol_chain(protocol: type) -> list[type]:
    return [k for k in protocol.__mro__ if getattr(k, "_is_protocol", False) and k not in (typing.Protocol, typing.Generic)]


@lru_cache(maxsize=None)
def requirements(protocol: type) -> Requirements:
    """The members ``protocol`` declares, read from its annotations and its method definitions."""
    hints = typing.get_type_hints(protocol, vars(interfaces))
    schemas, class_attributes, instance_attributes = [], [], []
    for name, hint in hints.items():
        if name.startswith("_"):
            continue
        if typing.get_origin(hint) is ClassVar:
            (inner,) = typing.get_args(hint)
            if typing.get_origin(inner) is type and typing.get_args(inner) == (BaseModel,):
                schemas.append(name)
            else:
                class_attributes.append(name)
        else:
            instance_attributes.append(name)
    methods: dict[str, int] = {}
    for klass in reversed(_protocol_chain(protocol)):
        for name, value in vars(klass).items():
            if not name.startswith("_") and inspect.isfunction(value):
                positional = [
                    p for p in inspect.signature(value).parameters.values()
                    if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
                ]
                methods[name] = len(positional) - 1
    return Requirements(tuple(schemas), tuple(class_attributes), tuple(instance_attributes), methods)


def schemas(kind: str) -> tuple[str, ...]:
    """The pydantic schemas a plugin of ``kind`` carries (Params, Gains, Settings)."""
    return requirements(CONTRACTS[kind][0]).schemas


_REQUIRED_SCHEMAS = {kind: schemas(kind) for kind in KINDS}  # derived, kept for older callers


@dataclass(frozen=True)
class PluginInfo:
    kind: str
    name: str
    value: str
    distribution: str
    version: str
    entry_point: Any = field(default=None, compare=False, repr=False)

    @property
    def label(self) -> str:
        return f"{self.distribution}[{self.name}]"


def group(kind: str) -> str:
    return f"pneumo.{kind}"


@lru_cache(maxsize=None)
def find(kind: str) -> tuple[PluginInfo, ...]:
    """All registered plugins of a kind, sorted by name (a name two distributions claim appears
    twice); imports nothing."""
    if kind not in API_VERSIONS:
        raise PluginError(f"unknown plugin kind {kind!r}; kinds are: {', '.join(KINDS)}")
    found: dict[tuple[str, str, str], PluginInfo] = {}
    for ep in metadata.entry_points(group=group(kind)):
        dist = getattr(ep, "dist", None)
        dist_name = dist.metadata["Name"] if dist is not None else "?"
        dist_version = dist.version if dist is not None else "?"
        found.setdefault((ep.name, dist_name, ep.value), PluginInfo(kind, ep.name, ep.value, dist_name, dist_version, ep))
    return tuple(sorted(found.values(), key=lambda p: (p.name, p.distribution)))


def names(kind: str) -> list[str]:
    return sorted({p.name for p in find(kind)})


def info(kind: str, name: str) -> PluginInfo:
    claims = [plugin for plugin in find(kind) if plugin.name == name]
    if len(claims) > 1:
        who = " and ".join(f"{p.distribution} {p.version} ({p.value})" for p in claims)
        raise PluginError(f"two {SINGULAR[kind]}s are called {name!r}: {who}; uninstall one of them")
    if claims:
        return claims[0]
    known = ", ".join(names(kind)) or "none installed"
    raise PluginError(f"unknown {SINGULAR[kind]} {name!r}; known: {known}")


def _import(plugin: PluginInfo) -> object:
    entry_point = plugin.entry_point
    if entry_point is None:
        entry_point = metadata.EntryPoint(plugin.name, plugin.value, group(plugin.kind))
    try:
        return entry_point.load()
    except Exception as exc:  # any import failure of third-party code is reported, not raised
        raise PluginError(f"{plugin.label}: cannot load {plugin.value}: {type(exc).__name__}: {exc}") from exc


def _takes(function: object, count: int) -> bool:
    """Whether ``function`` (as found on the class, so self first) accepts ``count`` positional
    arguments after self; a callable without a signature gets the benefit of the doubt."""
    try:
        signature = inspect.signature(function)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return True
    try:
        signature.bind(*([None] * (count + 1)))
    except TypeError:
        return False
    return True


def validate(kind: str, plugin: PluginInfo, cls: object) -> None:
    """Check a loaded plugin class against its kind's contract (everything checkable before it is built)."""
    if not inspect.isclass(cls):
        raise PluginError(f"{plugin.label}: {plugin.value} is not a class")
    expected = API_VERSIONS[kind]
    version = getattr(cls, "api_version", None)
    if version != expected:
        raise PluginError(
            f"{plugin.label}: built for {group(kind)} interface version {version!r}, this pneumo has version {expected}"
        )
    protocol = contract_for(kind, cls)
    needs = requirements(protocol)
    for name in needs.class_attributes:
        if not hasattr(cls, name):
            raise PluginError(f"{plugin.label}: missing class attribute {name} (see {protocol.__name__} in pneumo_cli.interfaces)")
    for name, count in needs.methods.items():
        method = getattr(cls, name, None)
        if not callable(method):
            raise PluginError(f"{plugin.label}: missing method {name}() (see {protocol.__name__} in pneumo_cli.interfaces)")
        if not _takes(method, count):
            raise PluginError(f"{plugin.label}: {name}() must take {count} argument{'s' if count != 1 else ''} besides self")
    for name in needs.schemas:
        model = getattr(cls, name, None)
        if not (inspect.isclass(model) and issubclass(model, BaseModel)):
            raise PluginError(f"{plugin.label}: {name} must be a pydantic model class")
    if not (cls.__doc__ or "").strip():
        raise PluginError(f"{plugin.label}: the plugin class has no docstring (it is its help text)")


def check_instance(kind: str, name: str, obj: object) -> object:
    """Check a built plugin for the data members its contract declares on instances; returns it."""
    protocol = contract_for(kind, type(obj))
    for attribute in requirements(protocol).instance_attributes:
        if not hasattr(obj, attribute):
            raise PluginError(
                f"{SINGULAR[kind]} {name!r}: the built {type(obj).__name__} has no attribute {attribute} "
                f"(see {protocol.__name__} in pneumo_cli.interfaces)"
            )
    return obj


@lru_cache(maxsize=None)
def load(kind: str, name: str):
    """Import and validate one plugin class."""
    plugin = info(kind, name)
    cls = _import(plugin)
    validate(kind, plugin, cls)
    _log.debug("%s[%s] = %s from %s %s", group(kind), name, plugin.value, plugin.distribution, plugin.version)
    return cls


def try_load(kind: str, name: str) -> tuple[object | None, str | None]:
    """(class, None) or (None, the load error); for listings."""
    try:
        return load(kind, name), None
    except PluginError as err:
        return None, str(err)


def clear_cache() -> None:
    find.cache_clear()
    load.cache_clear()
