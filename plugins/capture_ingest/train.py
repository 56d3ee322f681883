"""``hoconv train``: capture directory in, object package out (paper section III).

Stages (each its own module): capture check (:mod:`.capture`), skin model (:mod:`.skin`), hand
tracking (:mod:`.tracking`), object pose + articulation per frame (:mod:`.geometry`), object
states from the distance matrix (:mod:`.states`), partial meshes per extreme state by TSDF fusion
(:mod:`.geometry`), hand transition intervals and the pose prior
(:mod:`.intervals`), the package (:mod:`hoconv.package`). Never reads ``groundtruth/``.
Deterministic: the same capture gives the same package bytes.
"""
from __future__ import annotations

import contextlib
import os
import queue
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hoconv import __version__
from hoconv.errors import HoconvError, InputError
from hoconv.hand import JOINTS
from hoconv.progress import Progress

from . import geometry, intervals, skin, states
from .capture import open_capture
from .handmodel import HandModel
from .tracking import Tracker, predict

ROUND = 7


class _Timer:
    def __init__(self, progress):
        self.t = {}
        self.progress = progress
        self._last = time.perf_counter()

    def stage(self, name):
        now = time.perf_counter()
        return now

    def add(self, name, dt):
        self.t[name] = self.t.get(name, 0.0) + dt


def _say(progress, msg: str):
    """A stage line on a terminal (same rule as the progress bars: a tty and not -q)."""
    import sys
    from hoconv.progress import QUIET
    on = (sys.stderr.isatty() and not QUIET[0]) if progress is None else progress
    if on:
        sys.stderr.write(f"train: {msg}\n")
        sys.stderr.flush()


def _r(a):
    return np.round(np.asarray(a, dtype=np.float64), ROUND)


