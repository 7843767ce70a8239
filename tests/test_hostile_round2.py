"""The second hostile round: expansion bombs, user text that looks like markup, outputs that
must not be replaced, and the guards each path must hold. Each case is refused in one line with
the documented exit code, and nothing the user did not name is replaced."""

from __future__ import annotations

import os

import pytest

from pneumo_cli.exitcodes import ExitCode
from tests.test_hostile_inputs import one_line, pneumo

BAD = int(ExitCode.BAD_INPUT)


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def error_line(err: str) -> str:
    """The one error line of a command that also reported progress (``ran 9 runs in ...``)."""
    assert "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and err.rstrip().endswith(errors[0]), err
    return errors[0]


def _laughs(levels: int = 9) -> str:
    lines = ["name: lol", 'a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, levels + 1)]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("content,needle", [
    (_laughs(), "line 7: its aliases expand to more than 200000 values"),
    ("name: x\nbase: &b 1\n" + "".join(f"k{i}: *b\n" for i in range(1001)), "more than 1000 aliases"),
    ("name: &x [*x]\n", "alias *x refers to a node that contains it"),
])
def test_a_yaml_expansion_bomb_is_refused_before_it_is_composed(capsys, here, monkeypatch, content, needle):
    from pneumo_cli.profiles import loader

    def composed(*_args, **_kwargs):  # composing (expanding) the document is what hangs
        raise AssertionError("the document was composed before it was refused")

    monkeypatch.setattr(loader.yaml, "load", composed)
    (here / "bomb.yaml").write_text(content)
    code, _, err = pneumo(capsys, "profiles", "validate", "bomb.yaml")
    assert code == BAD
    line = one_line(err)
    assert "bomb.yaml" in line and needle in line, line


def test_a_few_aliases_still_load():
    from pneumo_cli.profiles.loader import parse_yaml

    data = parse_yaml("name: x\nbase: &b {a: 1, b: [1, 2]}\none: *b\ntwo: *b\n", "ok.yaml")
    assert data["one"] == data["two"] == {"a": 1, "b": [1, 2]}


def test_an_alias_bomb_in_a_set_value_is_refused(capsys, here):
    bomb = "[" + ",".join(["&a [1,1,1,1,1,1,1,1,1,1]"] + ["*a"] * 1001) + "]"
    code, _, err = pneumo(capsys, "sim", "--ctrl", "backstepping", "--no-plots", "--set", f"name={bomb}", "--out", "r")
    assert code == BAD and "more than 1000 aliases" in one_line(err)
    assert not (here / "r").exists()


# ------------------------------------------------------------------ user text is text


@pytest.mark.parametrize("name", ["[/]", "[bold]loud", "[red]x[/red] [link=http://x]y"])
def test_a_profile_name_that_looks_like_markup_is_printed_as_written(capsys, here, name):
    (here / "m.yaml").write_text(f'extends: 3sd-t\nname: "{name}"\n')
    code, out, err = pneumo(capsys, "profiles", "validate", "m.yaml")
    assert code == 0, err
    code, out, err = pneumo(capsys, "sim", "--profile", "m.yaml", "--ctrl", "backstepping", "--duration", "0.05",
                            "--no-plots", "--out", "r")
    assert code == 0, err
    assert f"{name} · backstepping" in out  # the title, literally: neither parsed nor swallowed
    code, out, err = pneumo(capsys, "log", "show", "r")
    assert code == 0, err
    assert name in out


def test_an_error_naming_user_text_keeps_it_literally(capsys, here):
    code, _, err = pneumo(capsys, "sim", "--ctrl", "[/]", "--out", "r")
    assert code == BAD and "--ctrl [/]: unknown controller '[/]'" in one_line(err)
    code, _, err = pneumo(capsys, "sim", "--ctrl", "backstepping", "--gain", "[bold]k1=3", "--out", "r")
    assert code == BAD and "no gain [bold]k1" in one_line(err)


