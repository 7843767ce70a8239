"""The thesis's kinds of tables, from a study's rows.

* **RMSE mean ± sd** per scenario × controller × trajectory (Tables 4.5.2, 5.2.1, 5.2.3, 5.3.4,
  5.3.5): over the repetitions that stayed stable, the sample standard deviation (n − 1, as the
  thesis's "Std. Dev." columns are); a cell where every repetition went unstable reads "unstable".
* **Change against the nominal scenario** in % (Tables 5.2.2, 5.2.4), trajectory by trajectory
  (matched by position, so systems with their own trajectories compare too), and on average: of
  the RMSE averaged over the trajectories, as the thesis's text reads its tables (+19 %, +5 %,
  +149 %, +116 % in 5.2.1-5.2.2).
* **RMSE normalised by stroke** averaged over trajectories (Table 5.3.6). Two numbers: the mean of
  RMSE/stroke in %, and the thesis's own figure, which is the *sum* of the mean RMSEs over the
  averaged trajectories scaled by (nominal stroke / stroke) — e.g. 3SD-T inverse dynamics
  0.0611 + 0.0716 + 0.1241 = 0.2568 mm, and SM-6 (0.0449 + 0.0822 + 0.1411) × 25.4 / 9.525 = 0.7152.
* **Unstable runs**, each with the reason the stated criterion gives.
"""

from __future__ import annotations

import math
import statistics
from typing import Any

from pneumo_cli.study.model import StudyDefinition
from pneumo_cli.units import format_number

OK = "ok"
#: Short controller names in the printed tables (the rows keep the full plugin names).
SHORT = {"inverse-dynamics": "ID", "backstepping": "BS", "pva": "PVA"}
LEGEND = "ID = inverse-dynamics (4.3), BS = backstepping (4.4), PVA = pva (4.2)"


def short(controller: str) -> str:
    return SHORT.get(controller, controller)


def _criterion() -> str:
    from pneumo_cli.metrics import CRITERION

    return CRITERION


def _cell_key(row: dict) -> tuple:
    return (row["scenario"], row["controller"], row.get("gain_set"), row["sensors"], row["trajectory_index"])


def _thesis_value(definition: StudyDefinition, scenario: str, controller: str, index: int, key: str = "rmse_mm"):
    if definition.thesis is None:
        return None
    values = getattr(definition.thesis, key).get(scenario, {}).get(controller)
    if values is None or index > len(values):
        return None
    return values[index - 1]


def status_disagreement(cell: dict) -> str | None:
    """Where the thesis's status and ours differ, why (the rig tracked and a run of ours went
    unstable, or the rig went unstable and ours tracked); None where they agree or the thesis is silent."""
    thesis = cell["thesis_mm"]
    if thesis is None or cell["runs"] == cell["errors"]:
        return None
    ours_unstable = cell["unstable"] > 0
    if thesis == "unstable" and not ours_unstable:
        return f"the thesis: unstable; ours: ok ({cell['stable']} of {cell['runs']} runs)"
    if thesis != "unstable" and ours_unstable:
        return f"the thesis: ok ({thesis:.4f} mm); ours: {cell['unstable']} of {cell['runs']} runs unstable"
    return None


def rmse_cells(definition: StudyDefinition, rows: list[dict]) -> list[dict]:
    cells: dict[tuple, list[dict]] = {}
    for row in rows:
        cells.setdefault(_cell_key(row), []).append(row)
    out = []
    for key, members in cells.items():
        scenario, controller, gain_set, sensors, index = key
        stable = [r["rmse_mm"] for r in members if r["status"] == OK and r["rmse_mm"] is not None]
        measured = [float(r["rmse_measured_mm"]) for r in members if r["status"] == OK and r.get("rmse_measured_mm") is not None]
        unstable_rmse = [r["rmse_mm"] for r in members if r["status"] not in (OK, "error") and r["rmse_mm"] is not None]
        unstable = sum(1 for r in members if r["status"] not in (OK, "error"))
        errors = sum(1 for r in members if r["status"] == "error")
        mean = statistics.fmean(stable) if stable else None
        sd = statistics.stdev(stable) if len(stable) > 1 else None
        cell = {
            "scenario": scenario, "controller": controller, "gain_set": gain_set, "sensors": sensors,
            "trajectory": members[0]["trajectory"], "trajectory_index": index,
            "runs": len(members), "stable": len(stable), "unstable": unstable, "errors": errors,
            "mean_mm": mean, "sd_mm": sd, "unstable_mean_mm": _mean(unstable_rmse), "stroke_mm": members[0].get("stroke_mm"),
            "measured_mean_mm": statistics.fmean(measured) if measured else None,
            "measured_sd_mm": statistics.stdev(measured) if len(measured) > 1 else None,
            "mean_force_N": _mean([r.get("mean_force_N") for r in members]),
            "thesis_mm": _thesis_value(definition, scenario, controller, index),
            "thesis_sd_mm": _thesis_value(definition, scenario, controller, index, "sd_mm"),
        }
        cell["status_disagreement"] = status_disagreement(cell)
        out.append(cell)
    return out


