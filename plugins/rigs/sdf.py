"""Signed distance primitives for the procedural hand skin (vectorised over points, metres)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (blend radius ``k``)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


@dataclass(frozen=True)
class RoundCone:
    """Tapered capsule from ``a`` (radius ``r1``) to ``b`` (radius ``r2``). ``scale`` squashes
    space per axis before the distance (an ellipsoidal cross-section; the result is then only an
    approximate distance, which is all a smooth union needs)."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    r1: float
    r2: float
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __call__(self, p: np.ndarray) -> np.ndarray:
        s = np.asarray(self.scale, dtype=np.float64)
        a = np.asarray(self.a, dtype=np.float64) / s
        b = np.asarray(self.b, dtype=np.float64) / s
        p = np.asarray(p, dtype=np.float64) / s
        r1, r2 = self.r1, self.r2
        ba = b - a
        l2 = float(ba @ ba)
        rr = r1 - r2
        a2 = l2 - rr * rr
        il2 = 1.0 / l2
        pa = p - a
        y = pa @ ba
        z = y - l2
        x2 = np.sum((pa * l2 - y[:, None] * ba) ** 2, axis=1)
        y2 = y * y * l2
        z2 = z * z * l2
        k = np.sign(rr) * rr * rr * x2
        d_end = np.sqrt(x2 + z2) * il2 - r2
        d_start = np.sqrt(x2 + y2) * il2 - r1
        d_mid = (np.sqrt(np.maximum(x2 * a2 * il2, 0.0)) + y * rr) * il2 - r1
        return np.where(np.sign(z) * a2 * z2 > k, d_end, np.where(np.sign(y) * a2 * y2 < k, d_start, d_mid))


@dataclass(frozen=True)
class HandShape:
    """Skin = smooth union of the palm group (blend ``k_palm``) with the fingers (each the hard
    union of its collinear segments; fingers blended with each other by ``k_between``), blended
    with ``k_finger``."""

    palm: tuple[RoundCone, ...]
    fingers: tuple[tuple[RoundCone, ...], ...]
    k_palm: float
    k_finger: float
    k_between: float

    def __call__(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        d = self.palm[0](p)
        for prim in self.palm[1:]:
            d = smin(d, prim(p), self.k_palm)
        f = None
        for segs in self.fingers:
            g = None
            for prim in segs:
                v = prim(p)
                g = v if g is None else np.minimum(g, v)
            f = g if f is None else smin(f, g, self.k_between)
        return smin(d, f, self.k_finger)

    def gradient(self, p: np.ndarray, h: float) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        g = np.empty_like(p)
        for i in range(3):
            e = np.zeros(3)
            e[i] = h
            g[:, i] = (self(p + e) - self(p - e)) / (2 * h)
        return g

    def bounds(self, margin: float) -> tuple[np.ndarray, np.ndarray]:
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for prim in self.palm + tuple(s for f in self.fingers for s in f):
            s = np.asarray(prim.scale)
            for c, r in ((prim.a, prim.r1), (prim.b, prim.r2)):
                lo = np.minimum(lo, np.asarray(c) - r * s)
                hi = np.maximum(hi, np.asarray(c) + r * s)
        return lo - margin, hi + margin
