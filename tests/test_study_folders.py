"""A study's --out is claimed like a run folder: another study's folder, a run folder or any other
non-empty folder is refused (unless --overwrite), two studies at once into one folder are refused,
and --resume checks the study's fingerprint and every line of progress.jsonl."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pneumo_cli.errors import PneumoError
from pneumo_cli.study import parse, run_study
from pneumo_cli.study import runner


def _study(masses=("1.2 kg", "1.6 kg", "2.0 kg"), name="tiny"):
    return parse({"name": name, "controllers": ["pva"], "trajectories": ["step-20mm"], "duration": 0.2,
                  "grid": {"load.moving_mass": {"values": list(masses), "applies": "plant"}}}, "test_study_folders.py")


def _run(folder, study=None, **options):
    return run_study(study or _study(), out=folder, executor="serial", plots=False, **options)


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_another_studys_folder_is_refused_and_left_as_it_was(tmp_path):
    folder = tmp_path / "st"
    _run(folder)
    before = _snapshot(folder)
    with pytest.raises(PneumoError, match="holds a study already; add --resume to continue it, --overwrite"):
        _run(folder, _study(name="other"))
    assert _snapshot(folder) == before
    replaced = _run(folder, _study(("1.3 kg", "1.4 kg"), name="other"), overwrite=True)
    assert len(replaced.rows) == 2 and json.loads((folder / "study.json").read_text())["study"] == "other"
    assert len((folder / "progress.jsonl").read_text().splitlines()) == 2


def test_a_run_folder_or_any_other_folder_is_refused(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text("{}")
    with pytest.raises(PneumoError, match=f"--out {run}: a run folder; choose a new folder, or add --overwrite"):
        _run(run)
    assert sorted(p.name for p in run.iterdir()) == ["metrics.json"]
    _run(run, overwrite=True)
    assert not (run / "metrics.json").exists() and (run / "rows.csv").is_file()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("keep me")
    with pytest.raises(PneumoError, match="not empty and not a study folder"):
        _run(mine)
    with pytest.raises(PneumoError, match="not a pneumo study or run folder; refusing to empty it"):
        _run(mine, overwrite=True)
    assert (mine / "thesis.tex").read_text() == "keep me" and sorted(p.name for p in mine.iterdir()) == ["thesis.tex"]


def test_a_second_study_into_a_folder_in_use_is_refused(tmp_path):
    folder = tmp_path / "st"
    folder.mkdir()
    held = runner._StudyClaim(folder)  # what a live study holds while it runs
    try:
        with pytest.raises(PneumoError, match="in use by another pneumo process"):
            _run(folder)
        with pytest.raises(PneumoError, match="in use by another pneumo process"):
            runner._StudyClaim(folder)
    finally:
        held.release()
    assert len(_run(folder).rows) == 3  # released: free again
    assert not (folder / ".pneumo.lock").exists()


def test_resume_of_another_definition_is_refused_by_its_fingerprint(tmp_path):
    folder = tmp_path / "st"
    _run(folder)
    other = parse({**_study().model_dump(mode="json"), "average_trajectories": [1]}, "edited.yaml")
    with pytest.raises(PneumoError, match=r"holds study 'tiny' as defined then, not this definition \(fingerprint"):
        _run(folder, other, resume=True)
    assert len(_run(folder, resume=True).rows) == 3  # the same definition resumes



@pytest.mark.parametrize("bad, what", [
    ("this is not json", "not JSON"),
    ("[1, 2]", "a JSON list, expected an object"),
    ('{"status": "ok", "metrics": {}}', "no run key"),
    ('{"key": "s999-nowhere", "status": "ok", "metrics": {}}', "run 's999-nowhere' is not one of this study's runs"),
    ("KEY_STATUS", "status 'fine', expected one of"),
    ("KEY_METRICS", '"metrics" is not a mapping'),
    ("", "an empty line"),
])
def test_a_bad_progress_line_is_one_error_naming_the_file_and_line(tmp_path, bad, what):
    folder = tmp_path / "st"
    _run(folder)
    progress = folder / "progress.jsonl"
    lines = progress.read_text().splitlines()
    first = json.loads(lines[0])
    if bad == "KEY_STATUS":
        bad = json.dumps({**first, "status": "fine"})
    elif bad == "KEY_METRICS":
        bad = json.dumps({**first, "metrics": [1]})
    progress.write_text("\n".join([lines[0], bad, *lines[1:]]) + "\n")
    with pytest.raises(PneumoError) as caught:
        _run(folder, resume=True)
    message = str(caught.value)
    assert message.startswith(f"--resume: {progress}: line 2: ") and what in message and "\n" not in message


def test_a_last_line_cut_short_by_a_kill_is_run_again(tmp_path):
    folder = tmp_path / "st"
    whole = _run(folder)
    progress = folder / "progress.jsonl"
    text = progress.read_text()
    progress.write_text(text[: text.rindex("\n", 0, len(text) - 1) + 1] + text.splitlines()[-1][:40])  # no newline
    again = _run(folder, resume=True)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    assert strip(again.rows) == strip(whole.rows)


def test_the_command_says_it_in_one_line(tmp_path):
    folder = tmp_path / "st"
    command = [sys.executable, "-m", "pneumo_cli", "study", "--ctrl", "pva", "--traj", "step-20mm", "--duration", "0.2",
               "--grid-plant", "load.moving_mass=1.2kg,1.6kg", "--executor", "serial", "--no-plots", "--out", str(folder)]
    assert subprocess.run(command, capture_output=True, text=True, timeout=300).returncode == 0
    with open(folder / "progress.jsonl", "a") as handle:
        handle.write('{"key": 3}\n')
    done = subprocess.run(command + ["--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [f"error: --resume: {folder / 'progress.jsonl'}: line 3: no run key "
                                                '("key": a string); the folder\'s progress was changed by hand or '
                                                "damaged: fix or remove that line, or start a new --out"]
    refused = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert refused.returncode == 1 and "holds a study already" in refused.stderr and "Traceback" not in refused.stderr
