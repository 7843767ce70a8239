"""The README's thesis tables are pinned to what `pneumo report thesis` prints.

The test runs the command end to end (``--json``, through the CLI) and parses the README's two
tables, so neither can drift from the other. Each README cell reads ``ours / thesis`` with ``!``
when flagged and ``osc.`` when the run is oscillating/diverged. Tolerance on *our* RMSE: a
stable run must match the README to its printed digits plus 2 % (the runs are deterministic;
the 2 % absorbs floating-point differences between machines); an oscillating run, whose RMSE is
sensitive to rounding, within 10 %. The thesis's number must match exactly to the printed digits,
and the flag and the status must be the same.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
ROWS = {"inverse dynamics": "inverse-dynamics", "backstepping": "backstepping"}
STABLE_TOLERANCE, OSCILLATING_TOLERANCE = 0.02, 0.10


def markdown_table(text: str, first_cell: str) -> tuple[list[str], list[list[str]]]:
    """(header cells, body rows) of the table whose header starts with ``first_cell``."""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and cells[0].startswith(first_cell):
            body = []
            for row in lines[i + 2:]:
                if not row.startswith("|"):
                    break
                body.append([c.strip() for c in row.strip().strip("|").split("|")])
            return cells, body
    raise AssertionError(f"README.md has no table starting with {first_cell!r}")


CELL = re.compile(r"^(?P<ours>[0-9.]+) / (?P<thesis>[0-9.]+)(?P<flag> !)?(?P<osc> osc\.)?$")


def parse_cell(cell: str) -> dict:
    match = CELL.match(cell)
    assert match, f"README cell {cell!r} is not 'ours / thesis [!] [osc.]'"
    return {
        "ours": match["ours"], "thesis": match["thesis"],
        "flagged": bool(match["flag"]) or bool(match["osc"]), "oscillating": bool(match["osc"]),
    }


def readme_cases() -> dict[str, dict]:
    text = README.read_text(encoding="utf-8")
    cases: dict[str, dict] = {}
    header, rows = markdown_table(text, "Table 4.4.1")
    for row in rows:
        ctrl = ROWS[row[0]]
        for traj, cell in zip(header[1:], row[1:]):
            cases[f"t441-{ctrl}-{traj}-real"] = parse_cell(cell)
    header, rows = markdown_table(text, "Table 5.4.2")
    for row in rows:
        name, valves = (part.strip() for part in row[0].split(","))
        ctrl, valves = ROWS[name], valves.split()[0]
        for freq, cell in zip(header[1:], row[1:]):
            hz = freq.split()[0]
            cases[f"t542-{ctrl}-sine-1hz-{hz}hz-{valves}"] = parse_cell(cell)
    return cases


def digits(text: str) -> float:
    """Half a unit of the last printed digit."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return 0.5 * 10.0 ** -decimals


def test_readme_tables_parse_into_every_case():
    cases = readme_cases()
    assert len(cases) == 8 + 16
    assert cases["t441-backstepping-step-20mm-real"] == {"ours": "0.0085", "thesis": "0.0079", "flagged": False,
                                                         "oscillating": False}


@pytest.mark.slow
def test_report_thesis_prints_the_readmes_tables(tmp_path):
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    result = subprocess.run([sys.executable, "-m", "pneumo_cli", "report", "thesis", "--json", "--out", str(tmp_path / "r")],
                            capture_output=True, text=True, env=env, timeout=900)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    printed = {c["case"]["key"]: c for c in report["cases"]}
    expected = readme_cases()
    assert set(printed) == set(expected), "the report's cases and the README's cells differ"
    problems = []
    for key, cell in expected.items():
        case = printed[key]
        ours, readme_ours = case["rmse_mm"], float(cell["ours"])
        tolerance = OSCILLATING_TOLERANCE if cell["oscillating"] else STABLE_TOLERANCE
        if ours is None or abs(ours - readme_ours) > digits(cell["ours"]) + tolerance * readme_ours:
            problems.append(f"{key}: RMSE {ours} mm, README {cell['ours']}")
        thesis = case["case"]["thesis_rmse_mm"]
        if abs(thesis - float(cell["thesis"])) > digits(cell["thesis"]) + 1e-12:
            problems.append(f"{key}: thesis {thesis} mm, README {cell['thesis']}")
        if case["flagged"] != cell["flagged"]:
            problems.append(f"{key}: flagged {case['flagged']}, README {'!' if cell['flagged'] else 'no flag'}")
        if (case["status"] != "ok") != cell["oscillating"]:
            problems.append(f"{key}: status {case['status']}, README {'osc.' if cell['oscillating'] else 'ok'}")
    assert not problems, "\n".join(problems)
    assert (tmp_path / "r" / "report.json").is_file()
