"""The study tables, checked on the thesis's own numbers (data our code did not produce): its
means and standard deviations (Table 5.2.1), its average changes (text of 5.2.1 and 5.2.2) and its
normalised table (5.3.6) must come out of its per-run and per-cell values."""

from __future__ import annotations

import pytest

from pneumo_cli.study import tables
from pneumo_cli.study.model import parse

ID, BS = "inverse-dynamics", "backstepping"


def _rows(values: dict[tuple[str, str, int], list[float | str]], stroke: dict[str, float] | None = None) -> list[dict]:
    rows = []
    for (scenario, controller, index), runs in values.items():
        for rep, value in enumerate(runs, start=1):
            unstable = value == "unstable"
            rows.append({
                "scenario": scenario, "controller": controller, "gain_set": "experiment", "sensors": "full",
                "trajectory": f"traj{index}", "trajectory_index": index, "seed": rep - 1, "repetition": rep,
                "rmse_mm": 20.0 if unstable else value, "status": "oscillating/diverged" if unstable else "ok",
                "reason": "test", "mean_force_N": None, "stroke_mm": (stroke or {}).get(scenario, 25.4),
                "folder": None,
            })
    return rows


def _definition(nominal: str, scenarios: list[str], **extra):
    return parse({"name": "t", "nominal": nominal, "scenarios": [{"name": s} for s in scenarios], **extra}, "t.yaml")


def test_mean_and_sample_sd_of_the_five_tests_are_table_5_2_1s():
    table_5_2_1 = {  # inverse dynamics, M = 2.326 kg, tests 1-5 (Mean 0.0595 / 0.1612, Std. Dev. 0.0157 / 0.0297)
        ("2.326 kg", ID, 1): [0.0756, 0.0536, 0.0430, 0.0768, 0.0484],
        ("2.326 kg", ID, 3): [0.2000, 0.1422, 0.1368, 0.1865, 0.1405],
        ("2.326 kg", BS, 1): [0.0798, 0.0847, 0.0825, 0.0402, 0.0406],
        ("2.326 kg", BS, 3): [0.1464, 0.1541, 0.1542, 0.1614, 0.1586],
    }
    cells = {(c["controller"], c["trajectory_index"]): c for c in tables.rmse_cells(_definition("2.326 kg", ["2.326 kg"]), _rows(table_5_2_1))}
    published = {(ID, 1): (0.0595, 0.0157), (ID, 3): (0.1612, 0.0297), (BS, 1): (0.0656, 0.0231), (BS, 3): (0.1549, 0.0057)}
    for key, (mean, sd) in published.items():
        assert cells[key]["mean_mm"] == pytest.approx(mean, abs=6e-5)
        assert cells[key]["sd_mm"] == pytest.approx(sd, abs=1.5e-4)  # the thesis rounded its tests to 4 digits


def test_average_change_against_nominal_is_the_thesiss_reading_of_tables_5_2_2_and_5_2_4():
    means = {  # Tables 5.2.2 and 5.2.4: (scenario, controller, trajectory) -> mean RMSE
        ("horizontal", ID, 1): [0.0611], ("horizontal", ID, 3): [0.1241],
        ("horizontal", BS, 1): [0.0737], ("horizontal", BS, 3): [0.1359],
        ("2.326 kg", ID, 1): [0.0595], ("2.326 kg", ID, 3): [0.1612],
        ("2.326 kg", BS, 1): [0.0656], ("2.326 kg", BS, 3): [0.1549],
        ("vertical", ID, 1): [0.1636], ("vertical", ID, 3): [0.2971],
        ("vertical", BS, 1): [0.0970], ("vertical", BS, 3): [0.3547],
        ("1.106 kg", ID, 1): ["unstable"], ("1.106 kg", ID, 3): ["unstable"],
    }
    definition = _definition("horizontal", ["horizontal", "2.326 kg", "vertical", "1.106 kg"])
    result = tables.build(definition, _rows(means))
    average = {(m["scenario"], m["controller"]): m["change_pct"] for m in result["mean_change"]}
    # 5.2.1: "increased by 19% on average ... backstepping by only 5%"; 5.2.2: "149% ... 116%".
    assert round(average[("2.326 kg", ID)]) == 19
    assert round(average[("2.326 kg", BS)]) == 5
    assert round(average[("vertical", ID)]) == 149
    assert round(average[("vertical", BS)]) == 116
    assert average[("1.106 kg", ID)] is None  # unstable: no percentage
    assert {(u["scenario"], u["controller"]) for u in result["unstable"]} == {("1.106 kg", ID)}
    assert "unstable" in tables.format_text(result)


