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
