"""Dynamic shell completion: profile, controller, trajectory and gain-set names.

Each completer answers from metadata and the profile folders only (no plugin is imported), so a
TAB stays fast. Install the completion with ``pneumo --install-completion``.
"""

from __future__ import annotations

from typing import Any

from pneumo_cli import registry
from pneumo_cli.profiles import loader


def _matching(names: list[str], incomplete: str) -> list[str]:
    return [name for name in names if name.startswith(incomplete)]


def profiles(incomplete: str) -> list[str]:
    """System profile names (search path and shipped)."""
    return _matching(list(loader.available(loader.SYSTEMS)), incomplete)


def trajectories(incomplete: str) -> list[str]:
    """Trajectory profile names (search path and shipped)."""
    return _matching(list(loader.available(loader.TRAJECTORIES)), incomplete)


def any_profile(incomplete: str) -> list[str]:
    """System and trajectory profile names."""
    return sorted(set(profiles(incomplete)) | set(trajectories(incomplete)))


def controllers(incomplete: str) -> list[str]:
    return _matching(registry.names("controllers"), incomplete)


def plugins(incomplete: str) -> list[str]:
    """Plugin names of every kind."""
    return sorted({name for kind in registry.KINDS for name in _matching(registry.names(kind), incomplete)})


def gain_sets(ctx: Any, incomplete: str) -> list[str]:
    """The gain sets the chosen profile (``--profile``, default 3sd-t) holds for the chosen
    controller (``--ctrl``, default the profile's), read from the raw YAML."""
    params = getattr(ctx, "params", {}) or {}
    try:
        data, _ = loader.read_yaml(params.get("profile") or "3sd-t", loader.SYSTEMS)
    except Exception:  # completion must never fail loudly: no suggestions instead
        return []
    if loader.is_run_file(data):
        data = data["system"]
    controller = params.get("ctrl") or data.get("controller")
    entry = (data.get("controllers") or {}).get(controller) or {}
    return _matching(sorted(entry.get("gains") or {}), incomplete)
