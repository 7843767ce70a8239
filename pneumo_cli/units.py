"""Quantities with units, parsed into SI floats.

A profile may write ``9.525 mm``, ``0.65 MPa``, ``5.52e-6 m^3``, ``5.68 N*s/m``, ``0.375 in``,
``80 psi`` or a bare number (taken as SI). Each field declares the dimension it expects; a unit of
another dimension is an error that names both.

Three kinds of unit carry an offset and so stand alone (never inside a compound such as
``psig/V``): temperatures ``°C``/``degC`` and ``°F``/``degF`` (to kelvin), and the gauge
pressures ``psig``, ``barg``, ``kPag``, ``MPag`` (to absolute, adding the atmospheric pressure
the caller passes: a profile's own ``gas.atmospheric_pressure``, else the standard atmosphere).

A small table is enough here: profiles use a few dozen units, and parsing must not cost the
start-up time of a general units library on every command.
"""

from __future__ import annotations

import functools
import math
import numbers
import re

# Dimension vectors: exponents of (m, kg, s, K, V).
Dim = tuple[int, int, int, int, int]

DIMENSIONLESS: Dim = (0, 0, 0, 0, 0)
LENGTH: Dim = (1, 0, 0, 0, 0)
AREA: Dim = (2, 0, 0, 0, 0)
VOLUME: Dim = (3, 0, 0, 0, 0)
MASS: Dim = (0, 1, 0, 0, 0)
TIME: Dim = (0, 0, 1, 0, 0)
FREQUENCY: Dim = (0, 0, -1, 0, 0)
TEMPERATURE: Dim = (0, 0, 0, 1, 0)
VOLTAGE: Dim = (0, 0, 0, 0, 1)
VELOCITY: Dim = (1, 0, -1, 0, 0)
ACCELERATION: Dim = (1, 0, -2, 0, 0)
FORCE: Dim = (1, 1, -2, 0, 0)
PRESSURE: Dim = (-1, 1, -2, 0, 0)
MASS_FLOW: Dim = (0, 1, -1, 0, 0)
DAMPING: Dim = (0, 1, -1, 0, 0)  # N*s/m == kg/s
STIFFNESS: Dim = (0, 1, -2, 0, 0)  # N/m
SPECIFIC_GAS_CONSTANT: Dim = (2, 0, -2, -1, 0)  # J/(kg*K)
PRESSURE_PER_VOLT: Dim = (-1, 1, -2, 0, -1)
LENGTH_PER_VOLT: Dim = (1, 0, 0, 0, -1)
SONIC_CONDUCTANCE: Dim = (4, -1, 1, 0, 0)  # m^3/(s*Pa)
DENSITY: Dim = (-3, 1, 0, 0, 0)

#: Pa: the standard atmosphere, the reference of gauge units when the caller gives none.
STANDARD_ATMOSPHERE_PA = 101_325.0

_DIM_NAMES = {
    DIMENSIONLESS: "dimensionless",
    LENGTH: "length (m)",
    AREA: "area (m^2)",
    VOLUME: "volume (m^3)",
    MASS: "mass (kg)",
    TIME: "time (s)",
    FREQUENCY: "frequency (Hz)",
    TEMPERATURE: "temperature (K)",
    VOLTAGE: "voltage (V)",
    VELOCITY: "velocity (m/s)",
    ACCELERATION: "acceleration (m/s^2)",
    FORCE: "force (N)",
    PRESSURE: "pressure (Pa)",
    MASS_FLOW: "mass flow (kg/s)",
    STIFFNESS: "stiffness (N/m)",
    SPECIFIC_GAS_CONSTANT: "specific gas constant (J/(kg*K))",
    PRESSURE_PER_VOLT: "pressure per volt (Pa/V)",
    LENGTH_PER_VOLT: "length per volt (m/V)",
    SONIC_CONDUCTANCE: "sonic conductance (m^3/(s*Pa))",
    DENSITY: "density (kg/m^3)",
}

_PREFIXES = {"G": 1e9, "M": 1e6, "k": 1e3, "c": 1e-2, "m": 1e-3, "u": 1e-6, "µ": 1e-6, "n": 1e-9, "d": 1e-1}

