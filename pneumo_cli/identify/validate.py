"""Open-loop validation of the model (thesis 3.6): the model driven by a recording's valve voltages."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pneumo_cli.errors import PneumoError
from pneumo_cli.identify.recordings import Recording, load_recording, sample_rate


@dataclass
class Validation:
    """Measured and simulated signals on the recording's time base, and per-signal errors."""

    source: str
    profile: str
    t: np.ndarray
    measured: dict[str, np.ndarray]
    simulated: dict[str, np.ndarray]
    metrics: dict[str, dict[str, float]] = field(default_factory=dict)  # signal -> rmse, max_error, range, nrmse
    notes: list[str] = field(default_factory=list)  # from reading the recording (rows skipped, ...)


def _initial_pressure(p: np.ndarray, k: int) -> float:
    return float(np.median(p[:k]))


def validate_model(recording: str | Path | Recording, profile: str | Path = "3sd-t", skip_bad_rows: bool = False) -> Validation:
    """Steps (1)–(6) of 3.6: start the model at the recording's first position and pressures (the
    median of the first 10 ms, at rest), hold each recorded voltage for one sample period
    (zero-order hold, as the loop does), integrate the plant of ``system`` (its valve model,
    friction and integrator), and compare position and pressures sample by sample.

    Metrics per signal: RMSE, the largest error, and the RMSE as a fraction of the measured range."""
    from pneumo_cli.build import build_backend, check_system
    from pneumo_cli.profiles import loader

    rec = recording if isinstance(recording, Recording) else load_recording(recording, str(profile), "auto", skip_bad_rows)
    src = rec.source
    missing = [name for name, col in (("y", rec.y), ("pa", rec.pa), ("pb", rec.pb)) if col is None]
    missing += [f"u{i}" for i in range(1, 5) if i not in rec.u]
    if missing or rec.y is None or rec.pa is None or rec.pb is None:
        raise PneumoError(f"{src}: no column {', '.join(missing)}; expected t, u1..u4, y, pa and pb for a validation run (3.6)")
    measured = {"y": rec.y, "pa": rec.pa, "pb": rec.pb}
    rate = sample_rate(rec.t, src)
    k = max(1, int(round(0.01 * rate)))
    y0, pa0, pb0 = float(np.median(rec.y[:k])), _initial_pressure(rec.pa, k), _initial_pressure(rec.pb, k)
    sets = [("initial.position", y0), ("initial.pressure_a", pa0), ("initial.pressure_b", pb0), ("sensors.mode", "ideal"), ("backend.name", "sim")]
    model, model_source = loader.load_system(str(profile), sets)
    check_system(model, model_source)
    backend = build_backend(model, y0, "sim", model_source)
    backend.open()
    from pneumo_cli.interfaces import ValveCommand

    command = ValveCommand()
    n = rec.t.size
    sim = {name: np.empty(n) for name in ("y", "pa", "pb")}
    u1, u2, u3, u4 = (np.asarray(rec.u[i], dtype=float) for i in range(1, 5))
    plant = backend.plant
    try:
        for j in range(n):
            sim["y"][j], sim["pa"][j], sim["pb"][j] = plant.y, plant.pa, plant.pb
            command.u1, command.u2, command.u3, command.u4 = u1[j], u2[j], u3[j], u4[j]
            backend.write(command)
    finally:
        backend.close()
    result = Validation(src, model.name, rec.t, measured, sim, notes=list(rec.notes))
    for name in ("y", "pa", "pb"):
        error = sim[name] - measured[name]
        if not np.all(np.isfinite(error)):
            raise PneumoError(f"{src}: the simulated {name} is not finite; expected the model to stay bounded (check the profile's valves)")
        span = float(np.ptp(measured[name])) or 1.0
        rmse = float(np.sqrt(np.mean(error**2)))
        result.metrics[name] = {"rmse": rmse, "max_error": float(np.max(np.abs(error))), "range": span, "nrmse": rmse / span}
    return result


def plot_validation(result: Validation, path: str | Path, overwrite: bool = True) -> Path:
    """Measured and simulated position and pressures, as Fig. 3.6.2."""
    from pneumo_cli.plots import _pyplot, save_figure

    plt = _pyplot()
    path = Path(path)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    scales = {"y": (1e3, "position [mm]"), "pa": (1e-6, "P_a [MPa]"), "pb": (1e-6, "P_b [MPa]")}
    for ax, name in zip(axes, ("y", "pa", "pb")):
        scale, label = scales[name]
        ax.plot(result.t, result.measured[name] * scale, color="C0", label="experiment")
        ax.plot(result.t, result.simulated[name] * scale, "--", color="C3", label="model")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(f"open-loop validation (3.6) · {result.profile}")
    fig.tight_layout()
    return save_figure(fig, path, overwrite=overwrite)

