"""Pydantic field types for quantities with units (see :mod:`pneumo_cli.units`)."""

from __future__ import annotations

from typing import Annotated

from pydantic import BeforeValidator

from pneumo_cli import units


def quantity(dim: units.Dim):
    def parse(value: object) -> float:
        return units.parse_quantity(value, dim)

    return Annotated[float, BeforeValidator(parse)]


Length = quantity(units.LENGTH)
Volume = quantity(units.VOLUME)
Mass = quantity(units.MASS)
Time = quantity(units.TIME)
Frequency = quantity(units.FREQUENCY)
Temperature = quantity(units.TEMPERATURE)
Voltage = quantity(units.VOLTAGE)
Velocity = quantity(units.VELOCITY)
Acceleration = quantity(units.ACCELERATION)
Force = quantity(units.FORCE)
Pressure = quantity(units.PRESSURE)
MassFlow = quantity(units.MASS_FLOW)
Damping = quantity(units.DAMPING)
Stiffness = quantity(units.STIFFNESS)
GasConstant = quantity(units.SPECIFIC_GAS_CONSTANT)
PressurePerVolt = quantity(units.PRESSURE_PER_VOLT)
LengthPerVolt = quantity(units.LENGTH_PER_VOLT)
SonicConductance = quantity(units.SONIC_CONDUCTANCE)
Number = quantity(units.DIMENSIONLESS)
