"""Quantities with units, parsed into SI floats.

A profile may write ``9.525 mm``, ``0.65 MPa``, ``5.52e-6 m^3``, ``5.68 N*s/m``, ``0.375 in``,
``80 psi`` or a bare number (taken as SI). Each field declares the dimension it expects; a unit of
another dimension is an error that names both.

Three kinds of unit carry an offset and so stand alone (never inside a compound such as
``psig/V``): temperatures ``°C``/``degC`` and ``°F``/``degF`` (to kelvin), and the gauge
pressures ``psig``, ``barg``, ``kPag``, ``MPag`` (to absolute, adding the atmospheric pressure
the caller passes: a profile's own ``gas.atmospheric_pressure``, else the standard atmosphere).

Absolute pressures may say so: ``psia``, ``bara``, ``kPaa``, ``MPaa`` (also standing alone). A
pressure that is naturally read as gauge (a supply, a pressure limit) must say which it is:
:func:`parse_marked_pressure` refuses a bare ``bar``/``psi``/``kPa``/``MPa`` there, naming the two
spellings to choose from. Common misspellings (``0.6 MPa(g)``, ``6 bar gauge``, ``lbs``) get the
right spelling suggested instead of a dimension error.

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
# Absolute pressures that say so: value_SI = value · scale (the same as the bare unit).
_ABSOLUTE_UNITS: dict[str, float] = {"psia": _BASE["psi"][0], "bara": 1e5, "kPaa": 1e3, "MPaa": 1e6}
# The bare pressure unit → its gauge and its absolute spelling.
_MARKED_SPELLINGS = {"psi": ("psig", "psia"), "bar": ("barg", "bara"), "kPa": ("kPag", "kPaa"), "MPa": ("MPag", "MPaa")}
_MARKED_LOOKUP = {name.lower(): name for name in _MARKED_SPELLINGS} | {"pa": "kPa"}
_MARKER = re.compile(r"^(psi|bar|kpa|mpa|pa)\s*[(\[]?\s*(g|gauge|gage|a|abs|absolute)\s*[)\]]?$", re.IGNORECASE)
# Spellings people type for a unit of the table.
_MISSPELLINGS = {"lbs": "lb", "lbm": "lb", "sec": "s", "secs": "s", "second": "s", "seconds": "s", "msec": "ms",
                 "mins": "min", "hr": "h", "hrs": "h", "inches": "in", "kgs": "kg", "deg C": "°C", "C": "°C", "F": "°F"}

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


def _suggestion(number_text: str, unit_text: str, fold_case: bool = True) -> str | None:
    """The spelling a misspelt unit most likely meant, as a whole quantity (``0.6 MPag``), or None."""
    marked = _MARKER.match(unit_text.strip())
    if marked:
        base = _MARKED_LOOKUP[marked.group(1).lower()]
        gauge = marked.group(2).lower() in ("g", "gauge", "gage")
        if marked.group(1).lower() == "pa":
            return f"{float(number_text) / 1e3:g} {_MARKED_SPELLINGS[base][0 if gauge else 1]}"
        return f"{number_text} {_MARKED_SPELLINGS[base][0 if gauge else 1]}"
    if unit_text in _MISSPELLINGS:
        return f"{number_text} {_MISSPELLINGS[unit_text]}"
    if not fold_case:
        return None
    folded = unit_text.lower()
    for known in (*_BASE, *_OFFSET_UNITS, *_ABSOLUTE_UNITS, "mm", "ms", "kg", "kPa", "MPa", "mbar", "kHz"):
        if known.lower() == folded and known != unit_text:
            return f"{number_text} {known}"
    return None


def _unit_error(number_text: str, unit_text: str, exc: UnitError, fold_case: bool) -> UnitError:
    suggestion = _suggestion(number_text, unit_text, fold_case)
    if suggestion is None:
        return exc
    return UnitError(f"cannot read unit {unit_text!r}; did you mean {suggestion!r}?")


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
        elif unit_text in _ABSOLUTE_UNITS:
            if expected != PRESSURE:
                raise UnitError(f"unit {unit_text!r} is {dimension_name(PRESSURE)}, expected {dimension_name(expected)}")
            number *= _ABSOLUTE_UNITS[unit_text]
        elif unit_text:
            if any(symbol in re.split(r"[*/() ^\d]+", unit_text) for symbol in _OFFSET_UNITS):
                raise UnitError(f"unit {unit_text!r}: {', '.join(_OFFSET_UNITS)} have an offset and must stand alone")
            try:
                scale, dim = parse_unit(unit_text)
            except UnitError as exc:  # an unknown unit: maybe a known one misspelt
                raise _unit_error(match.group(1), unit_text, exc, fold_case=True) from None
            if dim != expected:
                # A unit that parses to a dimension nobody means (`MPa(g)` is MPa times grams) is a
                # misspelling too; a real unit of another dimension is just the wrong one.
                raise _unit_error(match.group(1), unit_text, UnitError(
                    f"unit {unit_text!r} is {dimension_name(dim)}, expected {dimension_name(expected)}"), fold_case=False)
            number *= scale
    elif value is None:
        raise UnitError(f"expected a {dimension_name(expected)} quantity, got nothing (null)")
    else:
        raise UnitError(f"expected a {dimension_name(expected)} quantity, got {type(value).__name__}")
    if not math.isfinite(number):
        raise UnitError(f"expected a finite number, got {value!r}")
    return number


def parse_marked_pressure(value: object, atmosphere_Pa: float = STANDARD_ATMOSPHERE_PA) -> float:
    """An absolute pressure in Pa from a quantity that must say gauge or absolute: ``6 barg``,
    ``80 psig``, ``0.65 MPaa``, ``7 bara``, or a bare number (SI: Pa, absolute, as a resolved
    profile writes it). A bare ``6 bar``, ``87 psi``, ``600 kPa`` or ``0.6 MPa`` is refused with
    both readings, since a lab gauge reads gauge and the thesis's tables read absolute."""
    if isinstance(value, str):
        match = _NUMBER.match(value)
        if match:
            number_text, unit_text = match.group(1), match.group(2)
            bare = "kPa" if unit_text == "Pa" else unit_text
            if bare in _MARKED_SPELLINGS or unit_text == "Pa":
                gauge_unit, absolute_unit = _MARKED_SPELLINGS[bare]
                number = float(number_text) * (1.0 if unit_text != "Pa" else 1e-3)
                shown = f"{number:g}"
                scale = _ABSOLUTE_UNITS[absolute_unit]
                as_gauge = format_number((number * scale + atmosphere_Pa) / scale, 4)
                as_absolute = format_number((number * scale - atmosphere_Pa) / scale, 4)
                raise UnitError(
                    f"{value!r} does not say gauge or absolute: write '{shown} {gauge_unit}' (gauge, {as_gauge} {bare} absolute) "
                    f"or '{shown} {absolute_unit}' (absolute, {as_absolute} {bare} gauge)"
                )
    return parse_quantity(value, PRESSURE, atmosphere_Pa)


def describe_pressure(absolute_Pa: float, atmosphere_Pa: float = STANDARD_ATMOSPHERE_PA) -> str:
    """An absolute pressure as a lab reads it both ways: ``7.013 bar absolute = 6 bar gauge``."""
    return (f"{format_number(absolute_Pa / 1e5, 4)} bar absolute = "
            f"{format_number((absolute_Pa - atmosphere_Pa) / 1e5, 4)} bar gauge")