def run(capture_dir, *, progress: bool | None = None, report_dir=None) -> tuple:
    """Train. Returns (ObjectPackage, report dict)."""
    from hoconv.package import ObjectPackage

    tm = {}
    t0 = time.perf_counter()
    cap = open_capture(capture_dir)
    if not cap.hand_model:
        raise InputError("capture.json has no hand_model (the demonstrator's tracking hand model)", cap.root)
    hm = HandModel(cap.hand_model)
    obj = geometry.declared_object(cap.object_id)
    labels = cap.label_frames()
    tm["check"] = time.perf_counter() - t0

    _say(progress, "checked the capture; fitting the skin model")
    # -- stage 1: skin model from the labelled first frame ---------------------------------------
    t = time.perf_counter()
    f0 = cap.frames[0]
    rgb0, dep0 = cap.color(f0), cap.depth(f0)
    uvz = cap.project(labels[0]["joints_world"])
    sk = skin.fit(rgb0, dep0, uvz[:, :2], uvz[:, 2])
    pts0, _ = cap.backproject(dep0)
    planes = geometry.background_planes(pts0)
    up = _up(planes, cap)
    tm["skin"] = time.perf_counter() - t

    # -- stages 2 + 3 (online): hand tracking, object registration and articulation --------------
    tracker = Tracker(hm, cap)
    label_at = {l["frame"]: l for l in labels}
    # the labelled key poses: observations at their own frames, and (interpolated between them)
    # the weak prior for the fingers the depth data does not show
    key_x = {l["frame"]: hm.fit_joints(l["joints_world"]) for l in labels}
    tracker.set_key_poses(list(key_x), [v[6:] for v in key_x.values()])
    x0 = key_x[labels[0]["frame"]]
    F = cap.frames
    T = len(F)
    X = np.zeros((T, 26))
    hand_pts = np.zeros(T, int)
    obj_scans, obj_idx, cand_pts = [], [], []
    hyps = []
    a0 = 0.0
    poses = np.zeros((T, 4, 4))
    art = np.zeros(T)
    fit_rmse = np.zeros(T)
    arts = obj.state_articulations
    mg = geometry.ModelGrid(obj)
    floor = _floor(planes, up)
    props = []                    # (k-d tree of the registered passive props' samples)
    contact_j = [JOINTS.index(j) for j in ("palm", "thumb_tip", "index_tip", "middle_tip", "ring_tip", "little_tip",
                                           "thumb_distal", "index_distal", "middle_distal")]
    w_prev = None
    tt = 0.0
    # the hand of frame k+1 does not depend on the object of frame k: hand tracking runs on the
    # second core (a forked process, :class:`_HandTracking`), ahead of the object registration,
    # both in frame order, so the result is the same as one after the other
    with _single_threaded_blas(), _HandTracking(cap, sk, tracker, hm, F, x0, rgb0, dep0, label_at, key_x) as hands:
        with Progress(T, "train: track hand + object", enabled=progress) as bar:
            for k, i in enumerate(F):
                mask, x = hands.get(k)
                dep = dep0 if k == 0 else cap.depth(i)
                X[k] = x
                a = time.perf_counter()
                if k:
                    roi = np.zeros((cap.height, cap.width), bool)
                    for h in hyps:
                        c = h["poses"][k - 1][:3, :3] @ obj.rigid_pts.mean(0) + h["poses"][k - 1][:3, 3]
                        roi |= _sphere_roi(cap, c, obj.radius + 0.03)
                else:
                    roi = None
                pts, idx = _object_candidates(cap, dep, mask, hm, x, planes, roi)
                palm = hm.joints(x)[JOINTS.index("palm")]
                if k == 0:
                    view = geometry.View.of(cap, dep)       # the free-space test of the first frame's search
                    sel = _seed_component(pts, palm, obj)
                    props = _register_props(pts[sel], obj, up, view, floor)
                if props:
                    keep = _off_props(pts, props)
                    pts, idx = pts[keep], idx[keep]
                if k == 0:
                    sel = _seed_component(pts, palm, obj)
                    if sel.sum() < 30:
                        raise InputError("cannot find the object in the first frame (no non-skin surface near the "
                                         "hand off the background planes)", cap.root)
                    a0 = _rest_value(obj)
                    hyps = [{"poses": np.zeros((T, 4, 4)), "art": np.zeros(T), "rmse": np.zeros(T), "score": 0.0,
                             "scores": np.zeros(T), "init": P}
                            for P, _ in geometry.initial_pose(pts[sel], obj, up, {arts[0]: a0} if arts else {},
                                                              view=view, floor=floor, solids=props)]
                W = hm.wrist_matrix(x)
                hand = (W, W if w_prev is None else w_prev, hm.joints(x)[contact_j])
                w_prev = W
                for h in hyps:
                    _track_object(h, k, pts, obj, mg, a0 if k == 0 else None, hand, floor=floor, solids=props)
                hyps = _prune(hyps, k)
                cand_pts.append(pts)
                obj_idx.append(idx)
                tt += time.perf_counter() - a
                bar.update()
        hands.finish()
    hand_pts[:] = hands.n_raw
    tm["read+skin"] = hands.t_read
    th = hands.t_track
    best = min(hyps, key=lambda h: h["score"])
    hyp_scores = [round(h["score"] / T * 1000, 4) for h in hyps]
    poses, art, fit_rmse = best["poses"], best["art"], best["rmse"]
    if obj.symmetry_axis:         # a surface of revolution: its spin is unobservable, fixed by convention
        poses = geometry.zero_twist(poses)
    obj_idx = [idx[_near(p, poses[k], obj)] for k, (p, idx) in enumerate(zip(cand_pts, obj_idx))]
    for k, p in enumerate(cand_pts):
        p = p[_near(p, poses[k], obj)]
        inv = np.linalg.inv(poses[k])
        obj_scans.append(p @ inv[:3, :3].T + inv[:3, 3])
    del cand_pts
    tm["track_hand"] = th
    tm["object_pose"] = tt
    if np.mean(hand_pts < 50) > 0.5:
        raise InputError("the hand is not visible in most frames (no skin-coloured surface found)", cap.root)

    _say(progress, "object states (distance matrix, change points)")
    # -- stage 4: object states --------------------------------------------------------------------
    t = time.perf_counter()
    frames = np.asarray(F)
    sub_scans = [s[np.linspace(0, len(s) - 1, min(len(s), 500)).astype(int)] if len(s) else s for s in obj_scans]
    D = states.distance_matrix(sub_scans)
    cstd = states.column_std(D)
    if obj.rigid:
        seg = _rigid_states(poses, frames, cap.fps, D)
        signal = seg["signal"]
        state_names = ["still", "moving"]
        st_ranges = {}
    else:
        name = arts[0]
        sv = {s: v[name] for s, v in obj.model.state_values.items()}
        signal = art
        seg = states.segment(signal, sv, D, frames, cap.fps)
        state_names = seg["state_names"]
        st_ranges = states.ranges(signal, seg["labels"], state_names)
    tm["states"] = time.perf_counter() - t

    _say(progress, "partial meshes (TSDF) and per-frame ICP fit")
    # -- stage 3 (offline): partial mesh per extreme state, final ICP fit ---------------------------
    t = time.perf_counter()
    meshes = {}
    masks = {}
    for k, i in enumerate(F):
        masks[i] = geometry.mask_from_points(cap, obj_idx[k])
    state_meshes = {}
    for si, sname in enumerate(state_names):
        ks = np.flatnonzero(seg["labels"] == si)
        if not len(ks):
            continue
        use = ks[np.linspace(0, len(ks) - 1, min(len(ks), 40)).astype(int)]
        v, f = geometry.fuse_state(cap, [F[k] for k in use], {F[k]: poses[k] for k in use}, masks, obj)
        if len(f):
            meshes[sname] = geometry.canonical_glb(v, f)
            state_meshes[si] = v
    # The per-frame poses stay those registered on the declared model (exact geometry, joint with
    # the articulation): refitting each scan to the partial mesh fused from those same poses only
    # adds the fusion's own error (measured: phone 2.3 -> 3.1 mm, cup 0.8 -> 1.2 degrees).
    if obj.symmetry_axis:
        poses = geometry.zero_twist(poses)
    tm["fusion+fit"] = time.perf_counter() - t

    _say(progress, "hand transition intervals (PCA) and pose prior")
    # -- stage 5: hand transition intervals + pose prior --------------------------------------------
    t = time.perf_counter()
    angles = X[:, 6:]
    mids = [tr["midpoint"] for tr in seg["transitions"]]
    mid_idx = [float(np.interp(m, frames, np.arange(T))) for m in mids]
    hints, proj, comps, mean, var = intervals.transition_intervals(angles, mid_idx, cap.fps, frames=frames)
    wrists = np.array([hm.wrist_matrix(x) for x in X])
    joints = np.array([hm.joints(x) for x in X])
    inv_poses = np.linalg.inv(poses)
    wrist_obj = inv_poses @ wrists
    joints_obj = np.einsum("tij,tnj->tni", inv_poses[:, :3, :3], joints) + inv_poses[:, None, :3, 3]
    arrays = {}
    rest_t = np.asarray(cap.hand_model["rest_translations"], float)
    rest_q = np.asarray(cap.hand_model["rest_rotations"], float)
    arrays["demonstrator/rest_translations"] = _r(rest_t)
    arrays["demonstrator/rest_rotations"] = _r(rest_q)
    for si, sname in enumerate(state_names):
        ks = np.flatnonzero(seg["labels"] == si)
        arrays[f"prior/{sname}/angles"] = _r(angles[ks])
        arrays[f"prior/{sname}/wrist"] = _r(wrist_obj[ks])
        arrays[f"prior/{sname}/joints"] = _r(joints_obj[ks])
    meta_trans = []
    # the observed hand transitions kept for replay: the hand intervals with the reach before and
    # the withdrawal after them (the wrist travelling in the object's frame)
    windows = intervals.replay_windows(wrist_obj[:, :3, 3], hints, mid_idx, cap.fps, frames=frames)
    for k, (tr, (lo, hi), hs) in enumerate(zip(seg["transitions"], windows, hints)):
        ks = np.arange(max(0, lo), min(T - 1, hi) + 1)
        arrays[f"transition/{k}/times"] = _r((frames[ks] - tr["midpoint"]) / cap.fps)
        arrays[f"transition/{k}/angles"] = _r(angles[ks])
        arrays[f"transition/{k}/wrist"] = _r(wrist_obj[ks])
        arrays[f"transition/{k}/joints"] = _r(joints_obj[ks])
        meta_trans.append({"from": tr["from"], "to": tr["to"], "duration": tr["duration"], "count": 1,
                           "midpoint_time": round(tr["midpoint"] / cap.fps, 6),
                           "hand_intervals": [{"start": h["start"], "end": h["end"], "key_poses": h["key_poses"]}
                                              for h in hs]})
    # same from/to observed several times: count them
    pairs = {}
    for t_ in meta_trans:
        pairs[(t_["from"], t_["to"])] = pairs.get((t_["from"], t_["to"]), 0) + 1
    for t_ in meta_trans:
        t_["count"] = pairs[(t_["from"], t_["to"])]
    arrays["track/frames"] = frames.astype(np.int64)
    arrays["track/hand_pose"] = _r(X)
    arrays["track/joints"] = _r(joints)
    arrays["track/object_pose"] = _r(poses)
    arrays["track/articulation"] = _r(art)
    arrays["track/state"] = np.asarray(seg["labels"], np.int64)
    arrays["track/distance_matrix"] = np.round(D, 6).astype(np.float32)
    arrays["track/distance_std"] = np.round(cstd, 6).astype(np.float32)
    arrays["track/pca_projection"] = _r(proj)
    tm["intervals"] = time.perf_counter() - t

    _say(progress, "writing the package")
    # -- package -------------------------------------------------------------------------------------
    t = time.perf_counter()
    art_meta = []
    for a in obj.articulations:
        art_meta.append({"name": a["name"], "node": a["node"], "type": a["type"], "axis": a["axis"],
                         "range": a["range"], "states": a.get("states", {})})
    st_meta = []
    for sname in state_names:
        if obj.rigid:
            st_meta.append({"name": sname, "kind": "motion", "ranges": {}})
        else:
            r = st_ranges.get(sname)
            st_meta.append({"name": sname, "kind": "articulation", "ranges": {arts[0]: r} if r else {}})
    metrics = {"frames": int(cap.n_frames), "frames_used": T, "frames_skipped": list(map(int, cap.skipped)),
               "labelled_frames": [l["frame"] for l in labels],
               "hand_points_median": int(np.median(hand_pts)),
               "object_fit_rmse_mm": round(float(np.median(fit_rmse[fit_rmse > 0]) * 1000) if (fit_rmse > 0).any() else 0.0, 4),
               "transitions": len(meta_trans), "pca_explained": [round(float(v), 5) for v in var],
               "change_points": seg["change_points"]}
    anatomy = cap.hand_model.get("anatomy") or {}
    meta = {"object": cap.object_id, "articulations": art_meta, "states": st_meta, "transitions": meta_trans,
            "demonstrator": {"anatomy": anatomy, "dofs": cap.hand_model.get("dofs"),
                             "segments": cap.hand_model.get("segments"), "side": cap.hand_model.get("side", "right")},
            "fps": cap.fps,
            "provenance": {"capture": cap.root.resolve().name, "tool_version": __version__,
                           "trainer": "hoconv_plugins.capture_ingest", "metrics": metrics}}
    pkg = ObjectPackage(meta, arrays, meshes)
    tm["package"] = time.perf_counter() - t
    total = time.perf_counter() - t0
    report = {"capture": str(cap.root), "frames": T, "seconds": round(total, 3), "fps": round(T / max(total, 1e-9), 3),
              "stages": {k: round(v, 4) for k, v in tm.items()},
              "stage_share": {k: round(v / total, 4) for k, v in tm.items()},
              # (shares of the wall time; read+skin and track_hand run in their own process (or
              # thread), overlapping object_pose, so the shares add up to more than 1)
              "concurrent_stages": [["read+skin", "track_hand"], ["object_pose"]],
              "skin": sk.as_dict(), "planes": len(planes), "object_hypotheses_mean_fit_mm": hyp_scores, "tracking": dict(tracker.stats),
              "states": {"segments": seg["segments"], "transitions": seg["transitions"],
                         "change_points": seg["change_points"], "ranges": st_ranges},
              "intervals": hints, "metrics": metrics}
    if report_dir is not None:
        from .report import write_report
        write_report(report_dir, report, D, cstd, proj, seg, hints, frames, cap.fps, signal)
    return pkg, report


