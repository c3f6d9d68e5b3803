"""Rotation conversions, vectorised over leading axes, float32 or float64 in and out.

Conventions: quaternions are (w, x, y, z) unit quaternions (as Blender stores them); axis-angle
vectors are axis * angle in radians; matrices act on column vectors (v' = R v); the 6D
representation (Zhou et al. 2019) is the first two *columns* of R, stacked [c0, c1].

Every function is total: angles within 1e-7 of 0 use series expansions, angles near pi go
through the best-conditioned quaternion component (Shepperd's method), so nothing divides by
a vanishing number.
"""
from __future__ import annotations

import numpy as np

from .errors import RbmInputError

_SMALL = 1e-6


def _float(x) -> np.ndarray:
    x = np.asarray(x)
    return x if x.dtype in (np.float32, np.float64) else x.astype(np.float64)


def _norm(v) -> np.ndarray:
    """Euclidean norm over the last axis, kept as a length-1 axis (faster than np.linalg.norm)."""
    return np.sqrt(np.einsum("...i,...i->...", v, v))[..., None]


def quat_normalize(q) -> np.ndarray:
    """Unit quaternion of the same direction; a zero quaternion becomes the identity."""
    q = _float(q)
    n = _norm(q)
    ident = np.zeros_like(q)
    ident[..., 0] = 1
    return np.where(n > 0, q / np.where(n > 0, n, 1), ident)


def quat_canonical(q) -> np.ndarray:
    """The representative of ±q with w >= 0 (both denote the same rotation)."""
    q = _float(q)
    return np.where(q[..., :1] < 0, -q, q)


