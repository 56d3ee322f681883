"""interpolate pass (paper IV-C, issue 5 item 4): the hand between key frames.

For every frame of the object track outside an observed transition segment:

* between two key frames of which at least one is a contact key frame, every component of the
  26-vector (the joint angles, and the wrist in the object's frame) follows equation (2),
  ``phi_t = phi_0 + sqrt(t) (phi_1 - phi_0)`` with ``t`` the normalised time between the keys
  (fast at first, slowing down towards the target);
* otherwise the object is pausing in a state: the hand freezes in the previous key's pose (before
  the first key: the first key's pose; after the last: the last one's);
* frames inside a segment get the plain stretched replay of the observed transition (the blend
  pass then replaces it with the solution of equation (3)).

On the output rig, every run of frames between key frames that no segment covers is then kept
out of the object (:func:`geometry.clear_interval`): where the interpolated or frozen hand enters
it (a finger swept through a part between two presses, a part moving into a frozen hand), a
correction found at one frame of the run (solved clear there, or across a thin part pulled back
towards the nearer key just far enough) is eased in and out between the keys, which are left
untouched. Where that cannot work (the interpolation between two grips on either side of a
thin part sweeps the hand through it) the path is retimed to lift off the first key away from
the object, travel and descend onto the next (:func:`geometry.detour`); after the last key (a part
closing onto the frozen hand, e.g. with no observed transition for it) the hand backs away and
stays there (:func:`geometry.retreat`).

Options (defaults): ``warp`` "sqrt" (equation (2)); "linear" gives plain linear interpolation
(the naive baseline uses it); ``clear`` True; ``ease`` 0.4 s (a frozen pose that differs from the
next key moves to it over the pause's last ``ease`` seconds, eased in and out).
"""
from __future__ import annotations

import numpy as np

from .state import SynthState, replace

DEFAULTS = {"warp": "sqrt", "clear": True, "ease": 0.4}


def eq2(phi0, phi1, t, warp: str = "sqrt") -> np.ndarray:
    """Equation (2): ``phi0 + sqrt(t) * (phi1 - phi0)`` for normalised times ``t`` (N,) -> (N, D)."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    w = np.sqrt(t) if warp == "sqrt" else t
    phi0 = np.asarray(phi0, dtype=np.float64)
    phi1 = np.asarray(phi1, dtype=np.float64)
    return phi0[None] + w[:, None] * (phi1 - phi0)[None]


def sample_replay(seg, times) -> np.ndarray:
    """(N, 26) a segment's stretched replay linearly resampled at ``times``."""
    return np.stack([np.interp(times, seg.times, seg.poses[:, d]) for d in range(seg.poses.shape[1])], axis=1)


def in_segment(seg, times) -> np.ndarray:
    return (times >= seg.start - 1e-9) & (times <= seg.end + 1e-9)


def clear_intervals(state: SynthState, poses, bounds, keep_steps: bool = False) -> np.ndarray:
    """:func:`geometry.clear_interval` on each ``(lo, hi, open_start, open_end)`` frame interval;
    on the output rig only (a hand with a skin and an object with meshes). Intervals that share
    no frame but an end (a key frame, which clearing leaves as it is) are independent and are
    spread over the cores; overlapping ones are cleared one after the other, in order."""
    from hoconv.parallel import map_blocks

    from . import geometry as geo
    from .metrics import Penetration

    sdf = state.options.get("_sdf")
    rig = state.hand
    if sdf is None or state.space != "rig" or rig is None or not len(getattr(rig, "vertices", ())) or not bounds:
        return poses
    cache = state.options.setdefault("_clear_cache", {}) if isinstance(state.options, dict) else {}
    if cache.get("rig") is not rig:
        cache.update(rig=rig, pen=Penetration(rig, sdf, stride=4), surface=geo.HandSurface(rig))
    cache["pen"].prepare()
    poses = np.array(poses, dtype=np.float64)

    def one(bound):
        a, b, o0, o1 = bound
        out = geo.clear_interval(rig, poses, state.ref, sdf, state.track.part_tf, a, b, penetration=cache["pen"],
                                 surface=cache["surface"], open_start=o0, open_end=o1, keep_steps=keep_steps)
        return out[a:b + 1]

    # each interval reads and changes only its own frames (its end frames, key poses, unchanged):
    # disjoint intervals are independent, spread over the cores (the longest first)
    spans = sorted((a, b) for a, b, _o0, _o1 in bounds)
    if all(b0 <= a1 for (_a0, b0), (a1, _b1) in zip(spans[:-1], spans[1:])):
        parts = map_blocks(one, bounds, cost=[b - a for a, b, _, _ in bounds])
        for (a, b, _o0, _o1), part in zip(bounds, parts):
            poses[a:b + 1] = part
    else:
        for bound in bounds:
            poses[bound[0]:bound[1] + 1] = one(bound)
    return poses


