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

from hoconv import parallel, so3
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


class _Kinematics:
    """Per-rig constants of :func:`joint_world`: rest rotation matrices, DOF axes, and for every
    joint the DOFs that rotate it (in listed order)."""

    def __init__(self, rig: HandRig):
        self.rest_r = so3.to_matrix(so3.normalize(np.asarray(rig.rest_rotations, dtype=np.float64)))
        self.rest_t = np.asarray(rig.rest_translations, dtype=np.float64)
        axes = np.array([d.axis for d in rig.dofs], dtype=np.float64).reshape(-1, 3)
        self.axes = axes / np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-30)
        self.by_joint = [[k for k, d in enumerate(rig.dofs) if JOINT_INDEX[d.joint] == j] for j in range(26)]
        from hoconv.hand import TOPO_ORDER
        self.order = [j for j in TOPO_ORDER if PARENTS[j] >= 0]
        # the joints level by level from the wrist (each level one batched product); the first and
        # second DOF of each joint (index 20 = none: an identity rotation)
        depth = {}
        for j in TOPO_ORDER:
            depth[j] = 0 if PARENTS[j] < 0 else depth[PARENTS[j]] + 1
        self.levels = [(np.array([j for j in self.order if depth[j] == L]),
                        np.array([PARENTS[j] for j in self.order if depth[j] == L]))
                       for L in range(1, max(depth.values()) + 1)]
        self.simple = all(len(b) <= 2 for b in self.by_joint)
        n = len(rig.dofs)
        self.d1 = np.array([b[0] if len(b) > 0 else n for b in self.by_joint])
        self.d2 = np.array([b[1] if len(b) > 1 else n for b in self.by_joint])
        self.one = np.array([j for j, b in enumerate(self.by_joint) if len(b) == 1], dtype=np.int64)
        self.two = np.array([j for j, b in enumerate(self.by_joint) if len(b) == 2], dtype=np.int64)
        # for :func:`dof_axes`: each DOF's joint, the DOFs after it on that joint (applied after
        # it in the local rotation), and which joints it moves (its joint and every descendant)
        self.dof_joint = np.array([JOINT_INDEX[d.joint] for d in rig.dofs], dtype=np.int64)
        self.after = [b[b.index(k) + 1:] for k, d in enumerate(rig.dofs) for b in [self.by_joint[JOINT_INDEX[d.joint]]]]
        moves = np.zeros((n, 26))
        for k, j in enumerate(self.dof_joint):
            for c in range(26):
                a = c
                while a >= 0 and a != j:
                    a = PARENTS[a]
                moves[k, c] = float(a == j)
        self.moves = moves
        self.next_dof = np.array([b[0] if b else -1 for b in self.after], dtype=np.int64)


_KIN: dict = {}


def _kin(rig: HandRig) -> _Kinematics:
    key = id(rig)
    hit = _KIN.get(key)
    if hit is None or hit[0] is not rig:
        hit = (rig, _Kinematics(rig))
        _KIN[key] = hit
    return hit[1]


