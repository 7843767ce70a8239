"""Gauge or absolute is never silent (issue 22): a supply or a pressure limit says which it is."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from pneumo_cli import units
from pneumo_cli.cli.app import app
from pneumo_cli.errors import ProfileError
from pneumo_cli.profiles.loader import load_system

runner = CliRunner()


@pytest.mark.parametrize("name", ["3sd-t", "sm-6", "rm59104"])
def test_the_shipped_profiles_keep_their_absolute_pressures(name):
    # The thesis's tables are reproduced on these numbers: 0.65 MPa supply, 0.7 MPa limit, absolute.
    system = load_system(name)[0]
    assert system.gas.supply_pressure_Pa == 0.65e6
    assert system.loop.pressure_limit_Pa == 0.7e6


@pytest.mark.parametrize("key", ["gas.supply_pressure", "loop.pressure_limit"])
@pytest.mark.parametrize("text, gauge, absolute", [("6 bar", "6 barg", "6 bara"), ("87 psi", "87 psig", "87 psia"),
                                                   ("600 kPa", "600 kPag", "600 kPaa"), ("0.6 MPa", "0.6 MPag", "0.6 MPaa")])
def test_a_bare_unit_on_a_supply_or_limit_is_refused_with_both_spellings(key, text, gauge, absolute):
    sets = [(key, text)] + ([("loop.pressure_limit", "2 MPaa")] if key == "gas.supply_pressure" else [])
    with pytest.raises(ProfileError) as err:
        load_system("3sd-t", sets)
    message = str(err.value)
    assert key in message and "does not say gauge or absolute" in message
    assert f"'{gauge}' (gauge" in message and f"'{absolute}' (absolute" in message


def test_the_refusal_gives_both_readings_in_numbers():
    with pytest.raises(units.UnitError, match=r"'6 barg' \(gauge, 7\.013 bar absolute\) or '6 bara' \(absolute, 4\.987 bar gauge\)"):
        units.parse_marked_pressure("6 bar")


def test_marked_spellings_read_as_they_say():
    atmosphere = 95e3  # a lab at altitude: gauge units add the profile's own atmosphere
    assert units.parse_marked_pressure("6 barg", atmosphere) == pytest.approx(6e5 + atmosphere)
    assert units.parse_marked_pressure("6 bara", atmosphere) == pytest.approx(6e5)
    assert units.parse_marked_pressure("0.65 MPaa", atmosphere) == pytest.approx(0.65e6)
    assert units.parse_marked_pressure("80 psig", atmosphere) == pytest.approx(80 * 6894.757293168361 + atmosphere)
    assert units.parse_marked_pressure("94.27 psia", atmosphere) == pytest.approx(94.27 * 6894.757293168361)
    assert units.parse_marked_pressure(650000.0, atmosphere) == 650000.0  # SI, as a resolved profile writes it
    system = load_system("3sd-t", [("gas.atmospheric_pressure", "95 kPa"), ("gas.supply_pressure", "6 barg"), ("loop.pressure_limit", "8 bara")])[0]
    assert system.gas.supply_pressure_Pa == pytest.approx(695e3)


def test_other_pressures_keep_their_plain_units():
    # A chamber's start pressure and the sensors' offsets are not gauge-natural: a bare unit stays as it was.
    system = load_system("3sd-t", [("initial.pressure_a", "0.3 MPa")])[0]
    assert system.initial.pressure_a_Pa == pytest.approx(0.3e6)


@pytest.mark.parametrize("text, expected, dim", [
    ("0.6 MPa(g)", "0.6 MPag", units.PRESSURE), ("6 bar gauge", "6 barg", units.PRESSURE), ("6 bar (abs)", "6 bara", units.PRESSURE),
    ("600000 Pa g", "600 kPag", units.PRESSURE), ("1.2 lbs", "1.2 lb", units.MASS), ("3 sec", "3 s", units.TIME), ("5 MM", "5 mm", units.LENGTH),
])
def test_misspelt_units_get_the_right_spelling_suggested(text, expected, dim):
    with pytest.raises(units.UnitError) as err:
        units.parse_quantity(text, dim)
    assert f"did you mean '{expected}'?" in str(err.value)
    assert "dimension m^" not in str(err.value)


def test_profiles_validate_prints_the_supply_and_limit_both_ways(tmp_path):
    rig = tmp_path / "bench-1.yaml"
    rig.write_text("extends: 3sd-t\nname: bench-1\ngas: {supply_pressure: 6 barg}\nloop: {pressure_limit: 7 barg}\n")
    result = runner.invoke(app, ["profiles", "validate", str(rig)])
    assert result.exit_code == 0, result.output
    assert "supply 7.013 bar absolute = 6 bar gauge; pressure limit 8.013 bar absolute = 7 bar gauge" in result.output


def test_a_limit_below_the_supply_says_both_readings(tmp_path):
    rig = tmp_path / "bench-1.yaml"
    rig.write_text("extends: 3sd-t\ngas: {supply_pressure: 6 barg}\n")
    result = runner.invoke(app, ["profiles", "validate", str(rig)])
    assert result.exit_code == 1
    assert "loop.pressure_limit (7 bar absolute = 5.987 bar gauge) is below the supply pressure (7.013 bar absolute = 6 bar gauge)" in result.output
