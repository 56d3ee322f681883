"""ORACLE packages: an object package built from a simulated capture's **ground truth**
(``groundtruth/frames.npz``), for testing synthesis in isolation while trained packages are not
available. An evaluation tool, never a default: its provenance says ``"kind": "oracle"`` and
``hoconv demo`` says so when it uses one.

The content follows :mod:`hoconv.package` exactly, so a trained package drops in:

* states: articulation states from the object's named state values, each a range of +-5 % of the
  articulation's travel around the value; a rigid object gets the motion states still / moving
  from the object's speed (:func:`hoconv_plugins.synthesis.track.motion_states`, the same
  detector synthesis applies to an animation);
* transitions and their midpoints with the same rules synthesis uses on an animation
  (:func:`track.find_transitions`);
* hand intervals: around each object transition, the run of frames in which the hand is active
  (finger angle speed + wrist speed in the object's frame above a threshold), bounded halfway to
  the neighbouring transitions and at most MAX_EXTEND beyond the object transition; times relative to the object midpoint;
* pose priors: every frame's pose in each state (angles, wrist and joints in the object's frame);
* the demonstrator's skeleton (capture.json ``hand_model``).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hoconv import __version__
from hoconv.errors import InputError
from hoconv.package import ObjectPackage

from . import track as trk

STATE_TOLERANCE = 0.05   # fraction of an articulation's travel
ACTIVE_FRACTION = 0.06   # hand activity threshold, fraction of its 95th percentile
MAX_EXTEND = 1.3         # s: a hand interval reaches at most this far beyond its object transition
GAP_FRAMES = 3           # inactive frames bridged inside a hand interval
WRIST_WEIGHT = 20.0      # rad per metre when adding wrist speed to finger speed


def hand_activity(times, angles, wrist_obj) -> np.ndarray:
    """(T,) hand speed: finger angles (rad/s) + WRIST_WEIGHT x wrist speed in the object's frame."""
    dt = np.maximum(np.gradient(times), 1e-9)
    a = np.linalg.norm(np.gradient(angles, axis=0), axis=1) / dt
    w = np.linalg.norm(np.gradient(wrist_obj[:, :3, 3], axis=0), axis=1) / dt
    act = a + WRIST_WEIGHT * w
    k = np.array([0.25, 0.5, 0.25])
    return np.convolve(np.pad(act, 1, mode="edge"), k, mode="valid")


def hand_intervals(times, activity, transitions) -> list[tuple[int, int]]:
    """Frame ranges [a, b] of the hand interval of each transition."""
    thr = ACTIVE_FRACTION * max(np.percentile(activity, 95), 1e-9)
    active = activity > thr
    out = []
    T = len(times)
    for k, tr in enumerate(transitions):
        lo_t = -np.inf if k == 0 else 0.5 * (transitions[k - 1].end + tr.start)
        hi_t = np.inf if k == len(transitions) - 1 else 0.5 * (tr.end + transitions[k + 1].start)
        lo_t, hi_t = max(lo_t, tr.start - MAX_EXTEND), min(hi_t, tr.end + MAX_EXTEND)
        a = int(np.searchsorted(times, tr.start, side="left"))
        b = int(np.searchsorted(times, tr.end, side="right")) - 1
        a, b = min(max(a, 0), T - 1), min(max(b, 0), T - 1)
        if b < a:
            a, b = b, a
        a, b = _extend(active, times, a, -1, lo_t), _extend(active, times, b, +1, hi_t)
        out.append((max(a - 1, 0), min(b + 1, T - 1)))
    return out


def _extend(active, times, i, step, bound, gap: int = GAP_FRAMES) -> int:
    """Walk from frame ``i`` in direction ``step`` over active frames (and inactive gaps of at
    most ``gap`` frames) without passing ``bound`` (a time); the last active frame reached."""
    from hoconv_plugins.capture_ingest.intervals import walk

    # the time bound as a row bound: the first row at or after it walking back, the last at or
    # before it walking forward
    row = int(np.searchsorted(times, bound, side="left")) if step < 0 else \
        int(np.searchsorted(times, bound, side="right")) - 1
    return walk(active, i, step, row, gap)


