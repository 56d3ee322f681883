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

Options (defaults): ``warp`` "sqrt" (equation (2)); "linear" gives plain linear interpolation
(the naive baseline uses it).
"""
from __future__ import annotations

import numpy as np

from .state import SynthState, replace

DEFAULTS = {"warp": "sqrt"}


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
                        poses[f] = a.pose
        return replace(state, poses=poses)

    interpolate_pass.__name__ = "interpolate"
    return interpolate_pass


interpolate.name = "interpolate"
interpolate.defaults = DEFAULTS
