"""Signed distances against posed object parts and the grip solver (close fingers until contact)."""
from __future__ import annotations

import numpy as np

from hoconv import o3d as _o3d
from hoconv.hand import FINGERS, JOINT_INDEX, finger_chain

from .demonstrator import Demonstrator, FingerChain, finger_dofs

o3d = _o3d.full()  # (loaded so that hoconv can still fork: hoconv.o3d)


class ObjectSDF:
    """Signed distance (m, negative inside) to an object's parts at a given pose: the minimum over
    the parts, each part its own watertight scene (parts may overlap)."""

    def __init__(self, obj, include_props: bool = True):
        self.obj = obj
        self.scenes = {}
        for p in obj.parts:
            if p.mesh is None or (p.role == "prop" and not include_props):
                continue
            s = o3d.t.geometry.RaycastingScene()
            s.add_triangles(o3d.core.Tensor(np.asarray(p.mesh.vertices, dtype=np.float32)),
                            o3d.core.Tensor(np.asarray(p.mesh.faces, dtype=np.uint32)))
            self.scenes[p.name] = s

    def __call__(self, points, pose, values=None, parts=None) -> np.ndarray:
        """(N,) signed distance of world ``points (N, 3)`` to the posed object."""
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        world = self.obj.part_world(pose, values)
        out = np.full(len(points), np.inf)
        for name, scene in self.scenes.items():
            if parts is not None and name not in parts:
                continue
            m = np.linalg.inv(world[name])
            local = (points @ m[:3, :3].T + m[:3, 3]).astype(np.float32)
            d = scene.compute_signed_distance(o3d.core.Tensor(local)).numpy().astype(np.float64)
            out = np.minimum(out, d)
        return out


#: curl synergy per finger: (root flex, outer1, outer2) at full curl, radians
CURL = {"thumb": (0.55, 0.7, 0.9), "index": (1.35, 1.6, 1.0), "middle": (1.4, 1.65, 1.05),
        "ring": (1.4, 1.65, 1.05), "little": (1.4, 1.6, 1.0)}


def finger_vertices(hand: Demonstrator, joint_world, finger: str) -> np.ndarray:
    """(V, 3) world vertices of the finger's three segments."""
    v, _ = hand.surface(joint_world)
    segs = [s for s in hand.segments if s.startswith(finger + "_")]
    return np.vstack([hand.segment_vertices(v, s) for s in segs])


def close_finger(hand: Demonstrator, sdf: ObjectSDF, wrist, angles, finger: str, pose, values=None, *,
                 clearance: float = 0.0003, curl=None, start: float = 0.0, iters: int = 14):
    """Curl ``finger`` along its synergy from ``angles`` until its surface first touches the
    object (all vertices at >= ``clearance``). Returns (angles, curl fraction, min distance)."""
    curl = np.asarray(curl if curl is not None else CURL[finger])
    idx = finger_dofs(finger)
    base = np.array(angles, dtype=np.float64)
    lo = np.array([hand.rig.dofs[k].lower for k in idx])
    hi = np.array([hand.rig.dofs[k].upper for k in idx])

    def at(s):
        a = base.copy()
        a[idx[0]] = base[idx[0]] + s * curl[0]
        a[idx[2]] = base[idx[2]] + s * curl[1]
        a[idx[3]] = base[idx[3]] + s * curl[2]
        a[idx] = np.clip(a[idx], lo, hi)
        return a

    value_sets = values if isinstance(values, (list, tuple)) else [values]

    def dmin(s):
        v = finger_vertices(hand, hand.pose(wrist, at(s)), finger)
        return float(min(sdf(v, pose, vals).min() for vals in value_sets))

    if dmin(1.0) >= clearance:
        return at(1.0), 1.0, dmin(1.0)
    a, b = start, 1.0
    if dmin(a) < clearance:
        return at(a), a, dmin(a)
    for _ in range(iters):
        m = 0.5 * (a + b)
        if dmin(m) >= clearance:
            a = m
        else:
            b = m
    return at(a), a, dmin(a)


def seat_palm(hand: Demonstrator, sdf: ObjectSDF, wrist, angles, pose, values=None, *,
              clearance: float = 0.0008, max_shift: float = 0.06) -> np.ndarray:
    """Move the wrist along the palm normal (+Y of the palm joint) so the palm surface is
    ``clearance`` from the object: returns the new wrist (4, 4)."""
    wrist = np.array(wrist, dtype=np.float64)

    def palm_d(shift):
        w = wrist.copy()
        w[:3, 3] += shift * normal
        v, _ = hand.surface(hand.pose(w, angles))
        return float(sdf(hand.segment_vertices(v, "palm"), pose, values).min())

    jw = hand.pose(wrist, angles)
    normal = -jw[JOINT_INDEX["palm"], :3, 1]  # palm faces -Y: moving along -Y goes towards the object
    a, b = -max_shift, max_shift  # palm_d decreasing in shift (towards the object)
    if palm_d(a) < clearance:
        return wrist
    for _ in range(30):
        m = 0.5 * (a + b)
        if palm_d(m) >= clearance:
            a = m
        else:
            b = m
    wrist[:3, 3] += a * normal
    return wrist


