"""Pydantic field types for quantities with units (see :mod:`pneumo_cli.units`).

Each is ``Annotated[float, <parser>]``, so type checkers see a float. Gauge pressures (``psig``,
``barg``) are made absolute with the atmospheric pressure passed in the validation context
(``{"atmosphere_Pa": ...}``, the profile's ``gas.atmospheric_pressure``; the loader passes it),
else the standard atmosphere.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BeforeValidator, ValidationInfo

from pneumo_cli import units


def _parser(dim: units.Dim) -> BeforeValidator:
    def parse(value: object, info: ValidationInfo) -> float:
        context = info.context if isinstance(info.context, dict) else {}
        return units.parse_quantity(value, dim, context.get("atmosphere_Pa", units.STANDARD_ATMOSPHERE_PA))

    parse.dimension = dim  # type: ignore[attr-defined]  # read by `pneumo plugins show`
    return BeforeValidator(parse)


def quantity(dim: units.Dim) -> Any:
    """A field type for a quantity of dimension ``dim`` (for dimensions without a name below)."""
    return Annotated[float, _parser(dim)]


Length = Annotated[float, _parser(units.LENGTH)]
Area = Annotated[float, _parser(units.AREA)]
Volume = Annotated[float, _parser(units.VOLUME)]
Mass = Annotated[float, _parser(units.MASS)]
Density = Annotated[float, _parser(units.DENSITY)]
Time = Annotated[float, _parser(units.TIME)]
Frequency = Annotated[float, _parser(units.FREQUENCY)]
Temperature = Annotated[float, _parser(units.TEMPERATURE)]
Voltage = Annotated[float, _parser(units.VOLTAGE)]
Velocity = Annotated[float, _parser(units.VELOCITY)]
Acceleration = Annotated[float, _parser(units.ACCELERATION)]
Force = Annotated[float, _parser(units.FORCE)]
Pressure = Annotated[float, _parser(units.PRESSURE)]
MassFlow = Annotated[float, _parser(units.MASS_FLOW)]
Damping = Annotated[float, _parser(units.DAMPING)]
Stiffness = Annotated[float, _parser(units.STIFFNESS)]
GasConstant = Annotated[float, _parser(units.SPECIFIC_GAS_CONSTANT)]
PressurePerVolt = Annotated[float, _parser(units.PRESSURE_PER_VOLT)]
LengthPerVolt = Annotated[float, _parser(units.LENGTH_PER_VOLT)]
SonicConductance = Annotated[float, _parser(units.SONIC_CONDUCTANCE)]
VoltPerMetre = Annotated[float, _parser((-1, 0, 0, 0, 1))]  # V/m
VoltSecondPerMetre = Annotated[float, _parser((-1, 0, 1, 0, 1))]  # V·s/m, i.e. V/(m/s)
VoltSecond2PerMetre = Annotated[float, _parser((-1, 0, 2, 0, 1))]  # V·s²/m, i.e. V/(m/s²)
Number = Annotated[float, _parser(units.DIMENSIONLESS)]
VoltPerSecond = Annotated[float, _parser((0, 0, -1, 0, 1))]  # V/s, a valve's slew rate
LeakConductance = Annotated[float, _parser((1, 0, 1, 0, 0))]  # kg/(s*Pa), a laminar leak
