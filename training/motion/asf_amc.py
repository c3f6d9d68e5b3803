"""Acclaim ASF/AMC reader (CMU originals, HDM05): skeleton, motion and exact forward kinematics.

Bone b has a rest direction d_b and length in the world frame and its own axis frame C_b (the
``axis`` Euler angles, applied in the given order). A frame's dof rotation M_b (angles applied in
their listed order) acts in that axis frame, so relative to the rest pose W_b = W_parent · C_b M_b
C_b^-1, the bone's frame is G_b = W_b C_b, and it spans start_b (its parent's tip) to start_b +
length · W_b d_b. The root's ``order`` gives its translation and rotation channels the same way.
"""
from __future__ import annotations

import glob
import os

import numpy as np

from rbm_addon.errors import RbmInputError
from rbm_addon.rotations import euler_to_matrix

from .files import plain_name, read_text
from .skeletons import DIALECTS
from .source import SourceMotion

_ROT_DOFS = {"rx": "X", "ry": "Y", "rz": "Z"}


class AsfSkeleton:
    """Parsed ASF: ``bones`` name -> dict(direction, length, axis C, dofs), ``children``, root fields."""

    def __init__(self, path):
        self.path = str(path)
        self.bones, self.children = {}, {"root": []}
        self.length_unit, self.degrees = 1.0, True
        self.root_order, self.root_axis = ["tx", "ty", "tz", "rx", "ry", "rz"], np.eye(3)
        self.root_position = np.zeros(3)
        self.root_axis_order, self._root_orientation = "XYZ", [0.0, 0.0, 0.0]
        try:
            self._parse(read_text(path))
        except (ValueError, IndexError, KeyError, TypeError) as exc:
            raise RbmInputError(f"{path}: malformed ASF skeleton ({exc!r}); check its :bonedata "
                                "begin/end blocks") from exc
        if not self.bones:
            raise RbmInputError(f"{path}: no :bonedata in this ASF file; is it an Acclaim skeleton?")

    def _angle(self, values):
        v = np.asarray(values, dtype=float)
        return np.deg2rad(v) if self.degrees else v

    def _axis_matrix(self, angles, order):
        """Rotation of angles applied about the axes in ``order`` (first letter first)."""
        order = order.upper()
        idx = ["XYZ".index(c) for c in order]
        return euler_to_matrix(np.asarray(angles)[..., idx][..., ::-1], order[::-1])

    def _parse(self, text):
        section, bone = None, None
        for raw in text.splitlines():
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            tok = line.split()
            if tok[0].startswith(":"):
                section = tok[0][1:].lower()
                continue
            key = tok[0].lower()
            if section == "units":
                if key == "length":
                    self.length_unit = float(tok[1])
                elif key == "angle":
                    self.degrees = tok[1].lower().startswith("deg")
            elif section == "root":
                if key == "order":
                    self.root_order = [t.lower() for t in tok[1:]]
                elif key == "axis":
                    self.root_axis_order = tok[1]
                elif key == "position":
                    self.root_position = np.array([float(t) for t in tok[1:4]])
                elif key == "orientation":
                    self._root_orientation = [float(t) for t in tok[1:4]]
            elif section == "bonedata":
                if key == "begin":
                    bone = {"dofs": [], "axis": np.zeros(3), "axis_order": "XYZ"}
                elif key == "end":
                    self.bones[bone["name"]] = bone
                    self.children.setdefault(bone["name"], [])
                elif key == "name":
                    bone["name"] = tok[1]
                elif key == "direction":
                    d = np.array([float(t) for t in tok[1:4]])
                    bone["direction"] = d / max(np.linalg.norm(d), 1e-12)  # stored to ~6 digits
                elif key == "length":
                    bone["length"] = float(tok[1])
                elif key == "axis":
                    bone["axis"], bone["axis_order"] = [float(t) for t in tok[1:4]], tok[4]
                elif key == "dof":
                    bone["dofs"] = [t.lower() for t in tok[1:]]
            elif section == "hierarchy" and key not in ("begin", "end"):
                self.children.setdefault(tok[0], []).extend(tok[1:])
        for b in self.bones.values():
            if b["direction"].shape != (3,) or not np.isfinite(b["length"]) or len(b["axis"]) != 3:
                raise ValueError(f"bone {b['name']}: direction, length or axis incomplete")
            b["C"] = self._axis_matrix(self._angle(b["axis"]), b["axis_order"])
            bad = [d for d in b["dofs"] if d not in _ROT_DOFS]
            if bad:
                raise RbmInputError(f"{self.path}: bone {b['name']} has dofs {bad}; only rotation "
                                    "dofs (rx ry rz) are supported on non-root bones")
        self.root_axis = self._axis_matrix(self._angle(self._root_orientation), self.root_axis_order)

    def order(self):
        """Bones in parent-before-child order with their parents."""
        out, stack = [], [("root", c) for c in reversed(self.children.get("root", []))]
        while stack:
            parent, b = stack.pop()
            if b not in self.bones:
                raise RbmInputError(f"{self.path}: :hierarchy names bone {b!r} that :bonedata lacks")
            out.append((b, parent))
            stack.extend((b, c) for c in reversed(self.children.get(b, [])))
        return out


