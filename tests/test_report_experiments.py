"""The thesis's rig experiments: the transcribed data, the cases, and the report's comparison.

The data file's numbers are checked against the thesis's own arithmetic (the five tests give the
printed mean and sd; the means give the changes the text states), which catches a mistyped test.
The comparison is checked on outcomes built by hand (a thesis "unstable" cell that we track is a
status disagreement, and flagged) and on real runs (one cell through the batch engine, the JSON
through the CLI); the whole experiment report is the slow test at the end.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys

import pytest

from pneumo_cli import experiments, report
from pneumo_cli.batch import Outcome, RunStatus, run_batch

DATA = experiments.load()
ENV = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
ID, BS = "inverse-dynamics", "backstepping"


# ---------------------------------------------------------------------------------------- the data


@pytest.mark.parametrize("cell", [c for c in DATA.rmse_mm if c.tests],
                         ids=lambda c: f"{c.table}-{c.system}-{c.scenario}-{c.controller}-{c.trajectory}")
def test_the_five_tests_give_the_printed_mean_and_sd(cell):
    """Each test is printed to 4 decimals, so their mean is within 5e-5 of the true mean, and the
    printed mean is that rounded: within 1e-4 (a mistyped digit in the first three moves it more)."""
    assert len(cell.tests) == 5, "the thesis repeated every experiment five times"
    assert statistics.fmean(cell.tests) == pytest.approx(cell.mean, abs=1e-4)
    assert statistics.stdev(cell.tests) == pytest.approx(cell.sd, abs=1e-4)  # the sample sd (n - 1)


def test_every_published_cell_is_there_once_and_the_unstable_ones_are_the_thesiss():
    keys = [(c.table, c.system, c.scenario, c.controller, c.trajectory) for c in DATA.rmse_mm]
    assert len(keys) == len(set(keys))
    by_table = {t: sum(1 for c in DATA.rmse_mm if c.table == t) for t in {c.table for c in DATA.rmse_mm}}
    assert by_table == {"4.5.2": 8, "4.5.3": 3, "5.2.1": 4, "5.2.2": 4, "5.2.3": 4, "5.3.4": 8, "5.3.5": 8}
    unstable = sorted((c.system, c.scenario, c.controller, c.trajectory) for c in DATA.rmse_mm if c.status == "unstable")
    assert unstable == [
        ("3sd-t", "payload-1.106kg", BS, 1), ("3sd-t", "payload-1.106kg", BS, 3),
        ("3sd-t", "payload-1.106kg", ID, 1), ("3sd-t", "payload-1.106kg", ID, 3),
        ("sm-6", "nominal", ID, 4),
    ]


def test_table_4_5_1_s_range_is_its_worst_test_and_the_texts_figures():
    assert {c.controller: (max(c.tests), c.range) for c in DATA.sse_mm} == {ID: (0.08, 0.08), BS: (0.05, 0.05)}


def test_the_stated_changes_come_out_of_the_tables_means():
    """5.2.1: +19 % / +5 % with 2.326 kg; 5.2.2: +149 % / +116 % vertical — the RMSE averaged over
    trajectories 1 and 3 against the nominal means of Table 4.5.2."""
    assert len(DATA.changes_pct) == 4
    for stated in DATA.changes_pct:
        means = [DATA.rmse("3sd-t", stated.scenario, stated.controller, i).mean for i in stated.trajectories]
        nominal = [DATA.rmse("3sd-t", "nominal", stated.controller, i).mean for i in stated.trajectories]
        assert round(100 * (sum(means) / sum(nominal) - 1)) == stated.percent, stated


def test_the_report_and_the_shipped_studies_print_the_data_files_numbers():
    """The shipped studies carry the rig's numbers in their own thesis: blocks (a user's study has
    its own); they must be the data file's, means, sds and stated changes."""
    from pneumo_cli.study import builtin

    assert report.TABLE_4_5_3[("pva", "sine-1hz")] == 0.9226 and report.TABLE_4_5_3[(BS, "ramp-5mms")] == 0.0971
    assert report.TABLE_5_3[("sm-6", ID, 4)] is None and report.TABLE_5_3[("rm59104", BS, 4)] == 0.4974
    studies = {  # study -> (its scenario -> (system, data file scenario), trajectory positions)
        "payload": ({"1.532 kg": ("3sd-t", "nominal"), "2.326 kg": ("3sd-t", "payload-2.326kg"),
                     "1.106 kg": ("3sd-t", "payload-1.106kg")}, (1, 3)),
        "orientation": ({"horizontal": ("3sd-t", "nominal"), "vertical": ("3sd-t", "vertical")}, (1, 3)),
        "generality": ({"3sd-t": ("3sd-t", "nominal"), "sm-6": ("sm-6", "nominal"), "rm59104": ("rm59104", "nominal"),
                        "rm59104 tuned": ("rm59104", "nominal")}, (1, 2, 3, 4)),
    }
    checked = 0
    for name, (scenario_of, positions) in studies.items():
        thesis = builtin.load(name).thesis
        assert set(thesis.rmse_mm) == set(scenario_of), name
        for scenario, per_controller in thesis.rmse_mm.items():
            system, data_scenario = scenario_of[scenario]
            for controller, values in per_controller.items():
                sds = thesis.sd_mm.get(scenario, {}).get(controller, [None] * len(values))
                for index, value, sd in zip(positions, values, sds, strict=True):
                    cell = DATA.rmse(system, data_scenario, controller, index)
                    expected = ("unstable", None) if cell.status == "unstable" else (cell.mean, cell.sd)
                    assert (value, sd) == expected, (name, scenario, controller, index)
                    checked += 1
        for scenario, per_controller in thesis.change_pct.items():
            for controller, percent in per_controller.items():
                assert DATA.stated_change(scenario_of[scenario][1], controller).percent == percent
    assert checked == 12 + 8 + 32


