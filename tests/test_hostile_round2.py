"""The second hostile round: expansion bombs, user text that looks like markup, outputs that
must not be replaced, and the guards each path must hold. Each case is refused in one line with
the documented exit code, and nothing the user did not name is replaced."""

from __future__ import annotations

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
