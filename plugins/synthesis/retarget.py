"""retarget pass (paper IV-A, issue 5 item 3): from the demonstrator's anatomy to the output rig.

For every hand pose the synthesis holds (key frames, observed transition replays):

1. keep each fingertip where it is and lengthen/shorten the phalanges to the rig's lengths from
   the farthest to the nearest the palm, keeping every segment's direction (so the joint angles);
2. set the palm proportions: the rig's palm (its finger attachment points and wrist, rigid in the
   rig's wrist frame) is placed by the rigid motion that minimises the gaps to the adapted
   fingers' roots (weighted Kabsch);
3. map into the rig's degrees of freedom and limits: per finger, Gauss-Newton on the rig's 4
   angles (batched over poses) towards the adapted joint positions, the tip weighted most;
4. contact key frames are then solved again on the rig itself (:func:`keyposes.solve_contact`:
   tip on the target within 1 mm, finger pad flat on the surface, no skin vertex inside the object;
   started from the retargeted pose and, for a press following one with the same finger, from that
   one's solution; always pulled towards the retargeted pose), and every other key pose is pushed
   out of the object if the rig's skin enters it (the palm along the back of the hand, or, where
   that does not free it, along the way out of its vertices inside; then the fingers); a
   segment's replay gets the corrections of its end keys blended linearly. A rig without a skin
   (the demonstrator's skeleton) has no surface to keep out: tip and prior only.

``hand="left"`` (or a left rig): the poses are retargeted to the right version of the rig and
mirrored in the object's frame across the vertical plane (x = 0 or z = 0 of the object) that maps
the object's contact region best onto itself, then contacts are re-solved on the left hand.

A replay's retargeted finger angles are low-passed by ``smooth_retargeted`` passes of the
[1, 2, 1] / 4 filter: keeping the tips exactly amplifies its frame-to-frame changes where a finger
is near straight (the cup's thumb: 7.9 degrees a frame observed, 13.8 retargeted, 10.7 smoothed).

Options (defaults): ``hand`` None (the rig's side), ``gn_iterations`` 20, ``depenetrate`` True,
``tip_tolerance`` 0.001, ``clearance`` 0.0002, ``allow_unreachable`` False, ``max_depenetrate``
24 (key poses pushed out of the object), ``smooth_retargeted`` 1.
"""
from __future__ import annotations

import numpy as np

from hoconv.hand import FINGERS, JOINT_INDEX, finger_chain

from . import geometry as geo
from .keyposes import check_reach, smooth_replay, solve_contact
from .state import SynthState, replace

DEFAULTS = {"hand": None, "gn_iterations": 20, "depenetrate": True, "tip_tolerance": 0.001,
            "clearance": 0.0002, "allow_unreachable": False, "max_depenetrate": 24, "smooth_retargeted": 1}
ROOT = {f: finger_chain(f)[0 if f == "thumb" else 1] for f in FINGERS}
MIRROR_X = np.diag([-1.0, 1.0, 1.0])


def _dof_slots(rig) -> np.ndarray:
    """(5, 4) DOF indices of each finger in the rig's order."""
    out = np.zeros((5, 4), np.int64)
    fill = {f: [] for f in FINGERS}
    for k, d in enumerate(rig.dofs):
        fill[d.joint.split("_")[0]].append(k)
    for i, f in enumerate(FINGERS):
        out[i] = fill[f]
    return out


def _seg_len(rig) -> np.ndarray:
    return np.linalg.norm(np.asarray(rig.rest_translations), axis=1)


