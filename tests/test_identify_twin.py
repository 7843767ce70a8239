"""`pneumo identify twin`: the experiment statistics, the fit's parts, and a fit that recovers a
valve time constant from experiments it did not make."""

from __future__ import annotations

import json
import math
import statistics

import pytest
import yaml
from typer.testing import CliRunner

from pneumo_cli.errors import PneumoError
from pneumo_cli.identify import twin as twins


def test_the_shipped_thesis_experiments_re_derive_their_printed_means_and_sds():
    table, _ = twins.load_experiments("thesis")
    stable = [c for c in table.experiments if c.status == "ok"]
    assert len(table.experiments) == 36 and len(stable) == 31
    for cell in stable:
        assert len(cell.rmse_mm) == 5, cell.id
        assert statistics.mean(cell.rmse_mm) == pytest.approx(cell.rmse_mean_mm, abs=1e-4), cell.id  # printed to 4 places, rounded or cut
        assert statistics.stdev(cell.rmse_mm) == pytest.approx(cell.rmse_sd_mm, abs=1e-4), cell.id
    unstable = {c.id for c in table.experiments if c.status == "unstable"}
    assert unstable == {"5.2.2/3sd-t/id/1/payload-1.106kg", "5.2.2/3sd-t/id/3/payload-1.106kg",
                        "5.2.2/3sd-t/bs/1/payload-1.106kg", "5.2.2/3sd-t/bs/3/payload-1.106kg", "5.3.4/sm-6/id/4"}


@pytest.mark.parametrize("text, key, low, high, start", [
    ("valve_dynamics.time_constant=0.5ms:10ms:2ms", "backend.sim.rig.valve_dynamics.time_constant", 5e-4, 1e-2, 2e-3),
    ("friction.scale=0.8:1.2", "backend.sim.rig.friction.scale", 0.8, 1.2, 1.0),
    ("backend.sim.plant.friction.coulomb=2N:4N:3N", "backend.sim.plant.friction.coulomb", 2.0, 4.0, 3.0),
])
def test_a_parameter_is_key_low_high_and_start(text, key, low, high, start):
    p = twins.parse_parameter(text)
    assert (p.key, p.low, p.high, p.start) == (key, pytest.approx(low), pytest.approx(high), pytest.approx(start))
    span = high - low
    for x in (low + 0.01 * span, start, high - 0.01 * span):
        assert p.from_unbounded(p.to_unbounded(x)) == pytest.approx(x, rel=1e-9)
    assert low <= p.from_unbounded(-50.0) < p.from_unbounded(50.0) <= high  # every candidate inside the bounds


@pytest.mark.parametrize("text", ["tau", "tau=1", "tau=2:1", "tau=1:2:3", "tau=a:b"])
def test_a_bad_parameter_is_one_line(text):
    with pytest.raises(PneumoError, match=r"--param"):
        twins.parse_parameter(text)


def test_a_stable_cell_needs_its_rmse(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"name": "x", "experiments": [
        {"id": "a", "controller": "backstepping", "trajectory": "step-20mm", "status": "ok"}]}))
    with pytest.raises(PneumoError, match=r"bad.yaml.*experiments.0.*rmse"):
        twins.load_experiments(str(bad))


def _cell(**kw):
    data = dict(id="c", controller="backstepping", trajectory="step-20mm", system="3sd-t")
    data.update(kw)
    return twins.ExperimentCell.model_validate(data)


def test_the_residuals_are_log_ratios_and_status_shares():
    ok = twins.CellResult(_cell(rmse_mean_mm=0.1, rmse_sd_mm=0.01), True, [0.2, 0.2], ["ok", "ok"])
    shaky = twins.CellResult(_cell(status="unstable"), True, [0.3, None], ["ok", "unstable"])
    means, others = twins.residuals([ok, shaky])
    assert means == [pytest.approx(math.log(2.0))]
    assert others[0] == 0.0 and others[-1] == 0.5  # one of the two seeds disagrees with "unstable"
    assert ok.ratio == pytest.approx(2.0) and ok.flag  # ours twice the rig's: outside a factor 1.5
    assert shaky.status == "ok" and shaky.flag  # one seed of two unstable is not "unstable": a status disagreement


@pytest.mark.slow
def test_the_fit_recovers_a_valve_time_constant_it_did_not_make(tmp_path):
    """Experiment statistics made by simulating a twin with a 5 ms valve lag (runs this fit never
    made, with other seeds than the fit's), then fitted from a 1.5 ms start."""
    from pneumo_cli.batch import RunSpec, run_batch

    rig = (("backend.sim.rig.valve_dynamics.order", 1), ("backend.sim.rig.valve_dynamics.time_constant", 5e-3),
           ("backend.sim.rig.latency_ticks", 1))
    cells = []
    for traj in ("sine-2hz", "sine-1hz"):
        specs = [RunSpec(key=f"{traj}-{s}", ctrl="inverse-dynamics", traj=traj, gains="experiment", duration=2.0,
                         sensors="observer", set=rig, seed=100 + s) for s in range(2)]
        rmse = [o.rmse_mm for o in run_batch(specs)]
        cells.append({"id": traj, "table": "made", "system": "3sd-t", "controller": "inverse-dynamics",
                      "trajectory": traj, "set": {"trajectory.duration": "2 s"}, "rmse_mm": rmse})
    data = tmp_path / "made.yaml"
    data.write_text(yaml.safe_dump({"name": "made", "sensors": "observer", "experiments": cells}))
    out = tmp_path / "made-rig.yaml"
    from pneumo_cli.cli.app import app

    result = CliRunner().invoke(app, ["identify", "twin", str(data), "--fit-on", "made", "--seeds", "1", "--budget", "14",
                                      "--param", "valve_dynamics.time_constant=0.5ms:15ms:1.5ms",
                                      "--set", "backend.sim.rig.valve_dynamics.order=1", "--set", "backend.sim.rig.latency_ticks=1",
                                      "--executor", "serial", "--json", "--write", str(out)])
    assert result.exit_code == 0, result.output
    fitted = json.loads(result.stdout)
    tau = fitted["parameters"][0]["value"]
    assert tau == pytest.approx(5e-3, rel=0.3)
    assert out.is_file() and "extends: 3sd-t" in out.read_text()
