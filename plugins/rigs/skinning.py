"""Skin weights from bone proximity: normalised distances to each bone's skin primitive, an
exponential falloff restricted to kinematically related bones, Laplacian smoothing over the mesh
graph, then the four largest influences renormalised."""
from __future__ import annotations

import numpy as np

from hoconv.hand import JOINT_INDEX, JOINTS


def mesh_laplacian(n_vertices: int, faces: np.ndarray):
    """Row-normalised vertex adjacency (uniform weights), a ``scipy.sparse.csr_matrix``."""
    from hoconv._startup import scipy_sparse

    sp = scipy_sparse()
    f = np.asarray(faces, dtype=np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    a = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n_vertices, n_vertices)).tocsr()
    a.data[:] = 1.0
    deg = np.asarray(a.sum(axis=1)).ravel()
    return sp.diags(1.0 / np.maximum(deg, 1.0)) @ a


def top4(weights: np.ndarray, min_weight: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """(joints (V, 4) uint8, weights (V, 4)) from dense (V, 26) weights: the four largest, tiny
    ones dropped, renormalised, sorted by decreasing weight; unused slots joint 0, weight 0."""
    w = np.asarray(weights, dtype=np.float64)
    order = np.argsort(-w, axis=1, kind="stable")[:, :4]
    ww = np.take_along_axis(w, order, axis=1)
    ww = ww / ww.sum(axis=1, keepdims=True)
    ww = np.where(ww < min_weight, 0.0, ww)
    ww = ww / ww.sum(axis=1, keepdims=True)
    jj = np.where(ww > 0, order, 0)
    return jj.astype(np.uint8), ww


def proximity_weights(vertices: np.ndarray, faces: np.ndarray, bones: dict, allowed: dict,
                      sharpness: float = 4.0, smooth_iterations: int = 4,
                      smooth_lambda: float = 0.5) -> np.ndarray:
    """Dense (V, 26) weights.

    ``bones``: joint name -> list of (primitive, penalty) whose signed distance ``d`` and mean
    radius ``r`` give the normalised distance ``1 + d / r + penalty``. ``allowed``: primary joint
    -> joints that may share its vertices. Each vertex's primary bone is the one with the smallest
    normalised distance ``s``; bone ``b`` then gets ``exp(-sharpness * (s_b - s_min))``."""
    v = np.asarray(vertices, dtype=np.float64)
    names = list(bones)
    s = np.empty((len(v), len(names)))
    for k, name in enumerate(names):
        best = None
        for prim, penalty in bones[name]:
            r = 0.5 * (prim.r1 + prim.r2)
            val = 1.0 + prim(v) / r + penalty
            best = val if best is None else np.minimum(best, val)
        s[:, k] = best
    primary = np.argmin(s, axis=1)
    mask = np.zeros((len(names), len(names)), dtype=bool)
    for a, name in enumerate(names):
        for other in allowed[name]:
            mask[a, names.index(other)] = True
        mask[a, a] = True
    raw = np.exp(-sharpness * (s - s.min(axis=1, keepdims=True))) * mask[primary]
    dense = np.zeros((len(v), len(JOINTS)))
    for k, name in enumerate(names):
        dense[:, JOINT_INDEX[name]] = raw[:, k]
    dense /= dense.sum(axis=1, keepdims=True)
    lap = mesh_laplacian(len(v), faces)
    for _ in range(smooth_iterations):
        dense = (1.0 - smooth_lambda) * dense + smooth_lambda * (lap @ dense)
    return dense / dense.sum(axis=1, keepdims=True)