def _mean(values):
    values = [v for v in values if v is not None and math.isfinite(v)]
    return statistics.fmean(values) if values else None


def _nominal_of(definition: StudyDefinition, rows: list[dict]) -> str | None:
    if definition.nominal:
        return definition.nominal
    return None


def changes(definition: StudyDefinition, cells: list[dict]) -> list[dict]:
    nominal = _nominal_of(definition, cells)
    if nominal is None:
        return []
    reference = {(c["controller"], c["gain_set"], c["sensors"], c["trajectory_index"]): c
                 for c in cells if c["scenario"] == nominal}
    # A scenario with gains of its own (a system's tuned set) compares with the nominal's gains
    # where the nominal has one set per controller.
    loose: dict[tuple, list[dict]] = {}
    for c in cells:
        if c["scenario"] == nominal:
            loose.setdefault((c["controller"], c["sensors"], c["trajectory_index"]), []).append(c)
    out = []
    for c in cells:
        if c["scenario"] == nominal:
            continue
        ref = reference.get((c["controller"], c["gain_set"], c["sensors"], c["trajectory_index"]))
        if ref is None:
            candidates = loose.get((c["controller"], c["sensors"], c["trajectory_index"]), [])
            ref = candidates[0] if len(candidates) == 1 else None
        if ref is None:
            continue
        change = None
        if c["mean_mm"] is not None and ref["mean_mm"]:
            change = 100.0 * (c["mean_mm"] / ref["mean_mm"] - 1.0)
        thesis, thesis_nominal = _number_or_none(c["thesis_mm"]), _number_or_none(ref["thesis_mm"])
        out.append({
            "scenario": c["scenario"], "nominal": nominal, "controller": c["controller"], "gain_set": c["gain_set"],
            "nominal_gain_set": ref["gain_set"],
            "sensors": c["sensors"], "trajectory": c["trajectory"], "trajectory_index": c["trajectory_index"],
            "nominal_mm": ref["mean_mm"], "mean_mm": c["mean_mm"], "change_pct": change,
            "unstable": c["mean_mm"] is None,
            "thesis_nominal_mm": thesis_nominal, "thesis_mm": thesis,
            "thesis_change_pct": 100.0 * (thesis / thesis_nominal - 1.0) if thesis is not None and thesis_nominal else None,
            "thesis_unstable": c["thesis_mm"] == "unstable",
        })
    return out


def _number_or_none(value) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _average_change(values: list, nominal: list) -> float | None:
    if all(v is not None for v in values + nominal) and sum(nominal) > 0:
        return 100.0 * (sum(values) / sum(nominal) - 1.0)
    return None


def mean_changes(change_rows: list[dict], positions: list[int] | None = None,
                 definition: StudyDefinition | None = None) -> list[dict]:
    """The average change per scenario and controller: of the RMSE averaged over the trajectories,
    the thesis's reading ("increased by 19% on average": (0.0595 + 0.1612) / (0.0611 + 0.1241) − 1);
    beside ours the same of the thesis's means, and the change its text states."""
    groups: dict[tuple, list] = {}
    for c in change_rows:
        if positions is None or c["trajectory_index"] in positions:
            groups.setdefault((c["scenario"], c["controller"], c["gain_set"], c["sensors"]), []).append(c)
    stated = definition.thesis.change_pct if definition is not None and definition.thesis is not None else {}
    out = []
    for (scenario, controller, gain_set, sensors), members in groups.items():
        out.append({"scenario": scenario, "controller": controller, "gain_set": gain_set, "sensors": sensors,
                    "change_pct": _average_change([c["mean_mm"] for c in members], [c["nominal_mm"] for c in members]),
                    "thesis_change_pct": _average_change([c.get("thesis_mm") for c in members],
                                                         [c.get("thesis_nominal_mm") for c in members]),
                    "stated_change_pct": stated.get(scenario, {}).get(controller)})
    return out