def _hand_roi(cap, hm, xs, margin=40):
    """(v0, v1, u0, u1) image box around the last hand poses (pixels)."""
    J = np.vstack([hm.joints(x) for x in xs])
    uv = cap.project(J)
    u0, u1 = int(uv[:, 0].min()) - margin, int(uv[:, 0].max()) + margin
    v0, v1 = int(uv[:, 1].min()) - margin, int(uv[:, 1].max()) + margin
    return max(v0, 0), min(max(v1, 0), cap.height), max(u0, 0), min(max(u1, 0), cap.width)


def _up(planes, cap) -> np.ndarray:
    """Unit 'up' (table normal, towards the camera) from the largest plane."""
    if not planes:
        return np.array([0.0, 1.0, 0.0])
    n, d = planes[0]
    cam = cap.camera_pose[:3, 3]
    return n if n @ cam + d > 0 else -n


def _floor(planes, up):
    """The table plane (n towards the camera, d) or None."""
    if not planes:
        return None
    n, d = planes[0]
    return (up, float(d if n @ up > 0 else -d))


def _register_props(scan, obj, up, view, floor) -> list:
    """k-d trees (world) of the declared passive props (the pestle's mortar) registered in the first
    frame's scan, so that their points are never taken for the object; a prop whose best pose the
    depth image does not support (most of its visible samples unseen, or seen through) is skipped."""
    out = []
    for name, pp, pn in (obj.props or []):
        if len(scan) < 100:
            break
        hyp = geometry.initial_pose(scan, obj, up, view=view, model=(pp, pn), floor=floor, max_hypotheses=1)
        if not hyp:
            continue
        P = hyp[0][0]
        wp, wn = pp @ P[:3, :3].T + P[:3, 3], pn @ P[:3, :3].T
        front, seen, free = view.classify(wp, wn)
        if front.sum() and seen.sum() >= 0.15 * front.sum() and free.sum() <= 0.05 * front.sum():
            out.append((cKDTree(wp), wp, wn))
    return out