def _kabsch(src, dst, w) -> np.ndarray:
    """(N, 4, 4) rigid transforms mapping src (N, P, 3) onto dst (N, P, 3) with weights (P,)."""
    w = np.asarray(w, dtype=np.float64)[None, :, None]
    cs = (src * w).sum(1) / w.sum(1)
    cd = (dst * w).sum(1) / w.sum(1)
    H = np.einsum("npi,npj->nij", (src - cs[:, None]) * w, dst - cd[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    D = np.zeros_like(H)
    D[:, 0, 0] = 1
    D[:, 1, 1] = 1
    D[:, 2, 2] = d
    R = np.swapaxes(Vt, 1, 2) @ D @ np.swapaxes(U, 1, 2)
    m = np.zeros((len(src), 4, 4))
    m[:, :3, :3] = R
    m[:, :3, 3] = cd - np.einsum("nij,nj->ni", R, cs)
    m[:, 3, 3] = 1
    return m


def retarget_poses(poses, src, dst, ref, iterations: int = 12) -> np.ndarray:
    """(N, 26) poses of ``dst`` reproducing ``src`` poses (N, 26) (steps 1-3 of the module doc)."""
    poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
    N = len(poses)
    if N == 0:
        return poses.copy()
    jw = geo.joint_world(src, poses, ref)
    P = jw[:, :, :3, 3]
    Ld = _seg_len(dst)
    Q = P.copy()
    chains = {f: [JOINT_INDEX[j] for j in finger_chain(f)] for f in FINGERS}
    for f, ch in chains.items():
        r = ch.index(JOINT_INDEX[ROOT[f]])
        for k in range(len(ch) - 2, r - 1, -1):
            a, b = ch[k], ch[k + 1]
            d = P[:, a] - P[:, b]
            n = np.linalg.norm(d, axis=1, keepdims=True)
            Q[:, a] = Q[:, b] + d / np.maximum(n, 1e-12) * Ld[b]
    # palm: rig attachment points (roots) + wrist, rigid in the rig's wrist frame
    W = JOINT_INDEX["wrist"]
    roots = [JOINT_INDEX[ROOT[f]] for f in FINGERS]
    rest = dst.rest_world()
    rest_w = np.linalg.inv(rest[W])
    src_pts = np.stack([(rest_w @ rest[j])[:3, 3] for j in [W] + roots])  # in the rig's wrist frame
    dst_pts = np.concatenate([P[:, [W]], Q[:, roots]], axis=1)
    wrist = _kabsch(np.broadcast_to(src_pts, (N,) + src_pts.shape), dst_pts, [2.0, 1, 1, 1, 1, 1])
    # map into the rig's DOFs: initial angles with the DOF axis signs, then Gauss-Newton per finger
    sign = np.array([np.sign(np.dot(a.axis, b.axis)) or 1.0 for a, b in zip(src.dofs, dst.dofs)])
    ang = dst.clamp(poses[:, 6:] * sign)
    ang0 = ang.copy()
    mu = 2e-4  # a weak pull towards the demonstrator's angles: a unique answer that varies smoothly
    slots = _dof_slots(dst)
    lo = np.array([d.lower for d in dst.dofs])
    hi = np.array([d.upper for d in dst.dofs])
    targets, weights = [], []
    for f in FINGERS:
        ch = chains[f]
        r = ch.index(JOINT_INDEX[ROOT[f]])
        js = ch[r + 1:]
        targets.append(js)
        weights.append([0.3] * (len(js) - 1) + [10.0])
    tj = np.concatenate(targets)
    tw = np.concatenate(weights)
    fin = np.concatenate([[i] * len(t) for i, t in enumerate(targets)])
    goal = Q[:, tj]

    def fk(a):
        return geo.joint_world(dst, np.concatenate([np.zeros((len(a), 6)), a], 1), np.eye(3))

    wrist_inv = np.linalg.inv(wrist)
    goal_w = np.einsum("nij,nkj->nki", wrist_inv[:, :3, :3], goal) + wrist_inv[:, None, :3, 3]
    eps = 1e-5
    for _ in range(iterations):
        X = np.concatenate([ang[None], np.repeat(ang[None], 4, 0)])
        for s in range(4):
            X[1 + s][:, slots[:, s]] += eps
        pos = fk(X.reshape(-1, 20)).reshape(5, N, 26, 4, 4)[..., :3, 3][:, :, tj]  # (5, N, K, 3)
        r0 = (pos[0] - goal_w) * tw[None, :, None]
        Jc = (pos[1:] - pos[0][None]) / eps * tw[None, None, :, None]  # (4, N, K, 3)
        for i in range(5):
            sel = fin == i
            J = np.transpose(Jc[:, :, sel], (1, 2, 3, 0)).reshape(N, -1, 4)
            rr = r0[:, sel].reshape(N, -1)
            H = np.einsum("nki,nkj->nij", J, J) + (mu + 1e-6) * np.eye(4)
            H = H + 0.1 * H * np.eye(4)  # Levenberg-Marquardt damping
            g = np.einsum("nki,nk->ni", J, rr) + mu * (ang[:, slots[i]] - ang0[:, slots[i]])
            ang[:, slots[i]] -= np.linalg.solve(H, g[..., None])[..., 0]
        ang = np.clip(ang, lo, hi)
    return geo.make_pose(wrist, ang, ref)


def mirror_plane(state: SynthState, poses) -> np.ndarray:
    """Reflection (3, 3) of the object's frame (x or z) that best maps the hand's fingertips
    onto the object's surface."""
    sdf = state.options.get("_sdf")
    jw = geo.joint_world(state.hand, poses, state.ref)
    tips = jw[:, geo.TIP_INDEX][..., :3, 3].reshape(-1, 3)
    best, bd = MIRROR_X, np.inf
    for m in (MIRROR_X, np.diag([1.0, 1.0, -1.0])):
        if sdf is None:
            return MIRROR_X
        d = float(np.mean(np.abs(sdf.sd(tips @ m.T, state.track.part_tf[0]))))
        if d < bd - 1e-4:
            best, bd = m, d
    return best


def mirror_poses(poses, ref, plane) -> np.ndarray:
    """Right-hand poses mirrored into left-hand poses across ``plane`` of the object's frame."""
    w = geo.wrist_matrix(poses, ref)
    M = np.eye(4)
    M[:3, :3] = plane
    R = np.eye(4)
    R[:3, :3] = MIRROR_X
    w2 = M @ w @ R
    return geo.make_pose(w2, np.asarray(poses)[..., 6:], ref)


def retarget(**options):
    opts = {**DEFAULTS, **{k: v for k, v in options.items() if k in DEFAULTS and v is not None}}

    def retarget_pass(state: SynthState) -> SynthState:
        if state.space == "rig":
            return state
        from hoconv.parallel import map_blocks
        from hoconv_plugins.rigs.mirror import mirror_rig

        out_rig = state.rig
        work = mirror_rig(out_rig) if out_rig.side == "left" else out_rig
        src = state.hand
        plane = mirror_plane(state, _stack(state.keys, state.segments)) if out_rig.side == "left" else None

        def convert(poses):
            res = retarget_poses(poses, src, work, state.ref, opts["gn_iterations"])
            return res if plane is None else mirror_poses(res, state.ref, plane)

        new = replace(state, hand=out_rig, space="rig")
        keys = list(state.keys)
        contacts = [i for i, k in enumerate(keys) if k.kind == "contact"]
        others = [i for i, k in enumerate(keys) if k.kind != "contact"]

        # two independent parts, run side by side: the contact key poses (converted, then solved
        # again on the rig one after the other: each press may start from the one before) and
        # everything else (the other key poses, converted and kept out of the object, and the
        # replays)
        def contact_part():
            res = convert(np.stack([keys[i].pose for i in contacts])) if contacts else np.zeros((0, 26))
            return _refine_contacts(new, [(i, res[n]) for n, i in enumerate(contacts)], opts)

        def other_part():
            res = convert(_stack([keys[i] for i in others], state.segments))
            poses = _refine_others(new, [(i, res[n]) for n, i in enumerate(others)], opts)
            n = len(others)
            segs = []
            # (the tip-keeping fit amplifies a replay's frame-to-frame changes where a finger is
            # near straight: the cup's thumb 7.9 -> 13.8 degrees a frame; low-passed once more)
            for g in state.segments:
                p = np.array(res[n:n + len(g.poses)])
                p[:, 6:] = smooth_replay(p[:, 6:], int(opts["smooth_retargeted"]))
                segs.append(p)
                n += len(g.poses)
            return poses, segs, res[n:n + len(state.segments)], res[:len(others)]

        # (no contacts: no part to fork for)
        done = map_blocks(lambda part: part(), [contact_part, other_part] if contacts else [other_part])
        cposes, cinfo = done[0] if contacts else ([], [])
        oposes, seg_poses, theta1, oconv = done[-1]
        cposes, warnings = _finish_contacts(new, cposes, cinfo, opts)
        corrections = {}
        for (i, x), info in zip(cposes, cinfo):
            keys[i] = replace(keys[i], pose=x, info={**keys[i].info, **info})
        for n, (i, x) in enumerate(oposes):
            keys[i] = replace(keys[i], pose=x)
            corrections[(keys[i].kind, round(keys[i].time, 9))] = keys[i].pose - oconv[n]
        segs = []
        for g, p, t1 in zip(state.segments, seg_poses, theta1):
            # a segment's replay gets the corrections of its end keys, blended linearly
            d0 = corrections.get(("transition_start", round(g.start, 9)), np.zeros(26))
            d1 = corrections.get(("transition_end", round(g.end, 9)), np.zeros(26))
            u = (g.times - g.start) / max(g.end - g.start, 1e-9)
            end_key = next((kk for kk in keys if kk.kind == "transition_end" and abs(kk.time - g.end) < 1e-9), None)
            segs.append(replace(g, poses=p + (1 - u)[:, None] * d0 + u[:, None] * d1,
                                theta1=end_key.pose if end_key is not None else t1 + d1))
        return replace(new, keys=tuple(keys), segments=tuple(segs), warnings=tuple(state.warnings) + tuple(warnings))

    retarget_pass.__name__ = "retarget"
    return retarget_pass


def _stack(keys, segments) -> np.ndarray:
    """(N, 26) the key poses, then every segment's replay, then every segment's end pose."""
    blocks = [np.stack([k.pose for k in keys])] if keys else []
    if segments:
        blocks += [g.poses for g in segments] + [np.stack([g.theta1 for g in segments])]
    return np.concatenate(blocks) if blocks else np.zeros((0, 26))


def _group_at(track, t) -> tuple:
    """The artist's contacts at time ``t`` (one, or the fingers of a pinch)."""
    return tuple(c for c in track.contacts if abs(c.time - t) < 1e-9)


def _refine_others(state: SynthState, items, opts) -> list:
    """The key poses other than contacts (``items`` [(key index, converted pose)]) kept out of the
    object: the palm pushed back along the back of the hand, then (the first ``max_depenetrate``
    of them) the fingers."""
    sdf = state.options.get("_sdf")
    rig = state.hand
    track = state.track
    out = []
    for n, (i, x) in enumerate(items):
        if opts["depenetrate"] and sdf is not None:
            f = track.frame_at(state.keys[i].time)
            # (no contact to keep: a palm that the back of the hand does not free is pushed out
            # along the object's way out)
            x, _push = geo.palm_push(rig, x, state.ref, sdf, track.part_tf[f], opts["clearance"], way_out=True)
            if n < opts["max_depenetrate"]:
                x = geo.finger_clear(rig, x, state.ref, sdf, track.part_tf[f], opts["clearance"])
        out.append((i, x))
    return out


def _refine_contacts(state: SynthState, items, opts):
    """The contact key poses (``items`` [(key index, converted pose)], in time order) solved again
    on the rig, one after the other; (poses [(key index, pose)], info per key)."""
    sdf = state.options.get("_sdf")
    rig = state.hand
    surface = geo.HandSurface(rig)
    track = state.track
    poses, infos = [], []
    prev = None
    for i, x in items:
        k = state.keys[i]
        f = track.frame_at(k.time)
        if opts["depenetrate"] and sdf is not None:
            x, _push = geo.palm_push(rig, x, state.ref, sdf, track.part_tf[f], opts["clearance"])
        group = _group_at(track, k.time)
        fingers = tuple(c.finger for c in group)
        seeds = [x]
        if prev is not None and prev[2] == fingers and prev[0].info.get("state") == k.info.get("state"):
            # the previous contact's solution with the same finger: successive presses stay alike
            seeds.insert(0, prev[1])
        # started from either, always pulled towards this key's own (retargeted) pose
        # (a skeleton without a skin has no surface to keep out of the object: tip and prior only)
        x, info = solve_contact(state, rig, group, seeds, opts, surface, sdf if len(rig.vertices) else None,
                                prior_pose=x)
        prev = (k, x, fingers)
        poses.append((i, x))
        infos.append({"tip_error": info["tip_error"], "penetration": info["penetration"]})
    return poses, infos


def _finish_contacts(state: SynthState, poses, infos, opts):
    """The solved contact key poses (:func:`_refine_contacts`) with the fingers that do not touch
    kept out of the object (each key on its own: spread over the cores), then checked for reach;
    (poses, warnings)."""
    from hoconv.parallel import map_blocks

    sdf = state.options.get("_sdf")
    rig = state.hand
    track = state.track
    warnings = []

    def clear(n):
        i, x = poses[n]
        f = track.frame_at(state.keys[i].time)
        keep = tuple(c.finger for c in _group_at(track, state.keys[i].time))
        return geo.finger_clear(rig, x, state.ref, sdf, track.part_tf[f], opts["clearance"], keep=keep)

    poses = [(i, x) for (i, _x), x in zip(poses, map_blocks(clear, range(len(poses))))]
    for (i, x), info in zip(poses, infos):
        group = _group_at(track, state.keys[i].time)
        info = {**info, "wrist_move": 0.0}  # the wrist's excursion is checked by the keyposes pass
        if len(group) == 1:
            check_reach(group[0], info, opts, warnings, state.options.get("_path"))
        else:   # each finger's own miss (info's tip_error is the group's largest)
            jw = geo.joint_world(rig, x[None], state.ref)[0]
            for c in group:
                miss = float(np.linalg.norm(jw[JOINT_INDEX[f"{c.finger}_tip"], :3, 3] - c.target_obj))
                check_reach(c, {**info, "tip_error": miss}, opts, warnings, state.options.get("_path"))
    return poses, warnings


retarget.name = "retarget"
retarget.defaults = DEFAULTS
