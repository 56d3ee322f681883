"""Geometry shared by the rig builder and the user-rig loader: joint frames, DOF axes and limits,
ray casting onto a triangle mesh, and the mesh checks a bundled rig must pass.

Conventions (hoconv/hand.py): rig space has the wrist at the origin, the fingers along -Z and the
back of the hand along +Y. A joint frame has -Z along its bone (towards the fingertip) and +Y
dorsal; X = Y x Z. Positive flexion curls a finger towards the palm; positive abduction spreads
it (index and middle towards the thumb, ring and little towards the little-finger side, the thumb
away from the palm, palmar abduction). For a mirrored (left) rig the same angles give the mirrored
pose, which is what :func:`dof_axes` yields for either side.
"""
from __future__ import annotations

import numpy as np

from hoconv.hand import FINGERS, JOINT_INDEX, JOINTS, PARENTS, Dof, dof_layout

#: (lower, upper) limits in degrees for every DOF of :func:`hoconv.hand.dof_layout`, by
#: (finger, joint part, kind). Ranges after standard clinical active ranges of motion
#: (American Academy of Orthopaedic Surgeons), measured from the flat bind pose.
LIMITS_DEG: dict[tuple[str, str, str], tuple[float, float]] = {
    ("thumb", "metacarpal", "flex"): (-20.0, 50.0),    # CMC flexion across the palm / extension
    ("thumb", "metacarpal", "abduct"): (-15.0, 45.0),  # CMC palmar abduction / adduction
    ("thumb", "proximal", "flex"): (-10.0, 60.0),      # MCP
    ("thumb", "distal", "flex"): (-15.0, 80.0),        # IP
    ("index", "proximal", "flex"): (-20.0, 90.0),
    ("index", "proximal", "abduct"): (-15.0, 20.0),
    ("index", "intermediate", "flex"): (0.0, 105.0),
    ("index", "distal", "flex"): (0.0, 80.0),
    ("middle", "proximal", "flex"): (-20.0, 90.0),
    ("middle", "proximal", "abduct"): (-15.0, 15.0),
    ("middle", "intermediate", "flex"): (0.0, 105.0),
    ("middle", "distal", "flex"): (0.0, 80.0),
    ("ring", "proximal", "flex"): (-20.0, 90.0),
    ("ring", "proximal", "abduct"): (-15.0, 15.0),
    ("ring", "intermediate", "flex"): (0.0, 105.0),
    ("ring", "distal", "flex"): (0.0, 80.0),
    ("little", "proximal", "flex"): (-25.0, 95.0),
    ("little", "proximal", "abduct"): (-15.0, 20.0),
    ("little", "intermediate", "flex"): (0.0, 105.0),
    ("little", "distal", "flex"): (0.0, 85.0),
}

#: bones that carry skin weight: every joint except the palm and the five tips
WEIGHTED_JOINTS: tuple[str, ...] = tuple(j for j in JOINTS if j != "palm" and not j.endswith("_tip"))

#: angle (degrees) by which the thumb's dorsal (nail) direction is rolled from the back of the
#: hand towards the thumb side in a flat hand
THUMB_ROLL_DEG = 55.0


def unit(v, axis: int = -1) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.where(n > 1e-300, n, 1.0)


def frame(bone_dir, dorsal_ref) -> np.ndarray:
    """(3, 3) rotation whose columns are X, Y, Z: -Z along ``bone_dir``, Y = ``dorsal_ref`` made
    perpendicular to the bone, X = Y x Z."""
    z = -unit(bone_dir)
    y = unit(np.asarray(dorsal_ref, dtype=np.float64) - np.dot(dorsal_ref, z) * z)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def thumb_dorsal(bone_dir, hand_dorsal, radial) -> np.ndarray:
    """The thumb's dorsal (nail) direction: the back-of-hand normal rolled towards the thumb side
    (``radial``) by :data:`THUMB_ROLL_DEG`, made perpendicular to the thumb bone."""
    a = np.radians(THUMB_ROLL_DEG)
    ref = np.cos(a) * unit(hand_dorsal) + np.sin(a) * unit(radial)
    d = unit(bone_dir)
    return unit(ref - np.dot(ref, d) * d)


def radial_dir(side: str) -> np.ndarray:
    """Rig-space direction towards the thumb side: -X on a right hand, +X on a left hand."""
    return np.array([-1.0 if side == "right" else 1.0, 0.0, 0.0])


def _joint_part(joint: str) -> tuple[str, str]:
    finger, part = joint.split("_", 1)
    return finger, part


