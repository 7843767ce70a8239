"""Replay: a recorded run's sensor samples played back tick by tick, for testing a controller offline."""

from __future__ import annotations

import math
from array import array
from pathlib import Path

from pydantic import Field

from pneumo_cli.errors import PneumoError
from pneumo_cli.interfaces import Estimate, RawSample, ValveCommand
from pneumo_cli.profiles.schema import Strict, SystemProfile
from pneumo_cli.signals import Calibration

NEEDED = ("t", "y", "pa", "pb")
TRUTH = ("y_true", "v_true", "pa_true", "pb_true")


class ReplayEnd(PneumoError):
    """Read past the last recorded tick."""


class ReplayBackend:
    """Plays back the sensor samples of a recorded run (backend.replay.run: a run folder or its
    log.csv); nothing moves.

    ``read`` gives the sensor volts the run read (the log's y_V, pa_V, pb_V columns), so the chain
    sees exactly what it saw, noise included. A log without those columns has its volts rebuilt by
    inverting this profile's calibrations: of the recorded true state (y_true, pa_true, pb_true)
    where it is finite, i.e. a simulator's run, else of the recorded measurements (y, pa, pb).
    The recorded true state, where
    known, is passed on as the sample's truth. ``write`` records each command in ``written``
    (u1..u4) next to ``recorded`` (the log's columns), so a new controller's commands can be compared
    tick for tick. Reading past the last tick raises, which the loop turns into a safe stop.
    """

    api_version = 1
    realtime_clock = False

    class Settings(Strict):
        run: str = Field(alias="run", min_length=1, description="a run folder written by pneumo, or its log.csv")

    def __init__(self, system: SystemProfile, settings: Settings, start_position: float | None = None):
        from pneumo_cli.recorder import read_csv

        path = Path(settings.run).expanduser()
        log_path = path / "log.csv" if path.is_dir() else path
        if not log_path.is_file():
            raise PneumoError(f"backend replay: {settings.run}: no such run folder or log.csv")
        try:
            log = read_csv(log_path)
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise PneumoError(f"backend replay: {log_path}: cannot read the tick log: {exc}") from None
        missing = [name for name in NEEDED if name not in log]
        if missing:
            raise PneumoError(f"backend replay: {log_path}: not a pneumo tick log (no column {', '.join(missing)})")
        n = len(log["t"])
        if n == 0:
            raise PneumoError(f"backend replay: {log_path}: the log has no ticks")
        period = system.loop.period_s
        if n > 1:
            recorded = float(log["t"][1] - log["t"][0])
            if abs(recorded - period) > 1e-6 * period:
                raise PneumoError(
                    f"backend replay: {log_path}: recorded at {1.0 / recorded:g} Hz, "
                    f"but loop.rate is {system.loop.rate_Hz:g} Hz"
                )
        self.source = log_path
        self.recorded = log
        self.system = system
        self.ticks = n
        nan_column = [math.nan] * n
        columns = {name: [float(x) for x in log[name]] if name in log else nan_column for name in ("y", "pa", "pb", *TRUTH)}
        cal = Calibration(system.sensors, system.gas.atmospheric_pressure_Pa)
        isfinite = math.isfinite

        def volts(true_values, measured, invert):
            return [invert(tv) if isfinite(tv) else invert(mv) for tv, mv in zip(true_values, measured)]

        raw_columns = ("y_V", "pa_V", "pb_V")
        if all(name in log and all(isfinite(float(x)) for x in log[name]) for name in raw_columns):
            self._y_V, self._pa_V, self._pb_V = ([float(x) for x in log[name]] for name in raw_columns)
        else:
            self._y_V = volts(columns["y_true"], columns["y"], cal.volts_position)
            self._pa_V = volts(columns["pa_true"], columns["pa"], cal.volts_pressure_a)
            self._pb_V = volts(columns["pb_true"], columns["pb"], cal.volts_pressure_b)
        self._truth_rows = list(zip(columns["y_true"], columns["v_true"], columns["pa_true"], columns["pb_true"]))
        self._has_truth = [isfinite(y) and isfinite(pa) and isfinite(pb) for y, _v, pa, pb in self._truth_rows]
        self._truth = Estimate(a=math.nan)
        self._raw = RawSample()
        self._k = 0
        self.written = {name: array("d") for name in ("u1", "u2", "u3", "u4")}
        self.safe_calls = 0

    def open(self) -> None:
        self._k = 0
        for column in self.written.values():
            del column[:]
        self.safe_calls = 0

    def read(self) -> RawSample:
        """**real-time** The next recorded tick's volts (and truth, where the recording knows it)."""
        k = self._k
        if k >= self.ticks:
            raise ReplayEnd(
                f"the recording {self.source} ends after {self.ticks} ticks "
                f"({self.ticks * self.system.loop.period_s:g} s); replay no longer than that"
            )
        raw = self._raw
        raw.y_V, raw.pa_V, raw.pb_V = self._y_V[k], self._pa_V[k], self._pb_V[k]
        if self._has_truth[k]:
            truth = self._truth
            truth.y, truth.v, truth.pa, truth.pb = self._truth_rows[k]
            raw.truth = truth
        else:
            raw.truth = None
        self._k = k + 1
        return raw

    def write(self, command: ValveCommand) -> None:
        """**real-time** Record the command; nothing moves."""
        written = self.written
        written["u1"].append(command.u1)
        written["u2"].append(command.u2)
        written["u3"].append(command.u3)
        written["u4"].append(command.u4)

    def safe(self) -> None:
        self.safe_calls += 1

    def close(self) -> None:
        pass