def test_styling_is_not_taken_from_strings():
    """Every console has markup off: a string is text, styling is only ever a Text's style."""
    from pneumo_cli.cli import context

    for console in (context.console, context.err_console, context._alerts):
        with console.capture() as captured:
            console.print("[bold]x[/] [/]")
        assert captured.get().strip() == "[bold]x[/] [/]"


@pytest.mark.parametrize("args,needle", [
    (("--duration", "1e308"), "--duration: 1e+308 s is inf ticks of the 1000 Hz loop, more than the 1e+12 a run may hold"),
    (("--set", "cylinder.bore=1e400 mm"), "--set cylinder.bore=1e400 mm: expected a finite number"),
    (("--set", "sensors.noise.seed=-1"), "--set sensors.noise.seed=-1: Input should be greater than or equal to 0"),
])
def test_overflowing_numbers_and_negative_seeds_are_refused_in_one_line(capsys, here, args, needle):
    code, _, err = pneumo(capsys, "sim", "--ctrl", "backstepping", "--no-plots", *args, "--out", "r")
    assert code == BAD and needle in one_line(err)
    assert not (here / "r").exists()


def test_a_negative_study_seed_is_refused(capsys, here):
    (here / "s.yaml").write_text("name: s\nprofile: 3sd-t\ncontrollers: [backstepping]\nseed: -1\n")
    code, _, err = pneumo(capsys, "study", "s.yaml", "--out", "st")
    assert code == BAD and "s.yaml: seed: Input should be greater than or equal to 0, got -1" in one_line(err)
    code, _, err = pneumo(capsys, "study", "s.yaml", "--seed", "-2", "--out", "st")
    assert code == 2 and "--seed" in one_line(err)
    assert not (here / "st").exists()


def test_interactive_calibration_without_a_terminal_is_refused_at_once(tmp_path):
    import subprocess
    import sys

    for stdin in (subprocess.DEVNULL, "closed", "pipe"):
        extra = {"stdin": subprocess.DEVNULL} if stdin == subprocess.DEVNULL else (
            {"stdin": subprocess.PIPE} if stdin == "pipe" else {"preexec_fn": lambda: os.close(0)})
        proc = subprocess.Popen([sys.executable, "-m", "pneumo_cli", "calibrate", "sensors", "--backend", "sim", "--readings", "5",
                                 str(tmp_path / "t.csv")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "COLUMNS": "300"}, **extra)
        _, err = proc.communicate(input="0 MPa\n0.1 MPa\n\n" if stdin == "pipe" else None, timeout=120)
        assert proc.returncode == BAD, (stdin, err)
        line = one_line(err)
        assert "stdin is not one" in line and "pneumo calibrate sensors TABLE.csv" in line, line
        assert not (tmp_path / "t.csv").exists()


# ------------------------------------------------------------------ one writer for every output


@pytest.fixture(scope="module")
def a_run(tmp_path_factory):
    from tests.test_hostile_inputs import main  # noqa: F401  (the entry point, in this process)
    from pneumo_cli.cli.app import main as entry

    folder = tmp_path_factory.mktemp("run") / "run"
    try:
        entry(["sim", "--ctrl", "backstepping", "--duration", "0.3", "--no-plots", "--out", str(folder)])
    except SystemExit as exc:
        assert not exc.code
    return folder


def _outputs(run):
    """(command line writing OUTPUT, what it writes) for each user-named output file."""
    return [
        (("validate", str(run), "--plot", "{}"), "png"),
        (("log", "export", str(run), "--out", "{}"), "mat"),
        (("log", "compare", str(run), "--out", "{}"), "png"),
        (("identify", "valve", "--simulate", "--out", "{out}", "--write", "{}"), "yaml"),
    ]


def _expand(args, target, out):
    return [a.replace("{}", str(target)).replace("{out}", str(out)) for a in args]