# --------------------------------------------------------------------------------------- the cases


def test_the_experiment_tables_cases():
    cases = report.experiment_cases(["4.5.1", "4.5.2", "4.5.3", "5.2", "5.3"])
    count = {t: sum(1 for c in cases if c.table == t) for t in report.EXPERIMENT_TABLES}
    assert count == {"4.5.1": 2, "4.5.2": 8, "4.5.3": 9, "5.2": 16, "5.3": 16}
    assert {c.gains for c in cases} == {"experiment"} and {c.sensors for c in cases} == {"full"}
    heavy = [c for c in cases if c.scenario == "payload-2.326kg"]
    assert heavy and all(c.plant == (("load.moving_mass", "2.326 kg"),) and c.set == () for c in heavy)
    vertical = [c for c in cases if c.scenario == "vertical"]
    assert vertical and all(c.set == (("load.orientation", "vertical"),) and c.plant == () for c in vertical)
    unstable = [c for c in cases if c.thesis_status == "unstable"]
    assert len(unstable) == 5 and all(c.thesis_rmse_mm is None and c.thesis_sd_mm is None for c in unstable)
    nominal_5_2 = [c for c in cases if c.table == "5.2" and c.scenario == "nominal"]
    assert [(c.controller, c.trajectory_index, c.thesis_rmse_mm) for c in nominal_5_2] == [
        (ID, 1, 0.0611), (ID, 3, 0.1241), (BS, 1, 0.0737), (BS, 3, 0.1359)]  # Table 5.2.2's nominal rows
    assert len({c.key for c in cases}) == len(cases)
    # a cell two tables print runs once: its runs depend on what was run, not on the table
    spec_a = report.experiment_spec(nominal_5_2[0], "3sd-t", 3)
    twin = next(c for c in cases if c.table == "4.5.2" and c.run_cell == nominal_5_2[0].run_cell)
    assert report.experiment_spec(twin, "3sd-t", 3) == spec_a and spec_a.seed == 3