def _off_props(pts, props, tol: float = 0.006) -> np.ndarray:
    keep = np.ones(len(pts), bool)
    for tree, _, _ in props:
        d, _ = tree.query(pts, k=1, distance_upper_bound=tol)
        keep &= ~np.isfinite(d)
    return keep


def _near(pts, pose, obj) -> np.ndarray:
    c = pose[:3, :3] @ obj.rigid_pts.mean(0) + pose[:3, 3]
    return np.linalg.norm(pts - c, axis=1) < obj.radius + 0.02


def _track_object(h, k, pts, obj, mg, a_init, hand=None, floor=None, solids=()):
    """One frame of online object registration for hypothesis ``h``.

    Prediction: the last pose, its centre moved with the hand while the hand holds the object (two
    or more finger tips or the palm within 1.5 cm of its surface); ICP leaves the directions the
    scan cannot fix (a cup's spin while the hand covers its handle) at the prediction. An object
    the hand does not hold rests: it may not float above the table (``rest`` of
    :func:`geometry.track_icp`). Articulation: a global grid search at the predicted pose (a phone display flips
    open within a few frames), then joint pose + articulation ICP onto the declared model
    (:func:`geometry.track_icp`). Accumulates the hypothesis' fit score.

    ``hand``: (wrist (4x4), previous wrist, contact points (n, 3) world) of this frame; ``floor``,
    ``solids``: the table plane and the registered props, which the model may not penetrate."""
    P = h["poses"]
    if k == 0:
        pose, a_prev = h["init"], a_init
    else:
        pose, a_prev = P[k - 1], h["art"][k - 1]
    moved = None
    if k and hand is not None and h.get("held"):
        # the object's centre moves with the hand; its orientation keeps the last frame's (the
        # scan corrects the observable rotations; the tracked wrist's frame-to-frame jitter
        # would otherwise leak into the unobservable ones)
        M = hand[0] @ np.linalg.inv(hand[1])
        c0 = pose[:3, :3] @ obj.rigid_pts.mean(0) + pose[:3, 3]
        c1 = M[:3, :3] @ c0 + M[:3, 3]
        if 0.0005 < np.linalg.norm(c1 - c0) < 0.03:
            moved = pose.copy()
            moved[:3, 3] += c1 - c0
    pts = pts[_near(pts, pose if moved is None else moved, obj)]
    sub = pts[np.linspace(0, len(pts) - 1, min(len(pts), SUB)).astype(int)] if len(pts) else pts
    score = 0.01
    if moved is not None and len(sub) >= 30:
        # a hand-tracking jump must not drag the object: keep the prediction the scan prefers
        tree = mg.trees[mg.index(a_prev)]
        fit = [float(np.mean(np.minimum(tree.query(sub @ Q[:3, :3].T + Q[:3, 3], k=1, distance_upper_bound=0.008)[0],
                                        0.008))) for Q in (np.linalg.inv(pose), np.linalg.inv(moved))]
        if fit[1] < fit[0]:
            pose = moved
    if len(sub) >= 30:
        Tinv = np.linalg.inv(pose)
        if mg.articulated and k:
            loc = sub[::2] @ Tinv[:3, :3].T + Tinv[:3, 3]
            sc = mg.scores(loc)
            gb, gp = int(np.argmin(sc)), mg.index(a_prev)
            if sc[gb] < sc[gp] - 1e-4:
                a_prev = float(mg.values[gb])
        Tinv, a_prev, rmse, frac = geometry.track_icp(sub, mg, Tinv, a_prev, iterations=12, max_dist=0.015,
                                                      final_dist=0.004, trim=0.85, min_eig=MIN_EIG,
                                                      floor=floor, solids=solids,
                                                      rest=k > 0 and not h.get("held"))
        pose = np.linalg.inv(Tinv)
        h["rmse"][k] = rmse
        loc = sub @ Tinv[:3, :3].T + Tinv[:3, 3]
        d, _ = mg.trees[mg.index(a_prev)].query(loc, k=1, distance_upper_bound=0.008)
        score = float(np.mean(np.minimum(d, 0.008)))
    h["score"] += score
    h["scores"][k] = score
    P[k] = pose
    h["art"][k] = a_prev
    if hand is not None:
        inv = np.linalg.inv(pose)
        d, _ = mg.trees[mg.index(a_prev)].query(hand[2] @ inv[:3, :3].T + inv[:3, 3], k=1)
        h["held"] = bool((d < 0.015).sum() >= 2)