def _axis_rotations(axes, angles) -> np.ndarray:
    """(N, D, 3, 3) rotations about unit ``axes`` (D, 3) by ``angles`` (N, D) (Rodrigues)."""
    c, s = np.cos(angles)[..., None, None], np.sin(angles)[..., None, None]
    K = np.zeros(axes.shape[:1] + (3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = axes[:, 2], -axes[:, 1], axes[:, 0]
    outer = axes[:, :, None] * axes[:, None, :]
    return c * np.eye(3) + s * K + (1.0 - c) * outer


def wrist_matrix_fast(pose, ref) -> np.ndarray:
    """:func:`wrist_matrix` for (N, 26) poses by Rodrigues' formula (same result to rounding)."""
    r = pose[:, 3:6]
    ang = np.linalg.norm(r, axis=1)
    axis = np.where(ang[:, None] > 1e-12, r / np.maximum(ang, 1e-300)[:, None], [1.0, 0.0, 0.0])
    c, s_ = np.cos(ang)[:, None, None], np.sin(ang)[:, None, None]
    K = np.zeros((len(r), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    Rr = c * np.eye(3) + s_ * K + (1.0 - c) * axis[:, :, None] * axis[:, None, :]
    m = np.zeros((len(r), 4, 4))
    m[:, :3, :3] = np.asarray(ref, dtype=np.float64) @ Rr
    m[:, :3, 3] = pose[:, :3]
    m[:, 3, 3] = 1.0
    return m


def joint_world(rig: HandRig, poses, ref) -> np.ndarray:
    """(N, 26, 4, 4) joint transforms in the object's frame for pose vectors (N, 26).

    Same result as :func:`hoconv.hand.forward_kinematics` with :meth:`HandRig.local_rotations`
    (local rotation = rest * R(dof0) * R(dof1)), computed with rotation matrices in one batch."""
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    kin = _kin(rig)
    N = len(poses)
    R = np.empty((N, 26, 3, 3))
    t = np.empty((N, 26, 3))
    W = wrist_matrix_fast(poses, ref)
    if not len(rig.dofs):
        return forward_kinematics(W, rig.local_rotations(poses[:, 6:]), rig.rest_translations)
    D = _axis_rotations(kin.axes, poses[:, 6:6 + len(kin.axes)])
    root = JOINT_INDEX["wrist"]
    R[:, root], t[:, root] = W[:, :3, :3], W[:, :3, 3]
    if kin.simple:
        # local rotations rest * R(dof0) * R(dof1) (N, 26, 3, 3), the products only where a joint
        # has DOFs (the same numbers: a product with the identity is exact)
        loc = np.empty((N, 26, 3, 3))
        loc[:] = kin.rest_r[None]
        if len(kin.one):
            loc[:, kin.one] = kin.rest_r[kin.one][None] @ D[:, kin.d1[kin.one]]
        if len(kin.two):
            loc[:, kin.two] = kin.rest_r[kin.two][None] @ D[:, kin.d1[kin.two]] @ D[:, kin.d2[kin.two]]
        for js, ps in kin.levels:
            Rp = R[:, ps]
            R[:, js] = Rp @ loc[:, js]
            t[:, js] = (Rp @ kin.rest_t[js][..., None])[..., 0] + t[:, ps]
        out = np.zeros((N, 26, 4, 4))
        out[..., :3, :3] = R
        out[..., :3, 3] = t
        out[..., 3, 3] = 1.0
        return out
    for j in kin.order:
        p = PARENTS[j]
        loc = kin.rest_r[j]
        for k in kin.by_joint[j]:
            loc = loc @ D[:, k]
        R[:, j] = R[:, p] @ loc
        t[:, j] = R[:, p] @ kin.rest_t[j] + t[:, p]
    out = np.zeros((N, 26, 4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def dof_axes(rig: HandRig, pose, jw) -> tuple[np.ndarray, np.ndarray]:
    """(axes (D, 3) unit, origins (D, 3)) of the finger DOFs in the object's frame at one pose
    (26,) with joint transforms ``jw`` (26, 4, 4): turning DOF k by ``dq`` turns every joint it
    moves (``_kin(rig).moves``) by ``dq`` about that axis through that origin. With the local
    rotation ``rest R(a_0 q_0) R(a_1 q_1) ...`` of a joint of world rotation ``R_j``, DOF i's
    axis is ``R_j (R(a_(i+1) q_(i+1)) ...)^T a_i`` and its origin the joint's position."""
    kin = _kin(rig)
    R = jw[:, :3, :3]
    a = kin.axes
    if any(kin.after):
        D = _axis_rotations(kin.axes, np.asarray(pose, dtype=np.float64)[None, 6:6 + len(kin.axes)])[0]
        if kin.simple:   # at most one DOF after each: a_k <- R(a_next q_next)^T a_k at once
            nxt = kin.next_dof
            has = nxt >= 0
            a = a.copy()
            a[has] = np.einsum("kji,kj->ki", D[nxt[has]], a[has])
        else:
            a = a.copy()
            for k, after in enumerate(kin.after):
                for i in after:                 # (D_(i+1)^T first: the DOF next to it)
                    a[k] = D[i].T @ a[k]
    return np.einsum("kij,kj->ki", R[kin.dof_joint], a), jw[kin.dof_joint, :3, 3]


def pose_axes(rig: HandRig, pose, ref, jw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(wrist axes (3, 3), DOF axes (D, 3), DOF origins (D, 3)), object frame, at one pose: the
    axis about which the whole hand turns (through the wrist) as each wrist rotation value grows
    (the world rotation is ``ref exp([r]x)``: row i is ``ref J_l(r) e_i``,
    :func:`so3.rotvec_left_jacobian`), and :func:`dof_axes`."""
    wax = (np.asarray(ref, dtype=np.float64) @ so3.rotvec_left_jacobian(np.asarray(pose, np.float64)[3:6])).T
    axes, origins = dof_axes(rig, pose, jw) if len(rig.dofs) else (np.zeros((0, 3)), np.zeros((0, 3)))
    return wax, axes, origins


def point_jacobian(rig: HandRig, pose, ref, jw, X, W, axes=None) -> np.ndarray:
    """(26, 3, P) derivatives of points ``p = sum_j X_j`` (coordinates first) with respect to the
    26 pose values at ``pose`` (joint transforms ``jw`` (26, 4, 4), reference rotation ``ref``),
    where ``X`` (26, 3, P) is each joint's weighted share of each point (object frame; for a
    skinned vertex ``w_j M_j ibind_j v``) and ``W`` (26, P) its weight: wrist translation, wrist
    rotation vector (:func:`pose_axes`, through the wrist), finger DOFs (:func:`dof_axes`: a DOF
    turns the shares of the joints it moves; ``axes``: :func:`pose_axes` at this pose, if known).
    Exact (the linearisation a finite difference approximates). Coordinates first: every product
    runs along the points."""
    kin = _kin(rig)
    X = np.asarray(X, dtype=np.float64)
    W = np.asarray(W, dtype=np.float64)
    P = X.shape[2]
    nd = len(kin.axes)
    out = np.zeros((6 + nd, 3, P))
    ws = W.sum(0)
    out[0, 0] = out[1, 1] = out[2, 2] = ws
    wax, axes, origins = pose_axes(rig, pose, ref, jw) if axes is None else axes
    rel = X.sum(0) - jw[JOINT_INDEX["wrist"], :3, 3][:, None] * ws               # (3, P)
    out[3:6] = _cross_first(wax[:, :, None], rel[None])
    if nd:
        S = (kin.moves @ X.reshape(26, -1)).reshape(nd, 3, P)                    # what each DOF turns
        out[6:] = _cross_first(axes[:, :, None], S - origins[:, :, None] * (kin.moves @ W)[:, None, :])
    return out


def _cross_first(a, b) -> np.ndarray:
    """Cross products of broadcast (..., 3, N) arrays (coordinates on the second-last axis)."""
    return np.stack([a[..., 1, :] * b[..., 2, :] - a[..., 2, :] * b[..., 1, :],
                     a[..., 2, :] * b[..., 0, :] - a[..., 0, :] * b[..., 2, :],
                     a[..., 0, :] * b[..., 1, :] - a[..., 1, :] * b[..., 0, :]], axis=-2)


def joint_shares(jw, joints) -> tuple[np.ndarray, np.ndarray]:
    """(X (26, 3, N), W (26, N)) of joint positions (``joints`` (N,) indices) for
    :func:`point_jacobian`."""
    joints = np.asarray(joints, dtype=np.int64)
    X = np.zeros((26, 3, len(joints)))
    W = np.zeros((26, len(joints)))
    X[joints, :, np.arange(len(joints))] = np.asarray(jw)[joints, :3, 3]
    W[joints, np.arange(len(joints))] = 1.0
    return X, W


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
            self.dense = np.zeros((len(idx), 26))                # (P, 26) every joint's weight
            np.add.at(self.dense, (np.repeat(np.arange(len(idx)), self.j.shape[1]), self.j.reshape(-1)),
                      self.w.reshape(-1))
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

    def shares(self, jw, sel=None) -> tuple[np.ndarray, np.ndarray]:
        """(X (26, 3, P), W (26, P)) of one pose's joint transforms ``jw`` (26, 4, 4): each
        joint's weighted share of each point (coordinates first) and its weight
        (``points == X.sum(0).T`` to rounding), for :func:`point_jacobian`."""
        jw = np.asarray(jw)
        sel = slice(None) if sel is None else sel
        if self.kind == "skin":
            Wd = self.dense[sel].T                              # (26, P)
            m = (jw @ self.ibind)[:, :3, :]                     # (26, 3, 4)
            V = m[:, :, :3] @ self.v[sel].T + m[:, :, 3, None]  # (26, 3, P)
            return Wd[:, None, :] * V, Wd
        pairs, s = self.pairs[sel], self.s[sel]
        n = len(pairs)
        W = np.zeros((26, n))
        i = np.arange(n)
        np.add.at(W, (pairs[:, 0], i), 1.0 - s)
        np.add.at(W, (pairs[:, 1], i), s)
        return W[:, None, :] * np.asarray(jw)[:, :3, 3, None], W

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
def open3d_core():
    """open3d's compiled module (:func:`hoconv.o3d.core`: loaded so that workers can fork)."""
    from hoconv import o3d

    return o3d.core()


def query_threads() -> int:
    """Threads of an open3d query: its default, or one while :mod:`hoconv.parallel` workers fill
    the cores (in a worker, or here while they run). Each point's answer is the same either way.
    (open3d's pool is started on one CPU, :mod:`hoconv.o3d`, so its default is one thread too;
    the choice stays here for a pool that someone else started.)"""
    return 1 if parallel.sharing() else 0


def closest_on_triangles(tri, p) -> np.ndarray:
    """(N, 3) closest points of triangles (N, 3, 3) to points (N, 3), in float64: Ericson's
    "ClosestPtPointTriangle" (Real-Time Collision Detection 5.1.5) over all rows at once, its
    Voronoi regions tested in the book's order (the first that holds wins)."""
    tri = np.asarray(tri, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac = b - a, c - a

    def dot(u, v):
        return np.einsum("ij,ij->i", u, v)

    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    def ratio(num, den):  # num / den, 0 where den is 0 (that region is never chosen there)
        return num / np.where(den == 0.0, 1.0, den)

    den = va + vb + vc
    out = a + ab * ratio(vb, den)[:, None] + ac * ratio(vc, den)[:, None]  # the face (region 6)
    # the Voronoi regions in reverse order of the book's tests, so that the first that holds wins
    m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    out[m] = (b + (c - b) * ratio(d4 - d3, (d4 - d3) + (d5 - d6))[:, None])[m]
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out[m] = (a + ac * ratio(d2, d2 - d6)[:, None])[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out[m] = (a + ab * ratio(d1, d1 - d3)[:, None])[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    return out


class ObjectSDF:
    """Signed distance (m, negative inside) to the object's meshes, each part posed by its own
    transform relative to the object's frame: ``sd(points (N, 3) object frame, part_tf (P, 4, 4))``.
    Exact (open3d RaycastingScene) per part, queried in the part's own frame."""

    def __init__(self, parts: list[tuple[str, np.ndarray, np.ndarray]]):
        o3d = open3d_core()  # lazily

        self.names = [p[0] for p in parts]
        self.scenes = []
        self.bounds = []
        self.triangles = []
        for _, v, f in parts:
            self.triangles.append(np.asarray(v, np.float64)[np.asarray(f, np.int64)])
            sc = o3d.t.geometry.RaycastingScene()
            sc.add_triangles(o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32)))
            self.scenes.append(sc)
            self.bounds.append((np.asarray(v).min(0), np.asarray(v).max(0)))
        self._o3d = o3d

    def __len__(self):
        return len(self.scenes)

    def _query(self, k: int, local, inside=None) -> tuple[np.ndarray, np.ndarray]:
        """(signed distance (N,), its gradient (N, 3)) of points (N, 3) in part ``k``'s frame
        (``inside`` (N,) bool: their side, when the caller knows it already); see
        :meth:`_queries`."""
        return self._queries([(k, local, inside)])[0]

    def _queries(self, items) -> list[tuple[np.ndarray, np.ndarray]]:
        """:meth:`_query` of several ``(part k, points (N, 3) in its frame, inside or None)`` at
        once.

        open3d finds the closest triangle and the side (ray parity, ``compute_occupancy``, 3
        rays); the closest point on that triangle is then computed again in float64: open3d's own
        float32 closest point (and ``compute_signed_distance``) is off by up to ~2 um on large
        triangles, noise that stalled the pose solver at different points for the same animation
        read from glTF or USD. The gradient is the unit direction from the closest surface point
        (the face normal when the point lies on the surface). The float64 closest points of all
        the items are one call (row by row the same numbers; its cost is mostly per call)."""
        if not items:
            return []
        o3 = self._o3d
        sides, tris, normals, locals_ = [], [], [], []
        for k, local, inside in items:
            sc = self.scenes[k]
            q = o3.core.Tensor(np.ascontiguousarray(local, dtype=np.float32))
            if inside is None:
                inside = sc.compute_occupancy(q, nthreads=query_threads(), nsamples=3).numpy() > 0.5
            cp = sc.compute_closest_points(q, nthreads=query_threads())
            sides.append(np.where(inside, -1.0, 1.0))
            tris.append(self.triangles[k][cp["primitive_ids"].numpy().astype(np.int64)])
            normals.append(cp["primitive_normals"].numpy().astype(np.float64))
            locals_.append(np.asarray(local, dtype=np.float64))
        allc = closest_on_triangles(np.concatenate(tris), np.concatenate(locals_))
        out, at = [], 0
        for sign, fn, local in zip(sides, normals, locals_):
            c = allc[at:at + len(local)]
            at += len(local)
            v = local - c
            dist = np.linalg.norm(v, axis=1)
            grad = np.where((dist > 1e-9)[:, None], v / np.maximum(dist, 1e-30)[:, None] * sign[:, None], fn)
            out.append((sign * dist, grad))
        return out

    def depth_inside(self, k: int, local) -> np.ndarray:
        """(N,) how deep points (N, 3) in part ``k``'s frame lie inside it (0 outside): the side
        first (cheap ray parity), the exact distance (:meth:`_query`) only for the points inside."""
        local = np.asarray(local, dtype=np.float64)
        out = np.zeros(len(local))
        if not len(local):
            return out
        o3 = self._o3d
        q = o3.core.Tensor(np.ascontiguousarray(local, dtype=np.float32))
        inside = np.flatnonzero(self.scenes[k].compute_occupancy(q, nthreads=query_threads(), nsamples=3).numpy() > 0.5)
        if len(inside):
            out[inside] = np.maximum(0.0, -self._query(k, local[inside], np.ones(len(inside), bool))[0])
        return out

    def sd(self, points, part_tf, margin: float | None = None) -> np.ndarray:
        """(N,) signed distance of object-frame points; with ``margin`` points farther than that
        outside every part's bounding box get +margin (not computed). The last call's answer is
        kept: the same points asked again (a pose solve ends where the next one starts, both
        measuring the whole skin there) are not queried twice."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        tf = np.ascontiguousarray(part_tf, dtype=np.float64)
        key = (pts.tobytes(), tf.tobytes(), margin)
        last = getattr(self, "_last_sd", None)
        if last is not None and last[0] == key:
            return last[1].copy()
        out = self.sd_grad(pts, tf, margin, with_grad=False)[0]
        self._last_sd = (key, out.copy())
        return out

    def sd_grad(self, points, part_tf, margin: float | None = 0.02, with_grad: bool = True) \
            -> tuple[np.ndarray, np.ndarray | None]:
        """(signed distance (N,), its gradient (N, 3), object frame) of object-frame points; with
        ``margin``, points farther than that outside every part's box get +margin and a zero
        gradient (not computed)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(pts), np.inf if margin is None else float(margin))
        grad = np.zeros((len(pts), 3)) if with_grad else None
        part_tf = np.asarray(part_tf, dtype=np.float64)
        invs = np.linalg.inv(part_tf[:len(self.scenes)])
        items, where = [], []
        for k in range(len(self.scenes)):
            inv = invs[k]
            lt = inv[:3, :3] @ pts.T + inv[:3, 3, None]             # (3, N): the tests run along N
            if margin is None:
                near = np.arange(len(pts))
            else:
                lo, hi = self.bounds[k]
                near = np.flatnonzero(((lt > (lo - margin)[:, None]) & (lt < (hi + margin)[:, None])).all(axis=0))
            if len(near):
                items.append((k, np.ascontiguousarray(lt[:, near].T), None))
                where.append(near)
        for (k, _l, _i), near, (d, gl) in zip(items, where, self._queries(items)):
            better = d < out[near]
            idx = near[better]
            out[idx] = d[better]
            if with_grad:
                grad[idx] = gl[better] @ part_tf[k][:3, :3].T
        return out, grad


# ---------------------------------------------------------------------------------------------
# pose solver
# ---------------------------------------------------------------------------------------------
#: solve_pose's default prior weights: wrist translation (per m), rotation, finger angles (per rad)
PRIOR_WEIGHT = np.concatenate([np.full(3, 3.0), np.full(3, 0.3), np.full(20, 0.08)])
#: the clearing solve of :func:`clear_interval`: ``CLEAR_STEPS`` short steps, each with prior
#: weights 100 times the default towards the previous one (a proximal-point iteration): each
#: step well conditioned, so the pose that leaves the object is the one nearest the
#: interpolated pose and continuous in the input (one solve with the default weights has a flat
#: valley of ways out, and its end point followed float noise of the input: the same animation
#: from glTF, USD or FBX gave different hands)
CLEAR_STEPS = 4
#: solve_pose skips the distance query of points that a lower bound keeps outside the clearance
#: (off: every point queried; the same solve, slower). The bound has ``BOUND_SLACK`` of slack: a
#: distance is measured to the triangle open3d's float32 search picks, which can be ~1 um farther
#: than the nearest
SKIP_FAR = True
BOUND_SLACK = 1e-5
CLEAR_PRIOR_WEIGHT = 100.0 * PRIOR_WEIGHT


def dof_bounds(rig: HandRig) -> tuple[np.ndarray, np.ndarray]:
    lo = np.concatenate([np.full(6, -np.inf), [d.lower for d in rig.dofs]])
    hi = np.concatenate([np.full(6, np.inf), [d.upper for d in rig.dofs]])
    return lo, hi


def solve_pose(rig: HandRig, x0, ref, *, tips: dict | None = None, prior=None, prior_weight=None,
               sdf: ObjectSDF | None = None, part_tf=None, surface: HandSurface | None = None,
               clearance: float = 0.0002, free=None, iters: int = 15, tip_weight: float = 300.0,
               pen_weight: float = 300.0, exclude_from_pen=(), near: float = 0.012, normals: dict | None = None,
               normal_weight: float = 1.0) -> tuple[np.ndarray, dict]:
    """Levenberg-Marquardt on the 26-vector (exact Jacobian, :func:`point_jacobian`; limits by
    projection). Residuals: fingertip joints on their targets (``tips`` {joint index: point in
    the object's frame}), closeness to ``prior`` (26,) with ``prior_weight`` (26,), and no hand
    surface point inside the object (depth + ``clearance``), and with ``normals`` {tip joint:
    outward surface normal} the finger pad's outward normal (the rig's ``tip_normals``) turned
    against the surface normal (the pad lies flat on the target instead of digging its edge in).
    Returns (pose, info) with
    ``tip_error`` (m, max) and ``penetration`` (m, max depth of the surface points)."""
    x = np.array(x0, dtype=np.float64)
    lo, hi = dof_bounds(rig)
    x = np.clip(x, lo, hi)
    tips = tips or {}
    tj = np.array(list(tips), dtype=np.int64)
    tt = np.array([tips[k] for k in tips]).reshape(-1, 3)
    prior = x.copy() if prior is None else np.asarray(prior, dtype=np.float64)
    pw = PRIOR_WEIGHT if prior_weight is None \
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
    nj, nt, nl = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    if normals and len(rig.vertices) and np.any(rig.tip_normals):
        ib = rig.inverse_binds()
        nj = np.array(list(normals), dtype=np.int64)
        nt = np.array([normals[k] for k in normals], dtype=np.float64).reshape(-1, 3)
        nl = np.stack([ib[j][:3, :3] @ np.asarray(rig.tip_normals)[FINGERS.index(JOINTS[j][:-4])] for j in nj])
        nl = nl / np.maximum(np.linalg.norm(nl, axis=1, keepdims=True), 1e-30)

    rad = surface.radius[sel] if use_pen else None
    J_prior = np.diag(pw)[:, fidx]
    # a lower bound of every selected point's signed distance at the current pose: exact where it
    # was queried, else an earlier one less how far the point has moved since (the distance is
    # 1-Lipschitz). A trial pose queries only the points that bound allows to be inside the
    # clearance: the others' rows are exactly 0 either way, so the solve is the same, cheaper
    bound = {"P": P0[sel], "low": d0[sel] + rad} if use_pen else None

    def evaluate(xx):
        """(residual vector, (joint transforms, penetration rows' activity and gradient or
        None)) at one pose."""
        jw = joint_world(rig, xx[None], ref)
        parts = [(xx - prior) * pw]
        if len(tj):
            parts.append((tip_weight * (jw[0, tj, :3, 3] - tt)).reshape(-1))
        if len(nj):
            parts.append((normal_weight * (np.einsum("kij,kj->ki", jw[0, nj, :3, :3], nl) + nt)).reshape(-1))
        if not use_pen:
            return np.concatenate(parts), (jw[0], None)
        P = surface.points(jw, sel)[0]
        d = bound["low"] - np.linalg.norm(P - bound["P"], axis=1)
        grad = np.zeros((len(P), 3))
        need = np.flatnonzero(d <= clearance + rad + BOUND_SLACK) if SKIP_FAR else np.arange(len(P))
        if len(need):
            d[need], grad[need] = sdf.sd_grad(P[need], part_tf, margin=0.02)
        depth = clearance + rad - d
        act = depth > 0.0
        return np.concatenate(parts + [pen_weight * np.where(act, depth, 0.0)]), (jw[0], (act, grad), (P, d))

    def jacobian(xx, lin):
        """(m, nfree) Jacobian of :func:`evaluate`'s residuals at ``xx``: the kinematics exactly
        (:func:`point_jacobian`), the object's distance linearised at the pose (its gradient)."""
        jw, pen = lin[:2]
        axes = pose_axes(rig, xx, ref, jw)
        rows = [J_prior]
        if len(tj):
            Jt = point_jacobian(rig, xx, ref, jw, *joint_shares(jw, tj), axes=axes)[fidx]   # (nfree, 3, nt)
            rows.append(tip_weight * np.swapaxes(Jt, 1, 2).reshape(len(fidx), -1).T)
        if len(nj):
            n = np.einsum("kij,kj->ik", jw[nj, :3, :3], nl)                          # (3, nn)
            wax, dax, _o = axes
            dn = np.zeros((26, 3, len(nj)))
            dn[3:6] = _cross_first(wax[:, :, None], n[None])
            dn[6:] = _kin(rig).moves[:, None, nj] * _cross_first(dax[:, :, None], n[None])
            rows.append(normal_weight * np.swapaxes(dn[fidx], 1, 2).reshape(len(fidx), -1).T)
        if use_pen:
            act, grad = pen
            dP = point_jacobian(rig, xx, ref, jw, *surface.shares(jw, sel), axes=axes)[fidx]   # (nfree, 3, npts)
            rows.append((-pen_weight * act[None] * np.einsum("fip,pi->fp", dP, grad)).T)
        return np.concatenate(rows, axis=0)

    # Gauss-Newton / Levenberg-Marquardt: the kinematics' exact Jacobian, the object's distance
    # linearised at the current pose (its exact gradient), so a Jacobian costs no distance query
    lam = 1e-3
    r, lin = evaluate(x)
    cost = float(r @ r)
    for _ in range(iters):
        J = jacobian(x, lin)
        g = J.T @ r
        H = J.T @ J
        improved = False
        done = False
        for _try in range(6):
            step = np.linalg.solve(H + lam * (np.diag(np.diag(H)) + 1e-9 * np.eye(len(fidx))), -g)
            xn = x.copy()
            xn[fidx] += step
            xn = np.clip(xn, lo, hi)
            rn, linn = evaluate(xn)
            cn = float(rn @ rn)
            if cn < cost:
                x, r, lin, improved = xn, rn, linn, True
                if use_pen:
                    bound["P"], bound["low"] = lin[2]
                lam = max(lam * 0.3, 1e-7)
                done = cost - cn < 1e-4 * max(cost, 1e-30) or np.max(np.abs(step)) < 1e-7
                cost = cn
                break
            lam *= 10.0
        if not improved or done:
            break
    jw = lin[0]
    info = {"tip_error": float(np.max(np.linalg.norm(jw[tj, :3, 3] - tt, axis=1))) if len(tj) else 0.0,
            "penetration": 0.0, "cost": cost}
    if sdf is not None and surface is not None:
        # (the margin of the next solve's first query, which starts here: answered from memory)
        d = sdf.sd(surface.points(jw[None]).reshape(-1, 3), part_tf, margin=max(near + 0.01, 0.02)) - surface.radius
        info["penetration"] = float(max(0.0, np.max(-d[keep_all]) if keep_all.any() else 0.0))
    return x, info


def surface_normal(sdf: ObjectSDF, point, part_tf, h: float = 0.001) -> np.ndarray:
    """(3,) outward unit normal of the object at ``point`` (object frame): the signed distance's
    central-difference gradient over +-``h`` (smooth over small float changes of the point)."""
    p = np.asarray(point, dtype=np.float64).reshape(3)
    offs = np.concatenate([np.eye(3), -np.eye(3)]) * h
    d = sdf.sd(p[None] + offs, part_tf)
    g = (d[:3] - d[3:]) / (2 * h)
    n = np.linalg.norm(g)
    return g / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])


PALM_JOINTS = tuple(JOINT_INDEX[j] for j in ("wrist", "palm", "index_metacarpal", "middle_metacarpal",
                                               "ring_metacarpal", "little_metacarpal", "index_proximal",
                                               "middle_proximal", "ring_proximal", "little_proximal"))


WAY_OUT_STEP = 0.002       # m: palm_push's steps along the way out before bisecting
WAY_OUT_AGREEMENT = 0.1    # the palm's inside normals must agree this much (|sum w n| / sum w)


def palm_push(rig: HandRig, pose, ref, sdf: ObjectSDF, part_tf, clearance: float = 0.0002,
              max_push: float = 0.04, way_out: bool = False) -> tuple[np.ndarray, float]:
    """Move the whole hand rigidly along the back of the palm (+Y of the wrist) until no palm
    vertex is inside the object: (pose, push distance). Where that does not get it out within
    ``max_push`` (the palm between two parts, or pushed along a long part) and ``way_out`` is
    set, along the way out of the palm vertices inside instead (their depth-weighted mean outward
    normal, if they agree on it), to the first free push in ``WAY_OUT_STEP`` steps (not past a
    small part beyond). A rig without skin is returned as is; a palm that is not freed is left
    where it is."""
    if not len(rig.vertices) or sdf is None:
        return np.asarray(pose, dtype=np.float64), 0.0
    w = np.asarray(rig.skin_weights)
    j = np.asarray(rig.skin_joints)
    dom = j[np.arange(len(j)), np.argmax(w, axis=1)]
    idx = np.flatnonzero(np.isin(dom, PALM_JOINTS))
    surf = HandSurface.__new__(HandSurface)
    surf.kind, surf.w, surf.j, surf.v = "skin", w[idx], j[idx], np.asarray(rig.vertices)[idx]
    surf.ibind = rig.inverse_binds()
    v = surf.points(joint_world(rig, np.asarray(pose)[None], ref))[0]
    back = wrist_matrix(pose, ref)[:3, 1]
    # a vertex's distance changes by at most |s - s0| when the hand moves by s - s0 (unit
    # direction): one whose last distance (or the +0.01 cap, itself a lower bound) minus that is
    # above the clearance cannot be in the way at s, and is not queried again (the same answers,
    # as long as the inside test is right: a point open3d's ray parity put on the wrong side
    # would make its distance jump)
    bound = np.full(len(v), -np.inf)
    at = np.zeros(len(v))
    direction = back

    def inside(s) -> bool:
        """Whether some palm vertex lies closer than ``clearance`` to the object (or in it) at
        push ``s`` along ``direction``."""
        ask = np.flatnonzero(bound - np.abs(s - at) < clearance + 1e-6)
        if not len(ask):
            return False
        d = sdf.sd(v[ask] + s * direction, part_tf, margin=0.01)
        bound[ask], at[ask] = d, s
        return bool(np.min(d) < clearance)

    if not inside(0.0):
        return np.asarray(pose, dtype=np.float64), 0.0
    lo, hi = 0.0, max_push
    if inside(max_push):
        if not way_out:
            return np.asarray(pose, dtype=np.float64), 0.0
        d, g = sdf.sd_grad(v, part_tf, margin=0.01)
        depth = np.maximum(clearance - d, 0.0)
        out_dir = (depth[:, None] * g).sum(axis=0)
        # (the vertices inside must agree on the way out: where their normals nearly cancel, the
        # palm sits between parts and the direction would follow float noise)
        if np.linalg.norm(out_dir) < WAY_OUT_AGREEMENT * depth.sum():
            return np.asarray(pose, dtype=np.float64), 0.0
        direction = out_dir / np.linalg.norm(out_dir)
        bound[:], at[:] = -np.inf, 0.0
        # the first free push in steps of WAY_OUT_STEP (a push past a small part on the way would
        # free the palm too, on the far side of it), then bisected within that step
        steps = np.minimum(np.arange(1, int(np.ceil(max_push / WAY_OUT_STEP)) + 1) * WAY_OUT_STEP, max_push)
        hi = next((float(s_) for s_ in steps if not inside(s_)), None)
        if hi is None:
            return np.asarray(pose, dtype=np.float64), 0.0
        lo = max(hi - WAY_OUT_STEP, 0.0)
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if inside(mid):
            lo = mid
        else:
            hi = mid
    out = np.array(pose, dtype=np.float64)
    out[:3] += hi * direction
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


# ---------------------------------------------------------------------------------------------
# clearing the dense track between key frames
# ---------------------------------------------------------------------------------------------
def through_thin_part(rig: HandRig, pose, ref, sdf, part_tf, surface: HandSurface, tolerance: float) -> bool:
    """Whether the hand's points inside the object disagree on the way out (the mean of their
    distance gradients, each weighted by how deep it lies, is short): the hand lies across a thin
    part, where a local solve would pick a face by float noise. Inside a thick or convex part they
    agree. (Weighted by depth the measure is continuous in the pose; unweighted, points of unit
    gradients took a few exact values, and 6 against 2 is 0.5, the threshold itself: float noise
    then decided, and the phone from USD in centimetres got another hand than from glTF.)"""
    P = surface.points(joint_world(rig, np.asarray(pose)[None], ref))[0]
    d, g = sdf.sd_grad(P, part_tf, margin=0.01)
    w = np.maximum(-(d - surface.radius + tolerance), 0.0)
    if not w.any():
        return False
    return float(np.linalg.norm((w[:, None] * g).sum(axis=0)) / w.sum()) < 0.5


def clear_interval(rig: HandRig, poses, ref, sdf, part_tf, lo: int, hi: int, *, penetration=None,
                   surface: HandSurface | None = None, tolerance: float = 0.0008, ramp: int = 6,
                   clearance: float = 0.0005, rounds: int = 3, iters: int = 10, open_start: bool = False,
                   open_end: bool = False, keep_steps: bool = False) -> np.ndarray:
    """Keep the hand out of the object on frames ``lo < t < hi`` of ``poses (T, 26)`` whose end
    frames are the (cleared) key poses, where the interpolated or frozen hand enters the object
    (it moves through a part between two contacts, or a part moves into a frozen hand). For the
    run of frames inside the object (depth > ``tolerance``, ``penetration`` a
    :class:`metrics.Penetration`) with the most depth in total, a correction is found at its
    depth-weighted centre: inside a thick part the pose solved clear (close to itself); across a
    thin part (:func:`through_thin_part`) the pose pulled back along the straight path to the
    nearer key just far enough. It is added over the run, eased in (``sin^2``) from 0 at ``lo``
    and out to 0 at ``hi`` over at least ``ramp`` frames where the interval allows (the key frames
    are untouched). Every decision depends continuously on the input or with a wide margin, so the
    result does not follow float noise (the same animation from glTF, USD or FBX). Up to
    ``rounds`` corrections; with ``open_start`` / ``open_end`` the interval runs to the animation's first /
    last frame (no key there: the correction is held). A correction is kept only if it lowers the
    summed depth by 10 % without raising the largest one, and with ``keep_steps`` without making
    any DOF's largest per-frame change grow beyond its own or 0.07 (a quick observed transition).

    Where the hand sweeps through a part on its way between two keys (two grips on either side of
    a thin part) no local correction helps: between two keys the whole path is first tried as a
    :func:`detour` (lift off away from the object, travel, descend onto the next key), and a
    failed local correction falls back to a :func:`retreat` (the hand backed away from the
    object's centre, fingers relaxed, over the run; with ``open_end`` following the part frame by
    frame from ``lo`` and held to the last frame: a part that closes onto a frozen hand with no
    observed transition; with ``keep_steps``, a retreat that would make a step grow is applied as
    far as the steps allow)."""
    poses = np.array(poses, dtype=np.float64)
    if sdf is None or penetration is None or hi - lo < 2 or not len(rig.vertices):
        return poses
    surface = surface or HandSurface(rig)
    inner = np.arange(lo if open_start else lo + 1, hi + 1 if open_end else hi)
    depth = penetration.of_poses(poses[inner], ref, part_tf[inner])
    if not (open_start or open_end) and np.any(depth > tolerance):
        # between two keys, first the whole path: lift off, travel, descend
        trial, d2 = detour(rig, poses, ref, sdf, penetration, part_tf, lo, hi, tolerance, hold=ramp)
        # (retimed, the travel between the holds is quicker: kept only if that makes no new pop)
        if trial is not None and _accept(poses, trial, depth, d2, lo, hi, keep_steps) \
                and _no_new_pop(poses, trial, lo, hi):
            poses, depth = trial, d2
    for _ in range(rounds):
        bad = depth > tolerance
        if not bad.any():
            break
        # the run of frames inside the object with the most depth in total, solved at its
        # depth-weighted centre (the deepest frame of a plateau of equal depths would follow
        # float noise) ...
        edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(np.int8), [0]])))
        runs = list(zip(edges[::2], edges[1::2] - 1))
        r0, r1 = max(runs, key=lambda r: (round(float(depth[r[0]:r[1] + 1].sum()), 5), -r[0]))
        w = depth[r0:r1 + 1]
        k = int(np.floor(r0 + float((np.arange(len(w)) * w).sum() / w.sum()) + 0.5))
        f, r0, r1 = int(inner[k]), int(inner[r0]), int(inner[r1])
        t = np.arange(lo, hi + 1, dtype=np.float64)
        a_ = min(max(r0, lo + ramp), max(r1, lo + 1), hi)
        b_ = max(min(r1, hi - ramp), min(r0, hi - 1), a_)
        u = np.where(t < a_, (t - lo) / max(a_ - lo, 1), np.where(t > b_, (hi - t) / max(hi - b_, 1), 1.0))
        if open_start:
            u = np.where(t <= b_, 1.0, u)
        if open_end:
            u = np.where(t >= a_, 1.0, u)
        bump = np.sin(0.5 * np.pi * np.clip(u, 0.0, 1.0)) ** 2
        x = None
        if not through_thin_part(rig, poses[f], ref, sdf, part_tf[f], surface, tolerance):
            # inside a thick part the way out is clear: solved from where it is
            # (a few short, well-conditioned steps, each pulled towards the last: the way out
            # nearest the interpolated pose, continuous in the input)
            x = poses[f]
            for _step in range(CLEAR_STEPS):
                x, _info = solve_pose(rig, x, ref, prior=x, sdf=sdf, part_tf=part_tf[f], surface=surface,
                                      clearance=clearance, iters=iters, prior_weight=CLEAR_PRIOR_WEIGHT)
        else:
            # across a thin part a local solve would pick a face by float noise: pulled back along
            # the straight path towards the nearer key (outside) just far enough to leave the
            # object (the depth along the path is continuous, so is where it falls below the
            # tolerance); a frozen hand that a thin part closed through is left as it is
            start = poses[lo] if ((f - lo <= hi - f) and not open_start) or open_end else poses[hi]
            if np.abs(start - poses[f]).max() > 1e-3:
                s_ = np.linspace(0.0, 1.0, 21)
                cand = poses[f][None] + s_[:, None] * (start - poses[f])[None]
                dd = penetration.of_poses(cand, ref, np.repeat(part_tf[f][None], len(s_), 0))
                ok = np.flatnonzero(dd <= tolerance)
                if len(ok):
                    j = int(ok[0])
                    sj = 0.0
                    if j > 0:  # the crossing, linearly between the grid points
                        a0, a1 = dd[j - 1] - tolerance, dd[j] - tolerance
                        sj = s_[j - 1] + (s_[j] - s_[j - 1]) * a0 / max(a0 - a1, 1e-12)
                    x = poses[f] + sj * (start - poses[f])
        trial = d2 = None
        if x is not None:
            trial = poses.copy()
            trial[lo:hi + 1] += bump[:, None] * (x - poses[f])[None]
            d2 = penetration.of_poses(trial[inner], ref, part_tf[inner])
        if trial is None or not _accept(poses, trial, depth, d2, lo, hi, keep_steps):
            # the local corrections fail (the hand sweeps through a part on its way between two
            # keys, or a part closes onto a frozen hand): the hand retreats, eased in and out over
            # the run like the others (lift off, travel, descend onto the next key)
            away = _away(sdf, poses[f], part_tf[f])
            trial, d2 = retreat(rig, poses, ref, penetration, part_tf, f, bump, inner, lo, hi, tolerance,
                                direction=away, follow=open_end)
            if trial is not None and keep_steps and not open_end and not _steps_kept(poses, trial, lo, hi) \
                    and _accept(poses, trial, depth, d2, lo, hi, False):
                # it clears, but makes a step grow (a quick observed transition): as much of it as
                # keeps every step (bisected on the fraction; the steps grow with it)
                trial, d2 = _partial(poses, trial, penetration, ref, part_tf, inner, lo, hi)
            if trial is None or not _accept(poses, trial, depth, d2, lo, hi, keep_steps) \
                    or not _no_new_pop(poses, trial, lo, hi):
                break
        poses, depth = trial, d2
    return poses