def test_each_cells_own_change_against_nominal_has_its_sign_and_size():
    """Cell by cell (not only the average): 2.326 kg, inverse dynamics, trajectory 1 is 0.0595
    against 0.0611 (−2.6 %), trajectory 3 is 0.1612 against 0.1241 (+29.9 %): one better, one worse."""
    means = {
        ("horizontal", ID, 1): [0.0611], ("horizontal", ID, 3): [0.1241],
        ("2.326 kg", ID, 1): [0.0595], ("2.326 kg", ID, 3): [0.1612],
    }
    result = tables.build(_definition("horizontal", ["horizontal", "2.326 kg"]), _rows(means))
    cells = {c["trajectory_index"]: c for c in result["change"] if c["scenario"] == "2.326 kg"}
    assert cells[1]["change_pct"] == pytest.approx(100 * (0.0595 / 0.0611 - 1)) and cells[1]["change_pct"] < 0
    assert cells[3]["change_pct"] == pytest.approx(100 * (0.1612 / 0.1241 - 1)) and cells[3]["change_pct"] > 0
    assert cells[1]["nominal_mm"] == pytest.approx(0.0611) and cells[1]["mean_mm"] == pytest.approx(0.0595)


def test_normalised_average_reproduces_table_5_3_6():
    means = {  # Tables 4.5.3, 5.3.4, 5.3.5 (trajectory 4 left out of the average, as in the thesis)
        ("3sd-t", ID, 1): [0.0611], ("3sd-t", ID, 2): [0.0716], ("3sd-t", ID, 3): [0.1241],
        ("3sd-t", BS, 1): [0.0737], ("3sd-t", BS, 2): [0.0971], ("3sd-t", BS, 3): [0.1359],
        ("sm-6", ID, 1): [0.0449], ("sm-6", ID, 2): [0.0822], ("sm-6", ID, 3): [0.1411], ("sm-6", ID, 4): ["unstable"],
        ("sm-6", BS, 1): [0.0554], ("sm-6", BS, 2): [0.0678], ("sm-6", BS, 3): [0.1090], ("sm-6", BS, 4): [0.2755],
        ("rm59104", ID, 1): [0.1236], ("rm59104", ID, 2): [0.0561], ("rm59104", ID, 3): [0.5662], ("rm59104", ID, 4): [0.5707],
        ("rm59104", BS, 1): [0.1155], ("rm59104", BS, 2): [0.0974], ("rm59104", BS, 3): [0.4505], ("rm59104", BS, 4): [0.4974],
    }
    strokes = {"3sd-t": 25.4, "sm-6": 9.525, "rm59104": 20.0}
    definition = _definition("3sd-t", list(strokes), average_trajectories=[1, 2, 3])
    result = tables.build(definition, _rows(means, strokes))
    norm = {(n["scenario"], n["controller"]): n for n in result["normalised"]}
    table_5_3_6 = {("3sd-t", ID): 0.2568, ("sm-6", ID): 0.7152, ("rm59104", ID): 0.9473,
                   ("3sd-t", BS): 0.3067, ("sm-6", BS): 0.6192, ("rm59104", BS): 0.8425}
    for key, published in table_5_3_6.items():
        assert norm[key]["thesis_style_mm"] == pytest.approx(published, abs=1.5e-4), key
    # The per-stroke mean orders the systems the same way.
    assert norm[("sm-6", BS)]["mean_rmse_per_stroke_pct"] < norm[("rm59104", BS)]["mean_rmse_per_stroke_pct"]
    # 5.3 (3): backstepping's normalised RMSE is 13.5 % below inverse dynamics' for system 1, 11.1 % for system 2.
    assert 100 * (1 - norm[("sm-6", BS)]["thesis_style_mm"] / norm[("sm-6", ID)]["thesis_style_mm"]) == pytest.approx(13.4, abs=0.2)
    assert 100 * (1 - norm[("rm59104", BS)]["thesis_style_mm"] / norm[("rm59104", ID)]["thesis_style_mm"]) == pytest.approx(11.1, abs=0.2)


def test_a_cell_with_some_unstable_repetitions_averages_the_stable_ones_and_says_so():
    rows = _rows({("a", BS, 1): [0.1, 0.3, "unstable"]})
    (cell,) = tables.rmse_cells(_definition("a", ["a"]), rows)
    assert cell["mean_mm"] == pytest.approx(0.2)
    assert (cell["stable"], cell["unstable"], cell["runs"]) == (2, 1, 3)
    assert "1 of 3 unstable" in tables.format_text(tables.build(_definition("a", ["a"]), rows))


