"""Plugin discovery through real entry-point metadata, and the installed example package."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pneumo_cli import registry
from pneumo_cli.errors import PluginError

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def fake_dist(tmp_path, monkeypatch):
    """A folder on sys.path holding a dist-info with entry points and the modules they name."""

    def make(entry_points: str, modules: dict[str, str]):
        info = tmp_path / "fakeplug-1.2.dist-info"
        info.mkdir()
        (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fakeplug\nVersion: 1.2\n")
        (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
        for name, source in modules.items():
            (tmp_path / f"{name}.py").write_text(textwrap.dedent(source))
        monkeypatch.syspath_prepend(str(tmp_path))
        registry.clear_cache()
        return tmp_path

    yield make
    registry.clear_cache()
    for name in ("fake_good", "fake_broken", "fake_old"):
        sys.modules.pop(name, None)


GOOD = '''
    from pydantic import BaseModel
    class Hold:
        """Hold still."""
        api_version = 1
        class Gains(BaseModel): pass
        class Settings(BaseModel): pass
        def __init__(self, *a): pass
        def reset(self): pass
        def step(self, t, r, e): pass
'''


def test_builtin_plugins_are_registered_by_entry_points():
    for kind, expected in {
        "controllers": {"open-loop", "pva", "inverse-dynamics", "backstepping"},
        "valve_models": {"bipolynomial", "sectional", "nozzle", "iso6358", "ideal"},
        "friction_models": {"stribeck", "lugre"},
        "backends": {"sim"},
        "trajectories": {"step", "ramp", "sine"},
    }.items():
        found = {p.name: p for p in registry.find(kind)}
        assert expected <= set(found), kind
        for name in expected:
            assert found[name].distribution == "pneumo"
            registry.load(kind, name)


def test_discovers_a_third_party_plugin(fake_dist):
    fake_dist("[pneumo.controllers]\nhold = fake_good:Hold\n", {"fake_good": GOOD})
    info = registry.info("controllers", "hold")
    assert info.distribution == "fakeplug" and info.version == "1.2"
    assert registry.load("controllers", "hold").__name__ == "Hold"


def test_broken_plugin_is_reported_with_dist_and_name(fake_dist):
    fake_dist("[pneumo.controllers]\nbroken = fake_broken:Nope\n", {"fake_broken": "raise RuntimeError('boom')\n"})
    cls, error = registry.try_load("controllers", "broken")
    assert cls is None
    assert error.startswith("fakeplug[broken]: cannot load fake_broken:Nope: RuntimeError: boom")


def test_plugin_for_another_interface_version_is_refused(fake_dist):
    fake_dist("[pneumo.controllers]\nold = fake_old:Hold\n", {"fake_old": GOOD.replace("api_version = 1", "api_version = 0")})
    with pytest.raises(PluginError, match=r"fakeplug\[old\]: built for pneumo.controllers interface version 0"):
        registry.load("controllers", "old")


def test_plugin_missing_a_method_is_refused(fake_dist):
    fake_dist("[pneumo.controllers]\nhalf = fake_good:Hold\n", {"fake_good": GOOD.replace("def step(self, t, r, e): pass", "")})
    with pytest.raises(PluginError, match=r"missing method step\(\)"):
        registry.load("controllers", "half")


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(PluginError, match=r"unknown controller 'nope'; known: .*backstepping"):
        registry.load("controllers", "nope")


def test_example_plugin_package_installs_lists_and_runs(tmp_path):
    """Install examples/pneumo-example-plugin into a private target and use it from the CLI."""
    target = tmp_path / "site"
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(target),
         str(ROOT / "examples" / "pneumo-example-plugin")],
        capture_output=True, text=True, timeout=300,
    )
    assert install.returncode == 0, install.stderr
    env = {**__import__("os").environ, "PYTHONPATH": str(target), "COLUMNS": "250"}
    listed = subprocess.run([sys.executable, "-m", "pneumo_cli", "plugins", "list"], capture_output=True, text=True, env=env, timeout=120)
    assert listed.returncode == 0, listed.stderr
    assert "example-pd" in listed.stdout and "pneumo-example-plugin" in listed.stdout
    ran = subprocess.run(
        [sys.executable, "-m", "pneumo_cli", "sim", "--ctrl", "example-pd", "--traj",
         str(ROOT / "examples" / "pneumo-example-plugin" / "trapezoid.yaml"), "--no-plots", "--json", "--out", str(tmp_path / "run")],
        capture_output=True, text=True, env=env, timeout=120,
    )
    assert ran.returncode == 0, ran.stderr
    import json

    metrics = json.loads(ran.stdout)
    assert metrics["controller"] == "example-pd" and metrics["ticks"] == 2000
    assert metrics["sse_mm"] is not None and metrics["sse_mm"] < 1.0


def test_a_plain_install_runs_from_anywhere(tmp_path):
    """`pip install .` (not editable): the package, its plugins and its profiles are all installed."""
    import shutil

    # Build from a clean copy: an in-tree build/ folder would keep files a wrong package list drops.
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "runs", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis"))
    target = tmp_path / "site"
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(target), str(source)],
        capture_output=True, text=True, timeout=300,
    )
    assert install.returncode == 0, install.stderr
    assert (target / "pneumo_profiles" / "systems" / "3sd-t.yaml").is_file()
    assert not (target / "plugins").exists(), "no top-level module called plugins in site-packages"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # -S: no site processing, so the development checkout's editable-install hook cannot stand in
    # for a missing file; the dependencies come from site-packages on the path like any others.
    import sysconfig

    site_packages = sysconfig.get_paths()["purelib"]
    env = {**__import__("os").environ, "PYTHONPATH": os.pathsep.join([str(target), site_packages])}
    ran = subprocess.run(
        [sys.executable, "-S", "-c", "import sys, pneumo_cli, runpy; assert pneumo_cli.__file__.startswith(%r), pneumo_cli.__file__; "
         "sys.argv = ['pneumo', 'sim', '--ctrl', 'backstepping', '--duration', '0.3', '--no-plots', '--json', '--out', 'run']; "
         "runpy.run_module('pneumo_cli', run_name='__main__')" % str(target)],
        capture_output=True, text=True, env=env, cwd=elsewhere, timeout=120,
    )
    assert ran.returncode == 0, ran.stderr
    import json

    assert json.loads(ran.stdout)["ticks"] == 300


def test_two_distributions_claiming_one_name_are_reported_not_resolved(fake_dist, tmp_path):
    fake_dist("[pneumo.controllers]\nhold = fake_good:Hold\n", {"fake_good": GOOD})
    other = tmp_path / "otherplug-3.0.dist-info"
    other.mkdir()
    (other / "METADATA").write_text("Metadata-Version: 2.1\nName: otherplug\nVersion: 3.0\n")
    (other / "entry_points.txt").write_text("[pneumo.controllers]\nhold = fake_good:Hold\n")
    registry.clear_cache()
    assert [p.distribution for p in registry.find("controllers") if p.name == "hold"] == ["fakeplug", "otherplug"]
    with pytest.raises(PluginError, match=r"two controllers are called 'hold': fakeplug 1\.2 \(fake_good:Hold\) and otherplug 3\.0"):
        registry.load("controllers", "hold")
    assert registry.names("controllers").count("hold") == 1


def test_loading_goes_through_the_entry_point_object(fake_dist, monkeypatch):
    fake_dist("[pneumo.controllers]\nhold = fake_good:Hold\n", {"fake_good": GOOD})
    plugin = registry.info("controllers", "hold")
    calls = []
    original = type(plugin.entry_point).load

    def spy(self):
        calls.append(self.value)
        return original(self)

    monkeypatch.setattr(type(plugin.entry_point), "load", spy)
    registry.load("controllers", "hold")
    assert calls == ["fake_good:Hold"]


def test_the_checks_come_from_the_protocols():
    """Requirements are read from interfaces.py: adding a member there is enough to enforce it."""
    from pneumo_cli import interfaces

    needs = registry.requirements(interfaces.Backend)
    assert needs.schemas == ("Settings",)
    assert set(needs.methods) == {"open", "read", "write", "safe", "close"}
    assert needs.methods["write"] == 1 and needs.methods["read"] == 0
    assert "realtime_clock" in needs.instance_attributes
    static = registry.requirements(interfaces.StaticFriction)
    assert {"steady_force", "sliding_force"} <= set(static.methods) and "breakaway_force" in static.instance_attributes
    assert "dynamic" in static.class_attributes


def test_a_method_with_the_wrong_arity_is_refused(fake_dist):
    fake_dist("[pneumo.controllers]\nodd = fake_good:Hold\n", {"fake_good": GOOD.replace("def step(self, t, r, e)", "def step(self, t)")})
    with pytest.raises(PluginError, match=r"fakeplug\[odd\]: step\(\) must take 3 arguments besides self"):
        registry.load("controllers", "odd")


def test_a_static_friction_model_without_sliding_force_is_refused(fake_dist):
    fake_dist("[pneumo.friction_models]\nslip = fake_good:Slip\n", {"fake_good": '''
        from pydantic import BaseModel
        class Slip:
            """Coulomb only."""
            api_version = 1
            dynamic = False
            class Params(BaseModel): pass
            def __init__(self, friction, params): self.breakaway_force = 1.0
            def steady_force(self, v): return 0.0
    '''})
    with pytest.raises(PluginError, match=r"missing method sliding_force\(\) \(see StaticFriction"):
        registry.load("friction_models", "slip")


def test_a_built_plugin_missing_an_instance_member_is_a_one_line_profile_error(fake_dist):
    from pneumo_cli.build import build_friction
    from pneumo_cli.errors import ProfileError
    from pneumo_cli.profiles.loader import load_system

    fake_dist("[pneumo.friction_models]\nslip = fake_good:Slip\n", {"fake_good": '''
        from pydantic import BaseModel
        class Slip:
            """Coulomb only, but forgets its breakaway force."""
            api_version = 1
            dynamic = False
            class Params(BaseModel): pass
            def __init__(self, friction, params): pass
            def steady_force(self, v): return 0.0
            def sliding_force(self, v, direction): return 0.0
    '''})
    system, _ = load_system("3sd-t", [("friction.model", "slip")])
    with pytest.raises(ProfileError, match=r"friction\.model: friction model 'slip': the built Slip has no attribute breakaway_force"):
        build_friction(system)
