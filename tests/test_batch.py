"""The batch engine: specs in, typed outcomes out, the same on every executor; interruption leaves
no worker behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from pneumo_cli.batch import LocalExecutor, Outcome, RunSpec, RunStatus, SerialExecutor, make_executor, run_batch, run_spec
from pneumo_cli.errors import PneumoError

SHORT = dict(ctrl="backstepping", traj="sine-1hz", duration=0.6)


def test_spec_overrides_put_plant_only_values_under_the_plant_profile():
    spec = RunSpec("a", set=(("load.orientation", "vertical"),), plant=(("load.moving_mass", "2.326 kg"),), seed=7)
    assert spec.overrides() == [
        ("load.orientation", "vertical"), ("backend.sim.plant.load.moving_mass", "2.326 kg"), ("sensors.noise.seed", 7),
    ]


def test_a_plant_only_payload_leaves_the_controller_model_alone(tmp_path):
    nominal, plant_only, known = run_batch([
        RunSpec("nominal", **SHORT, out=str(tmp_path / "nominal")),
        RunSpec("plant", **SHORT, plant=(("load.moving_mass", "2.326 kg"),), out=str(tmp_path / "plant")),
        RunSpec("known", **SHORT, set=(("load.moving_mass", "2.326 kg"),), out=str(tmp_path / "known")),
    ], SerialExecutor())
    def resolved(outcome: Outcome):
        return yaml.safe_load((Path(outcome.folder) / "profile.yaml").read_text())["system"]
    assert resolved(plant_only)["load"]["moving_mass"] == resolved(nominal)["load"]["moving_mass"]
    assert resolved(plant_only)["backend"]["sim"]["plant"]["load"]["moving_mass"] in ("2.326 kg", 2.326)
    assert resolved(known)["load"]["moving_mass"] == pytest.approx(2.326)
    rmse = [o.rmse_mm for o in (nominal, plant_only, known)]
    assert all(o.status == RunStatus.OK for o in (nominal, plant_only, known)), [o.reason for o in (nominal, plant_only, known)]
    # The heavier plant is a different plant: the mismatch shows in the tracking error.
    assert rmse[1] != pytest.approx(rmse[0], rel=1e-3)
    assert rmse[2] != pytest.approx(rmse[1], rel=1e-3)


def test_outcomes_come_back_in_spec_order_and_the_same_on_every_executor():
    specs = [RunSpec(f"f{f}", **SHORT, set=(("trajectory.frequency", f"{f} Hz"),)) for f in (1, 2, 3)]
    seen: list[str] = []
    serial = run_batch(specs, SerialExecutor(), on_outcome=lambda o: seen.append(o.key))
    with LocalExecutor(2) as executor:
        local = run_batch(specs, executor)
    assert [o.key for o in serial] == [o.key for o in local] == ["f1", "f2", "f3"]
    assert sorted(seen) == ["f1", "f2", "f3"]
    assert [o.rmse_mm for o in serial] == [o.rmse_mm for o in local]  # bit for bit: runs are deterministic
    assert all(o.folder is None for o in serial)  # no out: the temporary folder is gone


def test_a_bad_spec_is_an_error_outcome_and_a_safe_stop_is_unstable():
    bad, stopped = run_batch([
        RunSpec("bad", profile="no-such-profile", **SHORT),
        RunSpec("stopped", ctrl="backstepping", traj="step-20mm", duration=0.6, set=(("loop.stroke_margin", "3 mm"),)),
    ], SerialExecutor())
    assert bad.status == RunStatus.ERROR and "no-such-profile" in bad.reason and bad.metrics == {}
    assert stopped.status == RunStatus.UNSTABLE and stopped.reason.startswith("safe stop:")
    assert stopped.stop_reason and "outside the stroke limits" in stopped.stop_reason


def test_keys_must_be_unique():
    with pytest.raises(ValueError, match="unique"):
        run_batch([RunSpec("a"), RunSpec("a")], SerialExecutor())


@pytest.mark.parametrize("text, kind", [("serial", SerialExecutor), ("local:1", SerialExecutor)])
def test_make_executor(text, kind):
    assert isinstance(make_executor(text), kind)


@pytest.mark.parametrize("text", ["local:0", "local:x", "dask", "ftp://x"])
def test_make_executor_refuses_in_one_line(text):
    with pytest.raises(PneumoError) as info:
        make_executor(text)
    assert "\n" not in str(info.value) and text in str(info.value)


def test_outcome_dict_is_plain_json():
    import json

    outcome = run_spec(RunSpec("one", **SHORT))
    data = json.loads(json.dumps(outcome.to_dict()))
    assert data["status"] == "ok" and data["key"] == "one" and data["metrics"]["rmse_mm"] == outcome.rmse_mm


SCRIPT = textwrap.dedent("""
    import sys
    from pneumo_cli.batch import LocalExecutor, RunSpec, run_batch
    from pneumo_cli.executor import Terminated
    executor = LocalExecutor(2)
    print(" ".join(str(p) for p in executor._pool._processes), flush=True)
    specs = [RunSpec(f"r{i}", ctrl="backstepping", traj="sine-1hz", duration=60.0) for i in range(4)]
    try:
        run_batch(specs, executor)
    except KeyboardInterrupt:
        sys.exit(130)
    except Terminated:
        sys.exit(143)
""")


def _gone(pid: int, within_s: float = 10.0) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state == "Z":
            return True
        time.sleep(0.05)
    return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("how, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130), (signal.SIGKILL, -9)])
def test_interrupting_a_batch_leaves_no_worker_alive(how, code):
    # The plain path: this is about worker processes (the compiled batch kernel would run the
    # whole batch in this process, in well under the second the test waits).
    env = {**os.environ, "PNEUMO_FAST": "0"}
    process = subprocess.Popen([sys.executable, "-c", SCRIPT], stdout=subprocess.PIPE, text=True, env=env)
    try:
        pids = [int(p) for p in process.stdout.readline().split()]
        assert len(pids) == 2
        time.sleep(1.0)  # the workers are busy simulating
        process.send_signal(how)
        assert process.wait(timeout=30) == code
        assert all(_gone(pid) for pid in pids), pids
    finally:
        if process.poll() is None:
            process.kill()
