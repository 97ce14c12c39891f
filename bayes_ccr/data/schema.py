"""Column headers: EnergyPlus ``Key:Variable [unit](Freq)`` and ``name [unit]``."""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["ColumnInfo", "parse_header"]

_HEADER = re.compile(
    r"^(?P<base>.*?)\s*\[(?P<unit>[^\]]*)\]\s*(?:\((?P<freq>[^)]*)\))?\s*$"
)


@dataclass(frozen=True)
class ColumnInfo:
    """What a header says about its column.

    Attributes
    ----------
    name : str
        The header with surrounding whitespace removed: the column's name everywhere.
    base : str
        The name without unit and frequency, e.g. ``Environment:Site Wind Speed``.
    unit : str or None
        The unit in brackets, e.g. ``m/s``; None when the header carries none.
    freq : str or None
        EnergyPlus reporting frequency in parentheses, e.g. ``Daily``.
    key : str or None
        EnergyPlus key before the last ``:``, e.g. ``Environment``.
    """

    name: str
    base: str
    unit: str | None
    freq: str | None
    key: str | None


def parse_header(header: str) -> ColumnInfo:
    """Parse one column header; whitespace around it is not part of the name."""
    name = header.strip()
    m = _HEADER.match(name)
    if m is None:
        base, unit, freq = name, None, None
    else:
        base, unit, freq = m["base"].strip(), m["unit"].strip() or None, m["freq"]
    key = base.rsplit(":", 1)[0].strip() if ":" in base else None
    return ColumnInfo(name=name, base=base, unit=unit, freq=freq, key=key)