def test_a_run_is_repeated_by_its_printed_command():
    case = next(c for c in report.experiment_cases(["5.2"]) if c.scenario == "payload-2.326kg")
    spec = report.experiment_spec(case, "3sd-t-rig", 4)
    assert report.command_of(spec) == (
        f"pneumo sim --profile 3sd-t-rig --ctrl {case.controller} --traj {case.trajectory} --gains experiment "
        "--sensors full --set 'backend.sim.plant.load.moving_mass=2.326 kg' --set sensors.noise.seed=4")


def test_the_experiments_default_to_the_rig_grade_twin_else_the_model_with_a_note():
    from pneumo_cli.profiles import loader

    known = loader.available(loader.SYSTEMS)
    profile, note = report.experiment_profile("sm-6")
    if "sm-6-rig" in known:
        assert (profile, note) == ("sm-6-rig", None)
    else:
        assert profile == "sm-6" and "sm-6-rig" in note
    assert report.experiment_profile("sm-6", {"sm-6": "my-sm-6"}) == ("my-sm-6", None)


# ---------------------------------------------------------------------------------- the comparison


def _outcome(key: str, status: RunStatus, rmse_measured: float, rmse: float, sse_measured: float | None = None) -> Outcome:
    metrics = {"rmse_mm": rmse, "rmse_measured_mm": rmse_measured, "max_error_mm": 2 * rmse,
               "max_error_measured_mm": 2 * rmse_measured, "sse_mm": None if sse_measured is None else sse_measured / 2,
               "sse_measured_mm": sse_measured, "stop_reason": None}
    return Outcome(key, status, "test", metrics, None, 0.5)


def _result(case, statuses, measured, truth=None, sse=None):
    specs = [report.experiment_spec(case, "p", seed) for seed in range(len(statuses))]
    truth = truth or measured
    sse = sse or [None] * len(statuses)
    runs = [(s, _outcome(s.key, st, m, t, e)) for s, st, m, t, e in zip(specs, statuses, measured, truth, sse)]
    return report.experiment_result(case, "p", runs)


OK, UNSTABLE = RunStatus.OK, RunStatus.UNSTABLE


def _case(table, scenario, controller, index, system="3sd-t"):
    return next(c for c in report.experiment_cases([table])
                if (c.system, c.scenario, c.controller, c.trajectory_index) == (system, scenario, controller, index))


def test_a_thesis_unstable_cell_that_we_track_is_a_status_disagreement_flagged_loudly():
    case = _case("5.2", "payload-1.106kg", ID, 1)
    assert case.thesis_status == "unstable" and case.thesis_rmse_mm is None
    res = _result(case, [OK] * 5, [0.05, 0.06, 0.05, 0.04, 0.05])
    assert res.status == "ok" and not res.status_agrees and res.flagged
    assert res.flag == "status: rig unstable, ours ok (0 of 5 repeats unstable)"
    assert res.ratio is None and res.within_2sd is None  # nothing to compare a number with
    data = report.Report("f", "3sd-t", "full", [res], profiles={"3sd-t": "p"}, summary=report.experiment_summary([res]))
    text = report.format_text(data)
    assert "STATUS DISAGREES WITH THE RIG in 1 cell(s):" in text and f"{case.key}: status: rig unstable, ours ok" in text
    assert "STATUS" in report.experiment_blocks(data)[0][2][0][-1]


def test_a_thesis_unstable_cell_that_goes_unstable_here_agrees():
    res = _result(_case("5.3", "nominal", ID, 4, "sm-6"), [UNSTABLE] * 5, [3.0, 2.5, 2.8, 3.1, 2.9])
    assert res.status == "oscillating/diverged" and res.status_agrees and not res.flagged and res.flag is None
    assert res.rmse_measured_mm == pytest.approx(2.86)  # no stable repeat: the unstable ones' mean, shown as such