def test_the_spread_over_a_grid_correlates_the_rmse_with_each_value():
    definition = parse({"name": "g", "grid": {"load.moving_mass": {"values": ["1 kg", "2 kg", "3 kg", "4 kg"], "applies": "plant"}}}, "g.yaml")
    rows = _rows({(f"m{m}", BS, 1): [0.01 * m] for m in (1, 2, 3, 4)} | {("m5", BS, 1): ["unstable"]})
    for row, mass in zip(rows, ["1 kg", "2 kg", "3 kg", "4 kg", "5 kg"]):
        row["param:load.moving_mass"] = mass
    (spread,) = tables.build(definition, rows)["spread"]
    assert (spread["runs"], spread["unstable"]) == (5, 1)
    assert spread["correlation"]["load.moving_mass"] == pytest.approx(1.0)
    assert (spread["min_mm"], spread["max_mm"]) == (pytest.approx(0.01), pytest.approx(0.04))


def test_a_status_that_differs_from_the_thesiss_is_flagged_both_ways():
    """The thesis's 1.106 kg cells are unstable: ours tracking there is a disagreement; a cell the rig
    tracked with one of ours unstable is one too; and both are listed on their own."""
    definition = _definition("1.532 kg", ["1.532 kg", "1.106 kg"], thesis={
        "source": "t", "rmse_mm": {"1.532 kg": {ID: [0.0611]}, "1.106 kg": {ID: ["unstable"], BS: ["unstable"]}},
        "sd_mm": {"1.532 kg": {ID: [0.0138]}}, "change_pct": {"1.106 kg": {ID: 12}}})
    rows = _rows({("1.532 kg", ID, 1): [0.05, "unstable", 0.05], ("1.106 kg", ID, 1): [0.04, 0.05, 0.06],
                  ("1.106 kg", BS, 1): ["unstable"] * 3})
    result = tables.build(definition, rows)
    cells = {(c["scenario"], c["controller"]): c for c in result["rmse"]}
    assert cells[("1.106 kg", ID)]["status_disagreement"] == "the thesis: unstable; ours: ok (3 of 3 runs)"
    assert cells[("1.532 kg", ID)]["status_disagreement"] == "the thesis: ok (0.0611 mm); ours: 1 of 3 runs unstable"
    assert cells[("1.106 kg", BS)]["status_disagreement"] is None  # both unstable: they agree
    assert cells[("1.532 kg", ID)]["thesis_sd_mm"] == 0.0138
    assert [(d["scenario"], d["controller"]) for d in result["status_disagreements"]] == [("1.532 kg", ID), ("1.106 kg", ID)]
    text = tables.format_text(result)
    assert "STATUS DIFFERS FROM THE THESIS in 2 cell(s)" in text and "0.0611 ± 0.0138" in text
    average = {(m["scenario"], m["controller"]): m for m in result["mean_change"]}
    assert average[("1.106 kg", ID)]["stated_change_pct"] == 12 and average[("1.106 kg", ID)]["thesis_change_pct"] is None


def test_the_thesiss_changes_print_beside_ours():
    definition = _definition("horizontal", ["horizontal", "vertical"], thesis={
        "source": "t", "rmse_mm": {"horizontal": {ID: [0.0611, 0.1241]}, "vertical": {ID: [0.1636, 0.2971]}},
        "change_pct": {"vertical": {ID: 149}}})
    rows = _rows({("horizontal", ID, 1): [0.05], ("horizontal", ID, 2): [0.10],  # positions in the study's list
                  ("vertical", ID, 1): [0.10], ("vertical", ID, 2): [0.20]})
    result = tables.build(definition, rows)
    average = result["mean_change"][0]
    assert average["change_pct"] == pytest.approx(100.0)
    assert average["thesis_change_pct"] == pytest.approx(100 * ((0.1636 + 0.2971) / (0.0611 + 0.1241) - 1))
    assert average["stated_change_pct"] == 149
    per_trajectory = {c["trajectory_index"]: c["thesis_change_pct"] for c in result["change"]}
    assert per_trajectory[1] == pytest.approx(100 * (0.1636 / 0.0611 - 1))
    change_block = next(b for b in tables.blocks(result) if b[0].startswith("Change"))
    assert change_block[1][-2:] == ["thesis change", "thesis states"]
    assert change_block[2][-1][-2:] == ["+149 %", "+149 %"]