def normalised(definition: StudyDefinition, cells: list[dict]) -> list[dict]:
    positions = definition.average_trajectories
    groups: dict[tuple, list[dict]] = {}
    for c in cells:
        if positions is None or c["trajectory_index"] in positions:
            groups.setdefault((c["scenario"], c["controller"], c["gain_set"], c["sensors"]), []).append(c)
    nominal = definition.nominal
    nominal_stroke = next((c["stroke_mm"] for c in cells if c["scenario"] == nominal and c["stroke_mm"]), None)
    out = []
    for (scenario, controller, gain_set, sensors), members in groups.items():
        members.sort(key=lambda c: c["trajectory_index"])
        stroke = members[0]["stroke_mm"]
        means = [c["mean_mm"] for c in members]
        complete = all(m is not None for m in means) and stroke
        reference_stroke = nominal_stroke or stroke
        out.append({
            "scenario": scenario, "controller": controller, "gain_set": gain_set, "sensors": sensors,
            "trajectories": [c["trajectory"] for c in members], "stroke_mm": stroke,
            "mean_rmse_per_stroke_pct": statistics.fmean(100.0 * m / stroke for m in means) if complete else None,
            "thesis_style_mm": sum(means) * reference_stroke / stroke if complete else None,
            "reference_stroke_mm": reference_stroke,
        })
    return out


