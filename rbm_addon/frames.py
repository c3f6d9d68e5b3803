"""Take time to Blender scene frames: frame rates as Blender stores them, sample frame numbers."""
from __future__ import annotations

import numpy as np

from .errors import RbmInputError


def scene_frame_rate(fps: float) -> tuple:
    """Blender's (render.fps, render.fps_base) for a rate in Hz: fps / fps_base == rate,
    fps an integer (120/1.001 Hz -> (120, 1.001))."""
    if not (np.isfinite(fps) and fps > 0):
        raise RbmInputError(f"frame rate must be a positive number, got {fps!r}; check the take's rate")
    whole = max(1, int(round(fps)))
    return whole, whole / float(fps)


def sample_frames(num_samples: int, take_fps: float, scene_fps: float, frame_start: float = 1.0):
    """Scene frame of every sample [T] (float): sample t sits at time t / take_fps."""
    if not (take_fps > 0 and scene_fps > 0):
        raise RbmInputError(f"frame rates must be positive (take {take_fps!r}, scene {scene_fps!r})")
    return frame_start + np.arange(num_samples, dtype=np.float64) * (scene_fps / take_fps)
