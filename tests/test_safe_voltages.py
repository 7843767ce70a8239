"""The safe state's voltages come from the profile (loop.safe_state and each valve's maximum voltage)."""

from __future__ import annotations

import pytest

from pneumo_cli.build import build_backend
from pneumo_cli.profiles.loader import load_system


@pytest.mark.parametrize("mode, expected", [("vent", (0.0, 4.5, 0.0, 4.0)), ("hold", (0.0, 0.0, 0.0, 0.0))])
def test_sim_backend_applies_the_profile_safe_voltages(mode, expected):
    system, source = load_system("3sd-t", [
        ("loop.safe_state", mode), ("valves.v2.max_voltage", 4.5), ("valves.v4.max_voltage", 4.0),
    ])
    assert system.safe_voltages == expected
    backend = build_backend(system, 0.0127, None, source)
    backend.open()
    backend.command.u1 = backend.command.u2 = backend.command.u3 = backend.command.u4 = 3.3
    backend.safe()
    assert backend.command.as_tuple() == expected
    backend.close()
