"""Stage 3: object geometry and pose.

* :func:`background_planes` -- the dominant planes of the first frame (table, wall, floor) by a
  seeded RANSAC; their points are background in every frame (the sensor does not move).
* :func:`object_points` -- a frame's object points: valid depth, off the background planes, not
  skin (dilated), not on the tracked hand model, not on the arm behind the wrist, near the
  object's last position.
* :class:`DeclaredObject` -- the object's declared description (parts, articulations, states;
  ``hoconv_plugins.objects``): surface samples of its rigid body and of each articulated part,
  which fix the package's object frame (the frame the artist's animation uses).
* :func:`icp` -- deterministic point-to-plane ICP (numpy + cKDTree, trimmed correspondences),
  optionally with the free-space term (:class:`View`: model samples the sensor sees through are
  pulled back onto the scan), the table plane and registered props as solids the model may not
  enter, and degenerate directions (a symmetric shape's spin, a slide along a face) left at the
  start value instead of the noise.
* :class:`ModelGrid` + :func:`track_icp` -- per-frame joint pose + articulation ICP onto the
  declared model posed at a grid of articulation values (with d(sample)/d(value)).
* :func:`initial_pose` -- global search (rotations about the table normal x the 24 cube
  rotations) + ICP of the first frame's scan onto the declared rigid body; the model's
  near-symmetries (:func:`self_symmetries`) add the equally good alternatives.
* :func:`zero_twist` -- the convention for a surface of revolution's unobservable spin.
* :func:`fuse_state` -- TSDF fusion (``o3d.pipelines.integration.UniformTSDFVolume``) of the
  frames of one extreme articulation state, in the object frame: that state's partial mesh.
* :func:`canonical_glb` -- the mesh as deterministic GLB bytes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hoconv.errors import InputError


# -- background ---------------------------------------------------------------------------------
def background_planes(points: np.ndarray, *, max_planes: int = 3, min_frac: float = 0.1, tol: float = 0.006,
                      iterations: int = 300, seed: int = 0) -> list[tuple[np.ndarray, float]]:
    rng = np.random.default_rng(seed)
    pts = points[np.linspace(0, len(points) - 1, min(len(points), 30000)).astype(int)]
    n_all = len(pts)
    planes = []
    for _ in range(max_planes):
        if len(pts) < 100:
            break
        tri = pts[rng.integers(0, len(pts), (iterations, 3))]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        ln = np.linalg.norm(n, axis=1)
        ok = ln > 1e-9
        n, tri = n[ok] / ln[ok, None], tri[ok]
        d = -np.einsum("ij,ij->i", n, tri[:, 0])
        sample = pts[np.linspace(0, len(pts) - 1, min(len(pts), 4000)).astype(int)]
        score = (np.abs(sample @ n.T + d) < tol).sum(0)
        b = int(np.argmax(score))
        inl = np.abs(pts @ n[b] + d[b]) < tol
        if inl.sum() < min_frac * n_all:
            break
        # least-squares refit
        c = pts[inl].mean(0)
        _, _, vt = np.linalg.svd(pts[inl] - c, full_matrices=False)
        nn = vt[2]
        planes.append((nn, float(-nn @ c)))
        pts = pts[np.abs(pts @ nn - nn @ c) >= tol]
    return planes


def off_planes(points: np.ndarray, planes, tol: float = 0.008, origin: np.ndarray | None = None) -> np.ndarray:
    """Points farther than ``tol`` from every plane. ``origin`` (the sensor's position): the
    tolerance grows with the depth noise, which grows with the squared range -- its coefficient
    estimated (median absolute residual) from the points within 3 cm of each plane -- so that a
    noisy sensor's far table does not survive as a cloud of points around the object."""
    keep = np.ones(len(points), bool)
    z2 = np.sum((points - origin) ** 2, axis=1) if origin is not None and len(points) else None
    for n, d in planes:
        r = np.abs(points @ n + d)
        t = tol
        if z2 is not None:
            near = r < 0.03
            if near.sum() > 200:
                c = 1.4826 * float(np.median(r[near] / z2[near]))
                t = np.clip(4.0 * c * z2, tol, 0.03)
        keep &= r > t
    return keep


# -- declared object -----------------------------------------------------------------------------
@dataclass
class DeclaredObject:
    id: str
    description: dict
    articulations: list            # declared articulation dicts with states
    state_articulations: list      # names of articulations that define object states
    rigid_pts: np.ndarray          # (N, 3) object frame, rest
    rigid_nrm: np.ndarray
    parts: dict                    # articulation name -> (local points, local normals) of the moving parts
    model: object
    radius: float
    props: list = None             # [(name, world points, world normals)] of passive props at their rest
    symmetry_axis: bool = False    # rotationally symmetric about the object's +Y axis (spin unobservable)

    def posed(self, values: dict) -> tuple[np.ndarray, np.ndarray]:
        """All object surface samples at articulation ``values``."""
        if not self.parts:
            return self.rigid_pts, self.rigid_nrm
        world = self.model.part_world(np.eye(4), values)
        P, N = [self.rigid_pts], [self.rigid_nrm]
        for a, (pl, nl, part_names, idx) in self.parts.items():
            for name, (s, e) in zip(part_names, idx):
                m = world[name]
                P.append(pl[s:e] @ m[:3, :3].T + m[:3, 3])
                N.append(nl[s:e] @ m[:3, :3].T)
        return np.vstack(P), np.vstack(N)

    @property
    def rigid(self) -> bool:
        return not self.state_articulations


def declared_object(object_id: str, n_points: int = 8000) -> DeclaredObject:
    try:
        from hoconv_plugins.objects import get_object
        model = get_object(object_id)
    except Exception:
        raise InputError(f"no declared description for object {object_id!r} (capture.json 'object'); "
                         f"training needs the object's parts and articulations (examples/objects/<id>.json)") from None
    import trimesh
    desc = model.description()
    state_arts = sorted({a for vals in (model.state_values or {}).values() for a in vals})
    moving = {}
    for a in model.articulations:
        if a.name not in state_arts:
            continue
        names = {a.node}
        for p in model.parts:
            if p.parent in names:
                names.add(p.name)
        moving[a.name] = names
    all_moving = set().union(*moving.values()) if moving else set()
    rest = model.part_world(np.eye(4), {})
    rp, rn, parts = [], [], {}
    meshes = [p for p in model.parts if p.mesh is not None and p.role == "object"]
    area = sum(p.mesh.area for p in meshes)
    for p in meshes:
        k = max(50, int(n_points * p.mesh.area / area))
        pts, fi = trimesh.sample.sample_surface(p.mesh, k, seed=7)
        nrm = p.mesh.face_normals[fi]
        if p.name in all_moving:
            a = next(n for n, s in moving.items() if p.name in s)
            pl, nl, names, idx = parts.get(a, (np.zeros((0, 3)), np.zeros((0, 3)), [], []))
            s = len(pl)
            parts[a] = (np.vstack([pl, pts]), np.vstack([nl, nrm]), names + [p.name], idx + [(s, s + len(pts))])
        else:
            m = rest[p.name]
            rp.append(pts @ m[:3, :3].T + m[:3, 3])
            rn.append(nrm @ m[:3, :3].T)
    rigid = np.vstack(rp)
    allp = np.vstack([rigid] + [v[0] for v in parts.values()]) if parts else rigid
    radius = float(np.linalg.norm(allp - allp.mean(0), axis=1).max())
    props = []
    for p in model.parts:
        if p.mesh is not None and p.role == "prop":
            pts, fi = trimesh.sample.sample_surface(p.mesh, max(500, n_points // 2), seed=7)
            m = rest[p.name]
            props.append((p.name, pts @ m[:3, :3].T + m[:3, 3], p.mesh.face_normals[fi] @ m[:3, :3].T))
    rn = np.vstack(rn)
    return DeclaredObject(object_id, desc, [a.as_dict() for a in model.articulations], state_arts, rigid,
                          rn, parts, model, radius, props, not parts and _symmetric_about_y(rigid))


def _symmetric_about_y(pts: np.ndarray, tol: float = 0.003) -> bool:
    """The samples map onto themselves under rotations about the object's +Y axis (x = z = 0):
    fewer than 0.5 % of the rotated samples farther than ``tol`` (or 4 sample spacings) from any
    sample. A surface of revolution (pestle), whose spin cannot be observed; a cup is not (its
    handle)."""
    tree = cKDTree(pts)
    spacing = float(np.median(tree.query(pts, k=2)[0][:, 1]))
    tol = max(tol, 4.0 * spacing)
    for ang in (0.7, 1.9, 3.1):
        R = Rotation.from_rotvec([0.0, ang, 0.0]).as_matrix()
        d, _ = tree.query(pts @ R.T, k=1)
        if np.mean(d > tol) > 0.005:
            return False
    return True


def zero_twist(P: np.ndarray) -> np.ndarray:
    """world_from_object ``P`` (4x4 or (T, 4, 4)) of an object symmetric about its +Y axis with the
    unobservable spin fixed by convention: the minimal rotation taking world +Y to the object's axis
    (an upright object keeps the world's x / z directions). The origin is on the axis: unchanged."""
    P = np.array(P, dtype=np.float64)
    one = P.ndim == 2
    P = P.reshape(-1, 4, 4)
    a = P[:, :3, 1] / np.linalg.norm(P[:, :3, 1], axis=1, keepdims=True)
    e = np.array([0.0, 1.0, 0.0])
    v = np.cross(e, a)
    s = np.linalg.norm(v, axis=1)
    c = a @ e
    ang = np.arctan2(s, c)
    axis = np.where(s[:, None] > 1e-12, v / np.maximum(s, 1e-12)[:, None], np.array([1.0, 0.0, 0.0]))
    P[:, :3, :3] = Rotation.from_rotvec(axis * ang[:, None]).as_matrix()
    return P[0] if one else P


# -- ICP -----------------------------------------------------------------------------------------
@dataclass
class View:
    """One depth frame as seen by the sensor: for the free-space test of a posed model."""
    depth: np.ndarray              # (H, W) metres, 0 = no measurement
    K: np.ndarray
    cam_from_world: np.ndarray

    near: np.ndarray = None        # (H, W) nearest measured depth in the 5x5 neighbourhood (0: none)

    def __post_init__(self):
        if self.near is None:
            d = np.where(self.depth > 0, self.depth, np.inf)
            d = ndimage.minimum_filter(d, size=5, mode="nearest")
            self.near = np.where(np.isfinite(d), d, 0.0)

    @classmethod
    def of(cls, cap, depth) -> "View":
        return cls(depth, cap.K, np.linalg.inv(cap.camera_pose))

    def classify(self, pts_world: np.ndarray, nrm_world: np.ndarray, tol: float = 0.006):
        """Per model point: (front-facing, seen: measured depth within ``tol``, free: the sensor
        sees through the point -- every measured depth within 2 pixels is beyond it, so the model
        occupies free space; silhouette jitter and mixed edge pixels do not count)."""
        M = self.cam_from_world
        pc = pts_world @ M[:3, :3].T + M[:3, 3]
        cosv = np.einsum("ij,ij->i", nrm_world @ M[:3, :3].T, pc) / np.maximum(np.linalg.norm(pc, axis=1), 1e-9)
        front = cosv < -0.2
        z = np.maximum(pc[:, 2], 1e-6)
        u = np.round(self.K[0, 0] * pc[:, 0] / z + self.K[0, 2]).astype(np.int64)
        v = np.round(self.K[1, 1] * pc[:, 1] / z + self.K[1, 2]).astype(np.int64)
        h, w = self.depth.shape
        ok = front & (u >= 0) & (u < w) & (v >= 0) & (v < h) & (pc[:, 2] > 0)
        zo = np.zeros(len(z))
        zo[ok] = self.depth[v[ok], u[ok]]
        zn = np.zeros(len(z))
        zn[ok] = self.near[v[ok], u[ok]]
        meas = ok & (zo > 0)
        return front, meas & (np.abs(zo - z) <= tol), ok & (zn > 0) & (zn > z + tol)


def free_space(view: View, pts: np.ndarray, nrm: np.ndarray, P: np.ndarray, tol: float = 0.006) -> float:
    """Fraction of the front-facing samples of the model posed at world_from_object ``P`` that the
    sensor sees through (0 for a pose consistent with the depth image)."""
    front, _, free = view.classify(pts @ P[:3, :3].T + P[:3, 3], nrm @ P[:3, :3].T, tol)
    return float(free.sum() / max(front.sum(), 1))


def _solve(A: np.ndarray, b: np.ndarray, scale: np.ndarray, min_eig: float):
    """Least squares A x = -b in the scaled variables; directions of the normal matrix whose
    eigenvalue is below ``min_eig`` x the largest are left at 0 (degenerate: a symmetric shape's
    spin, a slide along a face) so that the prediction decides them instead of the noise."""
    As = A * scale
    H = As.T @ As
    g = As.T @ b
    w, V = np.linalg.eigh(H)
    keep = w > max(min_eig * w[-1], 1e-12)
    y = -V[:, keep] @ ((V[:, keep].T @ g) / w[keep])
    return y * scale


def _floor_rows(T: np.ndarray, model: np.ndarray, floor, c: np.ndarray, tol: float = 0.0005, weight: float = 5.0,
                rest: bool = False):
    """Rows keeping the model above the table plane ``floor`` (unit normal n towards the camera,
    offset d: n.x + d = 0, world): samples below it (object frame ``model``, T object_from_world)
    are pushed back onto it. ``rest``: the object is not held, so it cannot float either -- if its
    lowest samples are less than 3 cm above the table they are pulled down onto it (the table
    plane's points, removed with the background, cannot tell a resting cup's height).
    Returns (A (k, 6), b (k,)) or None."""
    n_w, d_w = floor
    R, t = T[:3, :3], T[:3, 3]
    n = R @ n_w                      # the plane in the object frame: n.x + d = 0
    d = d_w - n @ t
    h = model @ n + d
    bad = h < -tol
    if rest and not bad.any():
        lo = float(h.min())
        if tol < lo < 0.03:
            bad = h < lo + 0.001
    if not bad.any():
        return None
    x0 = model[bad] - h[bad, None] * n
    A = -np.hstack([np.cross(x0 - c, n), np.broadcast_to(n, x0.shape)])
    return weight * A, weight * h[bad]


def _solid_rows(T: np.ndarray, model: np.ndarray, solids, c: np.ndarray, tol: float = 0.0005, weight: float = 5.0):
    """Rows keeping the model out of passive solids (registered props, world): each solid is
    (k-d tree, surface samples, outward normals); model samples behind the nearest solid sample's
    tangent plane (within 2 cm of it) are pushed back onto it. Returns (A, b) or None."""
    Ti = np.linalg.inv(T)
    w = model @ Ti[:3, :3].T + Ti[:3, 3]
    As, bs = [], []
    for tree, sp, sn in solids:
        d, j = tree.query(w, k=1, distance_upper_bound=0.02)
        ok = np.isfinite(d)
        if not ok.any():
            continue
        h = np.einsum("ij,ij->i", w[ok] - sp[j[ok]], sn[j[ok]])
        bad = h < -tol
        if not bad.any():
            continue
        n = sn[j[ok]][bad] @ T[:3, :3].T          # object frame
        m = model[ok][bad]
        x0 = m - h[bad, None] * n
        As.append(-np.hstack([np.cross(x0 - c, n), n]))
        bs.append(h[bad])
    if not As:
        return None
    return weight * np.vstack(As), weight * np.concatenate(bs)


def _constraints(A, b, T, model, c, floor, solids, rest: bool = False):
    """A, b with the floor and solid rows appended (columns padded with zeros)."""
    for rows in (_floor_rows(T, model, floor, c, rest=rest) if floor is not None else None,
                 _solid_rows(T, model, solids, c) if solids else None):
        if rows is not None:
            Ar = rows[0]
            if A.shape[1] > 6:
                Ar = np.hstack([Ar, np.zeros((len(Ar), A.shape[1] - 6))])
            A = np.vstack([A, Ar])
            b = np.concatenate([b, rows[1]])
    return A, b


def _apply(T: np.ndarray, x: np.ndarray, c: np.ndarray) -> np.ndarray:
    """T updated by the rotation x[:3] about the point c and the translation x[3:6]."""
    dT = np.eye(4)
    R = Rotation.from_rotvec(x[:3]).as_matrix()
    dT[:3, :3] = R
    dT[:3, 3] = c - R @ c + x[3:6]
    return dT @ T


def _gate(it: int, iterations: int, max_dist: float, final_dist: float) -> float:
    """Correspondence distance gate of iteration ``it``: from ``max_dist`` down to ``final_dist``
    over the first 60 % of the iterations."""
    return max_dist + (final_dist - max_dist) * min(it / max(iterations * 0.6, 1), 1.0)


def _matches(src, T, tree: cKDTree, gate: float, trim: float):
    """Trimmed nearest-neighbour correspondences of ``src`` posed by ``T``: (posed points (N, 3),
    inlier mask (N,), index into the tree's points (N,)), or None with fewer than 6 within
    ``gate``; ``trim`` < 1 keeps that quantile of the matched distances."""
    p = src @ T[:3, :3].T + T[:3, 3]
    d, i = tree.query(p, k=1, distance_upper_bound=gate)
    ok = np.isfinite(d)
    if ok.sum() < 6:
        return None
    if trim < 1.0:
        ok &= d <= np.quantile(d[ok], trim)
    return p, ok, i


def icp(src: np.ndarray, tgt: np.ndarray, tgt_nrm: np.ndarray, T0: np.ndarray, *, tree: cKDTree | None = None,
        iterations: int = 20, max_dist: float = 0.01, final_dist: float = 0.004, trim: float = 0.9,
        min_eig: float = 0.0, view: View | None = None, view_weight: float = 1.0, floor=None, solids=()):
    """Rigid T (4x4) with T @ src ~ tgt (point-to-plane). Returns (T, rmse, inlier fraction).

    ``view``: also pull the model (``tgt``, object frame) out of free space: front-facing model
    samples the sensor sees through are matched to their nearest scan point (point-to-point), so a
    partial view of a face (a phone held in the hand) cannot slide beyond the observed surface.
    ``floor``: (n, d) the table plane (world), which the model may not sink into; ``solids``: the
    same for registered props (:func:`_solid_rows`).
    ``min_eig``: see :func:`_solve`."""
    tree = tree or cKDTree(tgt)
    T = T0.copy()
    rmse, frac = np.inf, 0.0
    if len(src) < 6:
        return T, rmse, frac
    stree = cKDTree(src) if view is not None else None
    rev = tgt[np.linspace(0, len(tgt) - 1, min(len(tgt), 1500)).astype(int)] if view is not None else None
    rev_n = tgt_nrm[np.linspace(0, len(tgt) - 1, min(len(tgt), 1500)).astype(int)] if view is not None else None
    L = max(float(np.linalg.norm(tgt - tgt.mean(0), axis=1).max()), 0.01)
    scale = np.array([1 / L] * 3 + [1.0] * 3)
    for it in range(iterations):
        m = _matches(src, T, tree, _gate(it, iterations, max_dist, final_dist), trim)
        if m is None:
            break
        p, ok, i = m
        pp, q, n = p[ok], tgt[i[ok]], tgt_nrm[i[ok]]
        c = pp.mean(0)
        r = np.einsum("ij,ij->i", pp - q, n)
        A = np.hstack([np.cross(pp - c, n), n])
        b = r
        if view is not None:
            Ti = np.linalg.inv(T)
            _, _, free = view.classify(rev @ Ti[:3, :3].T + Ti[:3, 3], rev_n @ Ti[:3, :3].T)
            if free.any():
                m = rev[free]
                dd, j = stree.query(m @ Ti[:3, :3].T + Ti[:3, 3], k=1, distance_upper_bound=0.05)
                okr = np.isfinite(dd)
                if okr.any():
                    s_ = p[j[okr]]                    # scan points (object frame) nearest the free samples
                    e = s_ - m[okr]                   # residual of s_ -> m, 3 rows each
                    k = len(e)
                    wgt = view_weight
                    Ar = np.zeros((3 * k, 6))
                    for ax in range(3):
                        unit = np.zeros(3)
                        unit[ax] = 1.0
                        Ar[ax::3, :3] = np.cross(s_ - c, unit)
                        Ar[ax::3, 3 + ax] = 1.0
                    A = np.vstack([A, wgt * Ar])
                    b = np.concatenate([b, wgt * e.reshape(-1)])
        A, b = _constraints(A, b, T, rev if rev is not None else tgt[::4], c, floor, solids)
        x = _solve(A, b, scale, min_eig)
        T = _apply(T, x, c)
        rmse, frac = float(np.sqrt(np.mean(r ** 2))), float(ok.mean())
        if np.abs(x).max() < 1e-6:
            break
    return T, rmse, frac


class ModelGrid:
    """The declared model posed at a grid of values of its state articulation (one value for a
    rigid object): samples, normals, d(sample)/d(value) and a k-d tree per grid value."""

    def __init__(self, obj: DeclaredObject, n: int = 41):
        if obj.rigid:
            self.name, self.values = None, np.zeros(1)
            self.lo = self.hi = 0.0
        else:
            self.name = obj.state_articulations[0]
            a = next(a for a in obj.articulations if a["name"] == self.name)
            self.lo, self.hi = (float(v) for v in a["range"])
            self.values = np.linspace(self.lo, self.hi, n)
        self.pts, self.nrm, self.jac, self.trees = [], [], [], []
        eps = 1e-4
        for v in self.values:
            if self.name is None:
                P, N = obj.rigid_pts, obj.rigid_nrm
                J = np.zeros_like(P)
            else:
                P, N = obj.posed({self.name: float(v)})
                J = (obj.posed({self.name: float(v) + eps})[0] - obj.posed({self.name: float(v) - eps})[0]) / (2 * eps)
            self.pts.append(P)
            self.nrm.append(N)
            self.jac.append(J)
            self.trees.append(cKDTree(P))
        self.moving = np.linalg.norm(self.jac[0], axis=1) > 0 if len(self.jac) else None
        lever = max((float(np.linalg.norm(j, axis=1).max()) for j in self.jac), default=0.0)
        self.lever = lever if lever > 0 else 1.0
        self.radius = float(obj.radius)

    @property
    def articulated(self) -> bool:
        return self.name is not None

    def index(self, value: float) -> int:
        return int(np.argmin(np.abs(self.values - value)))

    def scores(self, loc: np.ndarray, cap_d: float = 0.008, stride: int = 1) -> np.ndarray:
        """Mean truncated distance of object-frame points to the model at every grid value."""
        out = np.full(len(self.values), np.inf)
        for g in range(0, len(self.values), stride):
            out[g] = np.mean(np.minimum(self.trees[g].query(loc, k=1, distance_upper_bound=cap_d)[0], cap_d))
        return out


def track_icp(src: np.ndarray, grid: ModelGrid, T0: np.ndarray, a0: float, *, iterations: int = 12,
              max_dist: float = 0.015, final_dist: float = 0.004, trim: float = 0.85, min_eig: float = 1e-3,
              floor=None, solids=(), rest: bool = False):
    """Joint pose + articulation ICP (point-to-plane): T (object_from_world, 4x4) and the state
    articulation value ``a`` with T @ src ~ the model posed at ``a``. Correspondences come from the
    nearest grid value and are moved to ``a`` by the samples' derivatives; degenerate directions
    (see :func:`_solve`) keep the prediction. ``floor``, ``solids``, ``rest``: see
    :func:`_floor_rows`, :func:`_solid_rows`. Returns (T, a, rmse, inlier fraction)."""
    T = T0.copy()
    a = float(a0)
    rmse, frac = np.inf, 0.0
    if len(src) < 6:
        return T, a, rmse, frac
    art = grid.articulated
    scale = np.array([1 / grid.radius] * 3 + [1.0] * 3 + ([1 / grid.lever] if art else []))
    for it in range(iterations):
        gi = grid.index(a)
        m = _matches(src, T, grid.trees[gi], _gate(it, iterations, max_dist, final_dist), trim)
        if m is None:
            break
        p, ok, i = m
        pp, q, n = p[ok], grid.pts[gi][i[ok]], grid.nrm[gi][i[ok]]
        c = pp.mean(0)
        r = np.einsum("ij,ij->i", pp - q, n)
        cols = [np.cross(pp - c, n), n]
        if art:
            nj = np.einsum("ij,ij->i", n, grid.jac[gi][i[ok]])
            r = r - nj * (a - grid.values[gi])
            cols.append(-nj[:, None])
        A, b = np.hstack(cols), r
        if floor is not None or solids:
            A, b = _constraints(A, b, T, grid.pts[gi][::6], c, floor, solids, rest)
        x = _solve(A, b, scale, min_eig)
        T = _apply(T, x, c)
        if art:
            a = float(np.clip(a + x[6], grid.lo, grid.hi))
        rmse, frac = float(np.sqrt(np.mean(r ** 2))), float(ok.mean())
        if np.abs(x).max() < 1e-6:
            break
    return T, a, rmse, frac


def _cube_rotations() -> np.ndarray:
    out = []
    for perm in ((0, 1, 2), (1, 2, 0), (2, 0, 1), (1, 0, 2), (0, 2, 1), (2, 1, 0)):
        for s in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1), (-1, 1, 1), (1, -1, 1), (1, 1, -1), (-1, -1, -1)):
            R = np.zeros((3, 3))
            for r, (c, sg) in enumerate(zip(perm, s)):
                R[r, c] = sg
            if np.linalg.det(R) > 0:
                out.append(R)
    return np.array(out)


def initial_pose(scan: np.ndarray, obj: DeclaredObject, up: np.ndarray, values: dict | None = None,
                 max_hypotheses: int = 3, view: View | None = None,
                 model: tuple[np.ndarray, np.ndarray] | None = None, floor=None,
                 solids=()) -> list[tuple[np.ndarray, float]]:
    """Distinct hypotheses [(world_from_object (4x4), score)] for the first frame's scan (object at
    articulation ``values``), best first: near-symmetric objects (a closed phone) keep several,
    decided later by how well each explains the whole sequence.

    Global search: rotations about the table normal x the 24 cube rotations, each refined by ICP;
    the best are refined again with the free-space term (``view``: a partial view cannot slide the
    model over the observed surface's edge). Score: mean truncated distance of the scan to the
    model + 1 cm x the fraction of the model's front-facing samples the sensor sees through.
    ``model``: (points, normals) to register instead of the declared object (a prop)."""
    model_pts, model_nrm = model if model is not None else obj.posed(values or {})
    tree = cKDTree(model_pts)
    src = scan[np.linspace(0, len(scan) - 1, min(len(scan), 400)).astype(int)]
    c_scan = src.mean(0)
    fs = np.linspace(0, len(model_pts) - 1, min(len(model_pts), 1500)).astype(int)
    fp, fn = model_pts[fs], model_nrm[fs]

    def score(T, pts):
        d, _ = tree.query(pts @ T[:3, :3].T + T[:3, 3], k=1)
        s = float(np.mean(np.minimum(d, 0.02)))
        if view is not None:
            s += 0.01 * free_space(view, fp, fn, np.linalg.inv(T))
        return s

    coarse = src[::2]
    cands = []
    for R0 in _cube_rotations():
        for yaw in np.radians(np.arange(0, 360, 30)):
            Ry = Rotation.from_rotvec(up * yaw).as_matrix()
            # object_from_world rotation guess
            R = (Ry @ R0).T
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = model_pts.mean(0) - R @ c_scan
            T, rmse, frac = icp(coarse, model_pts, model_nrm, T, tree=tree, iterations=12, max_dist=0.03,
                                final_dist=0.01, trim=0.8)
            cands.append((score(T, coarse), len(cands), T))
    cands.sort(key=lambda c: c[:2])
    refined = []
    for _, _, T in cands[:24]:
        T, rmse, frac = icp(src, model_pts, model_nrm, T, tree=tree, iterations=25, view=view, floor=floor,
                            solids=solids)
        s = score(T, src)
        # declared objects stand on their y = 0 base: among near-equal fits (symmetric shapes)
        # prefer the one whose +Y is closest to the table normal
        yw = np.linalg.inv(T)[:3, 1]
        s *= 1.0 + 0.25 * (1.0 - float(yw @ up)) / 2.0
        refined.append((s, len(refined), T))
    refined.sort(key=lambda c: c[:2])
    full = scan[np.linspace(0, len(scan) - 1, min(len(scan), 1500)).astype(int)]
    # the model's near-symmetries (a closed phone: its halves and ends swap) give equally good
    # alternatives of the best fits, which the search may miss: add them, the sequence decides
    syms = self_symmetries(model_pts)
    starts = []
    for s, _, T in refined:
        if s > 1.5 * refined[0][0] or len(starts) >= max_hypotheses:
            break
        starts.append(T)
    starts += [np.linalg.inv(np.linalg.inv(T) @ S) for T in starts[:1] for S in syms]
    out = []
    for T in starts:
        T, _, _ = icp(full, model_pts, model_nrm, T, tree=tree, iterations=40, max_dist=0.006, final_dist=0.003,
                      trim=0.85, view=view, floor=floor, solids=solids)
        P = np.linalg.inv(T)
        s = score(T, src) * (1.0 + 0.25 * (1.0 - float(P[:3, 1] @ up)) / 2.0)
        if all(_rot_deg(P, Q) > 20 or np.linalg.norm(P[:3, 3] - Q[:3, 3]) > 0.01 for Q, _ in out):
            out.append((P, s))
    out.sort(key=lambda o: o[1])
    return [o for o in out if o[1] <= 1.5 * out[0][1]][:max_hypotheses + len(syms)] if out else out


def self_symmetries(pts: np.ndarray, frac: float = 0.1) -> list[np.ndarray]:
    """Half-turns about the axes through the bounding-box centre (object frame, 4x4) that map the
    samples onto themselves except for a small part (< ``frac`` farther than 3 mm / 3 sample
    spacings): a closed phone's swapped halves and ends, a cup turned so its handle is behind."""
    tree = cKDTree(pts)
    spacing = float(np.median(tree.query(pts, k=2)[0][:, 1]))
    tol = max(0.003, 3.0 * spacing)
    c = (pts.min(0) + pts.max(0)) / 2
    out = []
    for ax in np.eye(3):
        S = np.eye(4)
        S[:3, :3] = Rotation.from_rotvec(np.pi * ax).as_matrix()
        S[:3, 3] = c - S[:3, :3] @ c
        d, _ = tree.query(pts @ S[:3, :3].T + S[:3, 3], k=1)
        if np.mean(d > tol) < frac:
            out.append(S)
    return out


def _rot_deg(A, B) -> float:
    R = A[:3, :3].T @ B[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


# -- fusion --------------------------------------------------------------------------------------
def fuse_state(cap, frames, poses, masks, obj: DeclaredObject, *, voxel: float = 0.002) -> tuple[np.ndarray, np.ndarray]:
    """TSDF fusion of ``frames`` (depth restricted to ``masks``) in the object frame; (V, 3), (F, 3)."""
    from hoconv import o3d as _o3d

    o3d = _o3d.full()
    L = 2.2 * obj.radius + 0.02
    res = int(np.ceil(L / voxel))
    centre = obj.rigid_pts.mean(0)
    vol = o3d.pipelines.integration.UniformTSDFVolume(length=res * voxel, resolution=res, sdf_trunc=4 * voxel,
                                                      color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
                                                      origin=(centre - res * voxel / 2).reshape(3, 1))
    intr = o3d.camera.PinholeCameraIntrinsic(cap.width, cap.height, cap.K[0, 0], cap.K[1, 1], cap.K[0, 2], cap.K[1, 2])
    inv_cam = np.linalg.inv(cap.camera_pose)
    for i in frames:
        d = cap.depth(i) * masks[i]
        if not (d > 0).any():
            continue
        color = o3d.geometry.Image(np.zeros((cap.height, cap.width, 3), np.uint8))
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            color, o3d.geometry.Image(np.ascontiguousarray(d, dtype=np.float32)), depth_scale=1.0, depth_trunc=10.0,
            convert_rgb_to_intensity=False)
        extr = inv_cam @ poses[i]          # camera_from_object
        vol.integrate(rgbd, intr, extr)
    mesh = vol.extract_triangle_mesh()
    return canonical_mesh(np.asarray(mesh.vertices), np.asarray(mesh.triangles))


def canonical_mesh(v: np.ndarray, f: np.ndarray, decimals: int = 5):
    """Order-independent mesh: rounded vertices sorted, faces renumbered and sorted."""
    if len(v) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    v = np.round(v, decimals)
    uniq, inv = np.unique(v, axis=0, return_inverse=True)
    f = inv.reshape(-1)[f]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    # rotate each face so its smallest index is first (keeps orientation), then sort
    r = np.argmin(f, axis=1)
    f = np.stack([f[np.arange(len(f)), (r + k) % 3] for k in range(3)], 1)
    f = np.unique(f, axis=0)
    return uniq, f


def canonical_glb(v: np.ndarray, f: np.ndarray) -> bytes:
    import trimesh
    m = trimesh.Trimesh(vertices=v.astype(np.float32), faces=f.astype(np.int64), process=False)
    return trimesh.exchange.gltf.export_glb(trimesh.Scene(m), include_normals=False)


def mask_from_points(cap, idx: np.ndarray) -> np.ndarray:
    m = np.zeros(cap.width * cap.height, bool)
    m[idx] = True
    return m.reshape(cap.height, cap.width)


def dilate(mask: np.ndarray, r: int) -> np.ndarray:
    return ndimage.binary_dilation(mask, iterations=r) if r > 0 else mask
