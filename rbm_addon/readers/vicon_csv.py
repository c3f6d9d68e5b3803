"""Vicon Tracker / Nexus CSV export: the ``Objects`` (Tracker) or ``Segments`` (Nexus) section.

Layout (one section; others such as ``Trajectories`` may follow after a blank line)::

    Objects                         <- or Segments
    100                             <- frame rate (Hz)
    ,,wand,,,,,,box,,,,,,           <- object names, each over its block of columns
    Frame,Sub Frame,RX,RY,RZ,TX,TY,TZ,RX,...
    ,,deg,deg,deg,mm,mm,mm,...      <- units row
    1,0,12.3,...

Rotations: ``RX RY RZ`` are helical (rotation vector, angle x axis) by default, which is what
Vicon exports unless told otherwise; ``rotation="XYZ"`` (any Euler order) reads them as Euler
angles, R = R_a R_b R_c in the letters' order; four columns ``RX RY RZ RW`` are a quaternion.
Units from the units row (deg/rad, mm/m; mm and deg assumed when absent). Vicon is Z up.
Empty cells mark untracked samples. Segment names ``Subject:Segment`` are kept as they are.
"""
from __future__ import annotations

import numpy as np

from ..errors import RbmInputError
from ..rotations import axis_angle_to_quat, euler_to_matrix, matrix_to_quat, quat_normalize
from ..tracks import RigidBodyTracks, convert_up_axis
from . import units as _units
from .tables import numeric_table

SECTIONS = ("Objects", "Segments")
DEFAULT_UP = "Z"
_ANG = {"deg": np.pi / 180, "rad": 1.0, "": np.pi / 180}


def read_vicon(data: bytes, source: str, up_axis=None, rotation=None, units=None) -> RigidBodyTracks:
    """Parse the first Objects/Segments section of a Vicon CSV (see the module docstring)."""
    lines = data.decode("utf-8-sig", errors="replace").splitlines()
    if len(lines) < 5:
        raise RbmInputError(f"{source}: a Vicon CSV needs a section name, rate, names, columns "
                            f"and units lines; the file has {len(lines)} lines")
    section = lines[0].split(",")[0].strip()
    try:
        rate = float(lines[1].split(",")[0])
    except ValueError:
        raise RbmInputError(f"{source}: line 2 must be the frame rate, got {lines[1][:30]!r}") from None
    if not (np.isfinite(rate) and rate > 0):
        raise RbmInputError(f"{source}: line 2 gives frame rate {lines[1][:30]!r}; it must be positive")
    names = [c.strip() for c in lines[2].split(",")]
    comps = [c.strip().upper() for c in lines[3].split(",")]
    unit_row = [c.strip().lower() for c in lines[4].split(",")]
    if comps[:2] != ["FRAME", "SUB FRAME"]:
        raise RbmInputError(f"{source}: line 4 must start 'Frame,Sub Frame', got {lines[3][:40]!r}")
    ncols = len(comps)
    names += [""] * (ncols - len(names))
    unit_row += [""] * (ncols - len(unit_row))
    blocks, current = {}, None
    for j in range(2, ncols):
        if names[j]:
            current = names[j]
            if current in blocks:
                raise RbmInputError(f"{source}: object {current!r} appears twice on line 3; names must be unique")
            blocks[current] = {}
        if current is not None and comps[j]:
            blocks[current][comps[j]] = j
    if not blocks:
        raise RbmInputError(f"{source}: line 3 names no objects")
    body = []
    for line in lines[5:]:
        if not line.strip(","):
            break
        body.append(line)
    if not body:
        raise RbmInputError(f"{source}: the {section} section holds no frames")
    vals = numeric_table(body, ncols, ",", source, 6)
    mode = (rotation or "helical").strip().upper()
    if mode != "HELICAL" and (len(mode) != 3 or set(mode) - set("XYZ")):
        raise RbmInputError(f"{source}: rotation={rotation!r}: use 'helical' or an Euler order like 'XYZ'")
    out_names, pos, quat, valid = [], [], [], []
    for name, c in blocks.items():
        tk, rk = [c.get(f"T{a}") for a in "XYZ"], [c.get(f"R{a}") for a in "XYZ"]
        if None in tk or None in rk:
            raise RbmInputError(f"{source}: object {name!r} lacks TX,TY,TZ or RX,RY,RZ columns")
        lu = units or unit_row[tk[0]] or "mm"
        scale = _units.override(lu, f"{source}: object {name!r}")
        au = unit_row[rk[0]]
        if au not in _ANG:
            raise RbmInputError(f"{source}: object {name!r}: angle unit {au!r} unknown (deg, rad)")
        p = vals[:, tk] * scale
        r = vals[:, rk]
        if "RW" in c:
            r = np.concatenate([vals[:, [c["RW"]]], r], 1)
            q = quat_normalize(np.nan_to_num(r))
        elif mode == "HELICAL":
            q = axis_angle_to_quat(np.nan_to_num(r) * _ANG[au])
        else:
            order_cols = [c.get(f"R{a}") for a in mode]
            q = matrix_to_quat(euler_to_matrix(np.nan_to_num(vals[:, order_cols]) * _ANG[au], mode))
        ok = np.isfinite(p).all(1) & np.isfinite(r).all(1)
        out_names.append(name)
        pos.append(np.where(ok[:, None], p, 0.0))
        quat.append(np.where(ok[:, None], q, [1.0, 0, 0, 0]))
        valid.append(ok)
    up = up_axis or DEFAULT_UP
    frames = vals[:, 0]
    meta = {"source": source, "format": f"vicon csv ({section})",
            "system": "Vicon Tracker" if section == "Objects" else "Vicon Nexus",
            "units": units or unit_row[blocks[out_names[0]]["TX"]] or "mm (assumed)",
            "rotation": "helical" if mode == "HELICAL" and "RW" not in blocks[out_names[0]] else mode,
            "up_axis_source": f"{up} ({'option' if up_axis else 'Vicon default'})", "up_axis": "Y",
            "frame_range": (int(np.nan_to_num(frames[0])), int(np.nan_to_num(frames[-1])))}
    tracks = RigidBodyTracks(out_names, rate, np.stack(pos, 1), np.stack(quat, 1), np.stack(valid, 1),
                             None, meta)
    out = convert_up_axis(tracks, up)
    out.metadata["up_axis_source"] = meta["up_axis_source"]
    return out
