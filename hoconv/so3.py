"""Rotation conversions, all in one place.

Quaternions are unit quaternions in **xyzw** order (glTF's and scipy's) unless a name says
otherwise (USD's ``GfQuatf`` is wxyz: use :func:`xyzw_to_wxyz` / :func:`wxyz_to_xyzw`).
Every function takes arrays of any leading shape ``(..., 4)`` / ``(..., 3, 3)`` / ``(..., 4, 4)``.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "normalize", "multiply", "conjugate", "rotate", "slerp", "continuous", "from_matrix",
    "to_matrix", "from_axis_angle", "to_axis_angle", "angle_between", "mirror_x",
    "xyzw_to_wxyz", "wxyz_to_xyzw", "compose", "decompose", "identity", "hat",
    "rotvec_left_jacobian",
]

_EPS = 1e-12


def identity(shape=()) -> np.ndarray:
    """(..., 4) identity quaternions."""
    q = np.zeros(tuple(np.atleast_1d(shape)) + (4,) if shape != () else (4,))
    q[..., 3] = 1.0
    return q


def normalize(q) -> np.ndarray:
    """(..., 4) unit quaternions; a zero quaternion becomes the identity."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    out = np.where(n > _EPS, q / np.maximum(n, _EPS), 0.0)
    out[..., 3] = np.where(n[..., 0] > _EPS, out[..., 3], 1.0)
    return out


def multiply(a, b) -> np.ndarray:
    """(..., 4) Hamilton product a*b (apply b first, then a)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


def conjugate(q) -> np.ndarray:
    """(..., 4) inverse of unit quaternions."""
    q = np.array(q, dtype=np.float64)
    q[..., :3] *= -1.0
    return q


def rotate(q, v) -> np.ndarray:
    """(..., 3) vectors v rotated by quaternions q."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def continuous(q, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` so consecutive quaternions have a non-negative dot product."""
    q = np.array(q, dtype=np.float64)
    q = np.moveaxis(q, axis, 0)
    if len(q) > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.cumprod(np.where(dots < 0.0, -1.0, 1.0), axis=0)
        q[1:] *= flips[..., None]
    return np.moveaxis(q, 0, axis)


def slerp(a, b, t) -> np.ndarray:
    """(..., 4) spherical interpolation from a (t=0) to b (t=1) along the shorter arc."""
    a = normalize(a)
    b = normalize(b)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-6
    safe = np.where(small, 1.0, sin_theta)
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(small, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)


def from_matrix(m) -> np.ndarray:
    """(..., 4) quaternions (w >= 0) from (..., 3, 3) rotation matrices (or the 3x3 of 4x4)."""
    m = np.asarray(m, dtype=np.float64)[..., :3, :3]
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Shepperd: pick the largest of w, x, y, z to divide by
    cand = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    k = np.argmax(cand, axis=-1)
    r = 0.5 * np.sqrt(np.maximum(np.take_along_axis(cand, k[..., None], -1)[..., 0], 1e-300))
    f = 0.25 / r
    q = np.empty(m.shape[:-2] + (4,))
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    choices = [
        np.stack([d21 * f, d02 * f, d10 * f, r], -1),
        np.stack([r, s01 * f, s02 * f, d21 * f], -1),
        np.stack([s01 * f, r, s12 * f, d02 * f], -1),
        np.stack([s02 * f, s12 * f, r, d10 * f], -1),
    ]
    for i, c in enumerate(choices):
        q = np.where((k == i)[..., None], c, q)
    q = normalize(q)
    return np.where(q[..., 3:4] < 0.0, -q, q)


def to_matrix(q) -> np.ndarray:
    """(..., 3, 3) rotation matrices from quaternions."""
    x, y, z, w = np.moveaxis(normalize(q), -1, 0)
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    return np.stack([
        np.stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)], -1),
        np.stack([2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)], -1),
        np.stack([2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)], -1),
    ], -2)


