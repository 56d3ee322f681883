"""Stage 4: object states from the distance matrix of equation (1).

* :func:`distance_matrix` -- ``d(S1, S2) = sum_p |p - q_p| + sum_q |q - p_q|`` over the globally
  aligned scans (skin removed, object frame), each nearest-neighbour distance read from the other
  scan's Euclidean distance transform on a voxel grid (exact up to the voxel size, truncated at
  ``trunc``), divided by ``|S1| + |S2|`` so that scans of different size compare.
* :func:`column_std` -- the standard deviation of each column (the paper's Fig. 4(b)).
* :func:`segment` -- change points of the frames' distance-matrix rows plus the per-frame state
  signal (``ruptures`` PELT), segments clustered into recurring states (nearest declared state of
  the segment's median articulation value), transitions between consecutive different states
  (stable runs of at least ``MIN_STATE`` frames of the median-filtered signal) with their midpoint
  (frame where the unfiltered signal crosses half-way, confirmed by the next frames:
  :func:`_half_way`) and duration (10 %..90 %).
* :func:`motion_segment` -- a rigid object's "still" / "moving" from its poses, each transition
  placed at the knee of a minimum-jerk fit to the displacement from rest (:func:`onset`).
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage


MIN_STATE = 5   # frames: a shorter stable run is not a state visit


def distance_matrix(scans: list[np.ndarray], *, voxel: float = 0.003, trunc: float = 0.02) -> np.ndarray:
    n = len(scans)
    allp = np.vstack([s for s in scans if len(s)]) if any(len(s) for s in scans) else np.zeros((1, 3))
    lo = np.quantile(allp, 0.005, axis=0) - trunc
    hi = np.quantile(allp, 0.995, axis=0) + trunc
    shape = np.maximum(np.ceil((hi - lo) / voxel).astype(int), 1)
    idx = []
    for s in scans:
        v = np.floor((s - lo) / voxel).astype(int)
        ok = np.all((v >= 0) & (v < shape), axis=1)
        idx.append(v[ok])
    dts = np.empty((n,) + tuple(shape), np.float16)
    for k, v in enumerate(idx):
        occ = np.ones(shape, bool)
        if len(v):
            occ[v[:, 0], v[:, 1], v[:, 2]] = False
            dts[k] = np.minimum(ndimage.distance_transform_edt(occ, sampling=voxel), trunc)
        else:
            dts[k] = trunc
    flat = dts.reshape(n, -1)
    lin = [np.ravel_multi_index(v.T, shape) if len(v) else np.zeros(0, int) for v in idx]
    S = np.zeros((n, n))       # S[i, j] = sum_{p in S_i} DT_j(p)
    for i in range(n):
        if len(lin[i]):
            S[i] = flat[:, lin[i]].astype(np.float32).sum(1)
    cnt = np.array([len(l) for l in lin], float)
    D = (S + S.T) / np.maximum(cnt[:, None] + cnt[None, :], 1)
    np.fill_diagonal(D, 0.0)
    return D


def column_std(D: np.ndarray) -> np.ndarray:
    return D.std(axis=0)


def change_points(features: np.ndarray, *, min_size: int = 4, pen: float | None = None) -> list[int]:
    import ruptures as rpt
    X = np.asarray(features, dtype=np.float64)
    X = (X - X.mean(0)) / np.maximum(X.std(0), 1e-9)
    pen = pen if pen is not None else 3.0 * np.log(len(X)) * X.shape[1]
    algo = rpt.Pelt(model="l2", min_size=min_size, jump=1).fit(X)
    return [int(b) for b in algo.predict(pen=pen)]


def segment(signal: np.ndarray, state_values: dict, D: np.ndarray, frames: np.ndarray, fps: float) -> dict:
    """States and transitions from the per-frame state signal ``signal`` (articulation value or
    displacement) and the distance matrix ``D``; ``state_values`` {state: value}, two or more.

    Returns {"labels": (T,) state index or -1 in transitions, "segments": [...],
    "transitions": [{from, to, start, end, midpoint (frame, float), duration (s)}],
    "change_points": [...]}.
    """
    names = list(state_values)
    vals = np.array([state_values[k] for k in names], float)
    T = len(signal)
    # features: a few principal coordinates of D (its rows) and the signal
    J = D - D.mean(0) - D.mean(1)[:, None] + D.mean()
    w, V = np.linalg.eigh(-0.5 * J)
    pc = V[:, -2:] * np.sqrt(np.maximum(w[-2:], 0))
    feats = np.column_stack([pc, signal])
    cps = change_points(feats)
    order = np.argsort(vals)
    span = vals[order[-1]] - vals[order[0]]
    # per-frame nearest state: a frame belongs to a state when within 25 % of the travel of it;
    # the signal median-filtered first (a 5-frame median keeps a monotone transition unchanged and
    # removes single-frame registration failures)
    from scipy.ndimage import median_filter
    raw = np.asarray(signal, np.float64)
    signal = median_filter(raw, size=5, mode="nearest") if T >= 5 else raw
    near = np.argmin(np.abs(signal[:, None] - vals[None]), axis=1)
    close = np.abs(signal - vals[near]) <= 0.25 * span
    labels = np.where(close, near, -1)
    # ruptures segments: a segment whose frames are mostly one state is that state (clustering)
    segs = []
    start = 0
    for b in cps:
        lab = labels[start:b]
        good = lab[lab >= 0]
        st = int(np.bincount(good).argmax()) if len(good) and (len(good) >= 0.6 * (b - start)) else -1
        segs.append({"start": int(frames[start]), "end": int(frames[b - 1]), "state": names[st] if st >= 0 else None,
                     "median": float(np.median(signal[start:b]))})
        start = b
    # transitions: between consecutive runs of different stable states
    runs = []
    for t in range(T):
        if labels[t] < 0:
            continue
        if runs and runs[-1][0] == labels[t] and t - runs[-1][2] <= 3:
            runs[-1][2] = t
        else:
            runs.append([labels[t], t, t])
    runs = [r for r in runs if r[2] - r[1] + 1 >= MIN_STATE]
    merged = []
    for r in runs:
        if merged and merged[-1][0] == r[0]:
            merged[-1][2] = r[2]
        else:
            merged.append(list(r))
    trans = []
    for a, b in zip(merged, merged[1:]):
        va, vb = vals[a[0]], vals[b[0]]
        lo_t, hi_t = a[2], b[1]
        s = (signal[lo_t:hi_t + 1] - va) / (vb - va)
        mid = _half_way(lo_t, (raw[lo_t:hi_t + 1] - va) / (vb - va))
        st10 = np.flatnonzero(s >= 0.1)
        st90 = np.flatnonzero(s >= 0.9)
        t0 = lo_t + (int(st10[0]) if len(st10) else 0)
        t1 = lo_t + (int(st90[0]) if len(st90) else hi_t - lo_t)
        fm = float(np.interp(mid, np.arange(T), frames))
        trans.append({"from": names[a[0]], "to": names[b[0]], "start": int(frames[t0]), "end": int(frames[t1]),
                      "midpoint": round(fm, 4), "duration": round(max(frames[t1] - frames[t0], 1) / fps, 6)})
    return {"labels": labels, "segments": segs, "transitions": trans, "change_points": [int(frames[c - 1]) for c in cps],
            "state_names": names}


def _minjerk(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def _fit_minjerk(d, t0, tau, chunk: int = 16):
    """SSE (G0, Gt) of ``d ~ b + A * minjerk((t - t0) / tau)`` (A >= 0) over the grids."""
    t = np.arange(len(d), dtype=np.float64)
    dc = d - d.mean()
    out = np.empty((len(t0), len(tau)))
    for c in range(0, len(t0), chunk):      # bounded memory: (chunk, Gt, n)
        B = _minjerk((t[None, None, :] - t0[c:c + chunk, None, None]) / tau[None, :, None])
        Bc = B - B.mean(-1, keepdims=True)
        var = (Bc * Bc).sum(-1)
        cov = Bc @ dc
        A = np.maximum(cov / np.maximum(var, 1e-12), 0.0)
        out[c:c + chunk] = (dc @ dc) - 2.0 * A * cov + A * A * var
    return out


def onset(d: np.ndarray, *, step: float = 0.05) -> tuple[float, float]:
    """(t0, residual rms): the frame where a movement from rest starts in ``d`` (a displacement
    from the rest pose, from rest until the movement is nearly done), by a least-squares fit of a
    minimum-jerk movement ``b + A * minjerk((t - t0) / tau)`` (``b`` and ``A >= 0`` in closed
    form; the knee ``t0`` and the duration ``tau`` on a coarse grid, then refined to ``step``).

    Human point-to-point movements follow minimum jerk (Flash & Hogan 1985; the paper's time
    warping [19]): they leave rest with zero velocity and acceleration, so a threshold on the
    displacement or the speed crosses late by the frames the motion takes to rise above the noise;
    the fitted knee does not.
    """
    d = np.asarray(d, np.float64)
    n = len(d)
    if n < 4:
        return float(max(n - 1, 0)), 0.0
    half = np.flatnonzero(d - d.min() >= 0.5 * (d.max() - d.min()))
    last = float(min(half[0] if len(half) else n - 2, n - 2))        # the knee precedes the half-way rise
    t0 = np.arange(0.0, last + 1e-9, 0.5)
    tau = np.arange(3.0, 2.0 * n + 1e-9, 1.0)
    sse = _fit_minjerk(d, t0, tau)
    i, j = np.unravel_index(int(np.argmin(sse)), sse.shape)
    t0f = np.arange(max(t0[i] - 0.5, 0.0), min(t0[i] + 0.5, last) + 1e-9, step)
    tauf = np.arange(max(tau[j] - 1.0, 2.0), tau[j] + 1.0 + 1e-9, 0.1)
    sse = _fit_minjerk(d, t0f, tauf)
    i, j = np.unravel_index(int(np.argmin(sse)), sse.shape)
    return float(t0f[i]), float(np.sqrt(max(float(sse[i, j]), 0.0) / n))


def motion_segment(poses: np.ndarray, frames: np.ndarray, fps: float, *, thr: float = 0.004,
                   min_run: int = 6, rise: float = 0.02, pre: int = 60) -> dict:
    """still / moving of a rigid object from its poses (T, 4, 4) (camera or world frame).

    Coarse labels: displacement from the nearer of the first and the last resting pose (so an
    object put down elsewhere is still again; median-filtered) above a threshold over the resting
    noise; runs shorter than ``min_run`` frames absorbed, and a moving run that never leaves a
    ``rise`` ball around rest is tracking jitter, not transport. Each boundary is then
    placed at the knee of the motion (:func:`onset`): for still -> moving the displacement from the
    rest pose before it, for moving -> still (time reversed) from the rest pose after it, over the
    frames from up to ``pre`` frames of rest until the displacement first reaches 90 % of its
    largest value in the moving run.
    The transition midpoint is that knee (where the object leaves / reaches rest), the convention of
    the synthesis' motion states (between the last still and the first moving frame)."""
    from scipy.ndimage import median_filter
    P = np.asarray(poses, np.float64)[:, :3, 3]
    T = len(P)
    frames = np.asarray(frames)
    n0 = max(3, T // 10)
    rest0, rest1 = np.median(P[:n0], axis=0), np.median(P[-n0:], axis=0)
    sig = np.minimum(np.linalg.norm(P - rest0, axis=1), np.linalg.norm(P - rest1, axis=1))
    sig_f = median_filter(sig, size=5, mode="nearest") if T >= 5 else sig
    floor = float(np.median(np.r_[sig_f[:n0], sig_f[-n0:]]))
    thr = max(thr, 5.0 * floor)
    lab = (sig_f > thr).astype(np.int64)
    for _ in range(T):                            # absorb short / jitter runs, one at a time
        runs = _runs(lab)
        if len(runs) < 2:
            break
        bad = [r for r in runs if r[1] - r[0] < min_run or (r[2] == 1 and sig_f[r[0]:r[1]].max() < rise)]
        if not bad:
            break
        a, b, v = min(bad, key=lambda r: (r[1] - r[0], r[0]))
        lab[a:b] = 1 - v
    runs = _runs(lab)
    trans = []
    for (a0, b0, v0), (a1, b1, v1) in zip(runs, runs[1:]):
        if v0 == 0:      # still [a0, b0) -> moving [a1, b1)
            r0 = max(a0, b0 - pre)
            ref = np.median(P[r0:b0], axis=0)
            d = np.linalg.norm(P[r0:b1] - ref, axis=1)
            k0 = b0 - r0
            over = np.flatnonzero(d[k0:] >= 0.9 * d[k0:].max())
            e = k0 + int(over[0]) + 1
            t0, _ = onset(d[:max(e, 4)])
            mid = r0 + t0
        else:            # moving [a0, b0) -> still [a1, b1): time reversed
            r1 = min(b1, a1 + pre)
            ref = np.median(P[a1:r1], axis=0)
            d = np.linalg.norm(P[a0:r1] - ref, axis=1)[::-1]
            k1 = r1 - a1
            over = np.flatnonzero(d[k1:] >= 0.9 * d[k1:].max())
            e = k1 + int(over[0]) + 1
            t0, _ = onset(d[:max(e, 4)])
            mid = r1 - 1 - t0
        mid = float(np.clip(mid, 0, T - 1))
        fm = float(np.interp(mid, np.arange(T), frames))
        names = ("still", "moving")
        trans.append({"from": names[v0], "to": names[v1], "start": int(frames[int(np.floor(mid))]),
                      "end": int(frames[min(int(np.floor(mid)) + 1, T - 1)]), "midpoint": round(fm, 4),
                      "duration": round(1.0 / fps, 6)})
    segs = [{"start": int(frames[a]), "end": int(frames[b - 1]), "state": ("still", "moving")[v]} for a, b, v in runs]
    cps = change_points(np.column_stack([sig_f]), min_size=3) if T > 8 else [T]
    return {"labels": lab, "segments": segs, "transitions": trans, "signal": sig,
            "change_points": [int(frames[c - 1]) for c in cps], "state_names": ["still", "moving"]}


def _runs(x) -> list[tuple[int, int, int]]:
    """[(start, end exclusive, value)] runs of equal values."""
    x = np.asarray(x)
    if not len(x):
        return []
    b = np.flatnonzero(np.diff(x)) + 1
    starts = np.r_[0, b]
    ends = np.r_[b, len(x)]
    return [(int(a), int(e), int(x[a])) for a, e in zip(starts, ends)]


def _half_way(lo: int, s: np.ndarray) -> float:
    """Row (``lo`` + fraction) where the normalised signal ``s`` (0 at the state left, 1 at the one
    reached) first crosses 0.5, on the unfiltered signal, at the first frame over half-way that at
    least two of it and the next two frames confirm. A single-frame registration failure after the
    crossing does not move it (the 5-frame median's crossing moved by a frame), nor does one at
    least three frames before it; one within two frames before it, or on it, still moves it by up
    to a frame or two (no rule on three frames can tell that glitch from the crossing)."""
    up = s >= 0.5
    ok = [k for k in np.flatnonzero(up) if up[k:k + 3].sum() >= min(2, len(s) - k)]
    k = int(ok[0]) if ok else (len(s) - 1) // 2
    if k == 0:
        return float(lo)
    s0, s1 = s[k - 1], s[k]
    return lo + k - 1 + float(np.clip((0.5 - s0) / max(s1 - s0, 1e-9), 0.0, 1.0))


def ranges(signal: np.ndarray, labels: np.ndarray, names: list[str]) -> dict:
    out = {}
    for k, n in enumerate(names):
        s = signal[labels == k]
        out[n] = [round(float(s.min()), 5), round(float(s.max()), 5)] if len(s) else None
    return out