def quat_conjugate(q) -> np.ndarray:
    """q* = (w, -x, -y, -z): the inverse of a unit quaternion."""
    q = _float(q)
    return q * np.array([1, -1, -1, -1], dtype=q.dtype)


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product a ⊗ b (apply b, then a)."""
    a, b = _float(a), _float(b)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_rotate(q, v) -> np.ndarray:
    """Rotate vectors v [...,3] by unit quaternions q [...,4]."""
    q, v = _float(q), _float(v)
    u = q[..., 1:]
    w = q[..., :1]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _sin_half_over_angle(theta: np.ndarray) -> np.ndarray:
    """sin(θ/2)/θ with its Taylor series near 0."""
    small = theta < _SMALL
    safe = np.where(small, 1.0, theta)
    return np.where(small, 0.5 - theta * theta / 48.0, np.sin(safe / 2) / safe)


def axis_angle_to_quat(v) -> np.ndarray:
    """Axis-angle [...,3] -> unit quaternion [...,4] with w = cos(θ/2) >= 0 for θ <= π."""
    v = _float(v)
    theta = _norm(v)
    return np.concatenate([np.cos(theta / 2), v * _sin_half_over_angle(theta)], axis=-1)


def quat_to_axis_angle(q) -> np.ndarray:
    """Unit quaternion -> axis-angle with angle in [0, π]; q and -q give the same result.

    θ = 2·atan2(‖xyz‖, w) after forcing w >= 0 (stable at 0 and at π).
    """
    q = _float(q)
    flip = np.where(q[..., :1] < 0, -1.0, 1.0).astype(q.dtype)     # canonical: w >= 0
    xyz = q[..., 1:] * flip
    n = _norm(xyz)
    w = q[..., :1] * flip
    theta = 2.0 * np.arctan2(n, w)
    small = n < _SMALL
    # θ/n -> 2/w (1 - n²/(3w²)) as n -> 0 (w -> 1 for a unit quaternion).
    w_safe = np.where(small, w, 1.0)
    factor = np.where(small, 2.0 / w_safe - 2.0 * n * n / (3.0 * w_safe ** 3),
                      theta / np.where(small, 1.0, n))
    return xyz * factor


def quat_log(q) -> np.ndarray:
    """Logarithm of a unit quaternion as a 3-vector: u·θ/2 (half the axis-angle vector).

    Sign-invariant (q and -q give the same log); the inverse of :func:`quat_exp`.
    """
    return 0.5 * quat_to_axis_angle(q)


def quat_exp(v) -> np.ndarray:
    """Exponential of a pure quaternion (0, v) -> unit quaternion; inverse of :func:`quat_log`."""
    return axis_angle_to_quat(2.0 * _float(v))


def quat_to_matrix(q) -> np.ndarray:
    """Unit quaternion [...,4] -> rotation matrix [...,3,3]."""
    q = _float(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.stack([
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    ], axis=-1)
    return m.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(m) -> np.ndarray:
    """Rotation matrix [...,3,3] -> unit quaternion with w >= 0 (Shepperd's method).

    Each of the four candidate formulas divides by its own largest component, so the result is
    accurate at every angle, π included.
    """
    m = _float(m)
    if m.ndim == 2:
        return matrix_to_quat(m[None])[0]
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4·q_i² for i = w, x, y, z.
    four_sq = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                        1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1)
    best = np.argmax(four_sq, axis=-1)
    r = np.sqrt(np.maximum(np.take_along_axis(four_sq, best[..., None], -1)[..., 0], 1e-30))
    q = np.stack([r * r, m21 - m12, m02 - m20, m10 - m01], -1)       # w largest: the common case
    other = np.nonzero(best)
    if other[0].size:                                                  # x, y or z largest
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = np.moveaxis(m[other], 0, -1)
        rr = r[other] * r[other]
        cand = np.stack([
            np.stack([a21 - a12, rr, a10 + a01, a02 + a20], -1),
            np.stack([a02 - a20, a10 + a01, rr, a12 + a21], -1),
            np.stack([a10 - a01, a02 + a20, a12 + a21, rr], -1),
        ], axis=-2)
        q[other] = np.take_along_axis(cand, best[other][:, None, None] - 1, -2)[:, 0]
    q = q / (2 * r[..., None])
    return quat_canonical(quat_normalize(q))


def axis_angle_to_matrix(v) -> np.ndarray:
    """Axis-angle [...,3] -> rotation matrix [...,3,3] (Rodrigues, via the quaternion)."""
    return quat_to_matrix(axis_angle_to_quat(v))


def matrix_to_axis_angle(m) -> np.ndarray:
    """Rotation matrix [...,3,3] -> axis-angle [...,3], angle in [0, π]."""
    return quat_to_axis_angle(matrix_to_quat(m))


def slerp(q0, q1, t) -> np.ndarray:
    """Spherical linear interpolation along the shorter arc; t broadcasts against q[..., 0].

    Nearly equal quaternions fall back to a normalised linear blend.
    """
    q0, q1 = _float(q0), _float(q1)
    t = np.asarray(t, dtype=q0.dtype)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), 0.0, 1.0)
    omega = np.arccos(dot)
    s = np.sin(omega)
    near = s < 1e-6
    s_safe = np.where(near, 1.0, s)
    w0 = np.where(near, 1 - t, np.sin((1 - t) * omega) / s_safe)
    w1 = np.where(near, t, np.sin(t * omega) / s_safe)
    return quat_normalize(w0 * q0 + w1 * q1)


def geodesic_angle(a, b) -> np.ndarray:
    """Angle (radians, in [0, π]) of the rotation taking a to b.

    Accepts unit quaternions [...,4] or rotation matrices [...,3,3] (both arguments alike).
    For quaternions: 2·atan2(‖vec(a*⊗b)‖, |w(a*⊗b)|), sign-invariant and stable at 0 and π.
    """
    a, b = _float(a), _float(b)
    if a.shape[-2:] == (3, 3):
        a, b = matrix_to_quat(a), matrix_to_quat(b)
    d = quat_multiply(quat_conjugate(a), b)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def matrix_to_sixd(m) -> np.ndarray:
    """Rotation matrix [...,3,3] -> 6D representation [...,6]: first column, then second."""
    m = _float(m)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def sixd_to_matrix(d) -> np.ndarray:
    """6D [...,6] -> rotation matrix by Gram-Schmidt on the two columns (Zhou et al. 2019)."""
    d = _float(d)
    a, b = d[..., :3], d[..., 3:]
    c0 = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b - np.sum(c0 * b, axis=-1, keepdims=True) * c0
    c1 = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    c2 = np.cross(c0, c1)
    return np.stack([c0, c1, c2], axis=-1)


def _axis_matrix(axis: str, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(angle), np.zeros_like(angle)
    rows = {"X": [one, zero, zero, zero, c, -s, zero, s, c],
            "Y": [c, zero, s, zero, one, zero, -s, zero, c],
            "Z": [c, -s, zero, s, c, zero, zero, zero, one]}[axis]
    return np.stack(rows, axis=-1).reshape(angle.shape + (3, 3))


def euler_to_matrix(angles, order: str) -> np.ndarray:
    """Euler angles [...,3] (radians) -> matrix, intrinsic rotations in the given order.

    ``order`` such as "ZXY" means R = R_Z(a0) · R_X(a1) · R_Y(a2): the first axis is rotated
    about first, in the parent's frame (the BVH and ASF convention); angles are given in the
    same order as the letters.
    """
    angles = _float(angles)
    order = order.upper()
    if len(order) != 3 or set(order) - set("XYZ"):
        raise RbmInputError(f"Euler order must be three of X, Y, Z, got {order!r}")
    m = _axis_matrix(order[0], angles[..., 0])
    m = m @ _axis_matrix(order[1], angles[..., 1])
    return m @ _axis_matrix(order[2], angles[..., 2])


def quat_continuous(q, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` so consecutive quaternions lie in the same hemisphere
    (⟨q_t, q_t-1⟩ >= 0); the rotations are unchanged, interpolation between keys takes the short way."""
    q = np.moveaxis(_float(q), axis, 0)
    if q.shape[0] < 2:
        return np.moveaxis(q.copy(), 0, axis)
    flips = np.sum(q[1:] * q[:-1], axis=-1, keepdims=True) < 0
    sign = np.concatenate([np.ones_like(flips[:1], dtype=np.int8),
                           np.where(flips, -1, 1).astype(np.int8)])
    sign = np.cumprod(sign, axis=0)
    return np.moveaxis(q * sign, 0, axis)
