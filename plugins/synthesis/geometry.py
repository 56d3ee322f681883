"""Shared geometry for the synthesis passes: the 26-vector hand pose, batched forward
kinematics, hand surface points, the object's signed distance and a small batched
Levenberg-Marquardt pose solver.

Hand pose vector (the paper's 26 DOFs): ``pose (..., 26)`` = ``[tx, ty, tz, rx, ry, rz, a_0..a_19]``:
the wrist joint's translation and rotation vector **in the object's frame** (rotation relative to a
reference rotation ``ref (3, 3)``: ``R = ref @ exp(r)``) followed by the 20 finger angles in the
hand's DOF order (:func:`hoconv.hand.dof_layout`). Keeping the wrist in the object's frame is what
makes the hand follow the object while it is held (item 6 of issue 5): the world wrist is
``object_pose(t) @ wrist_obj``.
"""
from __future__ import annotations

import numpy as np

from hoconv import so3
from hoconv.hand import FINGERS, JOINT_INDEX, JOINTS, PARENTS, HandRig, forward_kinematics

TIP_INDEX = np.array([JOINT_INDEX[f"{f}_tip"] for f in FINGERS])


# ---------------------------------------------------------------------------------------------
# pose vectors
# ---------------------------------------------------------------------------------------------
def rotvec_to_matrix(r) -> np.ndarray:
    """(..., 3, 3) from rotation vectors (..., 3)."""
    r = np.asarray(r, dtype=np.float64)
    ang = np.linalg.norm(r, axis=-1)
    return so3.to_matrix(so3.from_axis_angle(np.where(ang[..., None] > 1e-12, r, [1.0, 0, 0]), ang))


def matrix_to_rotvec(m) -> np.ndarray:
    """(..., 3) rotation vectors from (..., 3, 3) rotations (angle in [0, pi])."""
    axis, ang = so3.to_axis_angle(so3.from_matrix(m))
    return axis * ang[..., None]


def wrist_matrix(pose, ref) -> np.ndarray:
    """(..., 4, 4) wrist transforms in the object's frame from pose vectors (..., 26)."""
    pose = np.asarray(pose, dtype=np.float64)
    m = np.zeros(pose.shape[:-1] + (4, 4))
    m[..., :3, :3] = np.asarray(ref) @ rotvec_to_matrix(pose[..., 3:6])
    m[..., :3, 3] = pose[..., :3]
    m[..., 3, 3] = 1.0
    return m


def make_pose(wrist, angles, ref) -> np.ndarray:
    """(..., 26) pose vectors from wrist (..., 4, 4) in the object's frame and angles (..., 20)."""
    wrist = np.asarray(wrist, dtype=np.float64)
    rel = np.swapaxes(np.broadcast_to(ref, wrist[..., :3, :3].shape), -1, -2) @ wrist[..., :3, :3]
    return np.concatenate([wrist[..., :3, 3], matrix_to_rotvec(rel), np.asarray(angles, dtype=np.float64)], -1)


def continuous_rotvec(r) -> np.ndarray:
    """(N, 3) rotation vectors made continuous along axis 0 (r and r - 2 pi r/|r| are the same)."""
    r = np.array(r, dtype=np.float64)
    for i in range(1, len(r)):
        a = np.linalg.norm(r[i])
        if a > 1e-9:
            alt = r[i] * (1.0 - 2.0 * np.pi / a)
            if np.linalg.norm(alt - r[i - 1]) < np.linalg.norm(r[i] - r[i - 1]):
                r[i] = alt
    return r


def rebase_poses(poses, old_ref, new_ref) -> np.ndarray:
    """Express pose vectors relative to another reference rotation."""
    w = wrist_matrix(poses, old_ref)
    return make_pose(w, np.asarray(poses)[..., 6:], new_ref)