def test_one_unstable_repeat_of_a_cell_the_rig_tracked_disagrees():
    res = _result(_case("4.5.2", "nominal", BS, 3), [OK, OK, UNSTABLE, OK, OK], [0.13, 0.14, 5.0, 0.12, 0.15])
    assert res.statuses == ["ok", "ok", "oscillating/diverged", "ok", "ok"] and res.stable_runs == 4
    assert not res.status_agrees and res.flag.startswith("status: rig ok, ours oscillating/diverged (1 of 5")
    assert res.rmse_measured_mm == pytest.approx(0.135)  # the mean over the stable repeats


def test_ratio_factor_and_spread_are_against_the_measurement():
    case = _case("4.5.2", "nominal", ID, 1)  # rig 0.0611 ± 0.0138
    near = _result(case, [OK] * 5, [0.050, 0.052, 0.048, 0.051, 0.049], truth=[0.01] * 5)
    assert near.ratio == pytest.approx(0.050 / 0.0611) and near.within_factor and near.within_2sd and not near.flagged
    assert near.rmse_mm == pytest.approx(0.01) and near.rmse_measured_sd_mm == pytest.approx(statistics.stdev([0.050, 0.052, 0.048, 0.051, 0.049]))
    far = _result(case, [OK] * 5, [0.030] * 5)  # 0.49x, and 2.3 sd below the rig's mean
    assert far.within_factor is False and far.within_2sd is False and far.flag == "ratio 0.491 outside x1.5"
    inside_factor_outside_spread = _result(case, [OK] * 5, [0.0900] * 5)  # 1.47x, 2.1 sd above
    assert inside_factor_outside_spread.within_factor and inside_factor_outside_spread.within_2sd is False
    assert not inside_factor_outside_spread.flagged


def test_table_4_5_1_compares_the_worst_seeds_steady_state_error_with_the_rigs_range():
    case = _case("4.5.1", "nominal", BS, 1)
    res = _result(case, [OK] * 5, [0.07] * 5, sse=[0.03, 0.04, 0.035, 0.045, 0.03])
    assert res.sse_measured_range_mm == 0.045 and res.ratio == pytest.approx(0.045 / 0.05) and res.within_factor
    assert res.within_2sd is None


def test_the_changes_against_nominal_beside_the_thesiss():
    cases = {(c.scenario, c.controller, c.trajectory_index): c for c in report.experiment_cases(["5.2"])}
    measured = {("nominal", 1): 0.05, ("nominal", 3): 0.10, ("payload-2.326kg", 1): 0.06, ("payload-2.326kg", 3): 0.12,
                ("vertical", 1): 0.10, ("vertical", 3): 0.20}
    results = []
    for (scenario, _ctrl, index), case in cases.items():
        if scenario == "payload-1.106kg":
            results.append(_result(case, [UNSTABLE] * 2, [4.0, 4.0]))
        else:
            results.append(_result(case, [OK] * 2, [measured[(scenario, index)]] * 2))
    changes = {(c["scenario"], c["controller"]): c for c in report.experiment_changes(results)}
    heavy = changes[("payload-2.326kg", ID)]
    assert heavy["ours_pct"] == pytest.approx(20.0) and heavy["stated_pct"] == 19
    assert heavy["thesis_pct"] == pytest.approx(100 * ((0.0595 + 0.1612) / (0.0611 + 0.1241) - 1))
    assert changes[("vertical", BS)]["stated_pct"] == 116 and changes[("vertical", BS)]["ours_pct"] == pytest.approx(100.0)
    light = changes[("payload-1.106kg", BS)]
    assert light["ours_pct"] is None and light["thesis_pct"] is None and light["status"] == light["thesis_status"] != "ok"


# -------------------------------------------------------------------------------------- real runs


