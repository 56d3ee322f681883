"""Stage 4: object states from the distance matrix of equation (1).

* :func:`distance_matrix` -- ``d(S1, S2) = sum_p |p - q_p| + sum_q |q - p_q|`` over the globally
  aligned scans (skin removed, object frame), each nearest-neighbour distance read from the other
  scan's Euclidean distance transform on a voxel grid (exact up to the voxel size, truncated at
  ``trunc``), divided by ``|S1| + |S2|`` so that scans of different size compare.
* :func:`column_std` -- the standard deviation of each column (the paper's Fig. 4(b)).
* :func:`segment` -- change points of the frames' distance-matrix rows plus the per-frame state
  signal (``ruptures`` PELT), segments clustered into recurring states (nearest declared state of
  the segment's median articulation value; for a rigid object "still"/"moving" from the
  displacement), transitions between consecutive different states with their midpoint (frame
  where the signal crosses half-way) and duration (10 %..90 %).
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage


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
    # per-frame nearest state with hysteresis: a frame belongs to a state when within 25 % of it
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
    runs = [r for r in runs if r[2] - r[1] + 1 >= 3]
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
        half = np.flatnonzero(s >= 0.5)
        k = int(half[0]) if len(half) else (hi_t - lo_t) // 2
        if k > 0:
            s0, s1 = s[k - 1], s[k]
            mid = lo_t + k - 1 + (0.5 - s0) / max(s1 - s0, 1e-9)
        else:
            mid = float(lo_t)
        st10 = np.flatnonzero(s >= 0.1)
        st90 = np.flatnonzero(s >= 0.9)
        t0 = lo_t + (int(st10[0]) if len(st10) else 0)
        t1 = lo_t + (int(st90[0]) if len(st90) else hi_t - lo_t)
        fm = float(np.interp(mid, np.arange(T), frames))
        trans.append({"from": names[a[0]], "to": names[b[0]], "start": int(frames[t0]), "end": int(frames[t1]),
                      "midpoint": round(fm, 4), "duration": round(max(frames[t1] - frames[t0], 1) / fps, 6)})
    return {"labels": labels, "segments": segs, "transitions": trans, "change_points": [int(frames[c - 1]) for c in cps],
            "state_names": names}


def ranges(signal: np.ndarray, labels: np.ndarray, names: list[str]) -> dict:
    out = {}
    for k, n in enumerate(names):
        s = signal[labels == k]
        out[n] = [round(float(s.min()), 5), round(float(s.max()), 5)] if len(s) else None
    return out