def joint_world(rig: HandRig, poses, ref) -> np.ndarray:
    """(N, 26, 4, 4) joint transforms in the object's frame for pose vectors (N, 26)."""
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    return forward_kinematics(wrist_matrix(poses, ref), rig.local_rotations(poses[:, 6:]), rig.rest_translations)


def demonstrator_rig(package) -> HandRig:
    """The demonstrator's tracking skeleton as a HandRig (no skin) from a package."""
    from hoconv.hand import Dof

    meta = package.meta.get("demonstrator") or {}
    dofs = tuple(Dof(d["joint"], d["kind"], tuple(d["axis"]), float(d["lower"]), float(d["upper"]))
                 for d in meta.get("dofs", []))
    if len(dofs) != 20:
        from hoconv.errors import PackageError
        raise PackageError("package demonstrator has no 20 DOFs (meta.demonstrator.dofs)", package.path)
    return HandRig(name="demonstrator", side="right",
                   rest_translations=package.arrays["demonstrator/rest_translations"],
                   rest_rotations=package.arrays["demonstrator/rest_rotations"], dofs=dofs,
                   vertices=np.zeros((0, 3)), faces=np.zeros((0, 3)), skin_joints=np.zeros((0, 4)),
                   skin_weights=np.zeros((0, 4)), tip_normals=np.zeros((5, 3)),
                   meta={"segment_radius": meta.get("segment_radius", {})})