def oracle_package(capture_dir, *, limit_frames: int | None = None) -> ObjectPackage:
    """An ORACLE ObjectPackage from a capture's ground truth (see the module docstring)."""
    cap_dir = Path(capture_dir)
    try:
        cap = json.loads((cap_dir / "capture.json").read_text())
        gt_meta = json.loads((cap_dir / "groundtruth" / "meta.json").read_text())
        with np.load(cap_dir / "groundtruth" / "frames.npz") as z:
            gt = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise InputError(f"not a simulated capture with ground truth: {e}", cap_dir) from None
    if limit_frames:
        gt = {k: v[:limit_frames] for k, v in gt.items()}
    desc = gt_meta["object"]
    arts = [{k: a[k] for k in ("name", "node", "type", "axis", "range")} for a in desc["articulations"]]
    times = gt["times"]
    T = len(times)
    pose = gt["object_pose"]
    inv = np.linalg.inv(pose)
    wrist_obj = inv @ gt["wrist"]
    joints = gt["joints_world"]
    joints_obj = np.einsum("tij,tkj->tki", inv[:, :3, :3], joints) + inv[:, None, :3, 3]
    angles = gt["hand_angles"]
    if desc.get("state_values"):
        states = []
        for sname, vals in desc["state_values"].items():
            ranges = {}
            for an, v in vals.items():
                a = next(x for x in arts if x["name"] == an)
                tol = STATE_TOLERANCE * (a["range"][1] - a["range"][0])
                ranges[an] = [max(a["range"][0], v - tol) - 1e-9, min(a["range"][1], v + tol) + 1e-9]
            states.append({"name": sname, "kind": "articulation", "ranges": ranges})
        values = {a: gt["articulations"][:, k] for k, a in enumerate(gt_meta["articulations"])}
        state = trk.articulation_states(values, states)
        trans = trk.find_transitions(times, state, [s["name"] for s in states], values, states)
    else:
        states = [{"name": "still", "kind": "motion", "ranges": {}}, {"name": "moving", "kind": "motion", "ranges": {}}]
        state = trk.motion_states(times, pose)
        trans = trk.find_transitions(times, state, ["still", "moving"])
    act = hand_activity(times, angles, wrist_obj)
    intervals = hand_intervals(times, act, trans)
    arrays = {"demonstrator/rest_translations": np.asarray(cap["hand_model"]["rest_translations"], np.float64),
              "demonstrator/rest_rotations": np.asarray(cap["hand_model"]["rest_rotations"], np.float64)}
    for k, st in enumerate(states):
        sel = state == k
        arrays[f"prior/{st['name']}/angles"] = angles[sel]
        arrays[f"prior/{st['name']}/wrist"] = wrist_obj[sel]
        arrays[f"prior/{st['name']}/joints"] = joints_obj[sel]
    tmeta = []
    for k, (tr, (a, b)) in enumerate(zip(trans, intervals)):
        rel = times[a:b + 1] - tr.midpoint
        arrays[f"transition/{k}/times"] = rel
        arrays[f"transition/{k}/angles"] = angles[a:b + 1]
        arrays[f"transition/{k}/wrist"] = wrist_obj[a:b + 1]
        arrays[f"transition/{k}/joints"] = joints_obj[a:b + 1]
        # key poses: the interval's ends and the frames of slowest hand motion inside it
        seg = act[a:b + 1]
        inner = [int(i) for i in np.flatnonzero((seg[1:-1] < seg[:-2]) & (seg[1:-1] <= seg[2:])) + 1]
        tmeta.append({"from": tr.src, "to": tr.dst, "duration": float(tr.end - tr.start), "count": 1,
                      "hand_intervals": [{"start": float(rel[0]), "end": float(rel[-1]),
                                          "key_poses": sorted({0, len(rel) - 1, *inner})}]})
    hm = cap["hand_model"]
    meta = {
        "object": desc["object"], "articulations": arts, "states": states, "transitions": tmeta,
        "demonstrator": {"anatomy": hm.get("anatomy"), "dofs": hm["dofs"],
                         "segment_radius": {s["joint"]: s["radius"] for s in hm.get("segments", []) if s.get("radius")}},
        "provenance": {"kind": "oracle", "capture": str(cap.get("demo")), "seed": cap.get("seed"),
                       "tool_version": __version__,
                       "note": "ORACLE package built from simulator ground truth (evaluation only)",
                       "metrics": {"frames": int(T)}},
    }
    return ObjectPackage(meta, arrays, {})


def main(argv=None) -> int:
    """``python -m hoconv_plugins.synthesis.oracle CAPTURE -o OBJECT.hopkg`` (evaluation only)."""
    import argparse
    import sys

    from hoconv.errors import HoconvError
    from hoconv.package import save

    ap = argparse.ArgumentParser(prog="python -m hoconv_plugins.synthesis.oracle",
                                 description="build an ORACLE package from a simulated capture's ground truth")
    ap.add_argument("capture")
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args(argv)
    try:
        save(oracle_package(args.capture), args.output)
    except HoconvError as e:
        print(f"hoconv: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.output} (ORACLE package: simulator ground truth, for evaluation only)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
