"""The records passed along the flow (DESIGN.md): rigid-body tracks and SMPL motion.

Arrays are time-major; units are metres and seconds; quaternions are (w, x, y, z).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import RbmInputError


@dataclass
class RigidBodyTracks:
    """6-DoF tracks of N rigid bodies over T frames, in the core frame (Y up, metres).

    ``positions`` [T,N,3], ``quaternions`` [T,N,4] (w,x,y,z, unit), ``valid`` [T,N] bool,
    ``residuals`` [T,N] metres or None, ``metadata``: source file, system, units, up axis, ...
    Invalid samples hold finite placeholder values (position 0, identity rotation) so that
    vectorised code never meets NaN; always consult ``valid``.
    """

    names: list
    fps: float
    positions: np.ndarray
    quaternions: np.ndarray
    valid: np.ndarray
    residuals: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.names = [str(n) for n in self.names]
        self.positions = np.asarray(self.positions, dtype=np.float64)
        self.quaternions = np.asarray(self.quaternions, dtype=np.float64)
        self.valid = np.asarray(self.valid, dtype=bool)
        if self.residuals is not None:
            self.residuals = np.asarray(self.residuals, dtype=np.float64)
        t, n = self.valid.shape if self.valid.ndim == 2 else (-1, -1)
        where = self.metadata.get("source", "tracks")
        if (n != len(self.names) or self.positions.shape != (t, n, 3)
                or self.quaternions.shape != (t, n, 4)
                or (self.residuals is not None and self.residuals.shape != (t, n))):
            raise RbmInputError(
                f"{where}: inconsistent track shapes: {len(self.names)} names, positions "
                f"{self.positions.shape}, quaternions {self.quaternions.shape}, valid "
                f"{self.valid.shape}; expected [T,N,3], [T,N,4], [T,N] with N = number of names")
        if len(set(self.names)) != len(self.names):
            dup = sorted({x for x in self.names if self.names.count(x) > 1})
            raise RbmInputError(f"{where}: duplicated rigid-body names {dup}; rename them so each is unique")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise RbmInputError(f"{where}: frame rate must be a positive number, got {self.fps!r}")
        self.fps = float(self.fps)

    @property
    def num_frames(self) -> int:
        return self.positions.shape[0]

    def index(self, name: str) -> int:
        """Column of the rigid body ``name``; an :class:`RbmInputError` naming the known ones if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise RbmInputError(
                f"{self.metadata.get('source', 'tracks')}: no rigid body named {name!r}; "
                f"the take has {self.names}") from None


@dataclass
class SmplMotion:
    """SMPL body motion: ``betas`` [10], ``poses`` [T,24,3] axis-angle (SMPL joint order),
    ``trans`` [T,3] metres, ``fps``; the core frame (Y up)."""

    betas: np.ndarray
    poses: np.ndarray
    trans: np.ndarray
    fps: float
    gender: str = "neutral"
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.betas = np.asarray(self.betas, dtype=np.float64)
        self.poses = np.asarray(self.poses, dtype=np.float64)
        if self.poses.ndim == 2 and self.poses.shape[1] == 72:
            self.poses = self.poses.reshape(-1, 24, 3)
        self.trans = np.asarray(self.trans, dtype=np.float64)
        t = self.poses.shape[0]
        if self.poses.shape != (t, 24, 3) or self.trans.shape != (t, 3) or self.betas.ndim != 1:
            raise RbmInputError(
                f"SMPL motion: expected poses [T,24,3], trans [T,3], betas [B]; got poses "
                f"{self.poses.shape}, trans {self.trans.shape}, betas {self.betas.shape}")
        self.fps = float(self.fps)

    @property
    def num_frames(self) -> int:
        return self.poses.shape[0]