@pytest.mark.parametrize("case", range(4))
def test_an_existing_file_is_replaced_only_with_overwrite_and_then_whole(capsys, here, a_run, case):
    args, kind = _outputs(a_run)[case]
    if kind == "png":
        target = here / "mine.png"
    else:
        target = here / f"mine.{kind}"
    target.write_bytes(b"mine")
    code, _, err = pneumo(capsys, *_expand(args, target, here / "sim-out"))
    assert code == BAD and f"{target}: exists; add --overwrite to replace it" in one_line(err)
    assert target.read_bytes() == b"mine"
    code, _, err = pneumo(capsys, *_expand(args, target, here / "sim-out-2"), "--overwrite")
    assert code == 0, err
    assert target.read_bytes() != b"mine" and target.stat().st_size > 100
    assert not [p for p in here.iterdir() if p.name.startswith(".")]  # no temporary left


def test_a_device_named_as_output_is_written_through_never_replaced(capsys, here, a_run):
    before = os.stat("/dev/null")
    for args, _ in _outputs(a_run):
        code, _, err = pneumo(capsys, *_expand(args, "/dev/null", here / f"sim-{len(os.listdir(here))}"))
        assert code == 0, (args, err)
        after = os.stat("/dev/null")
        assert (after.st_ino, after.st_rdev) == (before.st_ino, before.st_rdev), args  # still the device


def test_a_fifo_named_as_output_is_written_through(capsys, here, a_run):
    import threading

    fifo = here / "pipe.png"
    os.mkfifo(fifo)
    received = []
    reader = threading.Thread(target=lambda: received.append(open(fifo, "rb").read()))
    reader.start()
    code, _, err = pneumo(capsys, "validate", str(a_run), "--plot", str(fifo))
    reader.join(timeout=60)
    assert code == 0, err
    assert received and received[0][:4] == b"\x89PNG"
    import stat

    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_a_symlink_inside_a_folder_is_never_followed(capsys, here, a_run):
    import shutil

    run = here / "run"
    shutil.copytree(a_run, run)
    victim = here / "victim.txt"
    victim.write_text("precious")
    (run / "overview.png").symlink_to(victim)
    code, _, err = pneumo(capsys, "log", "plot", str(run))
    assert code == BAD
    line = one_line(err)
    assert "overview.png: a symbolic link" in line and "refusing to write through it" in line
    assert victim.read_text() == "precious" and (run / "overview.png").is_symlink()
    assert not (run / "position.png").exists()  # refused before anything was drawn


