"""Numbers in identification's messages and tables: :func:`pneumo_cli.units.format_number`, and
the signed form residuals and shifts are shown in."""

from __future__ import annotations

from pneumo_cli.units import format_number


def signed_number(value: object, digits: int = 4, unit: str = "", fixed: bool = False) -> str:
    """:func:`~pneumo_cli.units.format_number` with a ``+`` before a positive or zero value (as
    ``{x:+.3g}``), so that a column of residuals reads as offsets."""
    text = format_number(value, digits, unit, fixed)
    return text if text.startswith(("-", "—")) or not isinstance(value, (int, float)) else f"+{text}"
