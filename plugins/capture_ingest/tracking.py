"""Stage 2: hand tracking as in the paper / Hamer et al. ICCV 2009.

Per frame:

1. *Observation*: the skin mask's depth pixels near the last hand position, the forearm (behind
   the wrist) cut off, as world points in a KD-tree; the depth image for free-space tests.
2. *Graphical model*: one node per hand segment (palm + 15 phalanges, :data:`SEGMENTS`, a tree
   rooted at the palm). Each node draws ``n_samples`` rigid states around its last state (moved by
   the wrist's constant-velocity prediction); a finger's samples are drawn along its chain (sample
   ``j`` of a phalanx hangs at the end of sample ``j`` of its parent, rotated mostly in flexion),
   so a whole finger can curl between frames. Unary score: the segment's camera-facing model
   surface samples against the observed points (truncated squared distance to the nearest point)
   plus a free-space violation (model in front of a measured, farther surface). Pairwise
   compatibility between neighbours: joint connection (the child's joint must sit where the
   parent's bone ends) and joint limits (flexion / abduction within the DOF limits, no twist, no
   abduction on hinge joints). Max-product belief propagation (min-sum in negative log space) on
   the tree is exact: one upward pass of messages, argmin at the root, backtracking.
3. *Local refinement*: Levenberg-Marquardt on the 26 kinematic DOFs (wrist 6 + 20 angles within
   limits), ICP-style: observed points to the model surface (capsules / palm slab) and visible,
   unoccluded model samples to the observed points, analytic Jacobians, plus a temporal prior.
4. *Re-acquisition*: when the skin points' centroid moves far from where the prediction moved
   the hand (a fast move, a lost track), a second hypothesis (the last pose shifted with the
   centroid) is tracked too and kept if it explains the depth data better (:meth:`Tracker.fit_score`).

Initialised from the first labelled frame (fit of the model to the labelled joints); at every
labelled key frame the labels are a soft observation of each joint (the labeller's error, 2 mm by
default) next to the depth data and the temporal prior (:meth:`Tracker.refine` with ``labels``), and
between key frames the interpolation of their fits is the weak prior of the finger angles (hidden
fingers drift towards the labels; the semi-automatic part of the paper). Taken as hard
observations, a labeller's 2 mm per joint came out as 10-24 degrees on a phalanx, and the track
jumped there by that much.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hoconv.hand import JOINT_INDEX, JOINTS, PARENTS

from .capture import LABEL_SIGMA
from .handmodel import SEG_PARENT, SEGMENTS, HandModel

WRIST = JOINT_INDEX["wrist"]


@dataclass
class Observation:
    points: np.ndarray          # (N, 3) world
    tree: cKDTree | None
    depth: np.ndarray           # (H, W) metres
    n_raw: int


def _ancestors(j):
    out = []
    while j >= 0:
        out.append(j)
        j = PARENTS[j]
    return out


class Tracker:
    def __init__(self, model: HandModel, capture, *, n_samples: int = 48, max_points: int = 600,
                 iterations: int = 5, seed: int = 0):
        self.m = model
        self.cap = capture
        self.S = n_samples
        self.max_points = max_points
        self.iterations = iterations
        self.rng = np.random.default_rng(seed)
        self.cam = capture.camera_pose[:3, 3]
        self.affects = np.zeros((26, 20), bool)
        for j in range(26):
            anc = set(_ancestors(j))
            for k in range(20):
                self.affects[j, k] = model.dof_joint[k] in anc
        # offset from the parent segment's carrying joint to each segment's joint (rest, no DOF)
        carry = [WRIST] + [JOINT_INDEX[s] for s in SEGMENTS[1:]]
        self.carry = np.array(carry)
        self.offsets = [np.eye(4)]
        for si in range(1, len(SEGMENTS)):
            j = carry[si]
            chain = []
            k = j
            while k != carry[SEG_PARENT[si]]:
                chain.append(k)
                k = PARENTS[k]
            M = np.eye(4)
            for k in reversed(chain):
                M = M @ model.rest_local[k]
            self.offsets.append(M)
        self.seg_pts = [np.flatnonzero(model.pt_seg == s) for s in range(len(SEGMENTS))]
        self.seg_dofs = {si: list(model.joint_dofs[carry[si]]) for si in range(1, len(SEGMENTS))}
        self.stats = {"bp_changed": 0, "frames": 0, "reacquired": 0}
        # temporal prior per frame (m, rad, rad): a finger flexes by up to 0.4 rad (24 degrees) in one
        # frame at 30 frames/s (a thumb flicking a display open); at 0.12 rad the tracked thumb
        # lagged such a flick by 5 frames, which merged two movements into one
        self.prior_t, self.prior_r, self.prior_a = 0.01, 0.1, 0.25
        self.w_d2m, self.w_m2d = 1.0, 0.0
        self.outlier, self.huber = 0.012, 0.004
        self.wrist_cut = -0.012
        self.anchor, self.anchor_sigma = None, 0.5
        self.centroid = self.centroid_prev = None   # skin-point centroids (this frame, the last one)
        self.jump = 0.02          # centroid shift beyond the predicted wrist motion that re-acquires
        self._raw = np.zeros((0, 3))
        self.chain, self.chain_sd = True, (0.25, 0.08, 0.02)   # flexion, abduction, twist (rad)

    # -- labelled key poses ----------------------------------------------------------------------
    def set_key_poses(self, frames, angles) -> None:
        """The labelled key frames' finger angles (fits of the model to the labels, part of the
        capture): between two of them the weak prior for what the data does not constrain (hidden
        fingers) is their interpolation, after the last one its value."""
        order = np.argsort(frames)
        self.key_frames = np.asarray(frames, dtype=np.float64)[order]
        self.key_angles = np.asarray(angles, dtype=np.float64)[order]

    def anchor_at(self, frame) -> np.ndarray | None:
        kf = getattr(self, "key_frames", None)
        if kf is None or not len(kf):
            return self.anchor
        return np.array([np.interp(frame, kf, self.key_angles[:, d]) for d in range(self.key_angles.shape[1])])

    def at_frame(self, frame) -> None:
        """Before :meth:`step` on ``frame``: the weak prior is the key poses' interpolation there."""
        if getattr(self, "key_frames", None) is not None and len(self.key_frames):
            self.anchor = self.anchor_at(frame)

    # -- observation ---------------------------------------------------------------------------
    def observe(self, mask: np.ndarray, depth: np.ndarray, x_pred: np.ndarray) -> Observation:
        pts, _ = self.cap.backproject(depth, mask)
        self._raw = pts
        if len(pts):
            self.centroid_prev, self.centroid = self.centroid, pts.mean(0)
        return self._crop(pts, depth, x_pred)

    def _crop(self, pts: np.ndarray, depth: np.ndarray, x_pred: np.ndarray) -> Observation:
        n_raw = len(pts)
        W = self.m.wrist_matrix(x_pred)
        if len(pts):
            palm = W[:3, :3] @ np.array([0.0, 0.0, -0.06]) + W[:3, 3]
            keep = np.linalg.norm(pts - palm, axis=1) < 0.14
            local_z = (pts - W[:3, 3]) @ W[:3, 2]
            keep &= local_z < self.wrist_cut     # forearm: behind the wrist (+Z points to the elbow)
            pts = pts[keep]
        if len(pts) > self.max_points:
            pts = pts[np.linspace(0, len(pts) - 1, self.max_points).astype(int)]
        return Observation(pts, cKDTree(pts) if len(pts) >= 10 else None, depth, n_raw)

    def fit_score(self, x: np.ndarray, depth: np.ndarray, tree: cKDTree) -> float:
        """Whole-hand data score of pose ``x`` (lower is better), independent of the crop: the
        visible, unoccluded model samples' truncated squared distance to the nearest skin point
        plus the free-space violation rate of the visible samples."""
        mp, mn, _ = self.m.surface_points(self.m.fk(x).world)
        vis = np.einsum("pi,pi->p", mn, mp - self.cam) < 0
        if not vis.any():
            return np.inf
        viol, occ = self._free_space(mp, depth)
        use = vis & ~occ
        dist, _ = tree.query(mp[use], k=1, distance_upper_bound=0.02)
        dist = np.minimum(dist, 0.02)
        data = float(((dist / 0.005) ** 2).sum() / max(use.sum(), 1))
        return data + 8.0 * float((viol & vis).sum() / vis.sum())

    def _free_space(self, pts_world: np.ndarray, depth: np.ndarray, margin=0.012) -> tuple[np.ndarray, np.ndarray]:
        """(violation (P,) bool: model point in front of a farther measured surface,
        occluded (P,) bool: something measured well in front of the model point)."""
        uvz = self.cap.project(pts_world)
        u = np.rint(uvz[:, 0]).astype(int)
        v = np.rint(uvz[:, 1]).astype(int)
        H, W = depth.shape
        ins = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        d = np.zeros(len(pts_world), np.float32)
        d[ins] = depth[v[ins], u[ins]]
        meas = d > 0
        viol = meas & (uvz[:, 2] < d - margin)
        occ = meas & (d < uvz[:, 2] - margin)
        return viol, occ

    # -- belief propagation --------------------------------------------------------------------
    def _segment_world(self, x):
        fk = self.m.fk(x)
        return fk.world[self.carry]                   # (16, 4, 4) carrying joint frames

    def _samples(self, T_pred: np.ndarray, si: int) -> np.ndarray:
        S = self.S
        rng = self.rng
        sr, st = (0.05, 0.005) if si == 0 else (0.22, 0.0015)
        rv = rng.normal(0, sr, (S, 3))
        rv[0] = 0
        tv = rng.normal(0, st, (S, 3))
        tv[0] = 0
        R = Rotation.from_rotvec(rv).as_matrix()
        out = np.tile(T_pred, (S, 1, 1))
        out[:, :3, :3] = T_pred[:3, :3] @ R           # rotate about the segment's joint (local)
        out[:, :3, 3] += tv
        return out

    def _chain_samples(self, Tpred: np.ndarray) -> list[np.ndarray]:
        """Samples of every segment, each finger's drawn along its kinematic chain: sample ``j`` of
        a phalanx hangs at the end of sample ``j`` of its parent phalanx (the proximal ones at the
        predicted palm) with the predicted relative rotation times a perturbation that is mostly
        flexion, so a whole finger can curl between frames (independent samples around each
        segment's last position cannot: a rotated parent moves its child's joint out of reach of
        the connection term)."""
        S, rng = self.S, self.rng
        out = [self._samples(Tpred[0], 0)]
        sd = np.array(self.chain_sd)
        for si in range(1, len(SEGMENTS)):
            p = SEG_PARENT[si]
            rel = np.linalg.inv(Tpred[p] @ self.offsets[si]) @ Tpred[si]     # predicted joint rotation
            rv = rng.normal(0.0, 1.0, (S, 3)) * sd
            rv[0] = 0
            if len(self.seg_dofs[si]) == 1:
                rv[:, 1] *= 0.3
            R = np.tile(np.eye(4), (S, 1, 1))
            R[:, :3, :3] = rel[:3, :3] @ Rotation.from_rotvec(rv).as_matrix()
            base = np.repeat(Tpred[0][None], S, 0) if p == 0 else out[p]
            out.append(base @ self.offsets[si] @ R)
        return out

    def _unary(self, T: np.ndarray, si: int, obs: Observation) -> np.ndarray:
        m = self.m
        idx = self.seg_pts[si]
        if si == 0:
            # palm points ride on the wrist: T is the wrist frame
            loc, nl = m.pt_local[idx], m.pt_normal[idx]
        else:
            loc, nl = m.pt_local[idx], m.pt_normal[idx]
        p = np.einsum("sij,pj->spi", T[:, :3, :3], loc) + T[:, None, :3, 3]
        n = np.einsum("sij,pj->spi", T[:, :3, :3], nl)
        view = p - self.cam
        vis = np.einsum("spi,spi->sp", n, view) < 0
        flat = p.reshape(-1, 3)
        if obs.tree is None:
            return np.zeros(len(T))
        dist, _ = obs.tree.query(flat, k=1, distance_upper_bound=0.02)
        dist = np.minimum(dist, 0.02).reshape(p.shape[:2])
        viol, occ = self._free_space(flat, obs.depth)
        viol = viol.reshape(p.shape[:2])
        occ = occ.reshape(p.shape[:2])
        use = vis & ~occ
        cnt = np.maximum(use.sum(1), 1)
        data = ((dist / 0.005) ** 2 * use).sum(1) / cnt
        free = (viol & vis).sum(1) / np.maximum(vis.sum(1), 1)
        return data + 8.0 * free

    def _pairwise(self, Tp: np.ndarray, Tc: np.ndarray, si: int) -> np.ndarray:
        """(S_parent, S_child) negative log compatibility."""
        E = Tp @ self.offsets[si]                                 # expected child joint frames
        dpos = np.linalg.norm(E[:, None, :3, 3] - Tc[None, :, :3, 3], axis=2)
        Rrel = np.einsum("pji,cjk->pcik", E[:, :3, :3], Tc[:, :3, :3])
        flex, abd, twist = _decompose(Rrel)
        dofs = self.seg_dofs[si]
        lo, hi = self.m.lo[dofs], self.m.hi[dofs]
        cost = (dpos / 0.002) ** 2 + (twist / 0.08) ** 2
        over_f = np.maximum(lo[0] - flex, 0) + np.maximum(flex - hi[0], 0)
        cost += (over_f / 0.05) ** 2
        if len(dofs) == 2:
            over_a = np.maximum(lo[1] - abd, 0) + np.maximum(abd - hi[1], 0)
            cost += (over_a / 0.05) ** 2
        else:
            cost += (abd / 0.08) ** 2
        return 0.5 * cost

    def belief_propagation(self, x_pred: np.ndarray, obs: Observation) -> np.ndarray:
        Tpred = self._segment_world(x_pred)
        nseg = len(SEGMENTS)
        if self.chain:
            samples = self._chain_samples(Tpred)
        else:
            samples = [self._samples(Tpred[s], s) for s in range(nseg)]
        unary = [self._unary(samples[s], s, obs) for s in range(nseg)]
        pair = {s: self._pairwise(samples[SEG_PARENT[s]], samples[s], s) for s in range(1, nseg)}
        choice = min_sum_tree(unary, pair, SEG_PARENT)
        self.stats["bp_changed"] += int(any(c != 0 for c in choice))
        T = [samples[s][choice[s]] for s in range(nseg)]
        # back to kinematic parameters: wrist from the palm node, angles from relative rotations
        x = x_pred.copy()
        x[:3] = T[0][:3, 3]
        x[3:6] = Rotation.from_matrix(T[0][:3, :3]).as_rotvec()
        for s in range(1, nseg):
            # relative to the *chosen* parent frame actually reached by the kinematic chain
            E = T[SEG_PARENT[s]] @ self.offsets[s]
            R = E[:3, :3].T @ T[s][:3, :3]
            f, a, _ = _decompose(R[None, None])
            dofs = self.seg_dofs[s]
            x[6 + dofs[0]] = f[0, 0]
            if len(dofs) == 2:
                x[6 + dofs[1]] = a[0, 0]
        x[6:] = np.clip(x[6:], self.m.lo, self.m.hi)
        return x

    # -- refinement ----------------------------------------------------------------------------
    def refine(self, x0: np.ndarray, x_prior: np.ndarray, obs: Observation, labels: np.ndarray | None = None,
               label_sigma: float = LABEL_SIGMA) -> np.ndarray:
        """Levenberg-Marquardt from ``x0``: the depth data, the temporal prior towards ``x_prior``,
        the weak key-pose anchor and, at a labelled frame, the labelled joint positions ``labels``
        (26, 3) world, each coordinate with the labeller's error ``label_sigma`` (m)."""
        m = self.m
        x = x0.copy()
        if obs.tree is None and labels is None:
            return x
        lam = 1e-3
        sd, sm = 0.003, 0.004
        for it in range(self.iterations):
            fk = m.fk(x)
            W = fk.world
            w = W[WRIST, :3, 3]
            rows, res = [], []
            # observed points -> model surface
            p = obs.points
            if obs.tree is not None:
                d, q, k, joint = m.distances(W, p)
                keep = np.abs(d) < self.outlier
                if keep.sum() > 10:
                    p_, q_, d_, j_ = p[keep], q[keep], d[keep], joint[keep]
                    n = p_ - q_
                    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
                    J = np.zeros((len(p_), 26))
                    J[:, :3] = -n
                    J[:, 3:6] = -np.cross(q_ - w, n)
                    J[:, 6:] = -_dof_moments(fk, q_, n) * self.affects[j_]
                    hub = np.minimum(1.0, self.huber / np.maximum(np.abs(d_), 1e-9)) ** 0.5   # Huber weights
                    wgt = self.w_d2m * hub / sd / np.sqrt(len(p_)) * np.sqrt(150)
                    rows.append(J * wgt[:, None]), res.append(d_ * wgt)
            # labelled joints: a soft observation of every joint (the labeller's error), so a label
            # corrects the track where the data allows and the data corrects the label's noise
            if labels is not None:
                q = W[:, :3, 3]
                E = np.tile(np.eye(3), (26, 1))                      # (78, 3): x, y, z of every joint
                qj = np.repeat(q, 3, axis=0)
                jj = np.repeat(np.arange(26), 3)
                J = np.zeros((78, 26))
                J[:, :3] = E
                J[:, 3:6] = np.cross(qj - w, E)
                J[:, 6:] = _dof_moments(fk, qj, E) * self.affects[jj]
                rows.append(J / label_sigma), res.append((q - labels).ravel() / label_sigma)
            # visible unoccluded model samples -> observed points (off by default: w_m2d = 0)
            if self.w_m2d > 0 and obs.tree is not None:
                mp, mn, seg = m.surface_points(W)
                vis = np.einsum("pi,pi->p", mn, mp - self.cam) < 0
                viol, occ = self._free_space(mp, obs.depth)
                use = vis & ~occ
                wv = np.full(len(mp), self.w_m2d / np.sqrt(max(int(use.sum()), 1)))
                if use.any():
                    mp_, j_, wv = mp[use], m.pt_joint[use], wv[use]
                    dist, ii = obs.tree.query(mp_, k=1, distance_upper_bound=0.02)
                    ok = np.isfinite(dist) & (dist > 1e-6)
                    if ok.sum() > 5:
                        mp_, j_, dist, o, wv = mp_[ok], j_[ok], dist[ok], obs.points[ii[ok]], wv[ok]
                        u = (mp_ - o) / dist[:, None]
                        J = np.zeros((len(mp_), 26))
                        J[:, :3] = u
                        J[:, 3:6] = np.cross(mp_ - w, u)
                        J[:, 6:] = _dof_moments(fk, mp_, u) * self.affects[j_]
                        wgt = wv / sm * np.sqrt(100)
                        rows.append(J * wgt[:, None]), res.append(dist * wgt)
            # temporal prior
            Jp = np.zeros((26, 26))
            rp = np.zeros(26)
            sig = np.concatenate([[self.prior_t] * 3, [self.prior_r] * 3, [self.prior_a] * 20])
            Jp[np.arange(26), np.arange(26)] = 1 / sig
            dx = x - x_prior
            rp[:] = dx / sig
            rp[3:6] = (Rotation.from_rotvec(x[3:6]) * Rotation.from_rotvec(x_prior[3:6]).inv()).as_rotvec() / sig[3:6]
            rows.append(Jp), res.append(rp)
            if self.anchor is not None:         # weak pull to the last labelled pose (unobserved fingers)
                rows.append(np.eye(26)[6:] / self.anchor_sigma)
                res.append((x[6:] - self.anchor) / self.anchor_sigma)
            J = np.vstack(rows)
            r = np.concatenate(res)
            H = J.T @ J
            g = J.T @ r
            step = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-6), g)
            x = self._apply(x, step)
            if np.abs(step).max() < 1e-5:
                break
        return x

    def _apply(self, x, step):
        y = x.copy()
        y[:3] = x[:3] + step[:3]
        y[3:6] = (Rotation.from_rotvec(step[3:6]) * Rotation.from_rotvec(x[3:6])).as_rotvec()
        y[6:] = np.clip(x[6:] + step[6:], self.m.lo, self.m.hi)
        return y

    # -- one frame -----------------------------------------------------------------------------
    def step(self, x_pred: np.ndarray, x_prev: np.ndarray, mask, depth) -> tuple[np.ndarray, Observation]:
        obs = self.observe(mask, depth, x_pred)
        self.stats["frames"] += 1
        if obs.tree is None:
            return x_pred, obs
        x = self.belief_propagation(x_pred, obs)
        x = self.refine(x, x_pred, obs)
        # re-acquisition: the skin points moved far from where the prediction put the hand (a fast
        # move, a lost track): a second hypothesis at the last pose shifted with the skin-point
        # centroid, kept if it explains the depth data better
        if self.centroid_prev is not None:
            shift = self.centroid - self.centroid_prev
            if np.linalg.norm(shift - (x_pred[:3] - x_prev[:3])) > self.jump:
                xc = x_prev.copy()
                xc[:3] += shift
                obs_c = self._crop(self._raw, depth, xc)
                if obs_c.tree is not None:
                    y = self.refine(self.belief_propagation(xc, obs_c), xc, obs_c)
                    raw = self._raw
                    if len(raw) > 2000:
                        raw = raw[np.linspace(0, len(raw) - 1, 2000).astype(int)]
                    tree = cKDTree(raw)
                    if self.fit_score(y, depth, tree) < self.fit_score(x, depth, tree):
                        self.stats["reacquired"] += 1
                        x, obs = y, obs_c
        return x, obs


