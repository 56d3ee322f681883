"""Range-of-motion clip: every degree of freedom through its limits, as riggers check skinning."""
from __future__ import annotations

import numpy as np

from . import so3
from .hand import FINGERS, JOINT_INDEX, HandMotion


def _sweep(lo: float, hi: float, n: int) -> np.ndarray:
    """(n,) 0 -> lo -> hi -> 0 with eased segments; the limits fall exactly on frames."""
    keys = np.array([0.0, lo, hi, 0.0])
    span = np.abs(np.diff(keys))
    out = np.zeros(n)
    if span.sum() == 0 or n < 4:
        return out
    counts = np.where(span > 0, np.maximum(1, np.round(span / span.sum() * (n - 1))), 0).astype(int)
    counts[int(np.argmax(counts))] += (n - 1) - counts.sum()
    k = 1
    for seg in range(3):
        if counts[seg] == 0:
            continue
        u = np.arange(1, counts[seg] + 1) / counts[seg]
        w = 0.5 - 0.5 * np.cos(np.pi * u)
        out[k:k + counts[seg]] = keys[seg] + w * (keys[seg + 1] - keys[seg])
        k += counts[seg]
    return out


def rom_motion(rig, fps: float = 30.0, seconds_per_dof: float = 1.0) -> tuple[HandMotion, list[dict]]:
    """(motion, segments): each finger DOF swept 0 -> lower -> upper -> 0 in turn, then a fist and
    a spread of all fingers, then the wrist rotated about its three axes by +-60 degrees.
    ``segments`` names what moves when (start, end seconds)."""
    n = int(round(seconds_per_dof * fps)) + 1
    dofs = rig.dofs
    blocks, segments = [], []
    t = 0.0
    for k, d in enumerate(dofs):
        a = np.zeros((n, len(dofs)))
        a[:, k] = _sweep(d.lower, d.upper, n)
        blocks.append((a, np.zeros((n, 3))))
        segments.append({"what": d.name, "start": t, "end": t + seconds_per_dof})
        t += seconds_per_dof
    # fist: every flexion to its upper limit; spread: every abduction to its limits
    m = 2 * n
    fist = np.zeros((m, len(dofs)))
    env = _sweep(0.0, 1.0, m)
    env = np.clip(env, 0.0, None)
    for k, d in enumerate(dofs):
        if d.kind == "flex":
            fist[:, k] = env * d.upper
        else:
            fist[:, k] = _sweep(d.lower, d.upper, m) * 0.7
    blocks.append((fist, np.zeros((m, 3))))
    segments.append({"what": "fist+spread", "start": t, "end": t + 2 * seconds_per_dof})
    t += 2 * seconds_per_dof
    for axis, name in enumerate("xyz"):
        w = np.zeros((n, 3))
        w[:, axis] = _sweep(-np.pi / 3, np.pi / 3, n)
        blocks.append((np.zeros((n, len(dofs))), w))
        segments.append({"what": f"wrist.rotate_{name}", "start": t, "end": t + seconds_per_dof})
        t += seconds_per_dof
    # join blocks, dropping the duplicated boundary frame (every block starts and ends at rest)
    angles = np.concatenate([b[0][(1 if i else 0):] for i, b in enumerate(blocks)])
    wrot = np.concatenate([b[1][(1 if i else 0):] for i, b in enumerate(blocks)])
    T = len(angles)
    times = np.arange(T) / fps
    rest_w = JOINT_INDEX["wrist"]
    wrist = np.broadcast_to(so3.compose(rig.rest_translations[rest_w], rig.rest_rotations[rest_w]), (T, 4, 4)).copy()
    rv = so3.to_matrix(so3.from_axis_angle(np.eye(3)[np.argmax(np.abs(wrot), axis=1)],
                                           wrot[np.arange(T), np.argmax(np.abs(wrot), axis=1)]))
    wrist[:, :3, :3] = wrist[:, :3, :3] @ rv
    motion = HandMotion(times, wrist, rig.local_rotations(angles))
    return motion, segments


__all__ = ["rom_motion", "FINGERS"]