MIN_EIG = 0.02
SUB = 550             # scan points per frame and hypothesis
PLANE_TOL = 0.008     # metres, the least distance from a background plane (grows with the depth noise)


@contextlib.contextmanager
def _single_threaded_blas():
    """numpy's and scipy's bundled OpenBLAS limited to one thread while training runs hand tracking
    and object registration on the two cores (their matrices are small: two BLAS threads per
    process on top oversubscribe the cores, 26 % slower here). The libraries' own
    ``*set_num_threads`` through ctypes, restored afterwards; nothing happens where they are not
    found (another BLAS, or ``OPENBLAS_NUM_THREADS`` set by the user, which is kept)."""
    import ctypes
    import glob

    found = []
    if "OPENBLAS_NUM_THREADS" not in os.environ:
        import scipy

        for mod in (np, scipy):
            for path in sorted(glob.glob(os.path.join(os.path.dirname(mod.__file__), "..", mod.__name__ + ".libs",
                                                      "*openblas*"))):
                try:
                    lib = ctypes.CDLL(path)
                except OSError:
                    continue
                for pre, suf in (("scipy_openblas_", "64_"), ("scipy_openblas_", ""), ("openblas_", "")):
                    get = getattr(lib, f"{pre}get_num_threads{suf}", None)
                    put = getattr(lib, f"{pre}set_num_threads{suf}", None)
                    if get is not None and put is not None:
                        found.append((put, int(get())))
                        put(1)
                        break
    try:
        yield
    finally:
        for put, n in found:
            put(n)