def _dof_moments(fk, q, n) -> np.ndarray:
    """(N, 20) ``axis_k . ((q - origin_k) x n)``: how fast rotating DOF k moves point q along n.
    Expanded as ``(q x n) . axis_k - n . (axis_k x origin_k)``: two (N, 3) x (3, 20) products
    instead of an (N, 20, 3) cross product."""
    return np.cross(q, n) @ fk.dof_axis.T - n @ np.cross(fk.dof_axis, fk.dof_origin).T


def min_sum_tree(unary: list, pairwise: dict, parent) -> list[int]:
    """Exact max-product belief propagation (min-sum of negative log potentials) on a tree.

    ``unary[s]`` (S_s,) node costs; ``pairwise[s]`` (S_parent, S_s) edge costs to the parent;
    ``parent[s]`` < s (root 0 has -1). One upward pass of messages, argmin at the root, backtrack.
    Returns the jointly optimal state index of every node.
    """
    n = len(unary)
    msg_in = [np.zeros(len(u)) for u in unary]
    best_child = {}
    for s in reversed(range(1, n)):
        tot = pairwise[s] + (unary[s] + msg_in[s])[None]
        best_child[s] = np.argmin(tot, axis=1)
        msg_in[parent[s]] = msg_in[parent[s]] + tot.min(axis=1)
    choice = [0] * n
    choice[0] = int(np.argmin(unary[0] + msg_in[0]))
    for s in range(1, n):
        choice[s] = int(best_child[s][choice[parent[s]]])
    return choice


def _decompose(R: np.ndarray):
    """flex (about -X), abduction (about +Y), twist of rotations R (..., 3, 3) = Rx(-flex) Ry(abd) Rz(twist)."""
    abd = np.arcsin(np.clip(R[..., 0, 2], -1.0, 1.0))
    phi = np.arctan2(-R[..., 1, 2], R[..., 2, 2])
    twist = np.arctan2(-R[..., 0, 1], R[..., 0, 0])
    return -phi, abd, twist


def predict(xs: list[np.ndarray]) -> np.ndarray:
    """Constant-velocity prediction of the wrist (angles: last value)."""
    if len(xs) < 2:
        return xs[-1].copy()
    a, b = xs[-2], xs[-1]
    x = b.copy()
    x[:3] = b[:3] + (b[:3] - a[:3])
    dr = Rotation.from_rotvec(b[3:6]) * Rotation.from_rotvec(a[3:6]).inv()
    x[3:6] = (dr * Rotation.from_rotvec(b[3:6])).as_rotvec()
    return x