# Base symbols: (scale to SI, dimension). Prefixes apply to the symbols in _PREFIXABLE.
_BASE: dict[str, tuple[float, Dim]] = {
    "m": (1.0, LENGTH),
    "g": (1e-3, MASS),
    "s": (1.0, TIME),
    "K": (1.0, TEMPERATURE),
    "V": (1.0, VOLTAGE),
    "N": (1.0, FORCE),
    "Pa": (1.0, PRESSURE),
    "bar": (1e5, PRESSURE),
    "Hz": (1.0, FREQUENCY),
    "J": (1.0, (2, 1, -2, 0, 0)),
    "W": (1.0, (2, 1, -3, 0, 0)),
    "L": (1e-3, VOLUME),
    "l": (1e-3, VOLUME),
    "min": (60.0, TIME),
    "h": (3600.0, TIME),
    "rad": (1.0, DIMENSIONLESS),
    "deg": (math.pi / 180.0, DIMENSIONLESS),
    "percent": (0.01, DIMENSIONLESS),
    "%": (0.01, DIMENSIONLESS),
    "1": (1.0, DIMENSIONLESS),
    # US customary (exact definitions: 1 in = 25.4 mm, 1 lb = 0.45359237 kg, g0 = 9.80665 m/s²).
    "in": (0.0254, LENGTH),
    "inch": (0.0254, LENGTH),
    "ft": (0.3048, LENGTH),
    "lb": (0.45359237, MASS),
    "lbf": (0.45359237 * 9.80665, FORCE),
    "psi": (0.45359237 * 9.80665 / 0.0254**2, PRESSURE),
}

# Units with an offset: symbol → (scale, offset, dimension, offset is the atmosphere).
# value_SI = value · scale + offset (+ the atmospheric pressure for gauge units).
_OFFSET_UNITS: dict[str, tuple[float, float, Dim, bool]] = {
    "°C": (1.0, 273.15, TEMPERATURE, False),
    "degC": (1.0, 273.15, TEMPERATURE, False),
    "°F": (5.0 / 9.0, 273.15 - 32.0 * 5.0 / 9.0, TEMPERATURE, False),
    "degF": (5.0 / 9.0, 273.15 - 32.0 * 5.0 / 9.0, TEMPERATURE, False),
    "psig": (_BASE["psi"][0], 0.0, PRESSURE, True),
    "barg": (1e5, 0.0, PRESSURE, True),
    "kPag": (1e3, 0.0, PRESSURE, True),
    "MPag": (1e6, 0.0, PRESSURE, True),
}
_PREFIXABLE = {"m", "g", "s", "V", "N", "Pa", "Hz", "J", "W", "L", "l", "bar"}

_NUMBER = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")
_FACTOR = re.compile(r"^([A-Za-zµ%]+|1)(?:\^?([-+]?\d+))?$")


class UnitError(ValueError):
    """A quantity could not be parsed, or has the wrong dimension."""


def dimension_name(dim: Dim) -> str:
    return _DIM_NAMES.get(dim, "units of dimension m^%d kg^%d s^%d K^%d V^%d" % dim)


def format_number(value: object, digits: int | None = 4, unit: str = "", fixed: bool = False) -> str:
    """The project's one way to print a number for people: ``digits`` significant digits (or, with
    ``fixed``, digits after the point, trailing zeros kept), then `` unit`` if given; ``—`` for
    None, NaN and ±inf, so a missing metric never prints as a number. Non-numbers print as they are.

    ``digits=None`` prints a number in full, to echo a value someone typed: an int with every
    digit, a float as the shortest text that reads back as the same float (``repr``), NaN and
    ±inf as Python spells them (``nan``, ``inf``, ``-inf``); None is still ``—``."""
    if value is None or isinstance(value, bool):
        return "—" if value is None else str(value)
    if isinstance(value, numbers.Real):  # int, float, and numpy's scalars
        if digits is None:
            text = str(int(value)) if isinstance(value, numbers.Integral) else repr(float(value))
        else:
            number = float(value)
            if not math.isfinite(number):
                return "—"
            text = f"{number:.{digits}f}" if fixed else f"{number:.{digits}g}"
    else:
        text = str(value)
    return f"{text} {unit}" if unit else text


