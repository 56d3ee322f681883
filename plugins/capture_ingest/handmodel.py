"""The demonstrator's tracking hand model, built from ``capture.json``'s ``hand_model``.

Skeleton: the 26-joint layout of :mod:`hoconv.hand` with the capture's rest transforms and 20 DOFs
(axis, limits). Surface (as the paper's tracker: one rigid surface per segment): each of the 15
phalanges is a capsule from its joint to the next joint (the distal one to the pad point nearest
the ``*_tip`` joint) with the capture's segment radius; the palm is a slab of spheres spanned by
the wrist line and the knuckles, as thick as the finger roots.

Pose vector ``x`` (26,): wrist translation (3), wrist rotation vector (3), 20 finger angles.
:meth:`HandModel.fk` returns joint transforms plus what the analytic Jacobians need (each DOF's
world axis and origin).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from hoconv import so3
from hoconv.errors import InputError
from hoconv.hand import FINGERS, JOINT_INDEX, JOINTS, PARENTS, TOPO_ORDER, finger_chain

SEGMENTS = ("palm",) + tuple(
    j for f in FINGERS for j in (finger_chain(f)[:3] if f == "thumb" else finger_chain(f)[1:4]))
#: parent segment of each segment (tree of the graphical model: palm root)
SEG_PARENT = tuple(-1 if s == "palm" else (0 if i % 3 == 1 else i - 1) for i, s in enumerate(SEGMENTS))


def _rotvec_matrices(v) -> np.ndarray:
    """(..., 3, 3) rotations of rotation vectors (..., 3), without scipy's per-call overhead (the
    tracker's forward kinematics calls this ~100 000 times per capture)."""
    v = np.asarray(v, dtype=np.float64)
    ang = np.linalg.norm(v, axis=-1)
    return so3.to_matrix(so3.from_axis_angle(np.where(ang[..., None] > 1e-12, v, [1.0, 0.0, 0.0]), ang))


@dataclass
class FK:
    world: np.ndarray        # (26, 4, 4)
    dof_axis: np.ndarray     # (20, 3) world axes
    dof_origin: np.ndarray   # (20, 3)