def _track_hands(cap, sk, tracker, hm, frames, x0, rgb0, dep0, label_at, key_x, emit) -> None:
    """Skin segmentation and hand tracking of every frame in order; ``emit(k, mask, x, n_raw)``
    after each (False from it stops). Finally ``emit(None, ...)`` with the tracker's stats and the
    stage times."""
    xs = []
    t_read = t_track = 0.0
    for k, i in enumerate(frames):
        a = time.perf_counter()
        rgb, dep = (rgb0, dep0) if k == 0 else (cap.color(i), cap.depth(i))
        roi = _hand_roi(cap, hm, xs[-2:] if xs else [x0])
        mask = sk.segment(rgb, dep, roi)
        t_read += time.perf_counter() - a
        a = time.perf_counter()
        if xs:   # the track's prediction and the key poses' prior at this frame
            xp = predict(xs[-2:])
            tracker.at_frame(i)
        if i in label_at:
            x = key_x[i].copy()
            obs = tracker.observe(mask, dep, x)
            if xs:
                # a labelled key frame: the labels are a soft observation next to the depth data
                # and the track so far (a labeller's few millimetres are tens of degrees on a
                # phalanx: taken alone they would snap the fingers to their noise), from the fit to
                # the labels; the first frame is the fit itself (the tracker's initialisation)
                x = tracker.refine(x, xp, obs, labels=label_at[i]["joints_world"], label_sigma=cap.label_sigma)
        else:
            x, obs = tracker.step(xp, xs[-1], mask, dep)
        xs.append(x)
        t_track += time.perf_counter() - a
        if emit(k, mask, x, int(obs.n_raw)) is False:
            return
    emit(None, dict(tracker.stats), (t_read, t_track), 0)