def si_unit(dim: Dim) -> str:
    """The SI unit of a dimension, as the profiles write it: ``Pa``, ``kg/s``, ``m^-1*V``."""
    name = _DIM_NAMES.get(dim)
    if name is not None and "(" in name:
        return name[name.index("(") + 1 : -1]
    if dim == DIMENSIONLESS:
        return "1"
    parts = [f"{symbol}^{power}" if power != 1 else symbol for symbol, power in zip(("m", "kg", "s", "K", "V"), dim) if power]
    return "*".join(parts)


def _symbol(symbol: str) -> tuple[float, Dim]:
    if symbol in _BASE:
        return _BASE[symbol]
    for prefix, scale in _PREFIXES.items():
        rest = symbol[len(prefix):]
        if symbol.startswith(prefix) and rest in _PREFIXABLE:
            base_scale, dim = _BASE[rest]
            return scale * base_scale, dim
    raise UnitError(f"unknown unit {symbol!r}")


@functools.lru_cache(maxsize=1024)  # pure, and a batch parses the same few units thousands of times
def parse_unit(text: str) -> tuple[float, Dim]:
    """Parse a unit expression such as ``N*s/m``, ``m^3``, ``J/(kg*K)`` into (scale, dimension)."""
    text = text.strip().replace("·", "*").replace(" ", "*")
    if not text:
        return 1.0, DIMENSIONLESS
    scale = 1.0
    dim = [0, 0, 0, 0, 0]
    # One level of parentheses after '/' is enough for the units profiles use: J/(kg*K).
    sign = 1
    tokens = re.split(r"([*/()])", text)
    group_sign: int | None = None
    pending_divide = False
    for token in tokens:
        if token in ("", "*"):
            continue
        if token == "/":
            pending_divide = True
            continue
        if token == "(":
            group_sign = -1 if pending_divide else 1
            pending_divide = False
            continue
        if token == ")":
            group_sign = None
            continue
        match = _FACTOR.match(token)
        if not match:
            raise UnitError(f"cannot read unit {text!r}")
        factor_scale, factor_dim = _symbol(match.group(1))
        power = int(match.group(2)) if match.group(2) else 1
        sign = group_sign if group_sign is not None else (-1 if pending_divide else 1)
        pending_divide = False
        scale *= factor_scale ** (sign * power)
        for i in range(5):
            dim[i] += factor_dim[i] * sign * power
    m, kg, s, K, V = dim
    return scale, (m, kg, s, K, V)


def parse_quantity(value: object, expected: Dim, atmosphere_Pa: float = STANDARD_ATMOSPHERE_PA) -> float:
    """Return ``value`` in SI units; bare numbers are taken as SI already. ``atmosphere_Pa`` is
    the reference of gauge pressure units (``psig``, ``barg``, ...)."""
    if isinstance(value, bool):
        raise UnitError(f"expected a {dimension_name(expected)} quantity, got a boolean")
    if isinstance(value, (int, float)):
        number = float(value)
    elif isinstance(value, str):
        match = _NUMBER.match(value)
        if not match:
            raise UnitError(f"expected a number with a unit of {dimension_name(expected)}, got {value!r}")
        number = float(match.group(1))
        unit_text = match.group(2)
        if unit_text in _OFFSET_UNITS:
            scale, offset, dim, gauge = _OFFSET_UNITS[unit_text]
            if dim != expected:
                raise UnitError(f"unit {unit_text!r} is {dimension_name(dim)}, expected {dimension_name(expected)}")
            number = number * scale + offset + (atmosphere_Pa if gauge else 0.0)
        elif unit_text:
            if any(symbol in re.split(r"[*/() ^\d]+", unit_text) for symbol in _OFFSET_UNITS):
                raise UnitError(f"unit {unit_text!r}: {', '.join(_OFFSET_UNITS)} have an offset and must stand alone")
            scale, dim = parse_unit(unit_text)
            if dim != expected:
                raise UnitError(
                    f"unit {unit_text!r} is {dimension_name(dim)}, expected {dimension_name(expected)}"
                )
            number *= scale
    elif value is None:
        raise UnitError(f"expected a {dimension_name(expected)} quantity, got nothing (null)")
    else:
        raise UnitError(f"expected a {dimension_name(expected)} quantity, got {type(value).__name__}")
    if not math.isfinite(number):
        raise UnitError(f"expected a finite number, got {value!r}")
    return number