# ---------------------------------------------------------------------------------------------
# hand surface points
# ---------------------------------------------------------------------------------------------
class HandSurface:
    """Points on the hand for intersection tests: skinned vertices (a subsample) of a rig with a
    skin, or points along the bones with a radius for a skeleton-only hand (the demonstrator).

    ``points(jw (N, 26, 4, 4)) -> (N, P, 3)``; ``radius (P,)`` is how far the surface lies
    outside each point (0 for skin vertices); ``joint (P,)`` the joint each point follows most.
    """

    def __init__(self, rig: HandRig, max_points: int = 2500, exclude_tips: bool = False):
        self.rig = rig
        if len(rig.vertices):
            V = len(rig.vertices)
            step = max(1, V // max_points)
            idx = np.arange(0, V, step)
            self.idx = idx
            self.w = np.asarray(rig.skin_weights)[idx]
            self.j = np.asarray(rig.skin_joints)[idx]
            self.v = np.asarray(rig.vertices)[idx]
            self.ibind = rig.inverse_binds()
            self.radius = np.zeros(len(idx))
            self.joint = self.j[np.arange(len(idx)), np.argmax(self.w, axis=1)]
            self.kind = "skin"
        else:
            radii = (rig.meta or {}).get("segment_radius") or {}
            pts, rad, jnt, par = [], [], [], []
            for c, p in enumerate(PARENTS):
                if p < 0 or JOINTS[c] == "palm" or JOINTS[p] == "wrist":
                    continue
                r = float(radii.get(JOINTS[p], 0.008) or 0.008)
                tip = JOINTS[c].endswith("_tip")
                for s in np.linspace(0.0, 0.6 if tip else 1.0, 3 if tip else 4):
                    pts.append(s)
                    par.append((p, c))
                    rad.append(r * 0.9)
                    jnt.append(p)
            self.s = np.array(pts)
            self.pairs = np.array(par)
            self.radius = np.array(rad)
            self.joint = np.array(jnt)
            self.kind = "bones"

    def points(self, jw, sel=None) -> np.ndarray:
        jw = np.asarray(jw)
        sel = slice(None) if sel is None else sel
        if self.kind == "skin":
            m = (jw @ self.ibind)[..., :3, :]  # (N, 26, 3, 4)
            w, j, v = self.w[sel], self.j[sel], self.v[sel]
            out = np.zeros(jw.shape[:1] + (len(v), 3))
            for k in range(w.shape[1]):
                mk = m[:, j[:, k]]  # (N, P, 3, 4)
                out += w[None, :, k, None] * (np.einsum("npij,pj->npi", mk[..., :3], v) + mk[..., 3])
            return out
        pairs, s = self.pairs[sel], self.s[sel]
        a = jw[:, pairs[:, 0]][..., :3, 3]
        b = jw[:, pairs[:, 1]][..., :3, 3]
        return a + (b - a) * s[None, :, None]


def skin_all(rig: HandRig, jw, chunk: int = 16) -> np.ndarray:
    """(N, V, 3) all skinned vertices, computed in chunks of frames (memory)."""
    out = np.empty((len(jw), len(rig.vertices), 3))
    for a in range(0, len(jw), chunk):
        out[a:a + chunk] = rig.skin(jw[a:a + chunk])
    return out


# ---------------------------------------------------------------------------------------------
# object signed distance
# ---------------------------------------------------------------------------------------------
class ObjectSDF:
    """Signed distance (m, negative inside) to the object's meshes, each part posed by its own
    transform relative to the object's frame: ``sd(points (N, 3) object frame, part_tf (P, 4, 4))``.
    Exact (open3d RaycastingScene) per part, queried in the part's own frame."""

    def __init__(self, parts: list[tuple[str, np.ndarray, np.ndarray]]):
        import open3d as o3d  # lazily: costs ~0.8 s at import

        self.names = [p[0] for p in parts]
        self.scenes = []
        self.bounds = []
        for _, v, f in parts:
            sc = o3d.t.geometry.RaycastingScene()
            sc.add_triangles(o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32)))
            self.scenes.append(sc)
            self.bounds.append((np.asarray(v).min(0), np.asarray(v).max(0)))
        self._o3d = o3d

    def __len__(self):
        return len(self.scenes)

    def sd(self, points, part_tf, margin: float | None = None) -> np.ndarray:
        """(N,) signed distance of object-frame points; with ``margin`` points farther than that
        outside every part's bounding box get +margin (not computed)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(pts), np.inf if margin is None else float(margin))
        for k, sc in enumerate(self.scenes):
            inv = np.linalg.inv(part_tf[k])
            local = pts @ inv[:3, :3].T + inv[:3, 3]
            if margin is not None:
                lo, hi = self.bounds[k]
                near = np.all((local > lo - margin) & (local < hi + margin), axis=1)
                if not near.any():
                    continue
                q = local[near]
            else:
                near = slice(None)
                q = local
            d = sc.compute_signed_distance(self._o3d.core.Tensor(q.astype(np.float32)), nsamples=3).numpy().astype(np.float64)
            out[near] = np.minimum(out[near], d)
        return out


# ---------------------------------------------------------------------------------------------
# pose solver
# ---------------------------------------------------------------------------------------------
def dof_bounds(rig: HandRig) -> tuple[np.ndarray, np.ndarray]:
    lo = np.concatenate([np.full(6, -np.inf), [d.lower for d in rig.dofs]])
    hi = np.concatenate([np.full(6, np.inf), [d.upper for d in rig.dofs]])
    return lo, hi


def solve_pose(rig: HandRig, x0, ref, *, tips: dict | None = None, prior=None, prior_weight=None,
               sdf: ObjectSDF | None = None, part_tf=None, surface: HandSurface | None = None,
               clearance: float = 0.0002, free=None, iters: int = 15, tip_weight: float = 300.0,
               pen_weight: float = 300.0, exclude_from_pen=(), near: float = 0.012) -> tuple[np.ndarray, dict]:
    """Levenberg-Marquardt on the 26-vector (batched finite-difference Jacobian, limits by
    projection). Residuals: fingertip joints on their targets (``tips`` {joint index: point in
    the object's frame}), closeness to ``prior`` (26,) with ``prior_weight`` (26,), and no hand
    surface point inside the object (depth + ``clearance``). Returns (pose, info) with
    ``tip_error`` (m, max) and ``penetration`` (m, max depth of the surface points)."""
    x = np.array(x0, dtype=np.float64)
    lo, hi = dof_bounds(rig)
    x = np.clip(x, lo, hi)
    tips = tips or {}
    tj = np.array(list(tips), dtype=np.int64)
    tt = np.array([tips[k] for k in tips]).reshape(-1, 3)
    prior = x.copy() if prior is None else np.asarray(prior, dtype=np.float64)
    pw = np.concatenate([np.full(3, 3.0), np.full(3, 0.3), np.full(20, 0.08)]) if prior_weight is None \
        else np.asarray(prior_weight, dtype=np.float64)
    use_pen = sdf is not None and surface is not None
    sel = None
    if use_pen:
        keep_all = ~np.isin(surface.joint, np.asarray(exclude_from_pen, dtype=np.int64))
        P0 = surface.points(joint_world(rig, x[None], ref))[0]
        d0 = sdf.sd(P0, part_tf, margin=near + 0.01) - surface.radius
        sel = np.flatnonzero(keep_all & (d0 < near))
        use_pen = len(sel) > 0
        if free is None and use_pen:
            fingers = {JOINTS[j].split("_")[0] for j in surface.joint[sel]} | {JOINTS[j].split("_")[0] for j in tips}
            free = np.array([True] * 6 + [d.joint.split("_")[0] in fingers for d in rig.dofs])
    free = np.ones(26, bool) if free is None else np.asarray(free, bool)
    fidx = np.flatnonzero(free)

    def residuals(X):
        X = np.atleast_2d(X)
        jw = joint_world(rig, X, ref)
        parts = [((X - prior) * pw)]
        if len(tj):
            parts.append((tip_weight * (jw[:, tj][..., :3, 3] - tt)).reshape(len(X), -1))
        if use_pen:
            P = surface.points(jw, sel)
            d = sdf.sd(P.reshape(-1, 3), part_tf, margin=0.02).reshape(len(X), -1)
            depth = np.maximum(0.0, clearance + surface.radius[sel][None] - d)
            parts.append(pen_weight * depth)
        return np.concatenate(parts, axis=1)

    lam = 1e-3
    eps = 1e-5
    r = residuals(x)[0]
    cost = float(r @ r)
    for _ in range(iters):
        X = np.repeat(x[None], 1 + len(fidx), axis=0)
        X[np.arange(1, len(fidx) + 1), fidx] += eps
        R = residuals(X)
        J = (R[1:] - R[0]).T / eps  # (m, nfree)
        g = J.T @ R[0]
        H = J.T @ J
        improved = False
        for _try in range(6):
            step = np.linalg.solve(H + lam * (np.diag(np.diag(H)) + 1e-9 * np.eye(len(fidx))), -g)
            xn = x.copy()
            xn[fidx] += step
            xn = np.clip(xn, lo, hi)
            rn = residuals(xn)[0]
            cn = float(rn @ rn)
            if cn < cost:
                x, r, improved = xn, rn, True
                lam = max(lam * 0.3, 1e-7)
                done = cost - cn < 1e-4 * max(cost, 1e-30) or np.max(np.abs(step)) < 1e-7
                cost = cn
                break
            lam *= 10.0
        if not improved or done:
            break
    jw = joint_world(rig, x[None], ref)[0]
    info = {"tip_error": float(np.max(np.linalg.norm(jw[tj, :3, 3] - tt, axis=1))) if len(tj) else 0.0,
            "penetration": 0.0, "cost": cost}
    if sdf is not None and surface is not None:
        d = sdf.sd(surface.points(jw[None]).reshape(-1, 3), part_tf, margin=0.02) - surface.radius
        info["penetration"] = float(max(0.0, np.max(-d[keep_all]) if keep_all.any() else 0.0))
    return x, info


PALM_JOINTS = tuple(JOINT_INDEX[j] for j in ("wrist", "palm", "index_metacarpal", "middle_metacarpal",
                                               "ring_metacarpal", "little_metacarpal", "index_proximal",
                                               "middle_proximal", "ring_proximal", "little_proximal"))


def palm_push(rig: HandRig, pose, ref, sdf: ObjectSDF, part_tf, clearance: float = 0.0002,
              max_push: float = 0.04) -> tuple[np.ndarray, float]:
    """Move the whole hand rigidly along the back of the palm (+Y of the wrist) until no palm
    vertex is inside the object: (pose, push distance). A rig without skin is returned as is."""
    if not len(rig.vertices) or sdf is None:
        return np.asarray(pose, dtype=np.float64), 0.0
    w = np.asarray(rig.skin_weights)
    j = np.asarray(rig.skin_joints)
    dom = j[np.arange(len(j)), np.argmax(w, axis=1)]
    idx = np.flatnonzero(np.isin(dom, PALM_JOINTS))
    jw = joint_world(rig, np.asarray(pose)[None], ref)[0]
    v = rig.skin(jw)[idx]
    back = wrist_matrix(pose, ref)[:3, 1]

    def depth(s):
        return float(-np.min(sdf.sd(v + s * back, part_tf, margin=0.01))) + clearance

    if depth(0.0) <= 0.0:
        return np.asarray(pose, dtype=np.float64), 0.0
    lo, hi = 0.0, max_push
    if depth(hi) > 0.0:
        return np.asarray(pose, dtype=np.float64), 0.0
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if depth(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    out = np.array(pose, dtype=np.float64)
    out[:3] += hi * back
    return out, hi


def finger_clear(rig: HandRig, pose, ref, sdf: ObjectSDF, part_tf, clearance: float = 0.0002,
                 keep=()) -> np.ndarray:
    """Per finger whose skin enters the object: the smallest change of its flexion (all its flex
    angles scaled by 1 - s, s in [-0.6, 0.6]) or abduction (+-0.3 rad) that clears the object
    (else the one with the least depth). Fingers named in ``keep`` are left alone."""
    if not len(rig.vertices) or sdf is None:
        return np.asarray(pose, dtype=np.float64)
    w = np.asarray(rig.skin_weights)
    jn = np.asarray(rig.skin_joints)
    dom = jn[np.arange(len(jn)), np.argmax(w, axis=1)]
    x = np.array(pose, dtype=np.float64)
    lo, hi = dof_bounds(rig)
    for f in FINGERS:
        if f in keep:
            continue
        joints = [JOINT_INDEX[j] for j in finger_chain_of(f)]
        idx = np.flatnonzero(np.isin(dom, joints))
        flex = np.array([6 + k for k, d in enumerate(rig.dofs) if d.joint.startswith(f + "_") and d.kind == "flex"])
        abd = np.array([6 + k for k, d in enumerate(rig.dofs) if d.joint.startswith(f + "_") and d.kind == "abduct"])
        surf = HandSurface.__new__(HandSurface)
        surf.kind, surf.w, surf.j, surf.v = "skin", w[idx], jn[idx], np.asarray(rig.vertices)[idx]
        surf.ibind = rig.inverse_binds()

        def depth(xx):
            P = surf.points(joint_world(rig, xx[None], ref))[0]
            return float(-np.min(sdf.sd(P, part_tf, margin=0.01))) + clearance

        d0 = depth(x)
        if d0 <= 0.0:
            continue
        cands = []
        for s in (0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6):
            for sg in (1.0, -1.0):
                c = x.copy()
                c[flex] = x[flex] * (1.0 - sg * s)
                cands.append((s, c))
        for a in (0.1, 0.2, 0.3):
            for sg in (1.0, -1.0):
                c = x.copy()
                c[abd] = x[abd] + sg * a
                cands.append((a, c))
        best, bd = x, d0
        for s, c in sorted(cands, key=lambda z: z[0]):
            c = np.clip(c, lo, hi)
            d = depth(c)
            if d < bd:
                best, bd = c, d
            if d <= 0.0:
                break
        x = best
    return x


def finger_chain_of(f: str) -> list[str]:
    from hoconv.hand import finger_chain
    return finger_chain(f)