def _steps_kept(poses, trial, lo, hi) -> bool:
    """:func:`_accept`'s step test: no DOF's largest per-frame change over ``lo..hi`` grows
    beyond its own or 0.06 rad, give or take 0.01."""
    s0 = np.abs(np.diff(poses[lo:hi + 1], axis=0)).max(axis=0)
    s1 = np.abs(np.diff(trial[lo:hi + 1], axis=0)).max(axis=0)
    return not np.any(s1 > np.maximum(s0, 0.06) + 0.01)


def _partial(poses, trial, penetration, ref, part_tf, inner, lo: int, hi: int, rounds: int = 8):
    """The largest fraction (bisected, ``rounds`` halvings) of the correction ``trial - poses``
    that passes :func:`_steps_kept`, and its depth of ``inner``; (None, None) if none does."""
    delta = trial - poses
    a, b = 0.0, 1.0
    for _ in range(rounds):
        m = 0.5 * (a + b)
        if _steps_kept(poses, poses + m * delta, lo, hi):
            a = m
        else:
            b = m
    if a <= 0.0:
        return None, None
    out = poses + a * delta
    return out, penetration.of_poses(out[inner], ref, np.asarray(part_tf)[inner])


def _no_new_pop(poses, trial, lo, hi) -> bool:
    """No finger angle of ``trial`` changes more in a frame of ``lo..hi`` than the largest change
    of ``poses`` over the same frames (or 0.06 rad), give or take 0.005 rad: the detour's quicker
    travel or the retreat's relaxed fingers make no new pop there (a fast observed transition
    elsewhere in the track does not license one: the phone's detour between two key presses moved
    the thumb 10.6 degrees in a frame, the interpolated path 4.3)."""
    track_step = float(np.abs(np.diff(poses[lo:hi + 1, 6:], axis=0)).max()) if hi > lo else 0.0
    return float(np.abs(np.diff(trial[lo:hi + 1, 6:], axis=0)).max()) <= max(track_step, 0.06) + 0.005