class _HandTracking:
    """:func:`_track_hands` ahead of the object registration, on the second core: in a forked
    process on Linux (the tracker is numpy and scipy only; one Python process
    cannot run both on two cores, its lock serialises them), else on a thread. Both go in frame
    order from the same start, so the result is the same as tracking in the main loop. ``get(k)``
    returns frame k's (skin mask, hand pose) and re-raises the tracker's error, if any."""

    def __init__(self, cap, sk, tracker, hm, frames, x0, rgb0, dep0, label_at, key_x, ahead: int = 8):
        import multiprocessing as mp

        self.args = (cap, sk, tracker, hm, frames, x0, rgb0, dep0, label_at, key_x)
        self.tracker = tracker
        self.n_raw = np.zeros(len(frames), int)
        self.t_read = self.t_track = 0.0
        self.shape = (cap.height, cap.width)
        # fork on Linux only (macOS's system libraries are not fork-safe; Windows has no fork)
        fork = sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods() \
            and os.environ.get("HOCONV_TRAIN_THREADS") != "1"
        if fork:
            ctx = mp.get_context("fork")
            self.q = ctx.Queue(maxsize=ahead)
            self.halt = ctx.Event()
            self.worker = ctx.Process(target=self._run, name="hoconv-hand-tracking", daemon=True)
        else:
            self.q = queue.Queue(maxsize=ahead)
            self.halt = threading.Event()
            self.worker = threading.Thread(target=self._run, name="hoconv-hand-tracking", daemon=True)
        self.worker.start()

    def _put(self, item) -> bool:
        while not self.halt.is_set():
            try:
                self.q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self):
        def emit(k, mask, x, n):
            if k is None:
                return self._put((None, "done", mask, x))
            return self._put((k, np.packbits(mask), x, n))
        try:
            _track_hands(*self.args, emit)
        except BaseException as e:  # noqa: BLE001 - handed to the consumer, which re-raises it
            # a user's error as it is (it pickles with its path), anything else described
            self._put((None, "error", e if isinstance(e, HoconvError) else f"{type(e).__name__}: {e}", None))

    def get(self, k: int):
        while True:
            try:
                item = self.q.get(timeout=1.0)
                break
            except queue.Empty:
                if not self.worker.is_alive():
                    raise RuntimeError("the hand-tracking worker stopped unexpectedly") from None
        got, a, b, c = item
        if got is None and a == "error":
            self._raise(b)
        assert got == k, (got, k)
        mask = np.unpackbits(a, count=self.shape[0] * self.shape[1]).reshape(self.shape).astype(bool)
        self.n_raw[k] = c
        return mask, b

    @staticmethod
    def _raise(err):
        if isinstance(err, BaseException):
            raise err
        raise RuntimeError(f"hand tracking failed: {err}")

    def finish(self):
        """The tracker's statistics and stage times, after the last frame."""
        got, a, stats, times = self.q.get(timeout=60.0)
        if got is None and a == "error":
            self._raise(stats)
        self.tracker.stats.update(stats)
        self.t_read, self.t_track = times

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        """Stops the worker (at the end, or on an error in either side)."""
        self.halt.set()
        self.worker.join(timeout=5.0)
        if hasattr(self.worker, "terminate") and self.worker.is_alive():
            self.worker.terminate()


