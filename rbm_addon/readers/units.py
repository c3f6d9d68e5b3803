"""Length units as files spell them, in metres; the ``units=`` override of every reader."""
from __future__ import annotations

from ..errors import RbmInputError

LENGTH = {"m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0, "mete": 1.0,
          "cm": 1e-2, "centimeters": 1e-2, "centimetres": 1e-2, "dm": 0.1,
          "mm": 1e-3, "millimeters": 1e-3, "millimetres": 1e-3, "in": 0.0254, "inch": 0.0254}


def known(text) -> float | None:
    """Metres per unit for a unit string (case and spaces ignored), None if unknown."""
    return LENGTH.get(str(text).strip().lower()) if text is not None else None


def override(units, where: str) -> float | None:
    """Metres per unit of a user's ``units=`` option (None: no override); unknown -> RbmInputError."""
    if units is None:
        return None
    k = known(units)
    if k is None:
        raise RbmInputError(f"{where}: units={units!r} unknown; use one of 'm', 'cm', 'mm', 'in'")
    return k
