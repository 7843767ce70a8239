"""`pneumo plugins list|show`."""

from __future__ import annotations

import inspect
import json
import math
import typing
from typing import Annotated, Any, Optional

import typer
from pydantic import BaseModel
from pydantic_core import PydanticUndefined
from rich.table import Table

from pneumo_cli import registry, units
from pneumo_cli.cli import completion
from pneumo_cli.cli.context import console, handled, styled
from pneumo_cli.errors import PluginError

app = typer.Typer(help="Installed plugins.", no_args_is_help=True)

JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON on stdout (nothing else).")]


def summary(cls) -> str:
    doc = (cls.__doc__ or "").strip()
    return doc.splitlines()[0] if doc else ""


@app.command("list")
@handled
def list_plugins(as_json: JsonOpt = False) -> None:
    """Every plugin of every kind: name, providing distribution, and its help or its load error."""
    rows = []
    for kind in registry.KINDS:
        for plugin in registry.find(kind):
            cls, error = registry.try_load(kind, plugin.name)
            rows.append({
                "kind": kind, "group": registry.group(kind), "name": plugin.name, "value": plugin.value,
                "distribution": plugin.distribution, "version": plugin.version,
                "summary": None if error else summary(cls), "error": error,
            })
    if as_json:
        print(json.dumps(rows))
        return
    table = Table(title="plugins", title_justify="left")
    table.add_column("kind")
    table.add_column("name", style="bold")
    table.add_column("distribution")
    table.add_column("status")
    for row in rows:
        status = styled(row["error"], "red") if row["error"] else (row["summary"] or "")
        table.add_row(row["group"], row["name"], f"{row['distribution']} {row['version']}", status)
    console.print(table)


# ----------------------------------------------------------------------------------------------
# One plugin in detail, from its pydantic models
# ----------------------------------------------------------------------------------------------


def _dimension(field: Any) -> units.Dim | None:
    """The dimension a quantity field parses (see pneumo_cli.profiles.quantities), if any."""
    stack: list[Any] = [*field.metadata, field.annotation]
    while stack:
        item = stack.pop()
        func = getattr(item, "func", None)
        dim = getattr(func, "dimension", None)
        if dim is not None:
            return dim
        stack.extend(getattr(item, "__metadata__", ()))
        stack.extend(getattr(item, "__args__", ()))
    return None


def _bounds(field: Any) -> dict[str, float]:
    found: dict[str, float] = {}
    for item in field.metadata:
        for name in ("gt", "ge", "lt", "le"):
            value = getattr(item, name, None)
            if value is not None:
                found[name] = value
    return found


def _plain(value: Any) -> Any:
    """A JSON-ready default."""
    if isinstance(value, BaseModel):
        return value.model_dump(by_alias=True, mode="json")
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def _type_name(field: Any, dim: units.Dim | None) -> str:
    if dim is not None:
        return units.dimension_name(dim)
    annotation = field.annotation
    if typing.get_origin(annotation) is typing.Literal:
        return "one of " + ", ".join(str(choice) for choice in typing.get_args(annotation))
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")


def describe_schema(model: type[BaseModel]) -> list[dict[str, Any]]:
    """Each field of a plugin's schema: its profile key, unit, bounds, default and description."""
    fields = []
    for name, field in model.model_fields.items():
        dim = _dimension(field)
        if field.default is not PydanticUndefined:
            default, required = _plain(field.default), False
        elif field.default_factory is not None:
            default, required = _plain(field.default_factory()), False  # type: ignore[call-arg]
        else:
            default, required = None, True
        fields.append({
            "key": field.alias or name,
            "type": _type_name(field, dim),
            "si_unit": units.si_unit(dim) if dim is not None else None,
            "bounds": _bounds(field),
            "required": required,
            "default": default,
            "description": field.description or "",
        })
    return fields


def describe(kind: str, name: str) -> dict[str, Any]:
    plugin = registry.info(kind, name)
    cls = registry.load(kind, name)
    schemas = {schema: describe_schema(getattr(cls, schema)) for schema in registry.requirements(registry.contract_for(kind, cls)).schemas}
    return {
        "kind": kind, "group": registry.group(kind), "name": name, "value": plugin.value,
        "distribution": plugin.distribution, "version": plugin.version,
        "doc": inspect.cleandoc(cls.__doc__ or ""), "schemas": schemas,
    }


def _kinds_of(name: str) -> list[str]:
    return [kind for kind in registry.KINDS if name in registry.names(kind)]


def _bound_text(bounds: dict[str, float]) -> str:
    symbols = {"gt": ">", "ge": "≥", "lt": "<", "le": "≤"}
    return ", ".join(f"{symbols[k]} {units.format_number(v, 6)}" for k, v in bounds.items())


@app.command("show")
@handled
def show(
    name: Annotated[str, typer.Argument(help="A plugin name (see `pneumo plugins list`).", autocompletion=completion.plugins)],
    kind: Annotated[Optional[str], typer.Option("--kind", help=f"The plugin kind, when the name is used by several: {', '.join(registry.KINDS)}.")] = None,
    as_json: JsonOpt = False,
) -> None:
    """A plugin's help text and its settings, gains or parameters with their units, bounds and
    defaults (values in SI units; a profile may write any unit of the same dimension)."""
    if kind is not None and kind not in registry.KINDS:
        raise PluginError(f"--kind {kind}: unknown plugin kind; kinds are: {', '.join(registry.KINDS)}")
    kinds = [kind] if kind else _kinds_of(name)
    if not kinds:
        known = ", ".join(sorted({n for k in registry.KINDS for n in registry.names(k)}))
        raise PluginError(f"unknown plugin {name!r}; installed: {known}")
    if len(kinds) > 1:
        raise PluginError(f"{name!r} names a plugin of several kinds ({', '.join(kinds)}); choose one with --kind")
    details = describe(kinds[0], name)
    if as_json:
        print(json.dumps(details))
        return
    console.print(styled(details["name"], "bold"), f"· {details['group']} · {details['distribution']} {details['version']} ({details['value']})")
    console.print(details["doc"])
    for schema, fields in details["schemas"].items():
        if not fields:
            console.print(f"\n{schema}: none")
            continue
        table = Table(title=schema, title_justify="left")
        for column in ("key", "unit (SI)", "bounds", "default", "description"):
            table.add_column(column)
        for f in fields:
            default = "required" if f["required"] else ("—" if f["default"] is None else str(f["default"]))
            cells = (f["key"], f["si_unit"] or f["type"], _bound_text(f["bounds"]), default, f["description"])
            table.add_row(*cells)
        console.print(table)
