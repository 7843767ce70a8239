"""Identified values as profile blocks (YAML)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence


from pneumo_cli.errors import PneumoError
from pneumo_cli.identify.calibration import SensorCalibration
from pneumo_cli.identify.friction import FrictionIdentification
from pneumo_cli.identify.valves import ValveIdentification




def _g(x: float, digits: int = 6) -> str:
    return f"{x:.{digits}g}"


def calibration_block(cal: SensorCalibration) -> dict:
    """A ``sensors:`` block of the profile (3.2.1: gains per volt, gauge offsets)."""
    unit, scale = cal.display_unit
    block = {}
    for s in cal.sensors:
        block[s.key] = {"gain": f"{_g(s.gain / scale)} {unit}/V", "offset": f"{_g(s.offset / scale)} {unit}"}
    return {"sensors": block}


def valve_block(result: ValveIdentification) -> dict:
    """``valves: v<N>: {max_flow, bipolynomial: {coefficients, max_flow}}`` (3.4.9, Table 3.4.2): the
    measured maximum flow is the valve's and the fit's cap; a sectional fit (3.4.5–3.4.8) comes along
    when both its laws were measured (a charging valve with voltages that settle below Ps)."""
    block: dict[str, object] = {"max_flow": f"{result.max_flow:.4g} kg/s"}
    for name, fit in result.models.items():
        if fit.complete:
            block[name] = dict(fit.block)
    if not result.models:
        block["bipolynomial"] = {"coefficients": [float(f"{c:.5g}") for c in result.coefficients], "max_flow": f"{result.max_flow:.4g} kg/s"}
    return {"valves": {f"v{result.valve}": block}}


def friction_block(result: FrictionIdentification) -> dict:
    """``friction:`` parameters of 3.5.1 (the profile's model and stick_velocity are kept)."""
    return {"friction": {
        "coulomb": f"{result.coulomb:.4g} N",
        "static": f"{result.static:.4g} N",
        "viscous": f"{result.viscous:.4g} N*s/m",
        "stribeck_velocity": f"{result.stribeck_velocity:.4g} m/s",
    }}


def block_yaml(block: dict) -> str:
    """A profile block as YAML in the shipped profiles' style: nested mappings in block style,
    leaf mappings of a sensors block and lists in flow style (``{gain: ..., offset: ...}``, ``[a, ..., i]``)."""
    import yaml

    class _Dumper(yaml.SafeDumper):
        pass

    def represent_dict(dumper: yaml.SafeDumper, data: dict) -> yaml.Node:
        flow = all(not isinstance(v, (dict, list)) for v in data.values()) and set(data) <= {"gain", "offset"}
        return dumper.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=flow)

    def represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True)

    _Dumper.add_representer(dict, represent_dict)
    _Dumper.add_representer(list, represent_list)
    return yaml.dump(block, Dumper=_Dumper, sort_keys=False, width=160, allow_unicode=True)


def write_block(path: str | Path, block: dict, comment: str = "", overwrite: bool = False) -> Path:
    """Write a profile block as YAML (a leading ``#`` comment says where it came from)."""
    from pneumo_cli import runfolder

    text = "".join(f"# {line}\n" for line in comment.splitlines()) + block_yaml(block)
    return runfolder.write_output(Path(path), text, "--write", overwrite=overwrite, create_parents=True)


def write_overlay(path: str | Path, base: str, block: dict, comment: str = "", inputs: Sequence[str | Path] = (),
                  name: str | None = None, overwrite: bool = False) -> tuple[Path, str]:
    """Write ``block`` as a profile overlay, ``extends: <base>`` and the identified keys, that
    ``pneumo profiles validate`` and ``pneumo sim --profile`` load as the base with the new values;
    returns the path and the overlay's name.

    The overlay keeps the base's identity: ``name`` (default: the base's own name, so a bench-1's
    run folders and titles still say bench-1 after its valves are identified) and a description
    saying what was identified (the comment's first line).

    The file is checked (loaded, plugins built) before it replaces anything at ``path``, so a bad
    result leaves nothing behind; ``path`` may not be the base profile or one of the ``inputs``. An
    existing regular file is replaced only with ``overwrite`` (:func:`pneumo_cli.runfolder.write_output`).
    """
    import os

    from pneumo_cli import runfolder
    from pneumo_cli.build import check_system
    from pneumo_cli.profiles import loader

    path = Path(path)
    base_ref = str(base)
    base_path = Path(base_ref)
    if base_path.is_dir():
        base_path = base_path / "profile.yaml"
    protected = [base_path, *(Path(i) / "log.csv" if Path(i).is_dir() else Path(i) for i in inputs)]
    for other in protected:
        if other.exists() and path.exists() and path.resolve() == other.resolve():
            raise PneumoError(f"--write {path}: that is an input ({other}); expected a new file for the overlay")
    if base_path.exists():
        if runfolder.is_stream(path):  # a device has no folder to be relative to
            base_ref = str(base_path.resolve())
        else:  # relative to the overlay's own folder, which is how the loader resolves it
            base_ref = os.path.relpath(base_path.resolve(), path.absolute().parent.resolve())
            if not base_ref.startswith("."):
                base_ref = f"./{base_ref}"
    base_system, _ = loader.load_system(str(base))
    name = name or base_system.name
    what = comment.splitlines()[0] if comment else "identified values"
    identity = {"extends": base_ref, "name": name, "description": f"{base_system.name}, with {what}"}
    header = "".join(f"# {line}\n" for line in comment.splitlines())
    text = header + block_yaml(identity) + block_yaml(block)

    def loads(written: Path) -> None:
        system, source = loader.load_system(str(written))
        check_system(system, source)

    return runfolder.write_output(path, text, "--write", overwrite=overwrite, check=loads, create_parents=True), name
