"""Hostile inputs and faults, as a user would try them: each ends in one line on stderr and the
documented exit code, with nothing replaced and nothing half-written left behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pneumo_cli.cli.app import main
from pneumo_cli.exitcodes import ExitCode

BAD, USAGE = int(ExitCode.BAD_INPUT), int(ExitCode.USAGE)


def pneumo(capsys, *args: str) -> tuple[int, str, str]:
    """Run the ``pneumo`` entry point in this process: (exit code, stdout, stderr)."""
    capsys.readouterr()
    try:
        main(list(args))
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("warning:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("error: "), lines[0]
    return lines[0]


def tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.is_symlink(), p.stat().st_size if p.exists() and p.is_file() else None)
            for p in sorted(folder.rglob("*"))}


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


SIM = ("sim", "--ctrl", "backstepping", "--no-plots")


@pytest.mark.parametrize("args,needle", [
    (("--out", ""), "--out '': expected a path"),
    (("--out", "."), "expected a path to a run folder"),
    (("--duration", "1e9", "--out", "r"), "the run's files would need about"),
    (("--duration", "0.0001", "--out", "r"), "less than one tick of the 1000 Hz loop"),
    (("--duration", "nan", "--out", "r"), "--duration: must be a positive number of seconds"),
    (("--gain", "k9=3", "--out", "r"), "--gain k9=3: backstepping has no gain k9 (its gains: k1, k2, k3, k4"),
    (("--gain", "k1", "--out", "r"), "--gain k1: expected NAME=VALUE, e.g. --gain k1=30"),
    (("--gain", "k1=abc", "--out", "r"), "--gain k1=abc: expected a number with a unit of frequency"),
    (("--set", "cylinder.bore=abc", "--out", "r"), "--set cylinder.bore=abc: expected a number with a unit of length"),
    (("--set", "load.moving_mass=1e-30", "--out", "r"), "1e-30 kg is outside the plausible range for a moving mass, 0.001 to 10000 kg"),
    (("--set", "gas.supply_pressure=1e12", "--out", "r"), "outside the plausible range for an absolute pressure, 1000 to 1e+08 Pa"),
    (("--set", "gas.temperature=1e-9", "--out", "r"), "outside the plausible range for a gas temperature, 100 to 1000 K"),
    (("--set", "loop.rate=1e9", "--out", "r"), "outside the plausible range for a loop rate, 1 to 100000 Hz"),
    (("--set", "backend.sim.substep=1e-9", "--out", "r"), "outside the plausible range for a plant sub-step"),
    (("--sensors", "psychic", "--out", "r"), "--sensors psychic: "),
])
def test_a_bad_run_request_is_one_line_and_leaves_nothing(capsys, here, args, needle):
    code, out, err = pneumo(capsys, *SIM, *args)
    assert code == BAD, err
    assert needle in one_line(err)
    assert list(here.iterdir()) == []  # no run folder, no runs/ root


def test_an_existing_run_folder_is_refused_unless_overwrite_and_then_emptied(capsys, here):
    code, _, err = pneumo(capsys, *SIM, "--duration", "0.05", "--out", "r")
    assert code == 0, err
    (here / "r" / "overview.png").write_bytes(b"a plot of the old run")
    before = tree(here)
    code, _, err = pneumo(capsys, *SIM, "--duration", "0.05", "--out", "r")
    assert code == BAD and "exists and is not empty" in one_line(err)
    assert tree(here) == before
    code, _, err = pneumo(capsys, *SIM, "--duration", "0.05", "--out", "r", "--overwrite")
    assert code == 0, err
    assert not (here / "r" / "overview.png").exists()  # no stale plot beside the new log
    (here / "f").write_text("a file")
    code, _, err = pneumo(capsys, *SIM, "--out", "f")
    assert code == BAD and "exists and is not a folder" in one_line(err)


def test_json_output_is_strict_and_names_the_whole_run_folder(capsys, here):
    deep = here / ("a-very-long-folder-name-" * 6) / "run"
    code, out, err = pneumo(capsys, "sim", "--ctrl", "open-loop", "--no-plots", "--duration", "0.05", "--json", "--out", str(deep))
    assert code == 0, err

    def refuse(name):
        raise AssertionError(f"{name} is not JSON")

    data = json.loads(out, parse_constant=refuse)
    assert data["run_folder"] == str(deep) and data["rmse_mm"] is None  # open loop: no tracking error
    json.loads((deep / "metrics.json").read_text(), parse_constant=refuse)
    code, out, err = pneumo(capsys, "sim", "--no-plots", "--duration", "0.05", "--out", str(deep.with_name("again")))
    assert code == 0 and f"run folder: {deep.with_name('again')}" in out  # whole, never cut with an ellipsis


@pytest.mark.parametrize("args", [("sim", "--bogus"), ("sim", "--duration", "abc"), ("log", "show"), ("nope",)])
def test_usage_errors_are_one_line_with_exit_2(capsys, args):
    code, _, err = pneumo(capsys, *args)
    assert code == USAGE
    assert "--help" in one_line(err)


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    from pneumo_cli.session import RunRequest, simulate

    folder = tmp_path_factory.mktemp("good") / "run"
    simulate(RunRequest(ctrl="backstepping", duration=0.3, plots=False, out=folder))
    return folder


def _bad_logs(root: Path, good: Path) -> dict[str, Path]:
    text = (good / "log.csv").read_text()
    lines = text.splitlines(keepends=True)
    cases = {
        "empty": b"",
        "garbage": bytes(range(256)) * 40,
        "wrong header": b"a,b,c\n1,2,3\n",
        "bad row": "".join(lines[:100] + [lines[100].replace(",", ",x", 1)] + lines[101:]).encode(),
        "nul bytes": b"\0" * 50_000,
    }
    folders = {}
    for name, content in cases.items():
        folder = root / name.replace(" ", "-")
        folder.mkdir()
        (folder / "log.csv").write_bytes(content)
        folders[name] = folder
    corrupt = root / "corrupt-metrics"
    corrupt.mkdir()
    (corrupt / "log.csv").write_text(text)
    (corrupt / "metrics.json").write_text('{"rmse_mm": 0.1,')
    folders["corrupt metrics"] = corrupt
    return folders


@pytest.mark.parametrize("command", [("log", "show"), ("log", "export"), ("log", "export", "-f", "csv"), ("log", "plot")])
def test_reading_a_bad_run_folder_is_one_line(capsys, tmp_path, good_run, command):
    for name, folder in _bad_logs(tmp_path, good_run).items():
        if name == "corrupt metrics" and command[1] in ("export", "plot"):
            continue  # neither needs the metrics
        before = tree(tmp_path)
        code, _, err = pneumo(capsys, *command, str(folder))
        assert code == BAD, (name, err)
        line = one_line(err)
        assert str(folder) in line, (name, line)
        assert tree(tmp_path) == before, name  # nothing written beside a bad log
        for p in tmp_path.iterdir():
            shutil_rm(p)
    # the malformed row is named by its line
    folders = _bad_logs(tmp_path, good_run)
    code, _, err = pneumo(capsys, *command, str(folders["bad row"]))
    assert "line 101" in one_line(err)


def shutil_rm(path: Path) -> None:
    import shutil

    shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()


def test_an_export_never_replaces_what_is_not_its_own(capsys, tmp_path, good_run):
    target = tmp_path / "real.mat"
    target.write_bytes(b"keep me")
    link = tmp_path / "link.mat"
    link.symlink_to(target)
    code, _, err = pneumo(capsys, "log", "export", str(good_run), "--out", str(link))
    assert code == BAD and "exists; add --overwrite" in one_line(err)
    assert target.read_bytes() == b"keep me"
    code, _, err = pneumo(capsys, "log", "export", str(good_run), "--out", str(link), "--overwrite")
    assert code == 0, err
    assert link.is_symlink() and target.read_bytes()[:6] == b"MATLAB"  # written through the link
    dangling = tmp_path / "dangling.mat"
    dangling.symlink_to(tmp_path / "nowhere" / "x.mat")
    code, _, err = pneumo(capsys, "log", "export", str(good_run), "--out", str(dangling))
    assert code == BAD and "does not exist" in one_line(err) and dangling.is_symlink()
    code, _, err = pneumo(capsys, "log", "export", str(good_run), "--out", "/dev/null")
    assert code == 0, err
    assert os.path.exists("/dev/null") and not Path("/dev/null").is_file()
    code, _, err = pneumo(capsys, "log", "export", str(good_run), "--out", str(good_run / "log.csv"), "-f", "csv", "--overwrite")
    assert code == BAD and "is the tick log itself" in one_line(err)


@pytest.mark.parametrize("content,needle", [
    ("a: " + "[" * 20000 + "]" * 20000 + "\n", "nesting"),
    ("a: " + "{b: " * 5000 + "1" + "}" * 5000 + "\n", "nested more than 32 levels deep"),
    ("name: x\n" + "".join(f"k{i}: [{','.join(['1'] * 50)}]\n" for i in range(2000)), "larger than the 100 kB a profile may be"),
])
def test_oversized_or_deep_yaml_is_refused_quickly(capsys, here, content, needle, monkeypatch):
    from pneumo_cli.profiles import loader

    def composed(*_args, **_kwargs):  # composing such a document is the slow part (19 s for the first)
        raise AssertionError("the document was composed before it was refused")

    monkeypatch.setattr(loader.yaml, "load", composed)
    (here / "p.yaml").write_text(content)
    code, _, err = pneumo(capsys, "sim", "--profile", "p.yaml", "--out", "r")
    assert code == BAD and needle in one_line(err)
    assert not (here / "r").exists()


def test_tune_and_identify_check_their_outputs_before_any_work(capsys, here, monkeypatch):
    from pneumo_cli import session
    from pneumo_cli.tune import evaluation

    def ran(*_args, **_kwargs):
        raise AssertionError("a simulation ran before the output was checked")

    monkeypatch.setattr(evaluation, "run_batch", ran)  # every tuning candidate goes through it
    monkeypatch.setattr(session, "execute", ran)  # every identification experiment goes through it
    (here / "used").mkdir()
    (here / "used" / "x").write_text("x")
    code, _, err = pneumo(capsys, "tune", "gains", "--ctrl", "backstepping", "--out", "used", "--budget", "2")
    assert code == BAD and "--out used: exists and is not empty" in one_line(err)
    code, _, err = pneumo(capsys, "identify", "valve", "--simulate", "--write", "used")
    assert code == BAD and "--write used: is a folder" in one_line(err)
    assert sorted(os.listdir(here)) == ["used"]


def test_a_replay_run_repeats_from_another_directory(capsys, here, good_run, monkeypatch):
    code, _, err = pneumo(capsys, "sim", "--ctrl", "backstepping", "--no-plots", "--backend", "replay", "--duration", "0.2",
                          "--set", f"backend.replay.run={os.path.relpath(good_run, here)}", "--out", "replayed")
    assert code == 0, err
    elsewhere = here / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    code, _, err = pneumo(capsys, "sim", "--profile", str(here / "replayed"), "--no-plots", "--out", "again")
    assert code == 0, err


# ------------------------------------------------------------------ real processes, real signals


def _env(**extra) -> dict:
    return {**os.environ, "COLUMNS": "80", "NO_COLOR": "1", **extra}


def test_sigterm_during_sim_is_a_safe_stop_with_metrics_and_exit_143(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "pneumo_cli", "sim", "--ctrl", "backstepping", "--duration", "600",
                             "--no-plots", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env())
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if (out / "log.csv").is_file() and (out / "log.csv").stat().st_size > 50_000:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM)" in one_line(err)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] == "SIGTERM" and metrics["safe_state"]["tick"] == metrics["ticks"] > 0
    assert not (out / ".pneumo.lock").exists()


def test_an_ascii_terminal_gets_ascii(tmp_path):
    result = subprocess.run([sys.executable, "-m", "pneumo_cli", "sim", "--ctrl", "backstepping", "--duration", "0.2",
                             "--no-plots", "--out", str(tmp_path / "run")], capture_output=True, env=_env(PYTHONIOENCODING="ascii"))
    assert result.returncode == 0, result.stderr
    result.stdout.decode("ascii")  # every byte ASCII
    assert b"us" in result.stdout and b"Traceback" not in result.stderr


def test_a_usage_error_is_one_line_from_the_real_entry_point(tmp_path):
    result = subprocess.run([sys.executable, "-m", "pneumo_cli", "sim", "--bogus"], capture_output=True, text=True, env=_env())
    assert result.returncode == USAGE
    assert "No such option: --bogus" in one_line(result.stderr)
