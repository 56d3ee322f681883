"""Stage 5: hand transition intervals (paper section III-C) and the pose prior.

One definition, used by training on the tracked hand and by the evaluation on the simulator's
ground truth (:func:`transition_intervals`):

* hand state space: the finger angles (the wrist's translation and rotation excluded), reduced
  by PCA (:func:`pca`) to the leading components that explain ``VARIANCE`` of it (at most
  ``MAX_COMPONENTS``; the paper plots the first);
* hand speed: the norm of the time derivative of that projection, Gaussian-smoothed
  (:func:`hand_speed`), less its resting level (the ``REST`` quantile over the capture: a tracked
  hand jitters, a true one rests; without it the jitter stretched every tracked interval into the
  slow tails of a movement and lifted near-threshold movements over ``RAPID``);
* intervals of rapid change (:func:`rapid_intervals`): runs where the speed exceeds ``RAPID`` x
  its peak over the capture, each widened to where the speed falls below ``EDGE`` x that run's
  own peak (where the motion starts and ends, the key poses "surrounding" the rapid change), runs
  that then touch or overlap merged, and a run split again at every dip of the speed below
  ``VALLEY`` x the lower of the peaks on either side (two movements one after the other: two
  presses, a reach and a grip; on tracked data the noise fills the short pause between them,
  which on clean data keeps them apart), no piece shorter than ``MIN_LEN``;
* per object transition (midpoint ``m``): the intervals whose fastest frame lies in
  ``[m - WINDOW, m + WINDOW]`` and between the halfway points to the neighbouring transitions'
  midpoints, clipped to that window (what is left of at least ``MIN_LEN`` frames; a movement that
  only grazes the window belongs to another); start and end in seconds relative to ``m``; key
  poses: the interval's ends
  and its fastest frame (offsets in frames within the interval);
* the observed hand transition stored for replay (:func:`replay_windows`): the span of a
  transition's hand intervals, widened over a reach before it and a withdrawal after it (the
  wrist travelling more than ``REACH_DISTANCE`` in the object's frame at more than
  ``REACH_SPEED``, which the finger PCA does not see), within the same window.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

VARIANCE = 0.9       # PCA: components explaining this fraction of the finger-angle variance
MAX_COMPONENTS = 3
SMOOTH = 1.5         # frames, Gaussian sigma before differentiation
RAPID = 0.2          # a run of rapid change: speed above this fraction of the capture's peak speed
EDGE = 0.2           # its ends: where the speed falls below this fraction of the run's own peak (at 0.1 the ends
                     # sat on the long, flat tails of a minimum-jerk movement, where noise moves them most)
MIN_LEN = 3          # frames
VALLEY = 0.5         # a run is split where its speed dips below this fraction of the lower neighbouring peak
REST = 0.2           # the resting level subtracted from the speed: its REST quantile over the capture
WINDOW = 1.5         # s: the hand intervals of a transition start / end at most this far from its midpoint
REACH_SPEED = 0.03   # m/s: the wrist moving at least this fast in the object's frame ...
REACH_DISTANCE = 0.03  # m: ... over at least this far is a reach (withdrawal) kept with the replay
REACH_GAP = 0.3      # s: pauses of the wrist bridged inside a reach


def pca(angles: np.ndarray, k: int = 3):
    """(projection (T, k), components (k, 20), mean (20,), explained variance ratio (k,))."""
    X = np.asarray(angles, dtype=np.float64)
    mu = X.mean(0)
    U, S, Vt = np.linalg.svd(X - mu, full_matrices=False)
    # deterministic sign: largest |loading| positive
    sgn = np.sign(Vt[np.arange(len(Vt)), np.argmax(np.abs(Vt), axis=1)])
    Vt = Vt * sgn[:, None]
    var = S ** 2 / max(np.sum(S ** 2), 1e-12)
    return (X - mu) @ Vt[:k].T, Vt[:k], mu, var[:k]


def n_components(var) -> int:
    """Leading components explaining ``VARIANCE`` (1..MAX_COMPONENTS)."""
    c = np.cumsum(np.asarray(var, float))
    return int(min(MAX_COMPONENTS, len(c), np.searchsorted(c, VARIANCE - 1e-12) + 1)) if len(c) else 1


def hand_speed(proj: np.ndarray, smooth: float = SMOOTH) -> np.ndarray:
    """(T,) speed of the hand in the PCA space (units per frame)."""
    P = np.asarray(proj, np.float64)
    if P.ndim == 1:
        P = P[:, None]
    if len(P) < 2:
        return np.zeros(len(P))
    if len(P) > 3 and smooth > 0:
        P = ndimage.gaussian_filter1d(P, smooth, axis=0, mode="nearest")
    return np.linalg.norm(np.gradient(P, axis=0), axis=1)


def rapid_intervals(proj: np.ndarray, *, rel: float = RAPID, edge: float = EDGE, smooth: float = SMOOTH,
                    min_len: int = MIN_LEN, valley: float = VALLEY, rest: float = REST):
    """([(start, end)] inclusive frame index runs of rapid change, speed above the resting level
    (T,)); see the module doc."""
    v = hand_speed(proj, smooth)
    if len(v) and rest > 0:
        v = np.maximum(v - np.percentile(v, 100 * rest), 0.0)
    if not len(v) or v.max() <= 1e-12:
        return [], v
    fast = v > rel * v.max()
    d = np.diff(np.r_[0, fast.astype(np.int8), 0])
    cores = list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))
    runs = []
    for a, b in cores:
        low = edge * v[a:b + 1].max()
        # widen while the speed stays above the run's edge level and keeps falling away from it
        while a > 0 and v[a - 1] > low and v[a - 1] <= v[a]:
            a -= 1
        while b < len(v) - 1 and v[b + 1] > low and v[b + 1] <= v[b]:
            b += 1
        if runs and a <= runs[-1][1] + 1:
            runs[-1][1] = max(runs[-1][1], int(b))
        else:
            runs.append([int(a), int(b)])
    out = []
    for a, b in runs:
        out += split_at_valleys(v, a, b, valley, min_len)
    return [(a, b) for a, b in out if b - a + 1 >= min_len], v


def split_at_valleys(v, a: int, b: int, valley: float = VALLEY, min_len: int = MIN_LEN) -> list[tuple[int, int]]:
    """The run ``[a, b]`` of speed ``v`` cut at its interior local minima that lie below
    ``valley`` x the lower of the highest speeds before and after them in the run (the minimum's
    frame ends the earlier piece), the deepest first, every piece at least ``min_len`` frames."""
    if valley <= 0 or b - a + 1 < 2 * min_len:
        return [(a, b)]
    i = np.arange(a + min_len - 1, b - min_len + 1)        # both pieces >= min_len frames
    i = i[(v[i] <= v[i - 1]) & (v[i] <= v[i + 1])]
    if not len(i):
        return [(a, b)]
    left = np.maximum.accumulate(v[a:b + 1])[i - a]
    right = np.maximum.accumulate(v[a:b + 1][::-1])[::-1][i + 1 - a]
    depth = v[i] / np.maximum(np.minimum(left, right), 1e-300)
    ok = depth < valley
    if not ok.any():
        return [(a, b)]
    c = int(i[ok][np.argmin(depth[ok])])
    return split_at_valleys(v, a, c, valley, min_len) + split_at_valleys(v, c + 1, b, valley, min_len)


def hand_intervals(proj: np.ndarray, midpoints: list[float], fps: float, *, window: float = WINDOW,
                   frames=None) -> list[list[dict]]:
    """For each object transition midpoint (index into ``proj``, ascending), its hand intervals;
    ``frames`` (T,): the capture frame number of each row (times are taken from them, so skipped
    frames count), default ``0..T-1``."""
    runs, speed = rapid_intervals(proj)
    T = len(speed)
    fr = np.arange(T, dtype=np.float64) if frames is None else np.asarray(frames, np.float64)
    mids = [float(m) for m in midpoints]
    out = []
    for k, m in enumerate(mids):
        fm = float(np.interp(m, np.arange(T), fr))
        lo, hi = _bounds(k, mids, fps, T, window)
        sel = []
        for a, b in runs:
            # a run belongs to the transition when its fastest frame lies in the window; then it is
            # clipped to the window (a run that only grazes the window is another movement's)
            if not lo <= a + int(np.argmax(speed[a:b + 1])) <= hi:
                continue
            a2, b2 = max(a, int(np.ceil(lo))), min(b, int(np.floor(hi)))
            if b2 - a2 + 1 < MIN_LEN:
                continue
            peak = a2 + int(np.argmax(speed[a2:b2 + 1]))
            sel.append({"start": round((fr[a2] - fm) / fps, 6), "end": round((fr[b2] - fm) / fps, 6),
                        "start_frame": int(a2), "end_frame": int(b2),
                        "key_poses": sorted({0, int(peak - a2), int(b2 - a2)})})
        out.append(sel)
    return out


def _bounds(k: int, mids: list[float], fps: float, T: int, window: float = WINDOW) -> tuple[float, float]:
    m = mids[k]
    lo = max(m - window * fps, 0.5 * (mids[k - 1] + m) if k else -np.inf, 0.0)
    hi = min(m + window * fps, 0.5 * (m + mids[k + 1]) if k + 1 < len(mids) else np.inf, T - 1.0)
    return lo, hi


def replay_windows(wrist_pos, hand_ints: list[list[dict]], midpoints: list[float], fps: float, frames=None,
                   *, speed: float = REACH_SPEED, distance: float = REACH_DISTANCE,
                   gap: float = REACH_GAP) -> list[tuple[int, int]]:
    """Per transition, the rows ``[lo, hi]`` (inclusive) of the observed hand transition kept for
    replay: its hand intervals' span (``mid +- fps`` without any), widened backwards over a reach
    and forwards over a withdrawal: while the wrist (``wrist_pos (T, 3)``, object frame, metres;
    Gaussian-smoothed) moves faster than ``speed`` (m/s), across pauses of up to ``gap`` seconds
    (the hand settles before the fingers close), kept only if it travels more than ``distance``
    (tracking jitter of a hand that holds the object does not), within the window of
    :func:`hand_intervals`."""
    P = np.asarray(wrist_pos, np.float64)
    T = len(P)
    fr = np.arange(T, dtype=np.float64) if frames is None else np.asarray(frames, np.float64)
    if T > 3:
        P = ndimage.gaussian_filter1d(P, SMOOTH, axis=0, mode="nearest")
    v = np.linalg.norm(np.gradient(P, fr, axis=0), axis=1) * fps if T > 1 else np.zeros(T)
    mids = [float(m) for m in midpoints]
    out = []
    for k, (m, hs) in enumerate(zip(mids, hand_ints)):
        blo, bhi = _bounds(k, mids, fps, T)
        lo = min([h["start_frame"] for h in hs], default=int(m - fps))
        hi = max([h["end_frame"] for h in hs], default=int(m + fps))
        lo, hi = int(max(lo, np.ceil(blo))), int(min(hi, np.floor(bhi)))
        lo = _reach(v, P, lo, -1, int(np.ceil(blo)), speed, distance, int(round(gap * fps)))
        hi = _reach(v, P, hi, +1, int(np.floor(bhi)), speed, distance, int(round(gap * fps)))
        out.append((lo, hi))
    return out


def walk(active, start: int, step: int, bound: int, gap: int) -> int:
    """From row ``start`` in direction ``step`` (+-1), not past row ``bound``: the last row of
    ``active`` (T,) bool reached over active rows, runs of up to ``gap`` inactive rows bridged."""
    last, j, idle = start, start + step, 0
    while (j - bound) * step <= 0 and 0 <= j < len(active):
        if active[j]:
            last, idle = j, 0
        else:
            idle += 1
            if idle > gap:
                break
        j += step
    return last


def _reach(v, P, start: int, step: int, bound: int, speed: float, distance: float, gap: int) -> int:
    """:func:`walk` over the rows of wrist speed ``v`` above ``speed``; ``start`` unless the wrist
    ``P`` there lies more than ``distance`` from where it is at ``start``."""
    last = walk(v > speed, start, step, bound, gap)
    return last if np.linalg.norm(P[last] - P[start]) > distance else start


def transition_intervals(angles: np.ndarray, midpoints: list[float], fps: float, frames=None):
    """The whole stage on finger angles (T, 20): (intervals per transition, projection (T, 3),
    components, mean, explained variance); the same call on tracked and on true angles."""
    proj, comps, mean, var = pca(angles)
    k = n_components(var)
    return hand_intervals(proj[:, :k], midpoints, fps, frames=frames), proj, comps, mean, var
