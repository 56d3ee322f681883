"""Stage 5: hand transition intervals (paper section III-C) and the pose prior.

PCA on the tracked finger angles (the wrist's translation and rotation excluded), the projection
on the first principal component, intervals of rapid change (smoothed speed of the projection
above a threshold relative to its peak), and for each object transition the intervals around
its midpoint with start/end in seconds relative to it and their key poses.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage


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


def rapid_intervals(proj: np.ndarray, *, rel: float = 0.2, smooth: float = 1.5, min_len: int = 3, gap: int = 2):
    """[(start, end)] frame index runs where |d proj / dt| exceeds ``rel`` x its peak."""
    p = ndimage.gaussian_filter1d(np.asarray(proj, float), smooth) if len(proj) > 3 else np.asarray(proj, float)
    v = np.abs(np.gradient(p)) if len(p) > 1 else np.zeros(len(p))
    if not len(v) or v.max() <= 1e-9:
        return [], v
    fast = v > rel * v.max()
    runs = []
    for t in np.flatnonzero(fast):
        if runs and t - runs[-1][1] <= gap + 1:
            runs[-1][1] = int(t)
        else:
            runs.append([int(t), int(t)])
    return [(a, b) for a, b in runs if b - a + 1 >= min_len], v


def hand_intervals(proj1: np.ndarray, midpoints: list[float], fps: float, *, window: float = 1.5) -> list[list[dict]]:
    """For each object transition midpoint (frame), the hand intervals within ``window`` s."""
    runs, speed = rapid_intervals(proj1)
    out = []
    for m in midpoints:
        sel = []
        for a, b in runs:
            if b >= m - window * fps and a <= m + window * fps:
                peak = a + int(np.argmax(speed[a:b + 1]))
                sel.append({"start": round((a - m) / fps, 6), "end": round((b - m) / fps, 6),
                            "start_frame": int(a), "end_frame": int(b),
                            "key_poses": [0, int(peak - a), int(b - a)]})
        out.append(sel)
    return out