def resolve_tips(hand: Demonstrator, sdf: ObjectSDF, wrist, angles, pose, values, *,
                 keep=(), margin: float = 0.0004, tolerance: float = 0.0005):
    """Push every fingertip (except fingers in ``keep``) that is inside the object by more than
    ``tolerance`` back out to ``margin`` outside, along the distance gradient, by IK."""
    from .demonstrator import solve_finger

    angles = np.array(angles, dtype=np.float64)
    for _ in range(3):
        jw = hand.pose(wrist, angles)
        tips = tip_positions(jw)
        d = sdf(tips, pose, values)
        bad = [k for k, f in enumerate(FINGERS) if d[k] < -tolerance and f not in keep]
        if not bad:
            break
        for k in bad:
            p = tips[k]
            e = 1e-4
            g = np.array([(sdf(p[None] + e * ax, pose, values) - sdf(p[None] - e * ax, pose, values))[0] / (2 * e)
                          for ax in np.eye(3)])
            g /= max(np.linalg.norm(g), 1e-9)
            target = p + g * (margin - d[k])
            angles, _ = solve_finger(hand, wrist, angles, FINGERS[k], target, None, prior_weight=1e-4)
    return angles


class FingerSkin:
    """Fast forward kinematics of one finger's skin for a fixed wrist: every ``stride``-th vertex
    of the finger's three segments, its tip joint and tip skin normal, for the finger's 4 angles."""

    def __init__(self, hand: Demonstrator, wrist, finger: str, stride: int = 3):
        self.chain = FingerChain(hand, wrist, finger)
        chain = finger_chain(finger)
        dof_joints = chain[:3] if finger == "thumb" else chain[1:4]
        inv = hand.rig.inverse_binds()
        self.local = []
        for j in dof_joints:
            sel = np.flatnonzero(hand.vertex_joint == JOINT_INDEX[j])[::stride]
            m = inv[JOINT_INDEX[j]]
            self.local.append(hand.vertices[sel] @ m[:3, :3].T + m[:3, 3])

    def __call__(self, x):
        """(tip (3,), tip normal (3,), skin vertices (V, 3)) in world for angles ``x (4,)``."""
        ms = self.chain.frames(x)
        verts = np.vstack([v @ m[:3, :3].T + m[:3, 3] for v, m in zip(self.local, ms)])
        return (*self.chain.tip_of(ms[-1]), verts)


def solve_finger_clear(hand: Demonstrator, sdf: ObjectSDF, wrist, angles, finger: str, target, normal,
                       pose, values=None, *, starts=None, normal_weight: float = 0.004,
                       prior_weight: float = 0.002, pen_weight: float = 3.0, allow: float = 0.0005,
                       stride: int = 3, refine: bool = True, allow_distal: float | None = None,
                       tip_weight: float = 1.0):
    """Like :func:`demonstrator.solve_finger` (tip on ``target``, pad against ``normal``) but with
    the finger's skin kept out of the object: a residual ``pen_weight * max(0, -sd - allow)`` per
    (sub-sampled) skin vertex. The solve is started from ``angles`` and from each of ``starts``
    (finger 4-vectors; an LM started inside a thin slab stays there), the best is kept; with
    ``refine`` a second solve with a weak prior follows; ``tip_weight`` < 1 makes the target a
    preference (a finger in transit) rather than a contact. Returns (angles, tip residual, depth)."""
    from scipy.optimize import least_squares

    angles = np.array(angles, dtype=np.float64)
    idx = finger_dofs(finger)
    rig = hand.rig
    skin = FingerSkin(hand, wrist, finger, stride)
    lo = np.array([rig.dofs[k].lower for k in idx])
    hi = np.array([rig.dofs[k].upper for k in idx])
    target = np.asarray(target, dtype=np.float64)
    nrm = None if normal is None else np.asarray(normal, dtype=np.float64)
    # per-vertex allowance: the distal segment (the pad pressing the target) may sink in further
    allow_v = np.full(sum(len(v) for v in skin.local), allow)
    if allow_distal is not None:
        allow_v[-len(skin.local[-1]):] = allow_distal

    def solve(x0, pw, nw):
        x0 = np.clip(x0, lo + 1e-6, hi - 1e-6)

        def res(x):
            p, n, v = skin(x)
            r = [tip_weight * (p - target)]
            if nw:
                r.append(nw * (n + nrm))
            r.append(pw * (x - x0))
            r.append(pen_weight * np.maximum(0.0, -sdf(v, pose, values) - allow_v))
            return np.concatenate(r)

        sol = least_squares(res, x0, bounds=(lo, hi), xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=200,
                            diff_step=1e-4)
        return sol.x, float(sol.cost)

    cands = [angles[idx]] + [np.asarray(s, dtype=np.float64) for s in (starts or ())]
    best = min((solve(x0, prior_weight, normal_weight if nrm is not None else 0.0) for x0 in cands),
               key=lambda r: r[1])[0]
    if refine:
        best = solve(best, 1e-4, 0.0)[0]
    angles[idx] = best
    p, _, v = skin(best)
    return angles, float(np.linalg.norm(p - target)), float(-sdf(v, pose, values).min())


def tip_positions(joint_world) -> np.ndarray:
    """(5, 3) fingertip joint positions (thumb .. little)."""
    return np.stack([joint_world[JOINT_INDEX[f"{f}_tip"], :3, 3] for f in FINGERS])


__all__ = ["ObjectSDF", "FingerSkin", "solve_finger_clear", "close_finger", "seat_palm", "tip_positions", "finger_vertices", "FingerChain"]
