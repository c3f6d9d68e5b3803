"""Cluster map files: which marker labels make up each RBM, as JSON {RBM name: [labels]}.

The dict is what ``readers.read_tracks(path, clusters=...)`` takes for marker-only files.
"""
from __future__ import annotations

import json

from .errors import RbmInputError


def load_cluster_map(path) -> dict:
    """Read a cluster map JSON file; every problem is an :class:`RbmInputError` naming the entry."""
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except OSError as exc:
        raise RbmInputError(f"{path}: cannot open the cluster map ({exc.strerror or exc}); check the path") from None
    except (ValueError, UnicodeError) as exc:
        raise RbmInputError(f"{path}: the cluster map is not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not data:
        raise RbmInputError(f"{path}: a cluster map must be a JSON object "
                            '{"RBM name": ["marker label", ...], ...}')
    out = {}
    for name, labels in data.items():
        if not isinstance(labels, list) or len(labels) < 3 or not all(isinstance(x, str) for x in labels):
            raise RbmInputError(f"{path}: entry {name!r} must list at least 3 marker labels "
                                f"(strings), got {labels!r}")
        out[str(name)] = list(labels)
    return out
