"""Sampling glTF node animations: LINEAR (slerp for rotations), STEP and CUBICSPLINE."""
from __future__ import annotations

import numpy as np

from hoconv import so3

from .document import GltfDocument

PATH_SIZES = {"translation": 3, "rotation": 4, "scale": 3}


def node_rest_trs(node: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(translation, rotation xyzw, scale) of a node's static transform (matrix decomposed)."""
    if "matrix" in node:
        m = np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T  # column-major
        return so3.decompose(m)
    return (np.array(node.get("translation", [0.0, 0.0, 0.0]), dtype=np.float64),
            so3.normalize(np.array(node.get("rotation", [0.0, 0.0, 0.0, 1.0]), dtype=np.float64)),
            np.array(node.get("scale", [1.0, 1.0, 1.0]), dtype=np.float64))


def node_rest_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
    t, q, s = node_rest_trs(node)
    return so3.compose(t, q, s)


def sample_sampler(doc: GltfDocument, sampler: dict, path: str, times: np.ndarray) -> np.ndarray:
    """(T, k) values of one animation sampler at ``times`` (clamped outside its key range)."""
    keys = doc.read_accessor(sampler["input"])[:, 0]
    out = doc.read_accessor(sampler["output"])
    interp = sampler.get("interpolation", "LINEAR")
    k = PATH_SIZES[path]
    n = len(keys)
    if interp == "CUBICSPLINE":
        out = out.reshape(n, 3, -1)[..., :k]
        a_in, vals, b_out = out[:, 0], out[:, 1], out[:, 2]
    else:
        vals = out.reshape(n, -1)[:, :k]
    times = np.asarray(times, dtype=np.float64)
    if n == 1:
        res = np.repeat(vals[:1], len(times), axis=0)
        return so3.normalize(res) if path == "rotation" else res
    i = np.clip(np.searchsorted(keys, times, side="right") - 1, 0, n - 2)
    t0, t1 = keys[i], keys[i + 1]
    dt = np.where(t1 > t0, t1 - t0, 1.0)
    u = np.clip((times - t0) / dt, 0.0, 1.0)
    if interp == "STEP":
        res = np.where((times >= t1)[:, None], vals[i + 1], vals[i])
        res = np.where((times < keys[0])[:, None], vals[0], res)
    elif interp == "CUBICSPLINE":
        u2, u3 = u * u, u * u * u
        h00 = 2 * u3 - 3 * u2 + 1
        h10 = u3 - 2 * u2 + u
        h01 = -2 * u3 + 3 * u2
        h11 = u3 - u2
        res = (h00[:, None] * vals[i] + (h10 * dt)[:, None] * b_out[i]
               + h01[:, None] * vals[i + 1] + (h11 * dt)[:, None] * a_in[i + 1])
    elif path == "rotation":
        res = so3.slerp(vals[i], vals[i + 1], u)
    else:
        res = vals[i] + u[:, None] * (vals[i + 1] - vals[i])
    return so3.normalize(res) if path == "rotation" else res


def animated_trs(doc: GltfDocument, animations: list[int], times) -> dict[tuple[int, str], np.ndarray]:
    """{(node, path): (T, k)} for every node transform channel of ``animations`` (first wins)."""
    out: dict[tuple[int, str], np.ndarray] = {}
    anims = doc.json.get("animations", [])
    for a in animations:
        an = anims[a]
        for ch in an.get("channels", []):
            tgt = ch["target"]
            p = tgt.get("path")
            if "node" not in tgt or p not in PATH_SIZES or (tgt["node"], p) in out:
                continue
            out[(tgt["node"], p)] = sample_sampler(doc, an["samplers"][ch["sampler"]], p, times)
    return out


def parents(doc: GltfDocument) -> np.ndarray:
    nodes = doc.json.get("nodes", [])
    par = np.full(len(nodes), -1, dtype=np.int64)
    for i, n in enumerate(nodes):
        for c in n.get("children", []):
            par[c] = i
    return par


def world_matrices(doc: GltfDocument, node_ids: list[int], times, animations: list[int]) -> np.ndarray:
    """(N, T, 4, 4) world transforms of ``node_ids`` at ``times``."""
    times = np.atleast_1d(np.asarray(times, dtype=np.float64))
    T = len(times)
    nodes = doc.json.get("nodes", [])
    par = parents(doc)
    anim = animated_trs(doc, animations, times)
    cache: dict[int, np.ndarray] = {}

    def local(i: int) -> np.ndarray:
        node = nodes[i]
        if "matrix" in node and not any((i, p) in anim for p in PATH_SIZES):
            return np.broadcast_to(node_rest_matrix(node), (T, 4, 4))
        t, q, s = node_rest_trs(node)
        t = anim.get((i, "translation"), np.broadcast_to(t, (T, 3)))
        q = anim.get((i, "rotation"), np.broadcast_to(q, (T, 4)))
        s = anim.get((i, "scale"), np.broadcast_to(s, (T, 3)))
        return so3.compose(t, q, s)

    def world(i: int) -> np.ndarray:
        if i not in cache:
            chain = []
            j = i
            while j >= 0 and j not in cache:
                chain.append(j)
                j = par[j]
            m = cache[j] if j >= 0 else None
            for k in reversed(chain):
                m = local(k) if m is None else m @ local(k)
                cache[k] = m
        return cache[i]

    return np.stack([world(i) for i in node_ids]) if node_ids else np.zeros((0, T, 4, 4))


def duration(doc: GltfDocument, animation: int) -> tuple[float, float]:
    """(start, end) of an animation from its input accessors' min/max (or their data)."""
    an = doc.json["animations"][animation]
    lo, hi = np.inf, -np.inf
    for s in an.get("samplers", []):
        acc = doc.json["accessors"][s["input"]]
        if "min" in acc and "max" in acc:
            lo, hi = min(lo, acc["min"][0]), max(hi, acc["max"][0])
        else:
            keys = doc.read_accessor(s["input"])[:, 0]
            lo, hi = min(lo, float(keys.min())), max(hi, float(keys.max()))
    return (0.0, 0.0) if lo > hi else (float(lo), float(hi))
