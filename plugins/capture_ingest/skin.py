"""Stage 1: hand (skin) segmentation by colour, cleaned with depth.

A Gaussian skin model in the chroma plane (Cr, Cb of YCrCb, BT.601) is fitted to the hand pixels of
the labelled first frame: pixels near the labelled joints' image positions whose depth agrees with
the label's depth. A pixel is skin if its Mahalanobis distance is below ``threshold`` and its
brightness is not extreme; the mask is then cleaned with depth (valid measurement, within a depth
window of the hand) and a small morphological opening. Everything is vectorised.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from hoconv.errors import InputError


def ycrcb(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 Y, Cr, Cb (0..255) of an 8-bit RGB image."""
    c = rgb.astype(np.float32)
    r, g, b = c[..., 0], c[..., 1], c[..., 2]
    y = 0.299 * r + 0.587 * g + 0.114 * b
    cr = (r - y) * 0.713 + 128.0
    cb = (b - y) * 0.564 + 128.0
    return np.stack([y, cr, cb], -1)


@dataclass(frozen=True)
class SkinModel:
    mean: np.ndarray      # (2,) Cr, Cb
    icov: np.ndarray      # (2, 2)
    threshold: float
    y_range: tuple
    background_rate: float   # fraction of background samples classified as skin (fit quality)
    n_samples: int

    def likelihood_mask(self, rgb: np.ndarray) -> np.ndarray:
        yc = ycrcb(rgb)
        d = yc[..., 1:] - self.mean.astype(np.float32)
        m = np.einsum("...i,ij,...j->...", d, self.icov.astype(np.float32), d)
        return (m < np.float32(self.threshold ** 2)) & (yc[..., 0] >= self.y_range[0]) & (yc[..., 0] <= self.y_range[1])

    def segment(self, rgb: np.ndarray, depth: np.ndarray, roi=None) -> np.ndarray:
        """(H, W) bool hand mask: skin colour, valid depth, opened (removes speckle); only inside
        ``roi`` = (v0, v1, u0, u1) if given (the region around the predicted hand)."""
        if roi is None:
            roi = (0, depth.shape[0], 0, depth.shape[1])
        v0, v1, u0, u1 = roi
        out = np.zeros(depth.shape, bool)
        if v1 <= v0 or u1 <= u0:
            return out
        m = self.likelihood_mask(rgb[v0:v1, u0:u1]) & (depth[v0:v1, u0:u1] > 0)
        out[v0:v1, u0:u1] = ndimage.binary_opening(m, structure=np.ones((2, 2), bool))
        return out

    def as_dict(self) -> dict:
        return {"mean_crcb": [round(float(x), 3) for x in self.mean], "threshold": self.threshold,
                "y_range": [round(float(x), 2) for x in self.y_range],
                "background_false_positive_rate": round(self.background_rate, 5), "samples": self.n_samples}


def fit(rgb: np.ndarray, depth: np.ndarray, joints_pixel: np.ndarray, joints_depth: np.ndarray, *,
        threshold: float = 3.5, radius_px: int = 3) -> SkinModel:
    """Fit the skin model from one labelled frame (joint pixels (26, 2), joint camera depths (26,))."""
    H, W = depth.shape
    uv = np.rint(joints_pixel).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    if inside.sum() < 5:
        raise InputError("the labelled hand is not inside the first frame's image")
    oy, ox = np.mgrid[-radius_px:radius_px + 1, -radius_px:radius_px + 1]
    pu = (uv[inside, 0, None] + ox.ravel()[None]).ravel().clip(0, W - 1)
    pv = (uv[inside, 1, None] + oy.ravel()[None]).ravel().clip(0, H - 1)
    zj = np.repeat(joints_depth[inside], ox.size)
    z = depth[pv, pu]
    ok = (z > 0) & (np.abs(z - zj) < 0.02)
    if ok.sum() < 30:
        raise InputError("no hand in the first frame: the labelled joints see no depth near the labels "
                         "(is the hand in view?)")
    yc = ycrcb(rgb)
    s = yc[pv[ok], pu[ok]]
    # robust fit: drop the worst 10 % (edge pixels on the background) and refit
    mu = np.median(s[:, 1:], axis=0)
    for _ in range(2):
        cov = np.cov((s[:, 1:] - mu).T) + np.eye(2) * 4.0
        icov = np.linalg.inv(cov)
        d = s[:, 1:] - mu
        md = np.einsum("ni,ij,nj->n", d, icov, d)
        keep = md <= np.quantile(md, 0.9)
        mu = s[keep, 1:].mean(axis=0)
    cov = np.cov((s[keep, 1:] - mu).T) + np.eye(2) * 4.0
    icov = np.linalg.inv(cov)
    y_lo, y_hi = np.quantile(s[keep, 0], [0.01, 0.99])
    y_range = (float(max(0.0, y_lo - 25)), float(min(255.0, y_hi + 25)))
    # background: pixels far from the hand's bounding box
    u0, u1 = uv[inside, 0].min() - 40, uv[inside, 0].max() + 40
    v0, v1 = uv[inside, 1].min() - 40, uv[inside, 1].max() + 40
    bg = np.ones((H, W), bool)
    bg[max(v0, 0):max(v1, 0), max(u0, 0):max(u1, 0)] = False
    model = SkinModel(mu, icov, threshold, y_range, 0.0, int(keep.sum()))
    fp = float(model.likelihood_mask(rgb)[bg].mean()) if bg.any() else 0.0
    if fp > 0.2:
        raise InputError(f"skin colour cannot be told from the background ({fp:.0%} of background pixels look like skin)")
    return SkinModel(mu, icov, threshold, y_range, fp, int(keep.sum()))
