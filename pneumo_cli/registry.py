"""Plugins through entry points, in three stages: find (metadata only), load (import one), validate.

Groups are ``pneumo.<kind>``. Finding reads ``importlib.metadata`` once and sorts for determinism;
only the plugins a profile names are imported. A plugin that fails to import or does not honour
its contract is reported as ``dist[name]: what went wrong``.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata

from pydantic import BaseModel

from pneumo_cli.errors import PluginError
from pneumo_cli.interfaces import API_VERSIONS

KINDS: tuple[str, ...] = tuple(API_VERSIONS)

# What each kind's class must provide, checked at load time so a bad plugin fails before the loop.
_REQUIRED_METHODS: dict[str, tuple[str, ...]] = {
    "controllers": ("reset", "step"),
    "valve_models": ("flow", "voltage_for"),
    "friction_models": ("steady_force",),
    "backends": ("open", "read", "write", "safe", "close"),
    "trajectories": ("at",),
}
_REQUIRED_SCHEMAS: dict[str, tuple[str, ...]] = {
    "controllers": ("Gains", "Settings"),
    "valve_models": ("Params",),
    "friction_models": ("Params",),
    "backends": ("Settings",),
    "trajectories": ("Params",),
}

SINGULAR = {
    "controllers": "controller",
    "valve_models": "valve model",
    "friction_models": "friction model",
    "backends": "backend",
    "trajectories": "trajectory kind",
}


@dataclass(frozen=True)
class PluginInfo:
    kind: str
    name: str
    value: str
    distribution: str
    version: str

    @property
    def label(self) -> str:
        return f"{self.distribution}[{self.name}]"


def group(kind: str) -> str:
    return f"pneumo.{kind}"


@lru_cache(maxsize=None)
def find(kind: str) -> tuple[PluginInfo, ...]:
    """All registered plugins of a kind, sorted by name; imports nothing."""
    if kind not in API_VERSIONS:
        raise PluginError(f"unknown plugin kind {kind!r}; kinds are: {', '.join(KINDS)}")
    found: dict[str, PluginInfo] = {}
    for ep in metadata.entry_points(group=group(kind)):
        dist = getattr(ep, "dist", None)
        dist_name = dist.metadata["Name"] if dist is not None else "?"
        dist_version = dist.version if dist is not None else "?"
        found.setdefault(ep.name, PluginInfo(kind, ep.name, ep.value, dist_name, dist_version))
    return tuple(sorted(found.values(), key=lambda p: p.name))


def names(kind: str) -> list[str]:
    return [p.name for p in find(kind)]


def info(kind: str, name: str) -> PluginInfo:
    for plugin in find(kind):
        if plugin.name == name:
            return plugin
    known = ", ".join(names(kind)) or "none installed"
    raise PluginError(f"unknown {SINGULAR[kind]} {name!r}; known: {known}")


def _import(plugin: PluginInfo) -> object:
    module_name, _, attr = plugin.value.partition(":")
    try:
        module = __import__(module_name, fromlist=["_"])
        obj = module
        for part in attr.split(".") if attr else []:
            obj = getattr(obj, part)
    except Exception as exc:  # any import failure of third-party code is reported, not raised
        raise PluginError(f"{plugin.label}: cannot load {plugin.value}: {type(exc).__name__}: {exc}") from exc
    return obj


def validate(kind: str, plugin: PluginInfo, cls: object) -> None:
    """Check a loaded plugin class against its kind's contract."""
    if not inspect.isclass(cls):
        raise PluginError(f"{plugin.label}: {plugin.value} is not a class")
    expected = API_VERSIONS[kind]
    version = getattr(cls, "api_version", None)
    if version != expected:
        raise PluginError(
            f"{plugin.label}: built for {group(kind)} interface version {version!r}, this pneumo has version {expected}"
        )
    for method in _REQUIRED_METHODS[kind]:
        if not callable(getattr(cls, method, None)):
            raise PluginError(f"{plugin.label}: missing method {method}()")
    for schema in _REQUIRED_SCHEMAS[kind]:
        model = getattr(cls, schema, None)
        if not (inspect.isclass(model) and issubclass(model, BaseModel)):
            raise PluginError(f"{plugin.label}: {schema} must be a pydantic model class")
    if not (cls.__doc__ or "").strip():
        raise PluginError(f"{plugin.label}: the plugin class has no docstring (it is its help text)")


@lru_cache(maxsize=None)
def load(kind: str, name: str):
    """Import and validate one plugin class."""
    plugin = info(kind, name)
    cls = _import(plugin)
    validate(kind, plugin, cls)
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
