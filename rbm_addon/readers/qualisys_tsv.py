"""Qualisys QTM 6DOF TSV export.

Tab-separated header lines ``KEY<tab>value...`` (NO_OF_FRAMES, FREQUENCY, NO_OF_BODIES,
DATA_INCLUDED 6D, BODY_NAMES name...), then a column line starting ``Frame<tab>Time`` with one
16-column block per body: X Y Z (mm), Roll Pitch Yaw (deg), Residual (mm), Rot[0]..Rot[8].
The rotation is taken from Rot[0..8], which QTM documents as column-major; the reader checks
that against Roll/Pitch/Yaw (QTM default R = R_X(roll) R_Y(pitch) R_Z(yaw)) and uses the row
major reading only if that matches clearly better. NaN or empty cells mark untracked samples.
QTM is Z up by default.
"""
from __future__ import annotations

import numpy as np

from ..errors import RbmInputError
from ..rotations import euler_to_matrix, matrix_to_quat
from ..tracks import RigidBodyTracks, convert_up_axis
from . import units as _units
from .tables import numeric_table

DEFAULT_UP = "Z"
_BLOCK = ["X", "Y", "Z", "ROLL", "PITCH", "YAW", "RESIDUAL"] + [f"ROT[{i}]" for i in range(9)]


def read_qualisys(data: bytes, source: str, up_axis=None, units=None) -> RigidBodyTracks:
    """Parse a QTM 6DOF TSV (see the module docstring)."""
    lines = data.decode("utf-8-sig", errors="replace").splitlines()
    info, col_at = {}, None
    for i, line in enumerate(lines[:200]):
        cells = [c.strip() for c in line.split("\t")]
        if cells and cells[0].upper() == "FRAME":
            col_at = i
            break
        if cells and cells[0]:
            info[cells[0].upper()] = [c for c in cells[1:] if c]
    if col_at is None:
        raise RbmInputError(f"{source}: no 'Frame<tab>Time...' column line after the header; "
                            f"export the 6DOF data as TSV from QTM")
    names = info.get("BODY_NAMES", [])
    try:
        rate = float(info.get("FREQUENCY", [""])[0])
    except ValueError:
        raise RbmInputError(f"{source}: FREQUENCY line missing or not a number") from None
    if not (np.isfinite(rate) and rate > 0):
        raise RbmInputError(f"{source}: FREQUENCY {rate} must be positive")
    cols = [c.strip().upper() for c in lines[col_at].split("\t")]
    starts = [j for j in range(len(cols)) if cols[j] == "X" or cols[j].endswith(" X")]
    starts = [j for j in starts if [c.split(" ")[-1] for c in cols[j:j + 16]] == _BLOCK]
    if not starts:
        raise RbmInputError(f"{source}: the column line has no 6DOF block (X Y Z Roll Pitch Yaw "
                            f"Residual Rot[0]..Rot[8])")
    if len(names) != len(starts):
        names = [cols[j][:-2].strip() or f"body{k + 1}" for k, j in enumerate(starts)]
    if len(set(names)) != len(names):
        raise RbmInputError(f"{source}: BODY_NAMES repeats a name {names}; names must be unique")
    body = [l for l in lines[col_at + 1:] if l.strip()]
    if not body:
        raise RbmInputError(f"{source}: the file holds no frames")
    ncols = len(cols)
    vals = numeric_table(body, ncols, "\t", source, col_at + 2)
    scale = _units.override(units, source) or 1e-3                # QTM exports millimetres
    pos, quat, valid, res, layout = [], [], [], [], None
    for j in starts:
        blk = vals[:, j:j + 16]
        m = blk[:, 7:16]
        ok = np.isfinite(blk[:, :3]).all(1) & np.isfinite(m).all(1)
        m = np.nan_to_num(m).reshape(-1, 3, 3)
        if layout is None:
            layout = _matrix_layout(m[ok], np.deg2rad(blk[ok, 3:6]))
        rot = np.swapaxes(m, 1, 2) if layout == "column-major" else m
        with np.errstate(invalid="ignore"):
            ortho = np.abs(rot @ np.swapaxes(rot, 1, 2) - np.eye(3)).max((1, 2)) < 1e-2
        ok &= ortho & (np.linalg.det(rot) > 0)
        rot = np.where(ok[:, None, None], rot, np.eye(3))
        pos.append(np.where(ok[:, None], np.nan_to_num(blk[:, :3]) * scale, 0.0))
        quat.append(matrix_to_quat(rot))
        valid.append(ok)
        res.append(np.where(ok, np.nan_to_num(blk[:, 6]) * scale, 0.0))
    up = up_axis or DEFAULT_UP
    meta = {"source": source, "format": "qualisys tsv (6D)", "system": "Qualisys QTM",
            "units": f"{units} (option)" if units else "mm (QTM)",
            "rotation_matrix": layout, "up_axis_source": f"{up} ({'option' if up_axis else 'QTM default'})",
            "up_axis": "Y", "frame_range": (int(np.nan_to_num(vals[0, 0])), int(np.nan_to_num(vals[-1, 0])))}
    tracks = RigidBodyTracks(names, rate, np.stack(pos, 1), np.stack(quat, 1), np.stack(valid, 1),
                             np.stack(res, 1), meta)
    out = convert_up_axis(tracks, up)
    out.metadata["up_axis_source"] = meta["up_axis_source"]
    return out


def _matrix_layout(m, rpy) -> str:
    """'column-major' unless reading Rot[0..8] row by row matches Roll/Pitch/Yaw clearly better."""
    if len(m) == 0 or not np.isfinite(rpy).all():
        return "column-major"
    ref = euler_to_matrix(rpy, "XYZ")
    err_col = np.abs(np.swapaxes(m, 1, 2) - ref).mean()
    err_row = np.abs(m - ref).mean()
    return "row-major" if err_row < 0.5 * err_col else "column-major"