def _accept(poses, trial, depth, d2, lo, hi, keep_steps) -> bool:
    """A correction is kept if it lowers the summed depth by 10 % without raising the largest one
    (and with ``keep_steps`` without any DOF's largest per-frame change growing beyond its own or
    0.07 rad: up to ~4 degrees a frame is no pop)."""
    if keep_steps and not _steps_kept(poses, trial, lo, hi):
        return False
    return not (d2.sum() > 0.9 * depth.sum() or d2.max() > depth.max() + 1e-4)


RETREAT_DISTANCE = 0.06
RETREAT_OPEN = 0.6


def _away(sdf, pose, part_tf) -> np.ndarray:
    """(3,) unit direction from the object's centre to the wrist of ``pose`` (object frame)."""
    v = np.asarray(pose)[:3] - object_centre(sdf, part_tf)
    return v / max(float(np.linalg.norm(v)), 1e-9)


def retreat(rig: HandRig, poses, ref, penetration, part_tf, f: int, bump, inner, lo: int, hi: int,
            tolerance: float, steps: int = 12, direction=None, follow: bool = False,
            max_step: float = 0.05) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The hand of frame ``f`` moved along ``direction`` (unit, object frame; default the back of
    its palm, +Y of the wrist; :func:`clear_interval` passes the direction from the object's
    centre to the wrist) by up to ``RETREAT_DISTANCE`` with its fingers' flexion relaxed by up to ``RETREAT_OPEN`` (both
    proportional to one amount ``s`` in [0, 1]), added over ``lo..hi`` with the time window
    ``bump``: the smallest ``s`` that keeps every frame of ``inner`` within ``tolerance`` (the
    crossing linearly between grid points: continuous in the input), else the grid amount with
    the least largest depth. With ``follow`` (a part closing onto a hand that stays after the last
    key) the amount follows the part instead: at each frame the smallest that clears it, never
    going back, reached in time while changing by no more than ``max_step`` radians of any finger
    (and ``max_step`` / ``RETREAT_OPEN`` of the amount, 5 mm of the distance) a frame (per frame:
    at 30 frames/s), from 0 at ``lo``; the hand backs away as the part closes, with no pop.
    Returns (poses, per-frame depth of ``inner``) or (None, None)."""
    flex = np.array([6 + k for k, d in enumerate(rig.dofs) if d.kind == "flex"], dtype=np.int64)
    unit = np.zeros(26)
    unit[:3] = RETREAT_DISTANCE * (wrist_matrix(poses[f], ref)[:3, 1] if direction is None else np.asarray(direction))
    unit[flex] = -RETREAT_OPEN * poses[f][flex]
    s_ = np.linspace(0.0, 1.0, steps + 1)[1:]
    if follow:
        return _retreat_following(poses, ref, penetration, part_tf, unit, s_, inner, lo, hi, tolerance, max_step)
    sub = np.asarray(inner) - lo
    trials = np.repeat(poses[None], len(s_), axis=0)
    trials[:, lo:hi + 1] += s_[:, None, None] * bump[None, :, None] * unit[None, None]
    win = trials[:, lo:hi + 1][:, sub].reshape(-1, 26)
    tf = np.repeat(np.asarray(part_tf)[inner][None], len(s_), axis=0).reshape((-1,) + np.asarray(part_tf).shape[1:])
    dd = penetration.of_poses(win, ref, tf).reshape(len(s_), len(sub))
    worst = dd.max(axis=1)
    ok = np.flatnonzero(worst <= tolerance)
    if len(ok):
        j = int(ok[0])
        d0 = float(penetration.of_poses(poses[inner], ref, np.asarray(part_tf)[inner]).max()) \
            if j == 0 else worst[j - 1]
        sp = 0.0 if j == 0 else s_[j - 1]
        a0, a1 = d0 - tolerance, worst[j] - tolerance
        sj = sp + (s_[j] - sp) * a0 / max(a0 - a1, 1e-12)
        # a little past the crossing (the depth along s is not linear): the grid point if closer
        sj = min(s_[j], sj + 0.25 * (s_[j] - sp))
    else:
        sj = float(s_[int(np.argmin(np.round(worst, 5)))])
    trial = poses.copy()
    trial[lo:hi + 1] += sj * bump[:, None] * unit[None]
    d2 = penetration.of_poses(trial[inner], ref, np.asarray(part_tf)[inner])
    return trial, d2


def _retreat_following(poses, ref, penetration, part_tf, unit, s_, inner, lo: int, hi: int, tolerance: float,
                       max_step: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`retreat` with ``follow``: a per-frame amount."""
    inner = np.asarray(inner)
    tf = np.asarray(part_tf)
    # the depth of every frame of ``inner`` at every grid amount (and at none)
    grid = np.concatenate([[0.0], s_])
    cand = poses[inner][None] + grid[:, None, None] * unit[None, None]
    dd = penetration.of_poses(cand.reshape(-1, 26), ref, np.repeat(tf[inner][None], len(grid), 0)
                              .reshape((-1,) + tf.shape[1:])).reshape(len(grid), len(inner))
    # per frame: the smallest amount that clears it (the crossing, linearly between the grid
    # points); where none does, the least deep one if it is worth it (a tenth of a millimetre or
    # a fifth of the depth less), else none (no full retreat for nothing)
    c = np.arange(len(inner))
    ok = dd <= tolerance
    j = np.argmax(ok, axis=0)
    jp = np.maximum(j - 1, 0)
    a0, a1 = dd[jp, c] - tolerance, dd[j, c] - tolerance
    cross = np.where(j > 0, grid[jp] + (grid[j] - grid[jp]) * a0 / np.maximum(a0 - a1, 1e-12), 0.0)
    b = np.argmin(np.round(dd, 5), axis=0)
    worth = dd[0] - dd[b, c] >= np.maximum(1e-4, 0.2 * dd[0])
    need = np.zeros(hi - lo + 1)
    need[inner - lo] = np.where(ok.any(axis=0), cross, np.where(worth, grid[b], 0.0))
    need = np.maximum.accumulate(need)                   # once backed away, the hand stays
    rate = min(max_step / max(float(np.abs(unit[6:]).max()), 1e-12), max_step / RETREAT_OPEN)
    # started early enough to be there in time (amount[t] = max over s >= t of need[s] - rate (s - t)),
    # then from 0 at the key frame, which is left as it is, no faster than the rate
    ramp = rate * np.arange(len(need))
    amount = np.maximum.accumulate((need - ramp)[::-1])[::-1] + ramp
    amount[0] = 0.0
    amount = np.minimum.accumulate(amount - ramp) + ramp
    trial = poses.copy()
    trial[lo:hi + 1] += amount[:, None] * unit[None]
    d2 = penetration.of_poses(trial[inner], ref, tf[inner])
    return trial, d2


