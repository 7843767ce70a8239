"""``extends: BASE``: a small overlay on a base profile (shipped name or path), merged key by key."""

from __future__ import annotations

import pytest

from pneumo_cli.errors import ProfileError
from pneumo_cli.profiles.loader import load_system, load_trajectory, merge_overlay


def write(path, text):
    path.write_text(text, encoding="utf-8")
    return path


def test_overlay_changes_only_its_keys(tmp_path):
    base, _ = load_system("3sd-t")
    overlay = write(tmp_path / "heavy.yaml", "extends: 3sd-t\nname: heavy\nload:\n  moving_mass: 2.326 kg\n")
    system, source = load_system(str(overlay))
    assert source == str(overlay)
    assert system.name == "heavy"
    assert system.load.moving_mass_kg == pytest.approx(2.326)
    assert system.load.orientation == base.load.orientation  # a sibling key of the same mapping is kept
    assert system.cylinder == base.cylinder and system.valves == base.valves and system.friction == base.friction


def test_chain_of_paths_is_relative_to_each_file(tmp_path, monkeypatch):
    sub = tmp_path / "lab"
    sub.mkdir()
    write(sub / "heavy.yaml", "extends: 3sd-t\nload: {moving_mass: 2.0}\n")
    write(sub / "vertical.yaml", "extends: heavy.yaml\nload: {orientation: vertical}\n")
    monkeypatch.chdir(tmp_path)  # not the overlays' folder
    system, _ = load_system("lab/vertical.yaml")
    assert (system.load.moving_mass_kg, system.load.orientation) == (2.0, "vertical")


def test_overrides_apply_after_the_merge(tmp_path):
    overlay = write(tmp_path / "o.yaml", "extends: 3sd-t\nload: {moving_mass: 2.0}\n")
    system, _ = load_system(str(overlay), [("load.moving_mass", 3.0)])
    assert system.load.moving_mass_kg == 3.0


def test_trajectory_overlay(tmp_path):
    base, _ = load_trajectory("sine-1hz")
    overlay = write(tmp_path / "fast-sine.yaml", "extends: sine-1hz\nfrequency: 2 Hz\n")
    trajectory, _ = load_trajectory(str(overlay))
    assert trajectory.kind == base.kind
    assert trajectory.name == "fast-sine"


@pytest.mark.parametrize(
    "text, expected",
    [
        ("extends: 5\n", "extends: expected the name of a profile or a path"),
        ("extends: nope\n", "extends: 'nope': unknown system profile"),
        ("extends: missing.yaml\n", "extends: 'missing.yaml': no such file"),
        ("extends: self.yaml\n", "extends itself"),
    ],
)
def test_bad_extends_names_the_file_and_the_key(tmp_path, text, expected):
    path = write(tmp_path / "self.yaml", text)
    with pytest.raises(ProfileError) as info:
        load_system(str(path))
    assert str(info.value).startswith(f"{path}: ")
    assert expected in str(info.value)


def test_cycle_through_two_files(tmp_path):
    write(tmp_path / "a.yaml", "extends: b.yaml\n")
    write(tmp_path / "b.yaml", "extends: a.yaml\n")
    with pytest.raises(ProfileError, match="extends itself"):
        load_system(str(tmp_path / "a.yaml"))


def test_error_in_the_base_blames_the_overlay_key(tmp_path):
    path = write(tmp_path / "o.yaml", "extends: 3sd-t\nload: {moving_mass: -1}\n")
    with pytest.raises(ProfileError) as info:
        load_system(str(path))
    assert str(info.value).startswith(f"{path}: load.moving_mass: ")


def test_merge_replaces_lists_and_scalars_and_copies():
    base = {"a": {"x": 1, "y": [1, 2]}, "b": 1}
    merged = merge_overlay(base, {"a": {"y": [3]}, "b": {"z": 2}})
    assert merged == {"a": {"x": 1, "y": [3]}, "b": {"z": 2}}
    assert base == {"a": {"x": 1, "y": [1, 2]}, "b": 1}


def test_cli_runs_an_overlay(tmp_path):
    from typer.testing import CliRunner

    from pneumo_cli.cli.app import app

    overlay = write(tmp_path / "heavy.yaml", "extends: 3sd-t\nname: heavy\nload: {moving_mass: 2.326 kg}\n")
    result = CliRunner().invoke(app, ["profiles", "validate", str(overlay)])
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(app, ["sim", "--profile", str(overlay), "--ctrl", "backstepping", "--duration", "0.2",
                                      "--no-plots", "--json", "--out", str(tmp_path / "run")])
    assert result.exit_code == 0, result.output
    assert '"profile": "heavy"' in result.output


def test_an_overlay_without_a_name_is_named_after_its_file(tmp_path):
    overlay = write(tmp_path / "my-rig.yaml", "extends: 3sd-t\nload: {moving_mass: 2.0}\n")
    system, _ = load_system(str(overlay))
    assert system.name == "my-rig"
