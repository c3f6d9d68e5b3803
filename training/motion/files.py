"""Opening motion files: ``.gz`` read transparently, text decoded as Latin-1 (HDM05 bytes)."""
from __future__ import annotations

import gzip
import os

from rbm_addon.errors import RbmInputError


def read_bytes(path) -> bytes:
    """The file's bytes, gunzipped when the name ends in ``.gz``."""
    path = os.fspath(path)
    try:
        if path.lower().endswith(".gz"):
            with gzip.open(path, "rb") as f:
                return f.read()
        with open(path, "rb") as f:
            return f.read()
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise RbmInputError(f"{path}: cannot read ({exc}); check that the file exists and is "
                            "not truncated") from exc


def read_text(path) -> str:
    """The file as text; Latin-1 maps every byte, so no input byte can fail to decode."""
    return read_bytes(path).decode("latin-1")


def plain_name(path) -> str:
    """Lower-case base name without a trailing ``.gz`` (``a/HDM_x.AMC.gz`` -> ``hdm_x.amc``)."""
    name = os.path.basename(os.fspath(path)).lower()
    return name[:-3] if name.endswith(".gz") else name