def dof_axes(world_rot: np.ndarray, side: str, world_pos: np.ndarray | None = None,
             palm_normal=(0.0, 1.0, 0.0)) -> list[tuple[float, float, float]]:
    """Axes (in each joint's rest frame) of the 20 DOFs of :func:`hoconv.hand.dof_layout`.

    ``world_rot (26, 3, 3)``: rest joint rotations in rig space. Flexion: about ``n x d`` (``d``
    the bone direction, ``n`` the joint's dorsal axis), which turns the bone towards the palm.
    Abduction: about the dorsal axis of the joint (fingers: the palm normal made perpendicular to
    the bone, as the joint's Y axis is), with the sign that spreads the finger.
    """
    radial = radial_dir(side)
    out = []
    for joint, kind in dof_layout():
        r = world_rot[JOINT_INDEX[joint]]
        d = -r[:, 2]
        n = r[:, 1]
        if kind == "flex":
            a = np.cross(n, d)
        else:
            finger = joint.split("_")[0]
            a = n.copy()
            moves = np.cross(a, d)  # where the tip goes for a positive angle
            if finger == "thumb":
                want = -np.asarray(palm_normal, dtype=np.float64)  # palmar abduction
            elif finger in ("index", "middle"):
                want = radial
            else:
                want = -radial
            if np.dot(moves, want) < 0:
                a = -a
        local = r.T @ unit(a)
        local = np.where(np.abs(local) < 1e-12, 0.0, local)
        out.append(tuple(float(x) for x in local))
    return out


def default_dofs(world_rot: np.ndarray, side: str) -> tuple[Dof, ...]:
    """The 20 DOFs with geometric axes (:func:`dof_axes`) and :data:`LIMITS_DEG`."""
    axes = dof_axes(world_rot, side)
    dofs = []
    for (joint, kind), axis in zip(dof_layout(), axes):
        finger, part = _joint_part(joint)
        lo, hi = LIMITS_DEG[(finger, part, kind)]
        dofs.append(Dof(joint, kind, axis, float(np.radians(lo)), float(np.radians(hi))))
    return tuple(dofs)


def local_from_world(world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translations (26, 3), rotation matrices (26, 3, 3)) local to each parent, from world
    transforms (26, 4, 4)."""
    t = np.zeros((26, 3))
    r = np.zeros((26, 3, 3))
    for j, p in enumerate(PARENTS):
        if p < 0:
            t[j] = world[j, :3, 3]
            r[j] = world[j, :3, :3]
        else:
            rp = world[p, :3, :3]
            t[j] = rp.T @ (world[j, :3, 3] - world[p, :3, 3])
            r[j] = rp.T @ world[j, :3, :3]
    return t, r


# ---------------------------------------------------------------------------------------------
# ray casting (Moller-Trumbore, vectorised over triangles)
# ---------------------------------------------------------------------------------------------
def raycast(vertices, faces, origin, direction, max_dist: float = np.inf):
    """First hit of the ray ``origin + t * direction`` (t > 0) with the triangle mesh.

    Returns (point (3,), face index, t) or None when the ray misses."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    o = np.asarray(origin, dtype=np.float64)
    d = unit(direction)
    v0, v1, v2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-20
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - v0
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    w = (q @ d) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    eps = 1e-9
    hit = ok & (u >= -eps) & (w >= -eps) & (u + w <= 1 + eps) & (t > 1e-9) & (t <= max_dist)
    if not hit.any():
        return None
    idx = np.flatnonzero(hit)
    k = idx[np.argmin(t[idx])]
    return o + t[k] * d, int(k), float(t[k])


def face_normals(vertices, faces) -> np.ndarray:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return unit(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]))




def surface_normal_at(vertices, faces, face: int, point) -> np.ndarray:
    """Smooth (barycentric vertex-normal) outward normal at ``point`` on triangle ``face``."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = np.asarray(faces, dtype=np.int64)[face]
    a, b, c = v[tri]
    m = np.stack([b - a, c - a], axis=1)
    uv, *_ = np.linalg.lstsq(m, np.asarray(point) - a, rcond=None)
    bary = np.array([1.0 - uv.sum(), uv[0], uv[1]])
    # vertex normals of the three corners, from the faces around each corner only
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    corner = []
    for vi in tri:
        around = np.any(f == vi, axis=1)
        corner.append(unit(fn[around].sum(axis=0)))
    return unit(bary @ np.array(corner))


def point_triangle_distance(points, vertices, faces) -> np.ndarray:
    """(P,) unsigned distance of each point to the mesh (exact, brute force over triangles)."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False)
    _, dist, _ = trimesh.proximity.closest_point(mesh, np.atleast_2d(points))
    return dist


def mesh_report(vertices, faces) -> dict:
    """Topology facts of a closed skin: watertight, winding consistent, components, Euler
    characteristic, volume, smallest triangle area."""
    import trimesh

    m = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False)
    edges = m.edges_unique
    return {
        "vertices": int(len(m.vertices)), "faces": int(len(m.faces)),
        "watertight": bool(m.is_watertight), "winding_consistent": bool(m.is_winding_consistent),
        "components": int(len(trimesh.graph.connected_components(m.face_adjacency, nodes=np.arange(len(m.faces))))),
        "euler": int(len(m.vertices) - len(edges) + len(m.faces)),
        "volume": float(m.volume), "min_area": float(m.area_faces.min()),
    }


__all__ = ["LIMITS_DEG", "WEIGHTED_JOINTS", "frame", "thumb_dorsal", "radial_dir", "dof_axes",
           "default_dofs", "local_from_world", "raycast", "face_normals",
           "surface_normal_at", "point_triangle_distance", "mesh_report", "unit", "FINGERS"]
