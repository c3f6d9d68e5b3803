"""Numeric tables of delimited text, shared by the CSV and TSV readers."""
from __future__ import annotations

import numpy as np

from ..errors import RbmInputError


def numeric_table(lines: list, ncols: int, sep: str, source: str, first_line: int) -> np.ndarray:
    """[len(lines), ncols] floats from the first ``ncols`` cells of each line; empty cells are NaN.

    ``first_line`` is the file's line number of ``lines[0]``, for the error a non-number raises.
    """
    out = np.full((len(lines), ncols), np.nan)
    for k, line in enumerate(lines):
        for j, c in enumerate(line.split(sep)[:ncols]):
            c = c.strip()
            if c:
                try:
                    out[k, j] = float(c)
                except ValueError:
                    raise RbmInputError(f"{source}: line {first_line + k}: column {j + 1} holds "
                                        f"{c[:20]!r}, not a number") from None
    return out
