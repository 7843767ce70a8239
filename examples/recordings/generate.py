"""Make the example recordings of ``bench-1`` (examples/recordings/bench-1/): a rig that is not
the 3sd-t (12 mm bore, 4 mm rod, 40 mm stroke, 0.9 kg, 5 bar gauge supply, its own sensors,
valves and friction), simulated by the independent synthetic rig of the test suite
(``tests/synthetic_rig.py``: its own chamber, nozzle-valve and stick/slip friction physics, its
own sub-stepped integration, noise, tones and a 12-bit ADC; nothing of pneumo's plant).

    python examples/recordings/generate.py        # from the repository's root; about a minute

The files are the experiments of docs/guide/: a pressure calibration table (3.2.1), the valve
experiment of 3.4.1 for each valve at six voltages, open-loop and constant-velocity runs for
friction (3.5, 6.3(1)) and one open-loop run to validate the identified model against (3.6).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))

from synthetic_rig import Rig, Sensors, TrueFriction, TrueValve  # noqa: E402

OUT = Path(__file__).resolve().parent / "bench-1"
P0 = 101325.0
BAR = 1e5

RIG = Rig(
    bore=12e-3, rod=4e-3, stroke=40e-3, dead_a=3.1e-6, dead_b=2.7e-6, mass=0.9, supply=5 * BAR + P0, seed=22,
    valves=(
        TrueValve(True, area_max=1.30e-7, gain=1.05, dp_gain=0.08, closing=0.18, shape=1.15),
        TrueValve(False, area_max=1.20e-7, gain=1.10, dp_gain=0.05, closing=0.12, shape=1.0),
        TrueValve(True, area_max=1.55e-7, gain=0.95, dp_gain=0.10, closing=0.22, shape=1.1),
        TrueValve(False, area_max=1.05e-7, gain=1.15, dp_gain=0.04, closing=0.15, shape=1.25),
    ),
    friction=TrueFriction(coulomb=2.4, static=4.1, viscous=7.5, stribeck_velocity=0.04),
    sensors=Sensors(pa_gain=-0.3104e6, pa_offset=0.7390e6, pb_gain=-0.3121e6, pb_offset=0.7452e6, y_gain=-0.00880, y_offset=0.0410),
)
VOLTAGES = (2.0, 2.4, 2.8, 3.4, 4.2, 5.0)
OPEN_LOOP = ((1.0, 4.0, 2.5, 0.0), (0.5, 2.0, 2.0, 0.0), (1.0, 4.0, 2.0, 0.0), (1.0, 2.0, 2.0, 0.0), (2.0, 4.0, 2.0, 0.3), (1.0, 4.0, 3.0, 0.0))
SPEEDS = (0.005, 0.01, 0.02, 0.05, 0.1)


def write(path: Path, data: dict) -> Path:
    """A lab's CSV with units in the headers, six significant digits (the sensors resolve less)."""
    columns = [("t [s]", data["t"])] + [(f"u{i} [V]", data[f"u{i}"]) for i in range(1, 5)]
    columns += [("y [mm]", data["y"] * 1e3), ("pa_abs [kPa]", data["pa"] / 1e3), ("pb_abs [kPa]", data["pb"] / 1e3)]
    path.parent.mkdir(parents=True, exist_ok=True)
    table = np.column_stack([c for _, c in columns])
    with open(path, "w", encoding="utf-8") as handle:
        handle.write("# bench-1, made by examples/recordings/generate.py (the independent synthetic rig)\n")
        handle.write(",".join(h for h, _ in columns) + "\n")
        for row in table:
            handle.write(",".join(f"{x:.6g}" for x in row) + "\n")
    return path


def calibration_table(path: Path) -> Path:
    """3.2.1: a tank at known gauge pressures, both pressure sensors read in volts (12-bit ADC)."""
    s, rng = RIG.sensors, np.random.default_rng(5)
    lines = ["# bench-1 pressure sensors against a reference gauge (examples/recordings/generate.py)", "gauge_pressure [bar], pa [V], pb [V]"]
    for gauge_bar in np.arange(0.0, 5.01, 0.5):
        p = gauge_bar * BAR
        volts = [round(((p + rng.normal(0, 1.0e3)) - offset) / gain / (10 / 4096)) * (10 / 4096)
                 for gain, offset in ((s.pa_gain, s.pa_offset), (s.pb_gain, s.pb_offset))]
        lines.append(f"{gauge_bar:.1f}, {volts[0]:.4f}, {volts[1]:.4f}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def main() -> None:
    calibration_table(OUT / "pressure-calibration.csv")
    for valve in (1, 2, 3, 4):
        for u in VOLTAGES:
            write(OUT / "valves" / f"v{valve}-{u:.1f}V.csv", RIG.valve_run(valve, u, duration=0.8))
    for k, (amplitude, frequency, offset, shift) in enumerate(OPEN_LOOP, 1):
        write(OUT / "friction" / f"open-loop-{k}.csv", RIG.open_loop_run(amplitude, frequency, offset, duration=2.0, shift=shift))
    for k, speed in enumerate(SPEEDS, 1):
        run = RIG.constant_velocity_run(speed, y_from=5e-3, y_to=15e-3 if speed < 0.02 else 25e-3)
        write(OUT / "friction" / f"constant-velocity-{k}.csv", run)
    write(OUT / "open-loop.csv", RIG.open_loop_run(1.5, 2.0, 2.5, duration=3.0))


if __name__ == "__main__":
    main()