def test_one_experimental_cell_through_the_batch_engine_gives_both_errors_per_seed():
    """SM-6 inverse dynamics on its 2 Hz sine (the rig: unstable): two seeds on the batch engine;
    whatever our status, the comparison states it, and a disagreement is flagged."""
    case = _case("5.3", "nominal", ID, 4, "sm-6")
    specs = [report.experiment_spec(case, "sm-6", seed) for seed in (0, 1)]
    outcomes = run_batch(specs)
    res = report.experiment_result(case, "sm-6", list(zip(specs, outcomes)))
    assert [r.seed for r in res.runs] == [0, 1] and all(r.status in ("ok", "oscillating/diverged") for r in res.runs)
    assert all(r.rmse_measured_mm is not None and r.rmse_measured_mm != r.rmse_mm for r in res.runs)
    assert res.runs[0].rmse_measured_mm != res.runs[1].rmse_measured_mm, "two seeds, two noise draws"
    assert res.status_agrees == (res.status != "ok") and res.flagged == (not res.status_agrees)


def test_a_runs_printed_command_repeats_it(tmp_path):
    """The command in a run's record, run as typed, gives that run's numbers (plant-only payload, seed)."""
    import shlex

    case = _case("5.2", "payload-2.326kg", BS, 1)
    spec = report.experiment_spec(case, "3sd-t", 2)
    outcome = run_batch([spec, report.experiment_spec(case, "3sd-t", 3)])[0]
    res = report.experiment_result(case, "3sd-t", [(spec, outcome)])
    argv = shlex.split(res.runs[0].command)
    assert argv[:2] == ["pneumo", "sim"]
    done = subprocess.run([sys.executable, "-m", "pneumo_cli", *argv[1:], "--json", "--no-plots", "--out", str(tmp_path / "r")],
                          capture_output=True, text=True, env=ENV, timeout=300)
    assert done.returncode == 0, done.stderr
    again = json.loads(done.stdout)
    assert again["rmse_measured_mm"] == res.runs[0].rmse_measured_mm and again["rmse_mm"] == res.runs[0].rmse_mm


def test_the_json_schema_through_the_cli(tmp_path):
    done = subprocess.run([sys.executable, "-m", "pneumo_cli", "report", "thesis", "--table", "4.5.1", "--repeats", "2",
                           "--json", "--out", str(tmp_path / "r")], capture_output=True, text=True, env=ENV, timeout=600)
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert json.loads((tmp_path / "r" / "report.json").read_text()) == data
    assert set(data) >= {"cases", "profiles", "repeats", "summary", "changes", "notes", "status_criterion"}
    assert data["repeats"] == 2 and len(data["cases"]) == 2
    for entry in data["cases"]:
        check_case_schema(entry)
        assert entry["case"]["quantity"] == "sse" and entry["case"]["thesis_sse_mm"] in (0.08, 0.05)
        assert entry["ratio"] == pytest.approx(entry["sse_measured_range_mm"] / entry["case"]["thesis_sse_mm"])
        assert entry["sse_measured_range_mm"] == max(r["sse_measured_mm"] for r in entry["runs"])


CASE_KEYS = {"table", "source", "system", "scenario", "controller", "trajectory", "trajectory_index", "quantity",
             "thesis_status", "thesis_rmse_mm", "thesis_sd_mm", "thesis_tests_mm", "thesis_sse_mm", "thesis_sse_tests_mm",
             "gains", "sensors", "plant", "set", "key", "profile", "seeds"}
RESULT_KEYS = {"case", "profile", "runs", "statuses", "status", "stable_runs", "rmse_mm", "rmse_sd_mm", "rmse_measured_mm",
               "rmse_measured_sd_mm", "sse_mm", "sse_measured_mm", "sse_measured_range_mm", "ratio", "within_factor",
               "within_2sd", "status_agrees", "flagged", "flag", "seconds", "error", "reason"}
RUN_KEYS = {"seed", "key", "status", "reason", "rmse_mm", "rmse_measured_mm", "max_error_mm", "max_error_measured_mm",
            "sse_mm", "sse_measured_mm", "stop_reason", "folder", "command", "seconds"}


