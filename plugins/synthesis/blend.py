"""blend pass (paper IV-C, issue 5 item 5): observed transitions stretched to the animation's
timing, then equation (3) solved exactly.

For a segment with stretched replay increments ``dT~_t`` (n of them), start pose ``Theta_0`` and
target ``Theta_1`` (the start of the next transition, see the keyposes pass)::

    argmin_{dT}  sum_t |dT_t - dT~_t|^2 + alpha |Theta_0 + sum_t dT_t - Theta_1|^2

Setting the gradient to zero gives ``dT_t - dT~_t + alpha e = 0`` for every t with
``e = Theta_0 + sum_t dT_t - Theta_1``; summing over t, ``e = r / (1 + n alpha)`` with
``r = Theta_0 + sum_t dT~_t - Theta_1``. So the closed form is::

    dT_t = dT~_t - alpha r / (1 + n alpha)

(each of the 26 components independently): the replay's shape is kept and the gap to the next
transition spread evenly over the increments. A contact key frame inside a segment (or at its
start or end, where the keyposes pass cut the replay at a contact) is honoured by adding its
correction with a smooth (raised-cosine) window that is 1 at the contact: the wrist's part falls
to 0 at the segment's ends (or the neighbouring contacts), the fingers' part within ``release``
seconds of the contact (a press is quick: the fingers go back to the replayed motion while the
wrist does so over the segment), so several contacts inside one replay are all met exactly.

On the output rig the blended segment is then kept out of the object like the interpolated frames
(:func:`interpolate.clear_intervals`, between the segment's ends and its contacts), unless that
would make any DOF's largest per-frame step grow (a quick observed transition stays as observed).

Options (defaults): ``alpha`` 10, ``clear`` True, ``release`` 0.3 s.
"""
from __future__ import annotations

import numpy as np

from .interpolate import clear_intervals, in_segment, sample_replay
from .state import SynthState, replace

DEFAULTS = {"alpha": 10.0, "clear": True, "release": 0.3}


def eq3(theta0, replay_increments, theta1, alpha: float) -> np.ndarray:
    """Closed-form minimiser of equation (3): increments (n, D)."""
    d = np.asarray(replay_increments, dtype=np.float64)
    n = len(d)
    r = np.asarray(theta0, dtype=np.float64) + d.sum(axis=0) - np.asarray(theta1, dtype=np.float64)
    return d - alpha * r / (1.0 + n * alpha)


def window(t, a: float, tc: float, b: float) -> np.ndarray:
    """Raised cosine over times ``t``: 0 at ``a`` and ``b`` (and outside), 1 at ``tc``
    (``a <= tc <= b``; an end that coincides with ``tc`` is 1 there)."""
    t = np.asarray(t, dtype=np.float64)
    up = np.where(tc - a > 1e-9, (t - a) / max(tc - a, 1e-9), 1.0)
    down = np.where(b - tc > 1e-9, (b - t) / max(b - tc, 1e-9), 1.0)
    w = np.where(t <= tc, up, down)
    return np.where((t < a - 1e-9) | (t > b + 1e-9), 0.0, 0.5 - 0.5 * np.cos(np.pi * np.clip(w, 0.0, 1.0)))


def blend(**options):
    opts = {**DEFAULTS, **{k: v for k, v in options.items() if k in DEFAULTS and v is not None}}
    alpha = float(opts["alpha"])
    release = float(opts["release"])
    if not np.isfinite(release) or release < 0:
        from hoconv.errors import UsageError
        raise UsageError(f"release must be a number of seconds >= 0, not {release}")
    if not np.isfinite(alpha) or alpha < 0:
        from hoconv.errors import UsageError
        raise UsageError(f"--alpha must be a number >= 0, not {alpha}")

    def blend_pass(state: SynthState) -> SynthState:
        times = state.times
        poses = np.array(state.poses if state.poses is not None else np.full((len(times), 26), np.nan))
        bounds = []
        for g in state.segments:
            idx = np.flatnonzero(in_segment(g, times))
            if len(idx) < 2:
                continue
            R = sample_replay(g, times[idx])
            theta0 = R[0]
            inc = eq3(theta0, np.diff(R, axis=0), g.theta1, alpha)
            out = np.vstack([theta0, theta0 + np.cumsum(inc, axis=0)])
            # the contacts inside the segment, and at its ends (a replay cut at a contact)
            inner = sorted((k for k in state.keys if k.kind == "contact" and g.start - 1e-9 <= k.time <= g.end + 1e-9),
                           key=lambda k: k.time)
            anchors = [g.start] + [k.time for k in inner] + [g.end]
            base = out.copy()
            t = times[idx]
            for n, k in enumerate(inner, start=1):
                a, tc, b = anchors[n - 1], anchors[n], anchors[n + 1]
                j = int(np.argmin(np.abs(t - tc)))
                delta = k.pose - base[j]
                out[:, :6] += window(t, a, tc, b)[:, None] * delta[None, :6]
                out[:, 6:] += window(t, max(a, tc - release), tc, min(b, tc + release))[:, None] * delta[None, 6:]
            poses[idx] = out
            fa = [int(idx[0])] + [int(idx[np.argmin(np.abs(t - k.time))]) for k in inner] + [int(idx[-1])]
            bounds += [(a, b, False, False) for a, b in zip(fa[:-1], fa[1:]) if b - a >= 2]
        if opts["clear"]:
            # (every segment's intervals at once, once every segment is blended: spread over the cores)
            poses = clear_intervals(state, poses, bounds, keep_steps=True)
        return replace(state, poses=poses)

    blend_pass.__name__ = "blend"
    return blend_pass


blend.name = "blend"
blend.defaults = DEFAULTS