def _number(value) -> float | None:
    """The number in a drawn value (``2.1 kg`` → 2.1), or None."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    try:
        return float(str(value).split()[0])
    except (ValueError, IndexError):
        return None


def spread(definition: StudyDefinition, rows: list[dict]) -> list[dict]:
    """Over a grid's or random study's scenarios: per controller × trajectory, how the RMSE spreads
    (mean ± sd, min, max, unstable count) and its correlation with each varied parameter."""
    if not definition.grid and definition.random is None:
        return []
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["controller"], row.get("gain_set"), row["sensors"], row["trajectory_index"]), []).append(row)
    out = []
    parameters = sorted({k[len("param:"):] for r in rows for k in r if k.startswith("param:")})
    for (controller, gain_set, sensors, index), members in groups.items():
        stable = [r for r in members if r["status"] == OK and r["rmse_mm"] is not None]
        values = [r["rmse_mm"] for r in stable]
        correlation = {}
        for name in parameters:
            drawn = [(_number(r.get(f"param:{name}")), r["rmse_mm"]) for r in stable]
            pairs = [(x, y) for x, y in drawn if x is not None]
            xs = [x for x, _ in pairs]
            if len(pairs) > 2 and len(set(xs)) > 1 and len({y for _, y in pairs}) > 1:
                correlation[name] = statistics.correlation(xs, [y for _, y in pairs])
        out.append({
            "controller": controller, "gain_set": gain_set, "sensors": sensors, "trajectory_index": index,
            "trajectory": members[0]["trajectory"], "runs": len(members),
            "unstable": sum(1 for r in members if r["status"] not in (OK, "error")),
            "mean_mm": statistics.fmean(values) if values else None,
            "sd_mm": statistics.stdev(values) if len(values) > 1 else None,
            "min_mm": min(values) if values else None, "max_mm": max(values) if values else None,
            "correlation": correlation,
        })
    return out


def build(definition: StudyDefinition, rows: list[dict]) -> dict[str, Any]:
    cells = rmse_cells(definition, rows)
    change_rows = changes(definition, cells)
    return {
        "study": definition.name,
        "description": definition.description,
        "thesis_source": definition.thesis.source if definition.thesis else None,
        "criterion": _criterion(),
        "runs": len(rows),
        "rmse": cells,
        "change": change_rows,
        "mean_change": mean_changes(change_rows, definition.average_trajectories, definition),
        "normalised": normalised(definition, cells),
        "average_positions": definition.average_trajectories,
        "spread": spread(definition, rows),
        "unstable": [
            {k: r.get(k) for k in ("scenario", "controller", "trajectory", "seed", "status", "reason", "folder")}
            for r in rows if r["status"] != OK
        ],
        "status_disagreements": [
            {k: c[k] for k in ("scenario", "controller", "gain_set", "sensors", "trajectory", "trajectory_index",
                               "status_disagreement")}
            for c in cells if c["status_disagreement"]
        ],
    }


# ---------------------------------------------------------------------------------------------
# Text: (title, header, rows) blocks shared by tables.txt and the CLI's rich tables.


def _pct(x, missing: str = "unstable") -> str:
    return missing if x is None else f"{x:+.0f} %"


def _rmse_text(c: dict) -> str:
    if c["mean_mm"] is None:
        if not c["unstable"]:
            return "error"
        return "unstable" + (f" ({c['unstable_mean_mm']:.3g})" if c["unstable_mean_mm"] is not None else "")
    text = format_number(c["mean_mm"], 4, fixed=True) + (f" ± {c['sd_mm']:.4f}" if c["sd_mm"] is not None else "")
    if c["unstable"]:
        text += f"  ({c['unstable']} of {c['runs']} unstable)"
    return text


def _thesis_text(v, sd=None) -> str:
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    return f"{v:.4f}" + (f" ± {sd:.4f}" if sd is not None else "")


def blocks(tables: dict, limit: int | None = None) -> list[tuple[str, list[str], list[list[str]]]]:
    """The tables as (title, header, rows) of text; ``limit`` cuts long per-run and per-scenario
    tables (the CLI's view of a large random study; tables.txt holds all)."""
    out = []
    cells = tables["rmse"]
    if cells:
        multi = len({(c["gain_set"], c["sensors"]) for c in cells}) > 1
        has_thesis = any(c["thesis_mm"] is not None for c in cells)
        has_measured = any(c.get("measured_mean_mm") is not None and c["measured_mean_mm"] != c["mean_mm"] for c in cells)
        header = ["scenario", "ctrl"] + (["gains · sensors"] if multi else []) + ["trajectory", "runs", "RMSE mm"]
        header += ["measured mm"] if has_measured else []
        header += ["thesis mm", "vs thesis"] if has_thesis else []
        header += ["mean force N"] if any(c["mean_force_N"] is not None for c in cells) else []
        body = []
        for c in cells:
            line = [c["scenario"], short(c["controller"])] + ([f"{c['gain_set']} · {c['sensors']}"] if multi else [])
            line += [c["trajectory"], str(c["runs"]), _rmse_text(c)]
            if has_measured:
                line.append(format_number(c.get("measured_mean_mm"), 4, fixed=True)
                            + (f" ± {c['measured_sd_mm']:.4f}" if c.get("measured_sd_mm") is not None else ""))
            if has_thesis:
                line += [_thesis_text(c["thesis_mm"], c.get("thesis_sd_mm")), "STATUS DIFFERS" if c.get("status_disagreement") else ""]
            if "mean force N" in header:
                line.append(format_number(c["mean_force_N"], 2, fixed=True))
            body.append(line)
        source = f" · thesis: {tables['thesis_source']}" if tables.get("thesis_source") else ""
        out.append((f"RMSE per scenario and trajectory, mean ± sd over the stable repetitions{source}", header, body))
    if tables["change"]:
        nominal = tables["change"][0]["nominal"]
        has_thesis = any(c.get("thesis_mm") is not None or c.get("thesis_unstable") for c in tables["change"])
        header = ["scenario", "ctrl", "trajectory", f"{nominal} mm", "mm", "change"]
        header += ["thesis change", "thesis states"] if has_thesis else []

        def thesis_cells(change: float | None, unstable: bool = False, stated: float | None = None) -> list[str]:
            return [("unstable" if unstable else _pct(change, "—")), _pct(stated, "")] if has_thesis else []

        body = [[c["scenario"], short(c["controller"]), c["trajectory"], format_number(c["nominal_mm"], 4, fixed=True), format_number(c["mean_mm"], 4, fixed=True),
                 _pct(c["change_pct"])] + thesis_cells(c.get("thesis_change_pct"), c.get("thesis_unstable", False))
                for c in tables["change"]]
        positions = tables.get("average_positions")
        average = "average" + (f" {','.join(map(str, positions))}" if positions else "")
        body += [[m["scenario"], short(m["controller"]), average, "", "", _pct(m["change_pct"])]
                 + thesis_cells(m.get("thesis_change_pct"), False, m.get("stated_change_pct")) for m in tables["mean_change"]]
        out.append((f"Change against the nominal scenario ({nominal})", header, body))
    norm = tables["normalised"]
    if norm and len({n["stroke_mm"] for n in norm}) > 1:
        header = ["scenario", "ctrl", "stroke mm", "mean RMSE/stroke %", "thesis-style mm"]
        body = [[n["scenario"], short(n["controller"]), f"{n['stroke_mm']:g}", format_number(n["mean_rmse_per_stroke_pct"], 3, fixed=True),
                 format_number(n["thesis_style_mm"], 4, fixed=True)] for n in norm]
        ref = norm[0]["reference_stroke_mm"]
        positions = tables.get("average_positions")
        which = "trajectories " + ", ".join(map(str, positions)) if positions else "every trajectory"
        out.append((f"RMSE normalised by stroke over {which} (thesis-style, Table 5.3.6: "
                    f"sum of the mean RMSEs × {ref:g} mm / stroke)", header, body))
    if tables.get("spread"):
        names = sorted({k for sp in tables["spread"] for k in sp["correlation"]})
        header = ["ctrl", "trajectory", "runs", "unstable", "RMSE mm", "min mm", "max mm"] + [f"r({n})" for n in names]
        body = [[short(sp["controller"]), sp["trajectory"], str(sp["runs"]), str(sp["unstable"]),
                 format_number(sp["mean_mm"], 4, fixed=True) + (f" ± {sp['sd_mm']:.4f}" if sp["sd_mm"] is not None else ""),
                 format_number(sp["min_mm"], 4, fixed=True), format_number(sp["max_mm"], 4, fixed=True)]
                + [("—" if n not in sp["correlation"] else f"{sp['correlation'][n]:+.2f}") for n in names]
                for sp in tables["spread"]]
        out.append(("Spread over the varied values (r: correlation of the RMSE with each value)", header, body))
    if tables.get("status_disagreements"):
        header = ["scenario", "ctrl", "trajectory", "why"]
        body = [[d["scenario"], short(d["controller"]), str(d["trajectory"]), d["status_disagreement"]]
                for d in tables["status_disagreements"]]
        out.append((f"STATUS DIFFERS FROM THE THESIS in {len(body)} cell(s)", header, body))
    if tables["unstable"]:
        header = ["scenario", "ctrl", "trajectory", "seed", "reason"]
        body = [[u["scenario"], short(u["controller"]), str(u["trajectory"]), str(u["seed"]), u["reason"] or u["status"]]
                for u in tables["unstable"]]
        out.append((f"Unstable runs ({len(body)}; status {body[0] and tables['unstable'][0]['status']})", header, body))
    return _limited(out, limit)


def _limited(blocks_: list, limit: int | None) -> list:
    if limit is None:
        return blocks_
    out = []
    for title, header, body in blocks_:
        if len(body) > limit:
            body = body[:limit] + [[f"… {len(body) - limit} more in tables.txt"] + [""] * (len(header) - 1)]
        out.append((title, header, body))
    return out


def format_text(tables: dict, limit: int | None = None) -> str:
    lines = [f"study {tables['study']}: {tables['description']}", f"{tables['runs']} runs; status: {tables['criterion']}",
             LEGEND]
    for title, header, body in _limited(blocks(tables), limit):
        widths = [max(len(h), *(len(r[i]) for r in body)) if body else len(h) for i, h in enumerate(header)]
        lines += ["", title, "  ".join(h.ljust(w) for h, w in zip(header, widths))]
        lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in body]
    return "\n".join(lines)