def check_case_schema(entry: dict) -> None:
    """The schema docs/thesis-tables.md documents."""
    assert set(entry) == RESULT_KEYS and set(entry["case"]) == CASE_KEYS
    case = entry["case"]
    assert case["thesis_status"] in ("ok", "unstable")
    assert (case["thesis_rmse_mm"] is None) == (case["thesis_status"] == "unstable" or case["quantity"] == "sse")
    assert len(entry["runs"]) == len(case["seeds"]) == len(entry["statuses"])
    for run in entry["runs"]:
        assert set(run) == RUN_KEYS and run["command"].startswith("pneumo sim --profile ")
    assert entry["statuses"] == [r["status"] for r in entry["runs"]]
    assert entry["status_agrees"] == ((entry["status"] == "ok") == (case["thesis_status"] == "ok"))
    assert entry["flagged"] == (entry["flag"] is not None)


def test_the_printed_experiment_table_says_what_it_compared(tmp_path):
    done = subprocess.run([sys.executable, "-m", "pneumo_cli", "report", "thesis", "--table", "4.5.1", "--repeats", "1",
                           "--profile", "3sd-t", "--out", str(tmp_path / "r")], capture_output=True, text=True, env=ENV,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    data = json.loads((tmp_path / "r" / "report.json").read_text())
    assert data["profiles"] == {"3sd-t": "3sd-t"} and data["notes"] == []  # chosen, so no fallback note
    out = done.stdout
    assert "Table 4.5.1" in out and "0.06 0.05 0.06 0.07 0.08" in out and "±0.08" in out
    ours = [f"{c['runs'][0]['sse_measured_mm']:.3f}" for c in data["cases"]]
    assert all(value in out for value in ours), "each seed's measured steady-state error is printed"
    s = data["summary"]
    assert f"steady-state error within x1.5 of the rig's range: {s['sse_within_factor']} of 2" in out


def test_a_bad_profile_is_one_line_before_anything_runs(tmp_path):
    done = subprocess.run([sys.executable, "-m", "pneumo_cli", "report", "thesis", "--table", "5.3", "--profile", "sm-6=no-such",
                           "--out", str(tmp_path / "r")], capture_output=True, text=True, env=ENV, timeout=120)
    assert done.returncode == 1 and "no-such" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "r").exists()
    with pytest.raises(report.PneumoError, match="give SYSTEM=NAME"):  # a bare name is the 3SD-T's: none in 5.3
        report.thesis_report(tmp_path / "r", ["5.3"], profile="sm-6")
    with pytest.raises(report.PneumoError, match="no table asked for runs the sm-6 system"):
        report.thesis_report(tmp_path / "r", ["4.5.2"], profiles={"sm-6": "sm-6"})
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_every_experimental_cell_of_the_thesis_runs_five_seeds(tmp_path):
    """The report of issue 18's check: Tables 4.5.1, 4.5.2, 5.2 and 5.3, five seeds each, on the
    default (rig-grade where shipped) profiles; every cell present, the schema kept, the counts
    consistent with the cases."""
    done = subprocess.run([sys.executable, "-m", "pneumo_cli", "report", "thesis", "--table", "4.5.1", "--table", "4.5.2",
                           "--table", "5.2", "--table", "5.3", "--json", "--out", str(tmp_path / "r")],
                          capture_output=True, text=True, env=ENV, timeout=1800)
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert len(data["cases"]) == 2 + 8 + 16 + 16
    for entry in data["cases"]:
        check_case_schema(entry)
        assert entry["case"]["seeds"] == [0, 1, 2, 3, 4]
    thesis_unstable = {c["case"]["key"] for c in data["cases"] if c["case"]["thesis_status"] == "unstable"}
    assert len(thesis_unstable) == 5
    summary = data["summary"]
    assert summary["cells"] == 8 + 12 + 16  # the 5.2 nominal rows are Table 4.5.2's cells
    disagreeing = [c for c in data["cases"] if not c["status_agrees"]]
    assert {f"{c['case']['key']}: {c['flag']}" for c in disagreeing} >= set(summary["status_disagreements"])
    assert summary["status_matched"] == summary["cells"] - len(summary["status_disagreements"])
