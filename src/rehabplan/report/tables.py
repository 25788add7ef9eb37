"""How the report shows a value: its label and unit from its name, its text, HTML tables.

Values are shown at the edge units of the package: angles in degrees, every other value in
the SI unit its name ends with; every text is escaped.
"""

from __future__ import annotations

import html
import numbers
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from rehabplan.units import DEG, unit_suffix

SHOWN_IN_DEGREES = {"rad": "deg", "rad/s": "deg/s", "rad/s²": "deg/s²", "rad/s³": "deg/s³"}
"""Angular units the report shows in degrees (values times 180/π)."""
NAMED_UNITS = {
    "eta": "–",
    "E_f": "N·s",
    "E_theta": "rad²/s⁵",
    "E_tau": "N²·m²/s",
    "E": "N·s",
    "cycles": "–",
}
"""Units of the index names that carry none in a suffix (paper eq. 8–14)."""
LIST_SHOWN = 8
"""Lists longer than this are summarised by their length."""


def esc(value: object) -> str:
    """``value`` as HTML text, quotes escaped."""
    return html.escape(str(value), quote=True)


def split_unit(name: str) -> tuple[str, str, float]:
    """Label, displayed unit and conversion factor of a value named ``name``.

    The unit comes from the last dotted part of ``name`` that ends with a unit suffix
    (:func:`rehabplan.units.unit_suffix`: ``limits.rom_deg.hip_flexion`` → deg) or from
    :data:`NAMED_UNITS`; radians become degrees.  The label is ``name`` without that suffix.
    """
    parts = name.split(".")
    for k in range(len(parts) - 1, -1, -1):
        if parts[k] in NAMED_UNITS:
            return name, NAMED_UNITS[parts[k]], 1.0
        stem, unit = unit_suffix(parts[k])
        if unit:
            parts[k] = stem
            label = ".".join(parts)
            if unit in SHOWN_IN_DEGREES:
                return label, SHOWN_IN_DEGREES[unit], 1.0 / DEG
            return label, unit, 1.0
    return name, "", 1.0


def format_value(value: object, factor: float = 1.0) -> str:
    """Text of a value: numbers to 4 significant digits (times ``factor``), integers exactly,
    short lists item by item, long lists by their length."""
    if isinstance(value, str):
        return value
    if value is None:
        return "–"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, numbers.Integral) and factor == 1.0:
        return str(int(value))
    if isinstance(value, numbers.Real):
        return f"{float(value) * factor:.4g}"
    if isinstance(value, (list, tuple)):
        if len(value) > LIST_SHOWN:
            return f"{len(value)} values"
        return "[" + ", ".join(format_value(v, factor) for v in value) + "]"
    return str(value)


def flatten(values: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(dotted name, leaf value) pairs of a nested mapping; lists of mappings are indexed."""
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            yield from flatten(value, f"{name}.")
        elif isinstance(value, (list, tuple)) and any(isinstance(v, Mapping) for v in value):
            for i, item in enumerate(value):
                if isinstance(item, Mapping):
                    yield from flatten(item, f"{name}[{i}].")
                else:
                    yield f"{name}[{i}]", item
        else:
            yield name, value


def html_table(
    header: tuple[str, ...], rows: Sequence[tuple[str, ...]], numeric: tuple[int, ...] = ()
) -> str:
    """An HTML table; every cell is escaped here, columns in ``numeric`` right-aligned."""
    head = "".join(f"<th>{esc(h)}</th>" for h in header)
    body = "".join(
        "<tr>"
        + "".join(
            f'<td class="num">{esc(c)}</td>' if i in numeric else f"<td>{esc(c)}</td>"
            for i, c in enumerate(row)
        )
        + "</tr>"
        for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def value_table(values: Mapping[str, Any]) -> str:
    """A (quantity, value, unit) table of a nested mapping, at the report's units."""
    rows = []
    for name, value in flatten(values):
        label, unit, factor = split_unit(name)
        rows.append((label, format_value(value, factor), unit))
    return html_table(("quantity", "value", "unit"), rows, numeric=(1,))
