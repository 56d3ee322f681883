"""Stage 3: object geometry and pose.

* :func:`background_planes` -- the dominant planes of the first frame (table, wall, floor) by a
  seeded RANSAC; their points are background in every frame (the sensor does not move).
* :func:`object_points` -- a frame's object points: valid depth, off the background planes, not
  skin (dilated), not on the tracked hand model, not on the arm behind the wrist, near the
  object's last position.
* :class:`DeclaredObject` -- the object's declared description (parts, articulations, states;
  ``hoconv_plugins.objects``): surface samples of its rigid body and of each articulated part,
  which fix the package's object frame (the frame the artist's animation uses).
* :func:`icp` -- deterministic point-to-plane ICP (numpy + cKDTree, trimmed correspondences).
* :func:`initial_pose` -- global search (rotations about the table normal x the 24 cube
  rotations) + ICP of the first frame's scan onto the declared rigid body.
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


def off_planes(points: np.ndarray, planes, tol: float = 0.008) -> np.ndarray:
    keep = np.ones(len(points), bool)
    for n, d in planes:
        keep &= np.abs(points @ n + d) > tol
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

    def posed(self, values: dict) -> tuple[np.ndarray, np.ndarray]:
        """All object surface samples at articulation ``values``."""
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


def declared_object(object_id: str, n_points: int = 3000) -> DeclaredObject:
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
    return DeclaredObject(object_id, desc, [a.as_dict() for a in model.articulations], state_arts, rigid,
                          np.vstack(rn), parts, model, radius)


# -- ICP -----------------------------------------------------------------------------------------
def icp(src: np.ndarray, tgt: np.ndarray, tgt_nrm: np.ndarray, T0: np.ndarray, *, tree: cKDTree | None = None,
        iterations: int = 20, max_dist: float = 0.01, final_dist: float = 0.004, trim: float = 0.9):
    """Rigid T (4x4) with T @ src ~ tgt (point-to-plane). Returns (T, rmse, inlier fraction)."""
    tree = tree or cKDTree(tgt)
    T = T0.copy()
    rmse, frac = np.inf, 0.0
    if len(src) < 6:
        return T, rmse, frac
    for it in range(iterations):
        md = max_dist + (final_dist - max_dist) * min(it / max(iterations * 0.6, 1), 1.0)
        p = src @ T[:3, :3].T + T[:3, 3]
        d, i = tree.query(p, k=1, distance_upper_bound=md)
        ok = np.isfinite(d)
        if ok.sum() < 6:
            break
        if trim < 1.0:
            thr = np.quantile(d[ok], trim)
            ok &= d <= thr
        pp, q, n = p[ok], tgt[i[ok]], tgt_nrm[i[ok]]
        r = np.einsum("ij,ij->i", pp - q, n)
        A = np.hstack([np.cross(pp, n), n])
        x = np.linalg.lstsq(A.T @ A + 1e-9 * np.eye(6), -A.T @ r, rcond=None)[0]
        dT = np.eye(4)
        dT[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
        dT[:3, 3] = x[3:]
        T = dT @ T
        rmse, frac = float(np.sqrt(np.mean(r ** 2))), float(ok.mean())
        if np.abs(x).max() < 1e-6:
            break
    return T, rmse, frac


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
                 max_hypotheses: int = 3) -> list[tuple[np.ndarray, float]]:
    """Distinct hypotheses [(world_from_object (4x4), score)] for the first frame's scan (object at
    articulation ``values``), best first: near-symmetric objects (a closed phone) keep several,
    decided later by how well each explains the whole sequence."""
    model_pts, model_nrm = obj.posed(values or {})
    tree = cKDTree(model_pts)
    src = scan[np.linspace(0, len(scan) - 1, min(len(scan), 400)).astype(int)]
    c_scan = src.mean(0)
    best = (np.inf, None)
    cands = []
    for R0 in _cube_rotations():
        for yaw in np.radians(np.arange(0, 360, 20)):
            Ry = Rotation.from_rotvec(up * yaw).as_matrix()
            # object_from_world rotation guess
            R = (Ry @ R0).T
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = model_pts.mean(0) - R @ c_scan
            T, rmse, frac = icp(src, model_pts, model_nrm, T, tree=tree, iterations=15, max_dist=0.03,
                                final_dist=0.01, trim=0.8)
            p = src @ T[:3, :3].T + T[:3, 3]
            d, _ = tree.query(p, k=1)
            cands.append((float(np.mean(np.minimum(d, 0.02))), T))
    cands.sort(key=lambda c: c[0])
    refined = []
    for score, T in cands[:24]:
        T, rmse, frac = icp(src, model_pts, model_nrm, T, tree=tree, iterations=25)
        d, _ = tree.query(src @ T[:3, :3].T + T[:3, 3], k=1)
        s = float(np.mean(np.minimum(d, 0.02)))
        # declared objects stand on their y = 0 base: among near-equal fits (symmetric shapes)
        # prefer the one whose +Y is closest to the table normal
        yw = np.linalg.inv(T)[:3, 1]
        s *= 1.0 + 0.25 * (1.0 - float(yw @ up)) / 2.0
        refined.append((s, T))
    refined.sort(key=lambda c: c[0])
    full = scan[np.linspace(0, len(scan) - 1, min(len(scan), 1500)).astype(int)]
    out = []
    for s, T in refined:
        if s > 1.5 * refined[0][0] or len(out) >= max_hypotheses:
            break
        T, _, _ = icp(full, model_pts, model_nrm, T, tree=tree, iterations=80, max_dist=0.006, final_dist=0.003, trim=0.85)
        P = np.linalg.inv(T)
        if all(_rot_deg(P, Q) > 20 or np.linalg.norm(P[:3, 3] - Q[:3, 3]) > 0.01 for Q, _ in out):
            out.append((P, s))
    return out


def _rot_deg(A, B) -> float:
    R = A[:3, :3].T @ B[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


# -- fusion --------------------------------------------------------------------------------------
def fuse_state(cap, frames, poses, masks, obj: DeclaredObject, *, voxel: float = 0.002) -> tuple[np.ndarray, np.ndarray]:
    """TSDF fusion of ``frames`` (depth restricted to ``masks``) in the object frame; (V, 3), (F, 3)."""
    import open3d as o3d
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
