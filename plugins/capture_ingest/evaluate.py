"""``hoconv evaluate-training``: a trained package against the capture's ``groundtruth/``.

Figures (DESIGN.md section 9): tracking error (mean 3D joint error over frames, the worst
frame's mean), object pose error (mm of the object origin, degrees), transition midpoint error
(frames; every ground-truth transition matched by from/to and time, spurious ones counted),
hand interval offset error (frames: the training's interval definition,
:func:`intervals.transition_intervals`, run on the ground-truth finger angles around every
ground-truth midpoint; truth and trained intervals of a matched transition paired one-to-one by
overlap, a truth interval left over against its nearest trained one; the offsets are relative to
each side's own midpoint, so a midpoint error counts too; unpaired truth intervals are counted as
missed, unpaired trained ones as spurious), and the error of the span synthesis places (first
start .. last end).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hoconv import package as hpkg
from hoconv.errors import InputError

from . import intervals


def gt_transitions(gt: dict, meta: dict) -> list[dict]:
    st = np.asarray(gt["state"])
    names = meta["states"]
    arts = meta.get("articulations", [])
    sv = (meta.get("object") or {}).get("state_values") or {}
    out = []
    for t in np.flatnonzero(np.diff(st)) + 1:
        a, b = names[st[t - 1]], names[st[t]]
        mid = t - 0.5
        if sv and a in sv and b in sv:
            k = next(iter(sv[a]))
            j = arts.index(k)
            va, vb = sv[a][k], sv[b][k]
            sig = (gt["articulations"][:, j] - va) / (vb - va)
            if sig[t] != sig[t - 1]:
                mid = t - 1 + (0.5 - sig[t - 1]) / (sig[t] - sig[t - 1])
        out.append({"from": a, "to": b, "midpoint": float(mid)})
    return out


def match_intervals(truth: list[dict], est: list[dict]) -> list[tuple[dict, dict]]:
    """One-to-one pairs (truth, estimate) of hand intervals ({start, end} s relative to their
    transition's midpoint), greedily by largest overlap (intersection over union > 0)."""
    cand = []
    for i, h in enumerate(truth):
        for j, e in enumerate(est):
            inter = min(h["end"], e["end"]) - max(h["start"], e["start"])
            union = max(h["end"], e["end"]) - min(h["start"], e["start"])
            if inter > 0 and union > 0:
                cand.append((-inter / union, i, j))
    used_i, used_j, out = set(), set(), []
    for _, i, j in sorted(cand):
        if i not in used_i and j not in used_j:
            used_i.add(i)
            used_j.add(j)
            out.append((i, j))
    return [(truth[i], est[j]) for i, j in sorted(out)]


def evaluate(capture_dir, package_file) -> dict:
    root = Path(capture_dir)
    g = root / "groundtruth"
    if not (g / "frames.npz").is_file():
        raise InputError("capture has no groundtruth/frames.npz (only simulated captures can be evaluated)", root)
    gt = dict(np.load(g / "frames.npz"))
    meta = json.loads((g / "meta.json").read_text())
    fps = float(json.loads((root / "capture.json").read_text())["fps"])
    pkg = hpkg.load(package_file)
    A = pkg.arrays
    if "track/frames" not in A:
        raise InputError("package holds no training track (track/*): was it made by 'hoconv train'?", package_file)
    fr = A["track/frames"].astype(int)
    if fr.max() >= len(gt["times"]):
        raise InputError("package was trained on a longer capture than this one", package_file)
    # tracking
    je = np.linalg.norm(A["track/joints"] - gt["joints_world"][fr], axis=2) * 1000
    per_frame = je.mean(1)
    # object pose
    P, G = A["track/object_pose"], gt["object_pose"][fr]
    terr = np.linalg.norm(P[:, :3, 3] - G[:, :3, 3], axis=1) * 1000
    Rr = np.einsum("tji,tjk->tik", P[:, :3, :3], G[:, :3, :3])
    rerr = np.degrees(np.arccos(np.clip((np.trace(Rr, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    # transitions
    gtt = gt_transitions(gt, meta)
    est = [{"from": t["from"], "to": t["to"], "midpoint": t["midpoint_time"] * fps} for t in pkg.transitions]
    used, matches = set(), []
    for k, t in enumerate(gtt):
        best, bd = None, np.inf
        for j, e in enumerate(est):
            if j in used or (e["from"], e["to"]) != (t["from"], t["to"]):
                continue
            d = abs(e["midpoint"] - t["midpoint"])
            if d < bd and d <= 15:
                best, bd = j, d
        if best is not None:
            used.add(best)
            matches.append((k, best, est[best]["midpoint"] - t["midpoint"]))
    # hand intervals: the training's definition (intervals.transition_intervals) run on the true
    # finger angles around the true midpoints, for every true transition
    gmid = [float(np.interp(t["midpoint"], fr, np.arange(len(fr)))) for t in gtt]
    gh, *_ = intervals.transition_intervals(gt["hand_angles"][fr], gmid, fps, frames=fr)
    n_gt_int = sum(len(h) for h in gh)
    off_err, span_err, n_matched, n_est_int = [], [], 0, 0
    for k, j, _ in matches:
        ests = pkg.transitions[j].get("hand_intervals") or []
        n_est_int += len(ests)
        pairs = match_intervals(gh[k], ests)
        n_matched += len(pairs)
        paired = {id(h) for h, _ in pairs}
        if ests:   # a truth interval no trained one overlaps: its error to the nearest trained one
            pairs += [(h, min(ests, key=lambda e: abs(e["start"] - h["start"]) + abs(e["end"] - h["end"])))
                      for h in gh[k] if id(h) not in paired]
        for h, e in pairs:
            off_err += [abs(e["start"] - h["start"]) * fps, abs(e["end"] - h["end"]) * fps]
        if gh[k] and ests:   # the span synthesis places: first start .. last end
            span_err += [abs(min(e["start"] for e in ests) - min(h["start"] for h in gh[k])) * fps,
                         abs(max(e["end"] for e in ests) - max(h["end"] for h in gh[k])) * fps]
    mid_err = [abs(m[2]) for m in matches]
    return {
        "capture": root.name, "package": str(package_file), "frames": int(len(fr)),
        "tracking_mean_mm": round(float(per_frame.mean()), 3),
        "tracking_max_frame_mm": round(float(per_frame.max()), 3),
        "tracking_p95_frame_mm": round(float(np.percentile(per_frame, 95)), 3),
        "tracking_frames_over_30mm": int((per_frame > 30).sum()),
        "object_translation_mean_mm": round(float(terr.mean()), 3),
        "object_rotation_mean_deg": round(float(rerr.mean()), 3),
        "object_translation_max_mm": round(float(terr.max()), 3),
        "transitions_truth": len(gtt), "transitions_found": len(matches),
        "transitions_spurious": len(est) - len(matches),
        "midpoint_error_frames_mean": round(float(np.mean(mid_err)), 3) if mid_err else None,
        "midpoint_error_frames_max": round(float(np.max(mid_err)), 3) if mid_err else None,
        "hand_intervals_truth": n_gt_int, "hand_intervals_matched": n_matched,
        "hand_intervals_spurious": n_est_int - n_matched,
        "interval_offset_error_frames_mean": round(float(np.mean(off_err)), 3) if off_err else None,
        "interval_offset_error_frames_max": round(float(np.max(off_err)), 3) if off_err else None,
        "interval_span_error_frames_max": round(float(np.max(span_err)), 3) if span_err else None,
        "per_frame_tracking_mm": np.round(per_frame, 2).tolist(),
    }
