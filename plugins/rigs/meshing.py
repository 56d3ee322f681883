"""Iso-surface extraction: vectorised naive surface nets on a regular grid, projection of the
vertices onto the zero level set, and the topology checks a closed skin has to pass."""
from __future__ import annotations

import numpy as np


def sample_grid(fn, lo, hi, h: float, offset=(0.0, 0.0, 0.0), chunk: int = 400_000):
    """Values of ``fn`` on the grid ``lo + offset + h * (i, j, k)`` covering [lo, hi]."""
    lo = np.asarray(lo, dtype=np.float64) + np.asarray(offset) * h
    n = np.ceil((np.asarray(hi) - lo) / h).astype(int) + 1
    axes = [lo[i] + h * np.arange(n[i]) for i in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    vals = np.concatenate([fn(pts[s:s + chunk]) for s in range(0, len(pts), chunk)])
    return vals.reshape(tuple(n)), lo


def _cell_table() -> np.ndarray:
    """(256,) bool: cube corner sign configurations (bit i = corner i inside, corner i at
    offset (i & 1, i >> 1 & 1, i >> 2 & 1)) whose inside or outside corners fall apart into more
    than one edge-connected group, so one surface-nets vertex would join separate sheets."""
    edges = [(a, a | (1 << k)) for a in range(8) for k in range(3) if not a & (1 << k)]
    bad = np.zeros(256, dtype=bool)
    for case in range(256):
        for want in (True, False):
            members = [c for c in range(8) if bool(case >> c & 1) == want]
            if len(members) < 2:
                continue
            parent = {c: c for c in members}

            def find(c):
                while parent[c] != c:
                    c = parent[c]
                return c
            for a, b in edges:
                if a in parent and b in parent:
                    parent[find(a)] = find(b)
            if len({find(c) for c in members}) > 1:
                bad[case] = True
    return bad


_BAD_CELL = _cell_table()


def disambiguate(values: np.ndarray, max_rounds: int = 20) -> tuple[np.ndarray, int]:
    """Flip the sign of the smallest-magnitude corner of every grid face whose corners alternate
    in sign and of every cell whose inside or outside corners are not connected, until none is
    left; such sub-voxel saddles would make surface nets non-manifold. Returns (values, flips)."""
    f = np.array(values, dtype=np.float64)
    eps = 1e-12 + 1e-9 * float(np.abs(f).max())
    flips = 0
    for _ in range(max_rounds):
        inside = f < 0
        mark = np.zeros(f.shape, dtype=bool)
        # faces: for each axis, the face spanned by the two other axes
        for axis in range(3):
            o1, o2 = [a for a in range(3) if a != axis]

            def corner(d1, d2):
                sl = [slice(None)] * 3
                sl[o1] = slice(d1, f.shape[o1] - 1 + d1)
                sl[o2] = slice(d2, f.shape[o2] - 1 + d2)
                return tuple(sl)
            ring = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)]
            s = [inside[r] for r in ring]
            amb = (s[0] == s[2]) & (s[1] == s[3]) & (s[0] != s[1])
            if amb.any():
                mags = np.stack([np.abs(f[r]) for r in ring])
                pick = np.argmin(mags, axis=0)
                for k, r in enumerate(ring):
                    m = amb & (pick == k)
                    mark[r] |= m
        if not mark.any():
            nx, ny, nz = f.shape
            code = np.zeros((nx - 1, ny - 1, nz - 1), dtype=np.int64)
            sls = []
            for c in range(8):
                sl = tuple(slice(b, n - 1 + b) for b, n in zip((c & 1, c >> 1 & 1, c >> 2 & 1), f.shape))
                sls.append(sl)
                code |= inside[sl].astype(np.int64) << c
            amb = _BAD_CELL[code]
            if amb.any():
                mags = np.stack([np.abs(f[sl]) for sl in sls])
                pick = np.argmin(mags, axis=0)
                for c, sl in enumerate(sls):
                    mark[sl] |= amb & (pick == c)
        if not mark.any():
            return f, flips
        flips += int(mark.sum())
        f[mark] = np.where(f[mark] < 0, np.maximum(-f[mark], eps), np.minimum(-f[mark], -eps))
    raise ValueError("surface nets: ambiguous configurations remain")