def parse_amc(text: str, skeleton: AsfSkeleton, path="AMC") -> dict:
    """AMC text -> {bone: values [T,k]} (root: [T,6] in the ASF root order)."""
    counts = {"root": len(skeleton.root_order)} | {n: len(b["dofs"]) for n, b in skeleton.bones.items()}
    rows = {n: [] for n in counts}
    frames = 0
    for raw in text.splitlines():
        tok = raw.split()
        if not tok or tok[0][0] in "#:":
            continue
        if len(tok) == 1 and tok[0].isdigit():
            frames += 1
            continue
        name = tok[0]
        if name not in rows or len(tok) - 1 != counts[name]:
            raise RbmInputError(f"{path}: frame {frames}: line {raw.strip()[:60]!r} does not match the "
                                f"skeleton {skeleton.path} (unknown bone or wrong number of values)")
        rows[name].append(tok[1:])
    out = {}
    for name, vals in rows.items():
        if counts[name] and len(vals) != frames:
            raise RbmInputError(f"{path}: bone {name} appears in {len(vals)} of {frames} frames; the "
                                "AMC file is truncated or not :FULLY-SPECIFIED")
        try:
            out[name] = np.array(vals, dtype=float).reshape(frames, counts[name])
            if not np.isfinite(out[name]).all():
                raise ValueError("NaN or infinite value")
        except ValueError as exc:
            raise RbmInputError(f"{path}: non-numeric value for bone {name} ({exc})") from exc
    if frames == 0:
        raise RbmInputError(f"{path}: no frames in this AMC file")
    return out


def _dof_rotation(skeleton, dofs, values):
    """M [T,3,3] from rotation dof values [T,k] applied in their listed order."""
    t = values.shape[0]
    if not dofs:
        return np.broadcast_to(np.eye(3), (t, 3, 3))
    order = "".join(_ROT_DOFS[d] for d in dofs)
    ang = skeleton._angle(values)
    pad = [c for c in "XYZ" if c not in order]  # missing axes turn by zero
    ang = np.concatenate([ang, np.zeros((t, len(pad)))], axis=1)
    return euler_to_matrix(ang[:, ::-1], (order + "".join(pad))[::-1])


def forward_kinematics(skeleton: AsfSkeleton, channels: dict):
    """(names, parents, rotations [T,J,3,3], positions [T,J,3]) for AMC channels (see module doc)."""
    root = channels["root"]
    ro = skeleton.root_order
    pos_cols = [ro.index(c) for c in ("tx", "ty", "tz")]
    rot_dofs = [c for c in ro if c in _ROT_DOFS]
    m_root = _dof_rotation(skeleton, rot_dofs, root[:, [ro.index(c) for c in rot_dofs]])
    c_root = skeleton.root_axis
    w = {"root": c_root @ m_root @ c_root.T}
    tip = {"root": root[:, pos_cols] + skeleton.root_position}
    names, parents = ["root"], [-1]
    rots, poss = [w["root"] @ c_root], [tip["root"]]
    for b, parent in skeleton.order():
        bone = skeleton.bones[b]
        c = bone["C"]
        m = _dof_rotation(skeleton, bone["dofs"], channels[b])
        w[b] = w[parent] @ c @ m @ c.T
        names.append(b)
        parents.append(names.index(parent))
        rots.append(w[b] @ c)
        poss.append(tip[parent])
        tip[b] = tip[parent] + bone["length"] * (w[b] @ bone["direction"])
        if not skeleton.children.get(b):
            names.append(b + "_end")
            parents.append(len(names) - 2)
            rots.append(rots[-1])
            poss.append(tip[b])
    return names, np.array(parents), np.stack(rots, 1), np.stack(poss, 1)


def find_asf(amc_path) -> str:
    """The skeleton of an AMC: the only .asf beside it, or the one whose name prefixes the AMC's."""
    folder = os.path.dirname(os.path.abspath(amc_path))
    cands = [p for p in glob.glob(os.path.join(folder, "*")) if plain_name(p).endswith(".asf")]
    stem = plain_name(amc_path)
    matching = [p for p in cands if stem.startswith(plain_name(p)[:-4] + "_")]
    if len(cands) == 1:
        return cands[0]
    if len(matching) == 1:
        return matching[0]
    raise RbmInputError(f"{amc_path}: cannot tell its ASF skeleton ({len(cands)} .asf files in {folder}); "
                        "put exactly one .asf beside it, or name it so that it prefixes the AMC name")


def read_amc(path, asf_path=None, max_frames: int | None = None) -> SourceMotion:
    """Read an AMC (``.gz`` too) with its ASF into a :class:`SourceMotion` (120 fps, ASF units)."""
    skeleton = AsfSkeleton(asf_path or find_asf(path))
    channels = parse_amc(read_text(path), skeleton, path)
    if max_frames is not None:
        channels = {k: v[:max_frames] for k, v in channels.items()}
    names, parents, rot, pos = forward_kinematics(skeleton, channels)
    dialect = DIALECTS["asf_cmu"]
    missing = {v for v in list(dialect.pos.values()) + list(dialect.orient.values())
               if v is not None} - set(names)
    if missing:
        raise RbmInputError(f"{path}: ASF skeleton {skeleton.path} lacks bones {sorted(missing)}; only "
                            "CMU-style bone names (CMU, HDM05) are supported")
    zero = {k: np.zeros((1, v.shape[1])) for k, v in channels.items()}
    zero["root"][0, [skeleton.root_order.index(c) for c in ("tx", "ty", "tz")]] = \
        channels["root"][0, [skeleton.root_order.index(c) for c in ("tx", "ty", "tz")]]
    _, _, z_rot, z_pos = forward_kinematics(skeleton, zero)
    return SourceMotion(
        names=names, parents=parents, rotations=rot, positions=pos, fps=120.0,
        zero_rotations=z_rot[0], zero_positions=z_pos[0],
        metres_per_unit=0.0254 / skeleton.length_unit, dialect="asf_cmu",
        metadata={"source": str(path), "skeleton": skeleton.path})
