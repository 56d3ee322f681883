"""Quality figures of a synthesised hand (DESIGN.md section 9 definitions).

* ``contact_error_mm``: per contact, the distance from the finger's ``*_tip`` joint to the
  target at the contact time (and the maximum);
* ``penetration_max_mm`` / ``penetration_mean_mm``: the largest depth of a skinned hand vertex
  inside the object's mesh over all frames / the mean over frames of the per-frame maximum (every
  vertex of the rig's skin; joints whose vertices cannot reach the object are skipped by a
  bounding-sphere test, which is exact);
* ``slip_mm``: while the object moves, the drift in the object's frame of the fingertips that
  hold it (within 5 mm of its surface in every frame of that motion);
* ``max_rotation_step_deg``: the largest per-frame change of a finger joint's local rotation, and
  ``max_wrist_step_deg`` of the wrist's rotation in the object's frame; ``key_step_deg``: the
  largest finger step at key frames (a jump from blending would show there);
* ``sparc``: spectral arc length of the mean fingertip speed (closer to 0 is smoother).
"""
from __future__ import annotations

import numpy as np

from hoconv import so3
from hoconv.parallel import map_blocks
from hoconv.hand import JOINTS

from . import geometry as geo
from .track import motion_states

TOUCH = 0.005


def sparc(speed, fs: float, padlevel: int = 4, fc: float = 10.0, amp_th: float = 0.05) -> float:
    """SPARC (Balasubramanian et al. 2015) of a speed profile sampled at ``fs``."""
    speed = np.asarray(speed, dtype=np.float64)
    if len(speed) < 4 or not np.any(speed > 1e-9):
        return 0.0
    nfft = int(2 ** (np.ceil(np.log2(len(speed))) + padlevel))
    f = np.arange(nfft) / nfft * fs
    M = np.abs(np.fft.fft(speed, nfft))
    M = M / M.max()
    sel = f <= fc
    f, M = f[sel], M[sel]
    inx = np.flatnonzero(M >= amp_th)
    f, M = f[inx[0]:inx[-1] + 1], M[inx[0]:inx[-1] + 1]
    if len(f) < 2:
        return 0.0
    return float(-np.sum(np.sqrt((np.diff(f) / (f[-1] - f[0])) ** 2 + np.diff(M) ** 2)))


