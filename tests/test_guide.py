"""Every command of docs/guide/ (its fenced ``sh`` blocks, in page order) runs, from a fresh
folder, on the shipped example recordings (examples/recordings/bench-1), and what the walk
identifies is the rig that made the recordings (examples/recordings/generate.py)."""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from pneumo_cli.profiles.loader import load_system

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "guide"
RECORDINGS = ROOT / "examples" / "recordings"
FENCE = re.compile(r"^```sh\n(.*?)^```", re.MULTILINE | re.DOTALL)


def guide_pages() -> list[Path]:
    return [GUIDE / "README.md", *sorted(p for p in GUIDE.glob("[0-9]-*.md"))]


def guide_commands() -> list[tuple[str, str]]:
    """(page, command) for every line of every ``sh`` block, continuation lines joined."""
    commands = []
    for page in guide_pages():
        for block in FENCE.findall(page.read_text(encoding="utf-8")):
            for line in block.replace("\\\n", " ").splitlines():
                line = line.strip()
                if line and not line.startswith("#"):
                    commands.append((page.name, line))
    return commands


def generator():
    spec = importlib.util.spec_from_file_location("generate_recordings", RECORDINGS / "generate.py")
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def test_the_guide_walks_the_recordings_and_names_files_that_exist():
    commands = guide_commands()
    pages = {page for page, _ in commands}
    assert {"1-calibrate.md", "2-identify.md", "3-validate.md"} <= pages
    verbs = " ".join(c for _, c in commands)
    for step in ("calibrate sensors", "identify valve --valve 1", "identify valve --valve 2", "identify valve --valve 3",
                 "identify valve --valve 4", "identify friction", "validate examples/", "--write", "profiles validate friction.yaml"):
        assert step in verbs, step
    for _, command in commands:
        for word in shlex.split(command):
            if word.startswith("examples/"):
                assert list(ROOT.glob(word)), f"{command}: {word} names no file"


def test_the_readme_names_files_that_exist():
    readme = (ROOT / "README.md").read_text(encoding="utf-8").replace("$R/", "examples/recordings/bench-1/")  # its R=...
    assert "examples/recordings/bench-1/valves/v2-*.csv" in readme
    named = re.findall(r"(examples/[\w./*-]+)", readme)
    assert named
    for word in named:
        assert list(ROOT.glob(word.rstrip("."))), word


def test_the_recordings_are_small_and_independent():
    size = sum(p.stat().st_size for p in RECORDINGS.rglob("*") if p.is_file())
    assert size < 4e6  # bytes, the whole set
    for source in (RECORDINGS / "generate.py", ROOT / "tests" / "synthetic_rig.py"):
        text = source.read_text(encoding="utf-8")
        assert "pneumo_cli" not in text and "pneumo_plugins" not in text  # not pneumo's plant


@pytest.mark.slow
def test_every_guide_command_runs_on_the_example_recordings(tmp_path):
    (tmp_path / "examples").symlink_to(ROOT / "examples", target_is_directory=True)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}", "COLUMNS": "100",
           "PNEUMO_PROFILE_PATH": str(tmp_path / "no-lab-profiles")}
    for page, command in guide_commands():
        result = subprocess.run(["bash", "-c", command], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
        assert result.returncode == 0, f"{page}: {command}\n{result.stdout[-2000:]}\n{result.stderr[-2000:]}"
        assert "Traceback" not in result.stderr
    # The walk's last overlay loads back as the rig, with what the recordings' rig really has.
    rig = generator().RIG
    system, _ = load_system(str(tmp_path / "friction.yaml"))
    assert system.name == "bench-1" and system.cylinder.bore_m == pytest.approx(rig.bore)
    f, truth = system.friction, rig.friction
    assert f.coulomb_N == pytest.approx(truth.coulomb, rel=0.1)
    assert f.static_N == pytest.approx(truth.static, rel=0.1)
    assert f.viscous_N_s_per_m == pytest.approx(truth.viscous, rel=0.15)
    assert f.stribeck_velocity_m_per_s == pytest.approx(truth.stribeck_velocity, rel=0.15)
    for valve, identified in enumerate(system.valves.as_list, 1):
        # the largest flow of the rig's own law: at 5 V, from the supply into P0 or from Ps out
        start = rig.atmosphere if valve in (1, 3) else rig.supply
        assert identified.max_flow_kg_per_s == pytest.approx(float(rig.true_flow(valve, [5.0], [start])[0]), rel=0.05)
    calibration = system.sensors.pressure_a
    assert calibration.gain_Pa_per_V == pytest.approx(rig.sensors.pa_gain, rel=0.01)