def _prune(hyps, k, window: int = 15):
    """Drop hypotheses that clearly explain the recent frames worse than the best one."""
    if len(hyps) < 2 or k < window:
        return hyps
    rec = [float(np.mean(h["scores"][k - window + 1:k + 1])) for h in hyps]
    b = int(np.argmin([h["score"] for h in hyps]))
    return [h for j, h in enumerate(hyps) if j == b or not (rec[j] > 1.3 * rec[b] + 5e-4 and h["score"] > hyps[b]["score"])]


def _sphere_roi(cap, c, r) -> np.ndarray:
    """(H, W) bool: the image of a sphere (centre c, radius r, world)."""
    u, v, z = cap.project(c[None])[0]
    z = max(z, 0.05)
    rp = cap.K[0, 0] * r / z + 4
    m = np.zeros((cap.height, cap.width), bool)
    m[max(int(v - rp), 0):max(int(v + rp) + 1, 0), max(int(u - rp), 0):max(int(u + rp) + 1, 0)] = True
    return m


def _object_candidates(cap, dep, mask, hm, x, planes, roi=None):
    keep_px = ~geometry.dilate(mask, 3)
    if roi is not None:
        keep_px &= roi
    pts, idx = cap.backproject(dep, keep_px)
    if not len(pts):
        return pts, idx
    keep = geometry.off_planes(pts, planes, tol=PLANE_TOL, origin=cap.camera_pose[:3, 3])
    W = hm.wrist_matrix(x)
    rel = pts - W[:3, 3]
    lz = rel @ W[:3, 2]
    radial = np.linalg.norm(rel - lz[:, None] * W[:3, 2], axis=1)
    keep &= ~((lz > -0.005) & (radial < 0.07))             # the arm behind the wrist
    near = np.linalg.norm(rel, axis=1) < 0.25
    cand = np.flatnonzero(keep & near)
    if len(cand):
        d, _, _, _ = hm.distances(hm.fk(x).world, pts[cand])
        keep[cand[d < 0.006]] = False
    return pts[keep], idx[keep]


def _seed_component(pts, palm, obj) -> np.ndarray:
    """Points of the connected (1 cm voxels) component nearest the palm of object-like size."""
    if len(pts) < 30:
        return np.zeros(len(pts), bool)
    from scipy import ndimage
    v = np.floor((pts - pts.min(0)) / 0.01).astype(int)
    shape = v.max(0) + 1
    occ = np.zeros(shape, bool)
    occ[v[:, 0], v[:, 1], v[:, 2]] = True
    lab, n = ndimage.label(occ, structure=np.ones((3, 3, 3)))
    pl = lab[v[:, 0], v[:, 1], v[:, 2]]
    best, bd = None, np.inf
    for c in range(1, n + 1):
        m = pl == c
        if m.sum() < 30:
            continue
        p = pts[m]
        ext = np.linalg.norm(p.max(0) - p.min(0))
        if ext > 3.0 * obj.radius + 0.02:
            continue
        d = float(np.min(np.linalg.norm(p - palm, axis=1)))
        if d < bd:
            best, bd = m, d
    return best if best is not None else np.zeros(len(pts), bool)


def _rest_value(obj) -> float:
    if obj.rigid:
        return 0.0
    a = next(a for a in obj.articulations if a["name"] == obj.state_articulations[0])
    return float(min(max(0.0, a["range"][0]), a["range"][1]))


def _rigid_states(poses, frames, fps, D) -> dict:
    """still / moving of a rigid object from its tracked poses (:func:`states.motion_segment`;
    the distance matrix of a rigid object holds no state)."""
    return states.motion_segment(poses, frames, fps)