class Penetration:
    """Per-frame maximum depth of the rig's skin inside the object's meshes (``stride`` > 1: of
    every stride-th vertex of each joint's group, a quicker estimate)."""

    def __init__(self, rig, sdf, stride: int = 1, cluster: int = 96):
        self.rig, self.sdf = rig, sdf
        w = np.asarray(rig.skin_weights)
        j = np.asarray(rig.skin_joints)
        self.dom = j[np.arange(len(j)), np.argmax(w, axis=1)]
        self.ibind = rig.inverse_binds()
        rest = np.asarray(rig.vertices)
        rw = rig.rest_world()
        self.groups = []
        for k in range(26):
            idx = np.flatnonzero(self.dom == k)[::max(1, int(stride))]
            if not len(idx):
                continue
            local = rest[idx] @ self.ibind[k][:3, :3].T + self.ibind[k][:3, 3]
            # clusters of ~cluster vertices along the group's longest axis: tighter spheres
            # (fewer vertices skinned per frame), same test
            axis = np.linalg.svd(local - local.mean(0), full_matrices=False)[2][0] if len(idx) > 2 else np.eye(3)[0]
            order = np.argsort(local @ axis, kind="stable")
            for part in np.array_split(order, max(1, int(np.ceil(len(idx) / cluster)))):
                loc = local[part]
                c = loc.mean(0)
                r = float(np.max(np.linalg.norm(loc - c, axis=1))) + 0.015  # LBS slack
                self.groups.append((k, idx[part], c, r))
        del rw
        self._entries = None

    #: frames per block of :meth:`per_frame` (fixed: a block's result does not depend on how
    #: the blocks are spread over processes)
    BLOCK = 32

    def per_frame(self, jw_obj, part_tf) -> np.ndarray:
        """(T,) max depth (m, >= 0) for joint transforms in the object's frame (T, 26, 4, 4).

        Computed in blocks of :attr:`BLOCK` frames; from 4 blocks on they are spread over the
        machine's cores (:func:`hoconv.parallel.map_blocks`), the result the same either way."""
        jw_obj = np.asarray(jw_obj)
        return self._blocks(len(jw_obj), part_tf, lambda a, b: jw_obj[a:b])

    def of_poses(self, poses, ref, part_tf) -> np.ndarray:
        """:meth:`per_frame` of pose vectors (T, 26) (reference rotation ``ref``): each block's
        joint transforms computed where the block is (in the worker; never all at once)."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 26)
        return self._blocks(len(poses), part_tf, lambda a, b: geo.joint_world(self.rig, poses[a:b], ref))

    def _blocks(self, T: int, part_tf, transforms) -> np.ndarray:
        """:meth:`_block` over frames ``0..T-1`` in blocks of :attr:`BLOCK`, ``transforms(a, b)``
        giving frames a..b-1's joint transforms."""
        if self.sdf is None or not len(self.sdf) or not T:
            return np.zeros(T)
        part_tf = np.asarray(part_tf)
        self.prepare()
        B = self.BLOCK
        starts = list(range(0, T, B))
        run = lambda a: self._block(transforms(a, a + B), part_tf[a:a + B])  # noqa: E731
        parts = map_blocks(run, starts) if len(starts) >= 4 else [run(a) for a in starts]
        return np.concatenate(parts)

    def prepare(self) -> None:
        """The skinning matrix and the groups' arrays (once, before any block is spread over
        processes)."""
        if self._entries is not None:
            return
        from hoconv._startup import scipy_sparse

        sparse = scipy_sparse()

        W = np.asarray(self.rig.skin_weights)
        J = np.asarray(self.rig.skin_joints)
        V = np.asarray(self.rig.vertices)
        # linear blend skinning as one sparse product: vertex v = sum_k w_k M_(j_k) ibind v, so with
        # S[v, 4 j + c] = sum of w_k (ibind_j v)_c over v's influences k on joint j, the skinned
        # vertices of a frame are S @ (the joints' 3x4 matrices, stacked)
        vert_group = np.full(len(V) + 1, -1)
        for g, (_k, idx, _c, _r) in enumerate(self.groups):
            vert_group[idx] = g
        ent_v = np.repeat(np.arange(len(V)), J.shape[1])
        ent_j, ent_w = J.reshape(-1), W.reshape(-1)
        keep = ent_w > 0
        ent_v, ent_j, ent_w = ent_v[keep], ent_j[keep], ent_w[keep]
        Vh = np.concatenate([V, np.ones((len(V), 1))], axis=1)
        ent_a = np.einsum("eij,ej->ei", self.ibind[ent_j], Vh[ent_v]) * ent_w[:, None]  # (E, 4)
        rows, cols = np.repeat(ent_v, 4), (4 * ent_j[:, None] + np.arange(4)).reshape(-1)
        S = sparse.csr_matrix((ent_a.reshape(-1), (rows, cols)), shape=(len(V), 26 * 4))
        S.sum_duplicates()
        S.sort_indices()
        gj = np.array([g[0] for g in self.groups])
        gc = np.stack([g[2] for g in self.groups])
        gr = np.array([g[3] for g in self.groups])
        self._entries = (vert_group, S, gj, gc, gr)

    def _block(self, jw_obj, part_tf) -> np.ndarray:
        """:meth:`per_frame` of one block of frames."""
        T = len(jw_obj)
        out = np.zeros(T)
        vert_group, S, gj, gc, gr = self._entries
        jg = jw_obj[:, gj]
        centres = np.einsum("tgij,gj->tgi", jg[..., :3, :3], gc) + jg[..., :3, 3]
        near = _near_groups(self.sdf, centres, gr, part_tf)
        fr = np.flatnonzero(near.any(axis=1))
        if not len(fr):
            return out
        inv = np.linalg.inv(part_tf)  # (T, P, 4, 4)
        nf = np.concatenate([near[fr], np.zeros((len(fr), 1), bool)], axis=1)  # group -1 -> never
        vsel = np.flatnonzero(nf.any(axis=0)[vert_group[:-1]])
        M = np.ascontiguousarray(np.swapaxes(jw_obj[fr, :, :3, :], 1, 2)).reshape(len(fr) * 3, 26 * 4)
        p = np.asarray(S[vsel] @ M.T).T.reshape(len(fr), 3, len(vsel))  # (F, 3, n)
        use = nf[:, vert_group[vsel]]  # (F, n): the vertex's group is near in that frame
        deepest = np.zeros(use.shape)                    # (F, n) each vertex's depth (0 outside)
        for k in range(len(self.sdf.scenes)):
            # (coordinates first, (F, 3, n): every test runs along the vertices)
            q = inv[fr, k, :3, :3] @ p + inv[fr, k, :3, 3][..., None]
            lo, hi = self.sdf.bounds[k]
            sel = use & np.all((q > (lo - 0.002)[:, None]) & (q < (hi + 0.002)[:, None]), axis=1)
            if sel.any():
                deepest[sel] = np.maximum(deepest[sel], self.sdf.depth_inside(k, np.swapaxes(q, 1, 2)[sel]))
        out[fr] = deepest.max(axis=1) if use.shape[1] else 0.0
        return out