def surface_nets(values: np.ndarray, origin, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), triangles (F, 3)) of the surface ``values == 0`` (negative inside),
    outward facing (counter-clockwise seen from outside). One vertex per cell the surface
    crosses, at the mean of its edge crossings; one quad per crossed grid edge, split along its
    shorter diagonal. The surface must not touch the grid boundary."""
    f = np.asarray(values, dtype=np.float64)
    inside = f < 0
    nx, ny, nz = f.shape
    if inside[0].any() or inside[-1].any() or inside[:, 0].any() or inside[:, -1].any() \
            or inside[:, :, 0].any() or inside[:, :, -1].any():
        raise ValueError("the surface reaches the grid boundary")
    csum = np.zeros((nx - 1, ny - 1, nz - 1, 3))
    ccnt = np.zeros((nx - 1, ny - 1, nz - 1))
    edges = []
    for axis in range(3):
        sl0 = [slice(None)] * 3
        sl1 = [slice(None)] * 3
        sl0[axis] = slice(0, -1)
        sl1[axis] = slice(1, None)
        f0, f1 = f[tuple(sl0)], f[tuple(sl1)]
        cross = inside[tuple(sl0)] != inside[tuple(sl1)]
        idx = np.argwhere(cross)  # edge start (i, j, k), edge along ``axis``
        t = f0[cross] / (f0[cross] - f1[cross])
        pos = idx.astype(np.float64)
        pos[:, axis] += t
        edges.append((axis, idx, inside[tuple(sl0)][cross]))
        # the 4 cells sharing the edge: offsets -1/0 in the two other axes
        o1, o2 = [a for a in range(3) if a != axis]
        for d1 in (-1, 0):
            for d2 in (-1, 0):
                c = idx.copy()
                c[:, o1] += d1
                c[:, o2] += d2
                ok = np.all((c >= 0) & (c < np.array([nx - 1, ny - 1, nz - 1])), axis=1)
                ci = c[ok]
                lin = np.ravel_multi_index(ci.T, ccnt.shape)
                np.add.at(ccnt.reshape(-1), lin, 1.0)
                for q in range(3):
                    np.add.at(csum[..., q].reshape(-1), lin, pos[ok, q])
    active = ccnt.reshape(-1) > 0
    vid = np.full(active.shape, -1, dtype=np.int64)
    vid[active] = np.arange(int(active.sum()))
    verts = csum.reshape(-1, 3)[active] / ccnt.reshape(-1)[active][:, None]
    verts = np.asarray(origin, dtype=np.float64) + h * verts
    quads = []
    for axis, idx, start_inside in edges:
        o1, o2 = [a for a in range(3) if a != axis]
        # cells around the edge, counter-clockwise about +axis (o1 -> o2 is a positive turn
        # about ``axis`` for the cyclic axis order)
        ring = []
        for d1, d2 in ((-1, -1), (0, -1), (0, 0), (-1, 0)):
            c = idx.copy()
            c[:, o1] += d1
            c[:, o2] += d2
            ring.append(np.ravel_multi_index(c.T, ccnt.shape))
        q = vid[np.stack(ring, axis=1)]
        if (axis == 1):  # o1, o2 = (0, 2): x -> z is a negative turn about +y
            q = q[:, ::-1]
        # outward normal along +axis when the edge starts inside
        q = np.where(start_inside[:, None], q, q[:, ::-1])
        quads.append(q)
    quads = np.concatenate(quads)
    if (quads < 0).any():
        raise ValueError("surface nets: a crossed edge without its four cells")
    a, b, c, d = (verts[quads[:, i]] for i in range(4))
    short_ac = np.sum((a - c) ** 2, axis=1) <= np.sum((b - d) ** 2, axis=1)
    t1 = np.where(short_ac[:, None], quads[:, [0, 1, 2]], quads[:, [0, 1, 3]])
    t2 = np.where(short_ac[:, None], quads[:, [0, 2, 3]], quads[:, [1, 2, 3]])
    tris = np.empty((2 * len(quads), 3), dtype=np.int64)
    tris[0::2] = t1
    tris[1::2] = t2
    return verts, tris


def project(fn, grad, vertices: np.ndarray, iterations: int = 3, max_step: float | None = None) -> np.ndarray:
    """Newton steps of the vertices towards ``fn == 0`` along the gradient."""
    v = np.array(vertices, dtype=np.float64)
    for _ in range(iterations):
        d = fn(v)
        g = grad(v)
        g2 = np.maximum(np.sum(g * g, axis=1), 1e-12)
        step = (d / g2)[:, None] * g
        if max_step is not None:
            n = np.linalg.norm(step, axis=1, keepdims=True)
            step = step * np.minimum(1.0, max_step / np.maximum(n, 1e-30))
        v -= step
    return v


def relax(fn, grad, vertices: np.ndarray, faces: np.ndarray, iterations: int = 3,
          step: float = 0.5) -> np.ndarray:
    """Tangential Laplacian relaxation (evens out the triangles), each round projected back onto
    ``fn == 0``."""
    from .skinning import mesh_laplacian

    lap = mesh_laplacian(len(vertices), faces)
    v = np.array(vertices, dtype=np.float64)
    for _ in range(iterations):
        n = grad(v)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        d = lap @ v - v
        d -= np.sum(d * n, axis=1, keepdims=True) * n
        v = project(fn, grad, v + step * d, iterations=2)
    return v


def triangle_quality(vertices, faces) -> dict:
    """Smallest triangle angle (degrees) and area (m^2), and the 1st percentile of the angles."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    p = v[f]
    ang = []
    for k in range(3):
        a = p[:, (k + 1) % 3] - p[:, k]
        b = p[:, (k + 2) % 3] - p[:, k]
        c = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-30)
        ang.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    ang = np.min(np.stack(ang, axis=1), axis=1)
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    return {"min_angle": float(ang.min()), "angle_p1": float(np.percentile(ang, 1)),
            "min_area": float(area.min())}


def is_closed_sphere(vertices, faces) -> tuple[bool, dict]:
    """Watertight, winding-consistent, one component, Euler characteristic 2 (so no pinched
    vertices or handles), positive volume, no degenerate triangles."""
    from .geometry import mesh_report

    rep = mesh_report(vertices, faces)
    ok = (rep["watertight"] and rep["winding_consistent"] and rep["components"] == 1
          and rep["euler"] == 2 and rep["volume"] > 0 and rep["min_area"] > 0)
    return ok, rep