class HandModel:
    def __init__(self, desc: dict):
        try:
            self.rest_t = np.asarray(desc["rest_translations"], dtype=np.float64).reshape(26, 3)
            self.rest_q = np.asarray(desc["rest_rotations"], dtype=np.float64).reshape(26, 4)
            dofs = desc["dofs"]
            radius = {s["name"]: s.get("radius") for s in desc["segments"]}
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"capture.json hand_model is incomplete ({e})") from None
        if len(dofs) != 20:
            raise InputError("capture.json hand_model must declare 20 finger DOFs")
        self.desc = desc
        self.rest_R = so3.to_matrix(self.rest_q)
        self.dof_joint = np.array([JOINT_INDEX[d["joint"]] for d in dofs])
        self.dof_axes = np.array([d["axis"] for d in dofs], dtype=np.float64)
        self.lo = np.array([d["lower"] for d in dofs], dtype=np.float64)
        self.hi = np.array([d["upper"] for d in dofs], dtype=np.float64)
        self.rest_local = so3.compose(self.rest_t, self.rest_q)
        rw = self._world_rest()
        self.rest_world = rw
        # per joint: list of its DOFs in order
        self.joint_dofs = {j: [k for k in range(20) if self.dof_joint[k] == j] for j in range(26)}
        # segments
        self.seg_joint = np.array([JOINT_INDEX[s] for s in SEGMENTS])
        child = {p: j for j, p in enumerate(PARENTS) if p >= 0 and JOINTS[j] != "palm"}
        self.caps = []  # (segment index, joint, length, radius) capsules along local -Z
        for si, s in enumerate(SEGMENTS[1:], start=1):
            j = JOINT_INDEX[s]
            c = child[j]
            off = self.rest_t[c]
            r = float(radius.get(s) or 0.008)
            if JOINTS[c].endswith("_tip"):
                length = max(-off[2] - 0.5 * r, 0.005)
            else:
                length = float(np.linalg.norm(off))
            self.caps.append((si, j, length, r * 0.95))
        self.cap_joint = np.array([c[1] for c in self.caps])
        self.cap_len = np.array([c[2] for c in self.caps])
        self.cap_rad = np.array([c[3] for c in self.caps])
        # palm spheres in wrist space
        w = JOINT_INDEX["wrist"]
        inv_w = np.linalg.inv(rw[w])
        kn = np.array([(inv_w @ rw[JOINT_INDEX[f"{f}_proximal"]])[:3, 3] for f in FINGERS[1:]])
        mc = np.array([(inv_w @ rw[JOINT_INDEX[f"{f}_metacarpal"]])[:3, 3] for f in FINGERS[1:]])
        self.palm_h = float(np.mean([self.cap_rad[i] for i in range(len(self.caps)) if SEGMENTS[self.caps[i][0]].endswith("proximal") and not SEGMENTS[self.caps[i][0]].startswith("thumb")])) * 1.25
        centres = []
        for a in np.linspace(0.0, 1.0, 5):          # wrist line (a = 0) to knuckle line (a = 1)
            for b in np.linspace(0.0, 1.0, 5):      # index side to little side
                top = kn[0] + (kn[-1] - kn[0]) * b + np.array([0.0, 0.0, 0.004])
                bottom = np.array([0.6 * top[0], 0.0, -0.004])
                centres.append(bottom * (1 - a) + top * a)
        self.palm_centres = np.array(centres)  # wrist space
        self.palm_joint = JOINT_INDEX["palm"]
        self._local_points()

    # -- kinematics ----------------------------------------------------------------------------
    def _world_rest(self):
        return self.fk(np.zeros(26), _rest=True).world

    def fk(self, x, _rest=False) -> FK:
        x = np.asarray(x, dtype=np.float64)
        W = np.eye(4)
        if _rest:
            W = self.rest_local[JOINT_INDEX["wrist"]].copy()
        else:
            W[:3, :3] = _rotvec_matrices(x[3:6])
            W[:3, 3] = x[:3]
        ang = np.zeros(20) if _rest else x[6:]
        world = np.empty((26, 4, 4))
        axis = np.zeros((20, 3))
        origin = np.zeros((20, 3))
        Rd = _rotvec_matrices(self.dof_axes * ang[:, None])  # (20, 3, 3) every DOF at once
        for j in TOPO_ORDER:
            p = PARENTS[j]
            if p < 0:
                world[j] = W
                continue
            M = world[p] @ self.rest_local[j]
            for k in getattr(self, "joint_dofs", {}).get(j, ()):
                axis[k] = M[:3, :3] @ self.dof_axes[k]
                origin[k] = M[:3, 3]
                M[:3, :3] = M[:3, :3] @ Rd[k]
            world[j] = M
        return FK(world, axis, origin)

    def joints(self, x) -> np.ndarray:
        return self.fk(x).world[:, :3, 3]

    def wrist_matrix(self, x) -> np.ndarray:
        return self.fk(x).world[JOINT_INDEX["wrist"]]

    def x_from(self, wrist: np.ndarray, angles: np.ndarray) -> np.ndarray:
        return np.concatenate([wrist[:3, 3], Rotation.from_matrix(wrist[:3, :3]).as_rotvec(), angles])

    # -- surface -------------------------------------------------------------------------------
    def _local_points(self):
        """Surface sample points + normals per segment, in the segment joint's frame."""
        pts, nrm, seg = [], [], []
        ring = np.linspace(0, 2 * np.pi, 8, endpoint=False)
        for ci, (si, j, L, r) in enumerate(self.caps):
            zs = np.linspace(0.0, -L, max(3, int(L / 0.006) + 1))
            Z, A = np.meshgrid(zs, ring, indexing="ij")
            n = np.stack([np.cos(A), np.sin(A), np.zeros_like(A)], -1).reshape(-1, 3)
            p = n * r + np.stack([np.zeros_like(Z), np.zeros_like(Z), Z], -1).reshape(-1, 3)
            tipn = np.array([[0, 0, -1.0]])
            p = np.vstack([p, tipn * r + [0, 0, -L]])
            n = np.vstack([n, tipn])
            pts.append(p), nrm.append(n), seg.append(np.full(len(p), si))
        # palm: top and bottom faces of the slab + rim (wrist space; palm segment moves with the wrist)
        c = self.palm_centres
        h = self.palm_h
        up = np.array([0.0, 1.0, 0.0])
        pts += [c + up * h, c - up * h]
        nrm += [np.tile(up, (len(c), 1)), np.tile(-up, (len(c), 1))]
        seg += [np.zeros(len(c), int), np.zeros(len(c), int)]
        self.pt_local = np.vstack(pts)
        self.pt_normal = np.vstack(nrm)
        self.pt_seg = np.concatenate(seg)
        # joint that carries each point (palm points ride on the wrist)
        sj = np.array([JOINT_INDEX["wrist"]] + [self.caps[i][1] for i in range(len(self.caps))])
        self.pt_joint = sj[self.pt_seg]

    def surface_points(self, world: np.ndarray):
        """(P, 3) points, (P, 3) normals, (P,) segment of the model surface samples."""
        M = world[self.pt_joint]
        p = np.einsum("pij,pj->pi", M[:, :3, :3], self.pt_local) + M[:, :3, 3]
        n = np.einsum("pij,pj->pi", M[:, :3, :3], self.pt_normal)
        return p, n, self.pt_seg

    def distances(self, world: np.ndarray, pts: np.ndarray):
        """Distance of each point to the model surface: (d (N,), closest primitive centre point (N, 3),
        primitive index (N,): 0..14 capsules, 15.. palm spheres; primitive's joint (N,))."""
        J = world[self.cap_joint]                          # (C, 4, 4)
        a = J[:, :3, 3]
        axis = -J[:, :3, 2]
        rel = pts[:, None, :] - a[None]                    # (N, C, 3)
        t = np.clip(np.einsum("ncj,cj->nc", rel, axis), 0.0, self.cap_len[None])
        q = a[None] + t[..., None] * axis[None]
        dc = np.linalg.norm(pts[:, None] - q, axis=2) - self.cap_rad[None]
        Wm = world[JOINT_INDEX["wrist"]]
        pc = self.palm_centres @ Wm[:3, :3].T + Wm[:3, 3]
        dp = np.linalg.norm(pts[:, None] - pc[None], axis=2) - self.palm_h
        d = np.concatenate([dc, dp], 1)
        k = np.argmin(d, axis=1)
        n = np.arange(len(pts))
        nc = len(self.caps)
        qq = np.where((k < nc)[:, None], q[n, np.minimum(k, nc - 1)], pc[np.maximum(k - nc, 0)])
        joint = np.where(k < nc, self.cap_joint[np.minimum(k, nc - 1)], JOINT_INDEX["wrist"])
        return d[n, k], qq, k, joint

    # -- fitting to labels ---------------------------------------------------------------------
    def fit_joints(self, joints_world: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """Pose vector whose joints best match labelled joint positions (26, 3)."""
        target = np.asarray(joints_world, dtype=np.float64)
        if x0 is None:
            # wrist frame from the labelled palm triangle
            w, m, i, l = (target[JOINT_INDEX[n]] for n in ("wrist", "middle_proximal", "index_proximal", "little_proximal"))
            rw = self.rest_world
            src = np.array([rw[JOINT_INDEX[n], :3, 3] for n in ("wrist", "middle_proximal", "index_proximal", "little_proximal")])
            R, t = kabsch(src, np.array([w, m, i, l]))
            Wr = np.eye(4)
            Wr[:3, :3], Wr[:3, 3] = R, t
            Wr = Wr @ rw[JOINT_INDEX["wrist"]]
            x0 = self.x_from(Wr, np.clip(np.zeros(20), self.lo, self.hi))
        lo = np.concatenate([np.full(6, -np.inf), self.lo])
        hi = np.concatenate([np.full(6, np.inf), self.hi])
        x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)

        def res(x):
            return (self.joints(x) - target).ravel()
        sol = least_squares(res, x0, bounds=(lo, hi), x_scale="jac", max_nfev=200)
        return sol.x


def kabsch(a: np.ndarray, b: np.ndarray, w: np.ndarray | None = None):
    """R, t minimising sum w |R a + t - b|^2."""
    w = np.ones(len(a)) if w is None else w
    ca = (a * w[:, None]).sum(0) / w.sum()
    cb = (b * w[:, None]).sum(0) / w.sum()
    H = ((a - ca) * w[:, None]).T @ (b - cb)
    U, S, Vt = np.linalg.svd(H)
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cb - R @ ca
