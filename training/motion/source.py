"""The record every skeleton reader returns: a source skeleton posed over time by forward kinematics."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SourceMotion:
    """Global joint frames of a BVH or ASF/AMC skeleton, in the file's own units and axes.

    ``names`` [J] joints plus end sites (``<joint>_end``), ``parents`` [J] (root -1),
    ``rotations`` [T,J,3,3] global orientation of each joint's frame (the frame that carries the
    segment to its children), ``positions`` [T,J,3] global joint positions, ``fps`` the true rate,
    ``zero_rotations`` [J,3,3] / ``zero_positions`` [J,3] the skeleton with every channel at zero
    (BVH offsets pose; the ASF rest pose), ``metres_per_unit``, ``dialect`` (a key of
    ``skeletons.DIALECTS``), ``tpose`` [J,3,3]/[J,3] frames of a T-pose the file carries (None
    when it has none), ``metadata``.
    """

    names: list
    parents: np.ndarray
    rotations: np.ndarray
    positions: np.ndarray
    fps: float
    zero_rotations: np.ndarray
    zero_positions: np.ndarray
    metres_per_unit: float
    dialect: str
    tpose_rotations: np.ndarray | None = None
    tpose_positions: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return self.rotations.shape[0]

    def index(self, name: str) -> int:
        return self.names.index(name)