def _near_groups(sdf, centres, radius, part_tf) -> np.ndarray:
    """(T, G) whether group g's bounding sphere (centre (T, G, 3) object frame, ``radius`` (G,))
    reaches into a part in frame t: its centre's signed distance below the radius. A centre
    farther than the radius outside a part's box cannot be (no query)."""
    T, G = centres.shape[:2]
    near = np.zeros((T, G), bool)
    ct = np.swapaxes(centres, 1, 2)                      # (T, 3, G): the tests run along the groups
    invs = np.linalg.inv(part_tf)
    for k, sc in enumerate(sdf.scenes):
        inv = invs[:, k]
        local = inv[:, :3, :3] @ ct + inv[:, :3, 3, None]
        lo, hi = sdf.bounds[k]
        sel = np.all((local > lo[:, None] - radius[None, :]) & (local < hi[:, None] + radius[None, :]), axis=1) & ~near
        if sel.any():
            # (a conservative cull: open3d's float32 distance is plenty)
            d = sc.compute_signed_distance(sdf._o3d.core.Tensor(np.swapaxes(local, 1, 2)[sel].astype(np.float32)),
                                          nthreads=geo.query_threads(), nsamples=3).numpy()
            near[sel] = d < np.broadcast_to(radius[None], (T, G))[sel]
    return near


def compute(state, motion, sdf=None) -> dict:
    """The figures for a finished state (poses on the output rig) and its world motion."""
    rig, track = state.rig, state.track
    times = track.times
    poses = state.poses
    jw_obj = geo.joint_world(rig, poses, state.ref)
    jw = np.einsum("tij,tkjl->tkil", track.pose, jw_obj)
    out = {}
    errs = []
    for c in track.contacts:
        e = float(np.linalg.norm(jw[c.frame, JOINTS.index(f"{c.finger}_tip"), :3, 3] - c.target_world))
        errs.append({"time": c.time, "finger": c.finger, "target": c.label, "error_mm": round(e * 1000, 4)})
    out["contacts"] = errs
    out["contact_error_mm"] = max((e["error_mm"] for e in errs), default=0.0)
    sdf = sdf if sdf is not None else state.options.get("_sdf")
    if sdf is not None and len(rig.vertices):
        pen = Penetration(rig, sdf).per_frame(jw_obj, track.part_tf)
        out["penetration_max_mm"] = round(float(pen.max()) * 1000, 4)
        out["penetration_mean_mm"] = round(float(pen.mean()) * 1000, 4)
    # slip while the object moves
    mv = motion_states(times, track.pose)
    tips_obj = jw_obj[:, geo.TIP_INDEX][..., :3, 3]
    slip = 0.0
    a = None
    for i in range(len(times) + 1):
        moving = i < len(times) and mv[i] > 0
        if moving and a is None:
            a = i
        elif not moving and a is not None:
            start = max(a - 1, 0)
            touch = np.ones(5, bool)
            if sdf is not None:
                # the grasp: fingertips touching the object in every frame of the motion
                for f in range(start, i):
                    touch &= sdf.sd(tips_obj[f], track.part_tf[f], margin=TOUCH * 2) < TOUCH
                    if not touch.any():
                        break
            if touch.any():
                d = np.linalg.norm(tips_obj[start:i, touch] - tips_obj[start, touch], axis=-1)
                slip = max(slip, float(d.max()))
            a = None
    out["slip_mm"] = round(slip * 1000, 4)
    rot = so3.normalize(motion.rotations)
    fingers = [k for k, j in enumerate(JOINTS) if j not in ("wrist", "palm") and not j.endswith("_tip")]
    step = np.degrees(so3.angle_between(rot[1:, fingers], rot[:-1, fingers])) if len(rot) > 1 else np.zeros((0, 1))
    out["max_rotation_step_deg"] = round(float(step.max()) if step.size else 0.0, 4)
    wq = so3.from_matrix(geo.wrist_matrix(poses, state.ref))
    ws = np.degrees(so3.angle_between(wq[1:], wq[:-1])) if len(wq) > 1 else np.zeros(0)
    out["max_wrist_step_deg"] = round(float(ws.max()) if ws.size else 0.0, 4)
    kf = sorted({track.frame_at(k.time) for k in state.keys})
    ks = [float(step[max(f - 1, 0):f + 1].max()) for f in kf if step.size and f < len(times)]
    out["key_step_deg"] = round(max(ks, default=0.0), 4)
    fps = 30.0
    if len(times) > 4:
        grid = np.arange(times[0], times[-1] + 1e-9, 1.0 / fps)
        tips = np.stack([np.stack([np.interp(grid, times, jw[:, j, :3, 3][:, d]) for d in range(3)], -1)
                         for j in geo.TIP_INDEX], 1)
        speed = np.linalg.norm(np.diff(tips, axis=0), axis=-1).mean(axis=1) * fps
        out["sparc"] = round(sparc(speed, fps), 4)
    else:
        out["sparc"] = 0.0
    out["frames"] = int(len(times))
    out["duration_s"] = round(float(times[-1] - times[0]), 6)
    return out