def object_centre(sdf: ObjectSDF, part_tf) -> np.ndarray:
    """(3,) centre of the object's bounding boxes (every part posed by ``part_tf``), object frame."""
    pts = []
    for k, (lo, hi) in enumerate(sdf.bounds):
        c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        pts.append(c @ np.asarray(part_tf[k])[:3, :3].T + np.asarray(part_tf[k])[:3, 3])
    pts = np.concatenate(pts)
    return 0.5 * (pts.min(0) + pts.max(0))


DETOUR_DISTANCE = 0.12
DETOUR_OPEN = 0.0


def detour(rig: HandRig, poses, ref, sdf, penetration, part_tf, lo: int, hi: int, tolerance: float,
           hold: int = 6, steps: int = 12) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Lift off, travel, descend: the path between the key poses of frames ``lo`` and ``hi`` is
    retimed to wait ``hold`` frames at each key (the travel runs in between) while the hand moves
    away from the object (its wrist along the direction from the object's centre, blended from
    the one at ``lo`` to the one at ``hi``, by up to ``DETOUR_DISTANCE``, its fingers' flexion
    relaxed by up to ``DETOUR_OPEN``, 0: the fingers keep their path), eased in (``sin^2``) over
    the first hold and out over the last. The amount ``s`` in [0, 1] is the smallest that keeps every frame within ``tolerance``
    (the crossing linearly between grid points), else the grid amount with the least largest
    depth. Returns (poses, per-frame depth of ``lo < t < hi``) or (None, None)."""
    n = hi - lo
    hold = int(min(hold, n // 3))
    if hold < 1:
        return None, None
    poses = np.asarray(poses, dtype=np.float64)
    t = np.arange(lo, hi + 1, dtype=np.float64)
    # retimed: frame lo + g(t) of the original path, g = 0 over the first hold, n over the last
    g = np.clip((t - lo - hold) / max(n - 2 * hold, 1), 0.0, 1.0) * n
    base = np.stack([np.interp(g, np.arange(n + 1.0), poses[lo:hi + 1, d]) for d in range(26)], axis=1)
    u = np.clip(np.minimum(t - lo, hi - t) / hold, 0.0, 1.0)
    bump = np.sin(0.5 * np.pi * u) ** 2
    dirs = []
    for f in (lo, hi):
        v = poses[f, :3] - object_centre(sdf, part_tf[f])
        dirs.append(v / max(float(np.linalg.norm(v)), 1e-9))
    w = (g / n)[:, None]
    d = (1.0 - w) * dirs[0][None] + w * dirs[1][None]  # (not renormalised: continuous where they oppose)
    flex = np.array([6 + k for k, dd in enumerate(rig.dofs) if dd.kind == "flex"], dtype=np.int64)
    unit = np.zeros((n + 1, 26))
    unit[:, :3] = DETOUR_DISTANCE * bump[:, None] * d
    unit[:, flex] = -DETOUR_OPEN * bump[:, None] * base[:, flex]
    inner = np.arange(lo + 1, hi)
    s_ = np.linspace(0.0, 1.0, steps + 1)
    trials = (base[None] + s_[:, None, None] * unit[None])[:, 1:-1]
    tf = np.repeat(np.asarray(part_tf)[inner][None], len(s_), axis=0).reshape((-1,) + np.asarray(part_tf).shape[1:])
    dd = penetration.of_poses(trials.reshape(-1, 26), ref, tf).reshape(len(s_), len(inner))
    worst = dd.max(axis=1)
    ok = np.flatnonzero(worst <= tolerance)
    if len(ok):
        j = int(ok[0])
        sj = 0.0
        if j > 0:
            a0, a1 = worst[j - 1] - tolerance, worst[j] - tolerance
            sj = s_[j - 1] + (s_[j] - s_[j - 1]) * a0 / max(a0 - a1, 1e-12)
            sj = min(s_[j], sj + 0.25 * (s_[j] - s_[j - 1]))
    else:
        sj = float(s_[int(np.argmin(np.round(worst, 5)))])
    out = poses.copy()
    out[lo:hi + 1] = base + sj * unit
    out[lo], out[hi] = poses[lo], poses[hi]
    d2 = penetration.of_poses(out[inner], ref, np.asarray(part_tf)[inner])
    return out, d2
