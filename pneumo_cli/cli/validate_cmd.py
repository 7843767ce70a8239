"""`pneumo validate`: the model against a recorded open-loop run (thesis 3.6)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from pneumo_cli import runfolder
from pneumo_cli.cli import options as opt
from pneumo_cli.cli.context import console, handled, info


@handled
def validate(
    recording: Annotated[Path, typer.Argument(help="A recording with t, u1..u4, y, pa, pb: a run folder or a CSV with units (see docs/identification.md).")],
    profile: Annotated[str, typer.Option("--profile", "-p", help="The system profile to validate: a shipped name or a YAML path (an identify --write overlay too).")] = "3sd-t",
    plot: Annotated[Optional[Path], typer.Option("--plot", help="Write measured and simulated position and pressures (PNG), as Fig. 3.6.2.")] = None,
    skip_bad_rows: Annotated[bool, typer.Option("--skip-bad-rows", help="Skip malformed rows (and say how many) instead of refusing the file.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the metrics as JSON on stdout (nothing else).")] = False,
    overwrite: opt.ReplaceOpt = False,
) -> None:
    """Drive the model with a recording's valve voltages and compare (3.6).

    The model starts at the recording's first position and pressures and gets each recorded
    voltage for one sample period; position and pressures are compared sample by sample: RMSE,
    largest error, and RMSE as a fraction of the measured range.
    """
    from pneumo_cli.identify.validate import plot_validation, validate_model

    runfolder.check_file_option(plot, "--plot", overwrite=overwrite, create_parents=True)  # before the work
    result = validate_model(recording, profile, skip_bad_rows)
    units = {"y": ("mm", 1e3), "pa": ("kPa", 1e-3), "pb": ("kPa", 1e-3)}
    table = Table(title=f"open-loop validation 3.6 · {result.source} · {result.profile}", title_justify="left")
    for column in ("signal", "RMSE", "max error", "measured range", "RMSE / range"):
        table.add_column(column, justify="right" if column != "signal" else "left")
    for name, m in result.metrics.items():
        unit, scale = units[name]
        table.add_row(name, f"{m['rmse'] * scale:.3g} {unit}", f"{m['max_error'] * scale:.3g} {unit}", f"{m['range'] * scale:.3g} {unit}", f"{100 * m['nrmse']:.1f} %")
    if as_json:
        payload = {"source": result.source, "profile": result.profile, "samples": int(result.t.size), "metrics": result.metrics, "notes": result.notes}
        print(runfolder.strict_json(payload, indent=None))  # NaN and inf as null: strict JSON
    else:
        console.print(table)
        for note in result.notes:
            info(f"warning: {result.source}: {note}")
    if plot is not None:
        plot_validation(result, plot, overwrite)
        if not as_json:
            info(f"wrote {plot}")