def _disk_full(monkeypatch):
    import errno

    from pneumo_cli import runfolder

    def full(_fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(runfolder.os, "fsync", full)


@pytest.mark.parametrize("args", [
    ("log", "plot", "{run}"),
    ("validate", "{run}", "--plot", "{here}/v.png"),
    ("log", "compare", "{run}", "--out", "{here}/c.png", "--html", "{here}/c.html"),
    ("identify", "valve", "--simulate", "--out", "{here}/sim", "--write", "{here}/w.yaml"),
])
def test_a_full_disk_is_one_line_naming_the_path_and_leaves_nothing(capsys, here, a_run, monkeypatch, args):
    import shutil

    run = here / "run"
    shutil.copytree(a_run, run)
    before = {p.name for p in run.iterdir()}
    expanded = [a.replace("{run}", str(run)).replace("{here}", str(here)) for a in args]
    if args[0] == "identify":
        from pneumo_cli.identify import writing

        real = writing.write_overlay

        def overlay_on_full_disk(*a, **k):  # the experiment's runs fit; the overlay does not
            _disk_full(monkeypatch)
            return real(*a, **k)

        monkeypatch.setattr(writing, "write_overlay", overlay_on_full_disk)
        from pneumo_cli import identify

        monkeypatch.setattr(identify, "write_overlay", overlay_on_full_disk)
    else:
        _disk_full(monkeypatch)
    code, _, err = pneumo(capsys, *expanded)
    assert code == BAD
    line = error_line(err)
    assert "No space left on device" in line and str(here) in line, line
    assert {p.name for p in run.iterdir()} == before  # no 0-byte PNG, no temporary
    leftovers = [p for p in here.iterdir() if p.name not in ("run", "sim")]
    assert leftovers == [], leftovers


# ------------------------------------------------------------------ the rig's default is safe


class GapClock:
    """A paced clock on which tick ``at`` is ``late_s`` late and every other tick on time."""

    realtime = True

    def __init__(self, at: int, late_s: float):
        self.at, self.late_s = at, late_s

    def start(self) -> None:
        pass

    def wait(self, k: int, period: float) -> float:
        return self.late_s if k == self.at else 0.0


def _run_with_clock(capsys, monkeypatch, clock, *extra):
    import json

    from pneumo_cli import session

    monkeypatch.setattr(session, "RealTimeClock", lambda: clock)
    code, out, err = pneumo(capsys, "run", "--backend", "sim", "--ctrl", "backstepping", "--duration", "0.5", "--json",
                            "--out", "r", *extra)
    return code, json.loads(out.splitlines()[-1]), err


def test_a_control_gap_over_the_default_stops_the_run_in_the_safe_state_with_exit_4(capsys, here, monkeypatch):
    code, metrics, err = _run_with_clock(capsys, monkeypatch, GapClock(at=200, late_s=0.05))
    assert code == int(ExitCode.REALTIME_LIMIT), err
    assert "a 51.0 ms gap with no control update (limit 20 ms, loop.missed_ticks.max_gap)" in one_line(err)
    assert metrics["safe_state"]["tick"] == metrics["ticks"] == 200  # stopped at the gap, not at the end
    assert metrics["longest_gap_ms"] == pytest.approx(51.0)


def test_a_gap_under_warn_runs_on_by_explicit_choice_and_still_exits_4(capsys, here, monkeypatch):
    code, metrics, err = _run_with_clock(capsys, monkeypatch, GapClock(at=200, late_s=0.05),
                                         "--set", "loop.missed_ticks.policy=warn", "--set", "loop.missed_ticks.max_rate=0.5")
    assert code == int(ExitCode.REALTIME_LIMIT), err
    assert "the run broke its real-time limits: a 51.0 ms gap" in one_line(err)
    assert metrics["ticks"] == 500 - 50 and metrics["stop_reason"] is None


def test_a_gap_within_the_limit_is_reported_and_the_run_completes(capsys, here, monkeypatch):
    code, metrics, err = _run_with_clock(capsys, monkeypatch, GapClock(at=200, late_s=0.0101),
                                         "--set", "loop.missed_ticks.max_rate=0.5")
    assert code == 0, err
    assert metrics["longest_gap_ms"] == pytest.approx(11.1) and metrics["missed_ticks"] == 11


def test_an_abort_on_consecutive_missed_ticks_exits_4(capsys, here, monkeypatch):
    code, metrics, err = _run_with_clock(capsys, monkeypatch, GapClock(at=100, late_s=0.0155),
                                         "--set", "loop.missed_ticks.max_consecutive=10")
    assert code == int(ExitCode.REALTIME_LIMIT), err
    assert "16 consecutive missed ticks (limit 10)" in one_line(err)
    assert metrics["safe_state"]["tick"] == 100


# ------------------------------------------------------------------ log and metrics always agree


def _interrupt_after(opcodes: int, exc_type=KeyboardInterrupt):
    """A trace function that raises ``exc_type`` at the ``opcodes``-th bytecode executed in the
    loop or the recorder: a signal handler's exception, at a moment chosen by the test (Python
    runs a signal's handler between two bytecodes, and only there)."""
    from pneumo_cli import executor, recorder

    files = {executor.__file__, recorder.__file__}
    left = [opcodes]

    def local(frame, event, arg):
        if event == "opcode":
            left[0] -= 1
            if left[0] == 0:
                raise exc_type()
        return local

    def calls(frame, event, arg):
        if frame.f_code.co_filename in files:
            frame.f_trace_opcodes = True
            frame.f_trace_lines = False
            return local
        return None

    return calls, left


def _lines(path) -> list[str]:
    text = path.read_text()
    assert text.endswith("\n")
    lines = text.splitlines()[1:]
    assert all(len(line.split(",")) == 24 for line in lines)  # every row whole
    return lines


def test_a_signal_at_any_moment_leaves_the_log_the_metrics_and_the_count_agreeing(tmp_path):
    import random
    import sys

    from pneumo_cli.executor import Budget, Terminated, run_loop
    from pneumo_cli.recorder import Recorder
    from tests.test_executor import PERIOD, Chain, Ctrl, FakeBackend, Traj

    def one_run(path, opcodes, exc_type=KeyboardInterrupt):
        fed = []
        rec = Recorder(path, flush_every=7, on_chunk=lambda table: fed.append(len(table)))
        trace, left = _interrupt_after(opcodes, exc_type)
        sys.settrace(trace)
        escaped = False
        try:
            result = run_loop(FakeBackend(), Chain(), Ctrl(), Traj(), rec, PERIOD, 40, Budget(1.0))
        except (KeyboardInterrupt, Terminated):  # raised outside the loop's own handlers
            escaped, result = True, None
        finally:
            sys.settrace(None)
        rec.close()
        return rec, result, fed, escaped, opcodes - left[0]

    rec, result, fed, escaped, total = one_run(tmp_path / "whole.csv", 10**9)
    assert result.ticks == 40 and len(_lines(tmp_path / "whole.csv")) == 40 and not escaped
    rng = random.Random(21)
    interrupted = 0
    for trial in range(400):
        path = tmp_path / f"log-{trial}.csv"
        at = rng.randint(1, total)
        rec, result, fed, escaped, _ = one_run(path, at, rng.choice([KeyboardInterrupt, Terminated]))
        lines = _lines(path)
        assert len(lines) == rec.count, (trial, at)  # every counted row on disk, once
        # The streaming metrics get each flushed chunk; a signal in the few bytecodes between a
        # listener's return and its mark may feed it one chunk twice (the tick count is not theirs).
        assert rec.count <= sum(fed) <= rec.count + 7, (trial, at)
        assert [float(line.split(",")[0]) for line in lines] == [pytest.approx(i * PERIOD) for i in range(len(lines))]
        if not escaped:
            assert result.ticks == len(lines), (trial, at)  # what metrics.json would count
            if result.interrupted:
                interrupted += 1
                assert result.safe_at_tick == result.ticks
    assert interrupted > 300  # most moments are inside the loop


def test_a_disk_that_fills_mid_run_is_a_safe_stop_with_the_metrics_printed(capsys, here, monkeypatch):
    import errno
    import json

    from pneumo_cli import recorder

    real_write = os.write
    writes, full = [0], [False]

    def filling(fd, data):
        writes[0] += 1
        if writes[0] > 3:  # the first flushes of the log fit; then the disk is full
            full[0] = True
        if full[0]:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    monkeypatch.setattr(recorder.os, "write", filling)
    from pneumo_cli import runfolder

    real_fsync = os.fsync

    def fsync(fd):  # once full, nothing else fits either (metrics.json)
        if full[0]:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_fsync(fd)

    monkeypatch.setattr(runfolder.os, "fsync", fsync)
    from pneumo_cli import session

    monkeypatch.setattr(session, "RealTimeClock", lambda: GapClock(at=-1, late_s=0.0))
    code, out, err = pneumo(capsys, "run", "--backend", "sim", "--ctrl", "backstepping", "--duration", "2", "--json",
                            "--out", "r")
    assert code == int(ExitCode.SAFE_STOP), err
    metrics = json.loads(out.splitlines()[-1])  # printed although metrics.json could not be written
    line = error_line(err)
    assert "log.csv: cannot write the tick log: No space left on device" in line and "metrics.json" in line, line
    assert metrics["ticks"] < 2000 and metrics["safe_state"]["tick"] == metrics["ticks"]
    import re

    on_disk = int(re.search(r"after (\d+) ticks", metrics["log_error"]).group(1))
    assert len(_lines(here / "r" / "log.csv")) == on_disk > 0  # the flushes that fit, whole
    assert not (here / "r" / "metrics.json").exists()


def test_log_show_says_when_the_metrics_belong_to_another_run(capsys, here, a_run):
    import json
    import shutil

    run = here / "run"
    shutil.copytree(a_run, run)
    code, out, err = pneumo(capsys, "log", "show", str(run))
    assert code == 0 and "another run" not in err
    metrics = json.loads((run / "metrics.json").read_text())
    (run / "metrics.json").write_text(json.dumps({**metrics, "ticks": metrics["ticks"] * 3}))
    code, out, err = pneumo(capsys, "log", "show", str(run))
    assert code == 0
    assert f"counts {metrics['ticks'] * 3} ticks but {run / 'log.csv'} holds {metrics['ticks']}: these metrics belong to another run" in err


# ------------------------------------------------------------------ values mean what they say; sizes up front


@pytest.mark.parametrize("flag,needle", [
    (("--grid-plant", "controllers.backstepping.gains.experiment.k1=10,20"),
     "--grid-plant controllers.backstepping.gains.experiment.k1=10,20: controllers.backstepping.gains.experiment.k1 is not a plant value"),
    (("--grid-plant", "loop.rate=500,2000"), "--grid-plant loop.rate=500,2000: loop.rate is not a plant value"),
    (("--plant", "loop.rate=500"), "--plant loop.rate=500: loop.rate is not a plant value"),
    (("--uniform-plant", "loop.rate=500,2000,Hz", "--samples", "2"), "--uniform-plant loop.rate=500,2000,Hz: loop.rate is not a plant value"),
])
def test_a_plant_only_flag_on_a_value_the_plant_does_not_use_is_refused(capsys, here, flag, needle):
    (here / "s.yaml").write_text("name: s\nprofile: 3sd-t\ncontrollers: [backstepping]\n")
    (here / "g.yaml").write_text("name: g\nprofile: 3sd-t\ngrid: {loop.rate: {values: [500, 2000], applies: plant}}\n")
    code, _, err = pneumo(capsys, "study", "g.yaml", "--out", "st")
    assert code == BAD and "g.yaml: grid: loop.rate is not a plant value (applies: plant)" in one_line(err)
    code, _, err = pneumo(capsys, "study", "s.yaml", *flag, "--out", "st")
    assert code == BAD and needle in one_line(err)
    assert not (here / "st").exists()


@pytest.mark.parametrize("extra,runs", [
    ("grid:\n  load.moving_mass: {values: [%s], applies: plant}\n  gas.temperature: {values: [%s]}\n"
     % (", ".join(f"{1 + i / 1000:.4f} kg" for i in range(1000)), ", ".join(f"{290 + i / 100:.2f} K" for i in range(1000))), "1e+06 runs"),
    ("random: {samples: 1000000000, parameters: {load.moving_mass: {uniform: [1, 2], unit: kg, applies: plant}}}\n", "1e+09 runs"),
])
def test_a_study_too_big_to_run_is_refused_up_front_with_its_size(capsys, here, monkeypatch, extra, runs):
    from pneumo_cli.study import plan

    def planned(*_a, **_k):
        raise AssertionError("the study was planned before it was refused")

    monkeypatch.setattr(plan, "scenarios", planned)
    (here / "s.yaml").write_text("name: s\nprofile: 3sd-t\ncontrollers: [backstepping]\n" + extra)
    code, _, err = pneumo(capsys, "study", "s.yaml", "--out", "st")
    line = one_line(err)
    assert code == BAD and f"{runs} planned" in line and "at most 100000" in line, line


@pytest.mark.parametrize("args,option", [
    (("study", "s.yaml", "--workers", "99999", "--out", "st"), "--workers"),
    (("study", "s.yaml", "--executor", "local:99999", "--out", "st"), "--executor local:99999"),
    (("tune", "gains", "--ctrl", "backstepping", "--workers", "99999", "--out", "t"), "--workers"),
    (("tune", "gains", "--ctrl", "backstepping", "--executor", "local:99999", "--out", "t"), "--executor local:99999"),
])
def test_more_workers_than_the_machine_can_run_are_refused_at_once(capsys, here, monkeypatch, args, option):
    from pneumo_cli import batch

    def started(*_a, **_k):
        raise AssertionError("a process pool was started")

    monkeypatch.setattr(batch.futures, "ProcessPoolExecutor", started)
    (here / "s.yaml").write_text("name: s\nprofile: 3sd-t\ncontrollers: [backstepping]\n")
    code, _, err = pneumo(capsys, *args)
    line = one_line(err)
    assert code == BAD and f"{option}: 99999 worker processes; this machine may run at most {batch.max_workers()}" in line
    assert sorted(p.name for p in here.iterdir()) == ["s.yaml"]


# ------------------------------------------------------------------ each guard on each path


def test_the_position_error_is_reference_minus_position_everywhere():
    import numpy as np

    from pneumo_cli import metrics, svgplot
    from pneumo_cli.recorder import COLUMNS
    from pneumo_cli.study.plots import SIGNALS

    t = np.linspace(0.0, 1.0, 11)
    log = {name: np.zeros_like(t) for name in COLUMNS}
    log["t"], log["y_ref"], log["y"] = t, np.full_like(t, 0.011), np.full_like(t, 0.010)
    log["y_true"] = log["y"].copy()
    assert np.allclose(metrics.position_error(log), 0.001)  # behind the reference: positive
    error_panel = svgplot.overview_panels(log)[1]
    assert np.allclose(error_panel.traces[0].values, 1.0)  # mm
    assert np.allclose(SIGNALS["e"][1](log), 1.0)


# ------------------------------------------------------------------ a tuning's checkpoint is checked line by line


def _checkpoint_plan():
    from pneumo_cli import tune

    return tune.plan_tuning(tune.TuneRequest(profile="3sd-t", ctrl="backstepping", trajectories=["step-20mm"],
                                             start_gain_set="simulation", sensors="observer", duration=0.3))


def _good_row(plan) -> dict:
    gains = [plan.start_gains[r.name] for r in plan.ranges]
    score = {"key": plan.cases[0].key, "status": "ok", "reason": "", "rmse_mm": 0.05, "max_error_mm": 0.1,
             "completed": 1.0, "stop_reason": None, "seconds": 0.1, "folder": None}
    return {"gains": gains, "score": score}


def _resume(tmp_path, plan, lines: list[str]):
    import json

    from pneumo_cli.tune.evaluation import CHECKPOINT, Evaluator, fingerprint

    folder = tmp_path / "t"
    folder.mkdir(exist_ok=True)
    (folder / CHECKPOINT).write_text("\n".join([json.dumps({"plan": fingerprint(plan)}), *lines]) + "\n")
    evaluator = Evaluator(plan, folder=folder)
    try:
        evaluator.open(resume=True)
    finally:
        evaluator.close()
    return evaluator


def test_a_well_formed_checkpoint_resumes_and_a_cut_last_line_is_dropped(tmp_path):
    import json

    plan = _checkpoint_plan()
    row = json.dumps(_good_row(plan))
    assert _resume(tmp_path, plan, [row]).resumed_runs == 1
    from pneumo_cli.tune.evaluation import CHECKPOINT

    evaluator = _resume(tmp_path, plan, [row])
    path = tmp_path / "t" / CHECKPOINT
    path.write_text(path.read_text() + row[:20])  # killed mid-line: no newline at the end
    from pneumo_cli.tune.evaluation import Evaluator

    evaluator = Evaluator(plan, folder=tmp_path / "t")
    evaluator.open(resume=True)
    evaluator.close()
    assert evaluator.resumed_runs == 1


@pytest.mark.parametrize("damage,needle", [
    (lambda row: '{"gains": [1, 2', "line 2: not a JSON record"),                     # truncated, not the last line
    (lambda row: row.replace('"rmse_mm": 0.05', '"rmse_mm": NaN'), "line 2: not a JSON record (NaN is not a number JSON allows)"),
    (lambda row: row.replace('"status": "ok"', '"status": "great"'), "line 2: score: 'great' is not a valid RunStatus"),
    (lambda row: row.replace('"rmse_mm": 0.05', '"rmse_mm": -3'), "line 2: score: rmse_mm = -3; expected a number ≥ 0"),
    (lambda row: row.replace('"completed": 1.0', '"completed": 7'), "line 2: score: completed = 7"),
    (lambda row: row.replace('"key": "', '"key": "forged-'), "is not one of this tuning's cases"),
    (lambda row: row.replace('"gains": [', '"gains": [1e9, '), "line 2: gains: expected 4 numbers"),
    (lambda row: '[1, 2, 3]', "line 2: expected {\"gains\": [...], \"score\": {...}}"),
])
def test_a_damaged_or_forged_checkpoint_is_refused_naming_file_and_line(tmp_path, damage, needle):
    import json

    from pneumo_cli.errors import PneumoError

    plan = _checkpoint_plan()
    good = json.dumps(_good_row(plan))
    with pytest.raises(PneumoError) as err:
        _resume(tmp_path, plan, [damage(good), good])
    message = str(err.value)
    assert "checkpoint.jsonl: line 2" in message and needle in message and "\n" not in message, message


def test_a_checkpoint_gain_outside_its_range_is_refused(tmp_path):
    import json

    from pneumo_cli.errors import PneumoError

    plan = _checkpoint_plan()
    row = _good_row(plan)
    row["gains"][0] = plan.ranges[0].hi * 10
    with pytest.raises(PneumoError, match=f"line 2: gains: {plan.ranges[0].name} = .* is outside its range"):
        _resume(tmp_path, plan, [json.dumps(row)])


def test_tune_json_never_holds_a_bare_nan(tmp_path):
    from pneumo_cli.tune import output

    class Result:
        folder = tmp_path

        def as_dict(self):
            return {"cost": float("nan"), "nested": [float("inf"), 1.0]}

    path = output.write_json(Result())  # type: ignore[arg-type]
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text and '"cost": null' in text


@pytest.mark.parametrize("columns,needle", [(5000, "line 1: 5000 columns"), (10**6, "a header longer than 64 kB")])
def test_an_absurd_header_is_refused_before_the_file_is_read(capsys, here, monkeypatch, columns, needle):
    from pathlib import Path

    header = ",".join(["t", *(f"c{i}" for i in range(columns - 1))]) + "\n"
    (here / "wide.csv").write_text(header + ",".join(["1"] * columns) + "\n")
    (here / "run").mkdir()
    (here / "run" / "log.csv").write_text(header + ",".join(["1"] * columns) + "\n")

    read_text = Path.read_text

    def whole(self, *a, **k):
        if self.suffix == ".csv":
            raise AssertionError("the whole recording was read before its header was checked")
        return read_text(self, *a, **k)

    monkeypatch.setattr(Path, "read_text", whole)
    for args in (("validate", "wide.csv"), ("log", "show", "run"), ("identify", "valve", "run")):
        code, _, err = pneumo(capsys, *args)
        assert code == BAD and needle in one_line(err), (args, err)