def from_axis_angle(axis, angle) -> np.ndarray:
    """(..., 4) rotation by ``angle`` radians about unit ``axis`` (broadcast)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), _EPS)
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([axis * np.sin(half), np.cos(half)], axis=-1)


def to_axis_angle(q) -> tuple[np.ndarray, np.ndarray]:
    """(axis (..., 3), angle (...)) with angle in [0, pi]."""
    q = normalize(q)
    q = np.where(q[..., 3:4] < 0.0, -q, q)
    s = np.linalg.norm(q[..., :3], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 3])
    axis = np.where(s[..., None] > _EPS, q[..., :3] / np.maximum(s, _EPS)[..., None],
                    np.array([1.0, 0.0, 0.0]))
    return axis, angle


def angle_between(a, b) -> np.ndarray:
    """(...) rotation angle in radians between orientations a and b."""
    d = np.abs(np.sum(normalize(a) * normalize(b), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def mirror_x(q) -> np.ndarray:
    """Quaternions conjugated by the reflection x -> -x (right hand <-> left hand)."""
    q = np.array(q, dtype=np.float64)
    q[..., 1] *= -1.0
    q[..., 2] *= -1.0
    return q


def xyzw_to_wxyz(q) -> np.ndarray:
    """(..., 4) reorder xyzw -> wxyz (USD)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def wxyz_to_xyzw(q) -> np.ndarray:
    """(..., 4) reorder wxyz (USD) -> xyzw."""
    q = np.asarray(q)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def compose(t, q, s=None) -> np.ndarray:
    """(..., 4, 4) matrices T * R * S from translations (..., 3), quaternions (..., 4), scales."""
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    shape = np.broadcast_shapes(t.shape[:-1], q.shape[:-1])
    m = np.zeros(shape + (4, 4))
    r = to_matrix(np.broadcast_to(q, shape + (4,)))
    if s is not None:
        r = r * np.asarray(s, dtype=np.float64)[..., None, :]
    m[..., :3, :3] = r
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


def decompose(m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t (..., 3), q (..., 4), s (..., 3)) from affine (..., 4, 4) matrices without shear."""
    m = np.asarray(m, dtype=np.float64)
    t = m[..., :3, 3].copy()
    r = m[..., :3, :3]
    s = np.linalg.norm(r, axis=-2)
    det = np.linalg.det(r)
    s[..., 0] = np.where(det < 0.0, -s[..., 0], s[..., 0])
    r = r / np.where(np.abs(s) > _EPS, s, 1.0)[..., None, :]
    return t, from_matrix(r), s


def hat(v) -> np.ndarray:
    """(..., 3, 3) cross-product matrices ``[v]x`` (``hat(v) @ u == cross(v, u)``)."""
    v = np.asarray(v, dtype=np.float64)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return K


def rotvec_left_jacobian(r) -> np.ndarray:
    """(..., 3, 3) left Jacobian of SO(3) at rotation vectors ``r`` (..., 3): how the rotation
    ``exp([r]x)`` turns as ``r`` changes, ``exp([r + d]x) = exp([J d]x) exp([r]x)`` to first
    order, i.e. ``d exp([r]x) / d r_i = [J e_i]x exp([r]x)``:
    ``J = I + (1 - cos t) / t^2 [r]x + (t - sin t) / t^3 [r]x^2`` with ``t = |r|`` (its series
    near 0)."""
    r = np.asarray(r, dtype=np.float64)
    t = np.linalg.norm(r, axis=-1)[..., None, None]
    K = hat(r)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    a = np.where(small, 0.5 - t ** 2 / 24.0, (1.0 - np.cos(ts)) / ts ** 2)
    b = np.where(small, 1.0 / 6.0 - t ** 2 / 120.0, (ts - np.sin(ts)) / ts ** 3)
    return np.eye(3) + a * K + b * (K @ K)
