"""The replay backend: a recorded run's samples played back to a controller, tick for tick."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneumo_cli.errors import PneumoError
from pneumo_cli.recorder import COLUMNS, read_csv
from pneumo_cli.session import RunRequest, execute, prepare, simulate

COMMANDS = ("u1", "u2", "u3", "u4")
ESTIMATES = ("y", "v", "a", "pa", "pb")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A 0.5 s open-loop simulation, its run folder and its exact (in-memory) log."""
    folder = tmp_path_factory.mktemp("runs") / "a"
    outcome = simulate(RunRequest(profile="3sd-t", ctrl="open-loop", duration=0.5, plots=False, out=folder))
    assert outcome.result.stop_reason is None and outcome.result.ticks == 500
    return folder, outcome.result.recorder.as_arrays()


def replay(run, out, duration=0.5, *sets):
    request = RunRequest(profile="3sd-t", ctrl="open-loop", backend="replay", duration=duration, plots=False, out=out,
                         set=[("backend.replay.run", str(run)), *sets])
    prepared = prepare(request)
    return execute(prepared, out, realtime=False, plots=False)


def close(a, b, rtol=1e-9):
    """Equal to ~1e-9 of the signal's scale: the CSV the replay reads keeps 12 significant digits,
    and the observer's derivatives (v, a) amplify that rounding a little."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.max(np.abs(a - b)) <= rtol * max(np.max(np.abs(b)), 1e-300))


def test_replayed_commands_equal_the_recorded_ones_tick_for_tick(recorded, tmp_path):
    folder, exact = recorded
    outcome = replay(folder, tmp_path / "b")
    assert outcome.result.stop_reason is None and outcome.result.ticks == 500
    backend = outcome.prepared.backend
    assert type(backend).__name__ == "ReplayBackend" and backend.realtime_clock is False
    written = {u: np.frombuffer(backend.written[u]) for u in COMMANDS}
    for u in COMMANDS:
        assert len(written[u]) == 500
        assert np.array_equal(written[u], exact[u]), u  # open-loop commands depend on t only
        assert close(written[u], backend.recorded[u]), u  # and the log.csv it replays
    assert backend.safe_calls == 0


def test_replayed_estimates_reproduce_the_recorded_ones(recorded, tmp_path):
    folder, exact = recorded
    outcome = replay(folder, tmp_path / "b")
    log = outcome.result.recorder.as_arrays()
    for name in ESTIMATES:
        assert close(log[name], exact[name]), name
    assert np.max(np.abs(log["y"] - exact["y"])) < 1e-12  # metres
    assert np.max(np.abs(log["pa"] - exact["pa"])) < 1e-5 and np.max(np.abs(log["pb"] - exact["pb"])) < 1e-5  # pascals
    # the recorded true state comes along, so the replay's log can be compared with the recording's
    for name in ("y_true", "pa_true", "pb_true", "v_true"):
        assert close(log[name], exact[name]), name
    # and the replay's own run folder is complete
    assert (tmp_path / "b" / "log.csv").is_file() and (tmp_path / "b" / "metrics.json").is_file()


def test_a_log_csv_path_works_like_its_folder(recorded, tmp_path):
    folder, exact = recorded
    outcome = replay(folder / "log.csv", tmp_path / "b", 0.1)
    assert outcome.result.ticks == 100
    assert np.array_equal(np.frombuffer(outcome.prepared.backend.written["u1"]), exact["u1"][:100])


def test_hardware_log_replays_the_measured_values(recorded, tmp_path):
    """No true state in the log (NaN, as on hardware): the volts come from the measured y/pa/pb."""
    folder, exact = recorded
    log = read_csv(folder / "log.csv")
    for name in ("y_true", "v_true", "pa_true", "pb_true"):
        log[name] = np.full(len(log["t"]), math.nan)
    hardware = tmp_path / "hw"
    hardware.mkdir()
    with open(hardware / "log.csv", "w", encoding="utf-8") as out:
        out.write(",".join(COLUMNS) + "\n")
        for i in range(len(log["t"])):
            out.write(",".join(repr(float(log[c][i])) for c in COLUMNS) + "\n")
    outcome = replay(hardware, tmp_path / "b")
    replayed = outcome.result.recorder.as_arrays()
    for name in ESTIMATES:
        assert close(replayed[name], exact[name]), name
    assert np.all(np.isnan(replayed["y_true"]))


def test_replaying_past_the_end_is_a_safe_stop_with_a_clear_reason(recorded, tmp_path):
    folder, _ = recorded
    outcome = replay(folder, tmp_path / "b", 0.6)
    reason = outcome.result.stop_reason
    assert reason is not None and "ends after 500 ticks (0.5 s)" in reason
    assert str(folder / "log.csv") in reason
    assert outcome.result.ticks == 500
    assert outcome.prepared.backend.safe_calls == 1
    assert outcome.metrics["stop_reason"] == reason


def test_missing_recording_is_a_one_line_error_before_the_run_folder(tmp_path):
    with pytest.raises(PneumoError) as err:
        replay(tmp_path / "nothing", tmp_path / "b")
    assert "\n" not in str(err.value) and "no such run folder or log.csv" in str(err.value)
    assert not (tmp_path / "b").exists()


def test_the_recording_must_name_its_run(tmp_path):
    request = RunRequest(profile="3sd-t", ctrl="open-loop", backend="replay", duration=0.1, plots=False, out=tmp_path / "b")
    with pytest.raises(PneumoError, match=r"backend\.replay\.run: missing"):
        prepare(request)


def test_a_recording_at_another_rate_is_refused(recorded, tmp_path):
    folder, _ = recorded
    with pytest.raises(PneumoError, match="recorded at 1000 Hz, but loop.rate is 500 Hz"):
        replay(folder, tmp_path / "b", 0.1, ("loop.rate", "500 Hz"))


def test_ideal_sensors_cannot_replay(recorded, tmp_path):
    folder, _ = recorded
    with pytest.raises(PneumoError, match="ideal"):
        replay(folder, tmp_path / "b", 0.1, ("sensors.mode", "ideal"))


def test_a_noisy_run_replays_its_own_noise(tmp_path):
    """With sensors.mode full the run logs the noisy volts it read; the replay feeds those same
    volts through the same chain (noise, low-pass, observer) and gets the same estimates and the
    same closed-loop commands."""
    folder = tmp_path / "noisy"
    # No pre-roll (sensors.settle 0): the replay sees every sample the chain saw (a settled start's
    # pre-roll is not logged; see the next test).
    unsettled = [("sensors.settle", "0 s")]
    first = simulate(RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", duration=0.4, plots=False,
                                out=folder, sensors="full", set=unsettled))
    exact = first.result.recorder.as_arrays()
    assert np.std(np.diff(exact["pa_V"])) > 0  # the volts carry noise
    request = RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", backend="replay", duration=0.4,
                         plots=False, out=tmp_path / "again", sensors="full",
                         set=[("backend.replay.run", str(folder))] + unsettled)
    again = execute(prepare(request), request.out, plots=False)
    log = again.result.recorder.as_arrays()
    for name in ("y", "pa", "pb"):
        assert close(log[name], exact[name], rtol=1e-9), name
    written = {u: np.frombuffer(again.prepared.backend.written[u]) for u in COMMANDS}
    for u in COMMANDS:
        assert np.max(np.abs(written[u] - exact[u])) < 1e-6, u


def test_a_settled_run_replays_once_the_pre_roll_has_faded(tmp_path):
    """A run with a settled start (sensors.settle) pre-rolled its chain on samples it did not log; its
    replay starts the chain from the first logged sample instead. The chain is linear and stable, so
    the two estimates agree to 1e-6 once that start has faded (0.1 s: the observers' e^(-Kv·t))."""
    folder = tmp_path / "settled"
    first = simulate(RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", duration=0.4, plots=False,
                                out=folder, sensors="full"))
    exact = first.result.recorder.as_arrays()
    request = RunRequest(profile="3sd-t", ctrl="backstepping", traj="step-20mm", backend="replay", duration=0.4,
                         plots=False, out=tmp_path / "again", sensors="full", set=[("backend.replay.run", str(folder))])
    log = execute(prepare(request), request.out, plots=False).result.recorder.as_arrays()
    late = exact["t"] >= 0.1
    for name in ("y", "pa", "pb", "v"):
        assert close(log[name][late], exact[name][late], rtol=1e-6), name
    assert not np.array_equal(log["y"][:5], exact["y"][:5])  # the pre-roll did change the start