def clear_free_intervals(state: SynthState, poses, covered, keys) -> np.ndarray:
    """:func:`clear_intervals` on every run of frames between key frames (and before the first /
    after the last) that no observed transition covers."""
    if state.options.get("_sdf") is None or state.space != "rig":
        return poses
    T = len(state.times)
    times = state.times
    kf = set()
    for k in keys:
        f = state.track.frame_at(k.time)
        if not covered[f] and k.kind in ("transition_start", "transition_end"):
            # an observed transition's start / end key between two frames, rounded onto the first
            # frame the replay does not cover: the free interval starts (ends) at the replay's last
            # (first) frame, so that free frame is cleared too (it held the replay's end, unblended,
            # in the object); a key on a frame stays where it is
            for g in (f - 1, f + 1):
                if 0 <= g < T and covered[g] and (times[g] - k.time) * (times[f] - k.time) < 0:
                    f = g
                    break
        kf.add(f)
    kf = sorted(kf)
    bounds = [(0, kf[0], True, False)] + [(a, b, False, False) for a, b in zip(kf[:-1], kf[1:])] \
        + [(kf[-1], T - 1, False, True)]
    bounds = [(a, b, o0, o1) for a, b, o0, o1 in bounds
              if b - a >= (1 if (o0 or o1) else 2) and not covered[a + 1:b].any()]
    return clear_intervals(state, poses, bounds)


def interpolate(**options):
    opts = {**DEFAULTS, **{k: v for k, v in options.items() if k in DEFAULTS and v is not None}}

    def interpolate_pass(state: SynthState) -> SynthState:
        times = state.times
        T = len(times)
        poses = np.full((T, 26), np.nan)
        covered = np.zeros(T, bool)
        for g in state.segments:
            sel = in_segment(g, times)
            poses[sel] = sample_replay(g, times[sel])
            covered |= sel
        keys = sorted(state.keys, key=lambda k: k.time)
        if not keys:
            return replace(state, poses=poses)
        kt = np.array([k.time for k in keys])
        free = np.flatnonzero(~covered)
        if len(free):
            nxt = np.searchsorted(kt, times[free], side="right")
            for i, f in zip(nxt, free):
                if i == 0:
                    poses[f] = keys[0].pose
                elif i >= len(keys):
                    poses[f] = keys[-1].pose
                else:
                    a, b = keys[i - 1], keys[i]
                    if "contact" in (a.kind, b.kind) or a.kind == "state":
                        u = (times[f] - a.time) / max(b.time - a.time, 1e-12)
                        poses[f] = eq2(a.pose, b.pose, [u], opts["warp"])[0]
                    else:
                        # a pause freezes the hand; where the next key differs from the frozen
                        # pose (the retarget pass kept one of them out of the object) the change
                        # is eased in over the pause's last ``ease`` seconds, not popped at the key
                        span = min(float(opts["ease"]), b.time - a.time)
                        u = np.clip((times[f] - (b.time - span)) / max(span, 1e-12), 0.0, 1.0)
                        poses[f] = a.pose + (np.sin(0.5 * np.pi * u) ** 2) * (b.pose - a.pose)
        if opts["clear"]:
            poses = clear_free_intervals(state, poses, covered, keys)
        return replace(state, poses=poses)

    interpolate_pass.__name__ = "interpolate"
    return interpolate_pass


interpolate.name = "interpolate"
interpolate.defaults = DEFAULTS
