"""The demonstrator: the tracking hand model of the person who performs the demonstrations.

A right hand in the 26-joint OpenXR contract of :mod:`hoconv.hand` (same joint names, parents,
frame conventions and 20-DOF finger layout, packaged as a :class:`hoconv.hand.HandRig`), with one
rigid watertight surface per segment as the paper's tracker uses: the palm (convex hull of
rounded knuckle/wrist blobs) and three capsules per finger (thumb: metacarpal, proximal, distal;
fingers: proximal, intermediate, distal). A forearm and a sleeve are rendered too (a real sensor
sees the arm) but are not part of the tracking model.

Anatomy (deliberately unlike the rigs in ``rigs/``, ~19 cm "adult" and ~15.5 cm "small"): hand
length (wrist to middle tip) 18.0 cm, a wide palm (index-little knuckle distance 6.2 cm, palm
10.2 cm long) and short fingers (middle finger 8.0 cm from the knuckle).

DOF conventions (all local to the joint's rest frame, OpenXR: -Z along the bone, +Y back of hand):
``flex`` is a rotation about -X (positive curls towards the palm), ``abduct`` about +Y (positive
moves the finger towards the thumb side; for the thumb: away from the palm, "radial abduction").

Fingertips: each ``*_tip`` joint sits on the skin of the finger pad near the end of the distal
segment, where the pad meets the tip (55 degrees from the bone axis towards the palm): the point
that touches a key or a surface. ``tip_normals`` are the outward skin normals there.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import trimesh

from hoconv import so3
from hoconv.hand import FINGERS, JOINT_INDEX, JOINTS, PARENTS, Dof, HandRig, dof_layout, finger_chain

SKIN_ALBEDO = (0.78, 0.52, 0.40)      # linear RGB of a light skin tone (sRGB ~ 229, 190, 169)
SLEEVE_ALBEDO = (0.05, 0.07, 0.16)    # a dark blue sleeve
TIP_ANGLE = np.radians(55.0)
FLAT_Y = 0.88                         # segment cross-sections are 12 % flatter than wide

# finger: MCP (x, z), segment lengths (proximal, intermediate, distal to the end), radii
_FINGERS = {
    "index": ((-0.0310, -0.0965), (0.0375, 0.0215, 0.0185), (0.0098, 0.0086, 0.0077)),
    "middle": ((-0.0100, -0.1020), (0.0385, 0.0235, 0.0190), (0.0100, 0.0088, 0.0078)),
    "ring": ((0.0110, -0.0985), (0.0370, 0.0225, 0.0185), (0.0094, 0.0083, 0.0074)),
    "little": ((0.0300, -0.0885), (0.0295, 0.0175, 0.0165), (0.0082, 0.0073, 0.0066)),
}
_METACARPAL_BASE = {"index": (-0.0150, -0.012), "middle": (-0.0050, -0.014), "ring": (0.0070, -0.013),
                    "little": (0.0170, -0.012)}
_THUMB_CMC = (-0.0235, -0.0090, -0.0270)
_THUMB_DIR = (-0.60, -0.30, -0.74)
_THUMB_LEN = (0.0430, 0.0310, 0.0270)
_THUMB_RAD = (0.0130, 0.0104, 0.0094)

_LIMITS = {  # (flex lo, hi), (abduct lo, hi), outer1, outer2
    "thumb": ((-0.5, 1.0), (-0.7, 0.9), (-0.3, 1.1), (-0.35, 1.4)),
    "finger": ((-0.35, 1.6), (-0.35, 0.35), (0.0, 1.9), (0.0, 1.4)),
}


@dataclass(frozen=True)
class Demonstrator:
    """Tracking hand model: ``rig`` (26-joint skeleton + DOFs; its skin is the segments, each
    vertex bound rigidly to one joint), per-vertex ``vertex_joint (V,)`` into :data:`JOINTS` and
    rest-pose ``vertices (V, 3)`` in rig space, ``faces (F, 3)``; ``segment_of_face (F,)`` names
    the segment (index into ``segments``) each face belongs to; ``extra_*`` the forearm/sleeve."""

    rig: HandRig
    segments: tuple[str, ...]
    segment_joint: tuple[int, ...]
    vertices: np.ndarray
    faces: np.ndarray
    vertex_joint: np.ndarray
    segment_of_face: np.ndarray
    segment_vertex_ranges: tuple[tuple[int, int], ...]
    extra_vertices: np.ndarray
    extra_faces: np.ndarray
    extra_albedo: np.ndarray  # (F_extra, 3)
    segment_radius: dict

    @property
    def joint_names(self):
        return JOINTS

    def pose(self, wrist, angles) -> np.ndarray:
        """(26, 4, 4) joint world transforms for wrist world transform (4, 4) and angles (20,)."""
        return self.rig.world(np.asarray(wrist)[None], self.rig.local_rotations(np.asarray(angles)[None]))[0]

    def surface(self, joint_world) -> tuple[np.ndarray, np.ndarray]:
        """(hand vertices (V, 3), forearm/sleeve vertices (V', 3)) in world for joint transforms."""
        inv = self.rig.inverse_binds()
        m = joint_world @ inv  # (26, 4, 4) rig space -> world, per joint
        mv = m[self.vertex_joint]
        v = np.einsum("vij,vj->vi", mv[:, :3, :3], self.vertices) + mv[:, :3, 3]
        w = m[JOINT_INDEX["wrist"]]
        e = self.extra_vertices @ w[:3, :3].T + w[:3, 3]
        return v, e

    def segment_vertices(self, hand_vertices, segment: str) -> np.ndarray:
        a, b = self.segment_vertex_ranges[self.segments.index(segment)]
        return hand_vertices[a:b]

    def anatomy(self) -> dict:
        return self.rig.anatomy()

    def description(self) -> dict:
        """JSON-ready tracking model: skeleton, DOFs with limits, segment radii (metres)."""
        return {
            "name": self.rig.name, "side": self.rig.side, "joints": list(JOINTS),
            "parents": list(PARENTS),
            "rest_translations": np.round(self.rig.rest_translations, 7).tolist(),
            "rest_rotations": np.round(self.rig.rest_rotations, 7).tolist(),
            "dofs": [{"joint": d.joint, "kind": d.kind, "axis": list(d.axis), "lower": d.lower,
                      "upper": d.upper} for d in self.rig.dofs],
            "segments": [{"name": s, "joint": JOINTS[j], "radius": self.segment_radius.get(s)}
                         for s, j in zip(self.segments, self.segment_joint)],
            "anatomy": self.rig.anatomy(),
            "tip_normals": np.round(self.rig.tip_normals, 6).tolist(),
        }


def _frame(z_axis, y_hint) -> np.ndarray:
    """3x3 rotation whose -Z column is along ``z_axis`` (bone direction) and +Y near ``y_hint``."""
    z = -np.asarray(z_axis, dtype=np.float64)
    z /= np.linalg.norm(z)
    y = np.asarray(y_hint, dtype=np.float64) - np.dot(y_hint, z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def _capsule(length, radius) -> trimesh.Trimesh:
    """Capsule along -Z with sphere centres at z = 0 and z = -length, flattened in y."""
    m = trimesh.creation.capsule(height=max(length, 1e-4), radius=radius, count=[14, 10])
    m.apply_translation(-0.5 * (m.bounds[0] + m.bounds[1]))
    m.apply_translation((0, 0, -length / 2))
    m.vertices[:, 1] *= FLAT_Y
    return m


@lru_cache(maxsize=1)
def demonstrator() -> Demonstrator:
    """The demonstrator's hand (built once)."""
    rot_w = {j: np.eye(3) for j in JOINTS}          # rest world rotations (rig space)
    pos_w = {"wrist": np.zeros(3), "palm": np.array([-0.005, 0.0, -0.051])}
    seg_meshes: list[tuple[str, str, trimesh.Trimesh]] = []  # (segment, joint, mesh in joint frame)
    radius = {}

    def tip_offset(length, r):
        return np.array([0.0, -FLAT_Y * r * np.sin(TIP_ANGLE), -(length - r) - r * np.cos(TIP_ANGLE)])

    tip_normals = []
    # thumb
    R = _frame(_THUMB_DIR, (-0.55, 0.75, 0.1))
    p = np.array(_THUMB_CMC, dtype=np.float64)
    chain = finger_chain("thumb")
    for k, j in enumerate(chain[:3]):
        pos_w[j] = p.copy()
        rot_w[j] = R
        L, r = _THUMB_LEN[k], _THUMB_RAD[k]
        if k < 2:
            seg_meshes.append((j, j, _capsule(L, r)))
            p = p + R @ np.array([0, 0, -L])
        else:
            seg_meshes.append((j, j, _capsule(L - r, r)))
            pos_w[chain[3]] = p + R @ tip_offset(L, r)
            rot_w[chain[3]] = R
            n = np.array([0.0, -np.sin(TIP_ANGLE) / FLAT_Y, -np.cos(TIP_ANGLE)])
            tip_normals.append(R @ (n / np.linalg.norm(n)))
        radius[j] = r
    # fingers
    for f in FINGERS[1:]:
        (x, z), lens, rads = _FINGERS[f]
        mx, mz = _METACARPAL_BASE[f]
        chain = finger_chain(f)
        pos_w[chain[0]] = np.array([mx, 0.0, mz])
        p = np.array([x, 0.0, z])
        for k, j in enumerate(chain[1:4]):
            pos_w[j] = p.copy()
            L, r = lens[k], rads[k]
            if k < 2:
                seg_meshes.append((j, j, _capsule(L, r)))
                p = p + np.array([0, 0, -L])
            else:
                seg_meshes.append((j, j, _capsule(L - r, r)))
                pos_w[chain[4]] = p + tip_offset(L, r)
                n = np.array([0.0, -np.sin(TIP_ANGLE) / FLAT_Y, -np.cos(TIP_ANGLE)])
                tip_normals.append(n / np.linalg.norm(n))
            radius[j] = r
    # palm: convex hull of blobs at the knuckles, metacarpal bases and wrist
    blobs = []
    for f in FINGERS[1:]:
        (x, z), _, rads = _FINGERS[f]
        blobs.append(((x, 0.0, z + 0.004), rads[0] * 1.08))
        mx, mz = _METACARPAL_BASE[f]
    blobs += [((-0.024, 0.0, -0.050), 0.0125), ((0.026, 0.0, -0.052), 0.0120),
              ((-0.019, 0.0, -0.004), 0.0130), ((0.017, 0.0, -0.004), 0.0125),
              ((0.000, 0.001, -0.050), 0.0135)]
    sphere = trimesh.creation.icosphere(2, 1.0)
    pts = np.vstack([np.asarray(c) + r * sphere.vertices * (1, FLAT_Y * 0.95, 1) for c, r in blobs])
    palm = trimesh.convex.convex_hull(pts)
    palm.apply_translation(-pos_w["palm"])
    seg_meshes.insert(0, ("palm", "palm", palm))

    # local rest transforms
    rest_t = np.zeros((26, 3))
    rest_q = np.tile(so3.identity(), (26, 1))
    for j, name in enumerate(JOINTS):
        par = PARENTS[j]
        if par < 0:
            rest_t[j] = pos_w[name]
            rest_q[j] = so3.from_matrix(rot_w[name])
            continue
        pn = JOINTS[par]
        Rp = rot_w[pn]
        rest_t[j] = Rp.T @ (pos_w[name] - pos_w[pn])
        rest_q[j] = so3.from_matrix(Rp.T @ rot_w[name])

    dofs = []
    for (joint, kind) in dof_layout():
        finger = joint.split("_")[0]
        lim = _LIMITS["thumb" if finger == "thumb" else "finger"]
        chain = finger_chain(finger)
        root = chain[0] if finger == "thumb" else chain[1]
        if kind == "abduct":
            lo, hi = lim[1]
            axis = (0.0, 1.0, 0.0)
        else:
            pos = 0 if joint == root else (2 if joint == (chain[1] if finger == "thumb" else chain[2]) else 3)
            lo, hi = lim[pos]
            axis = (-1.0, 0.0, 0.0)
        dofs.append(Dof(joint, kind, axis, lo, hi))

    # bind-pose vertices in rig space, rigidly bound to the segment's joint
    verts, faces, vjoint, fseg, ranges = [], [], [], [], []
    names, sjoint = [], []
    off = 0
    for s, (seg, joint, mesh) in enumerate(seg_meshes):
        R, t = rot_w[joint], pos_w[joint]
        v = np.asarray(mesh.vertices) @ R.T + t
        verts.append(v)
        faces.append(np.asarray(mesh.faces) + off)
        vjoint.append(np.full(len(v), JOINT_INDEX[joint]))
        fseg.append(np.full(len(mesh.faces), s))
        ranges.append((off, off + len(v)))
        names.append(seg)
        sjoint.append(JOINT_INDEX[joint])
        off += len(v)
    V = np.vstack(verts)
    F = np.vstack(faces)
    vj = np.concatenate(vjoint)
    sj = np.zeros((len(V), 4), dtype=np.int64)
    sj[:, 0] = vj
    sw = np.zeros((len(V), 4))
    sw[:, 0] = 1.0
    rig = HandRig("demonstrator", "right", rest_t, rest_q, tuple(dofs), V, F, sj, sw, np.array(tip_normals),
                  description="structured-light demonstrator (tracking hand model), 18.0 cm")

    # forearm (skin) and sleeve, in wrist space (+Z is towards the elbow)
    arm = _capsule(0.07, 0.024)
    arm.apply_transform(so3.compose(np.array([0.0, 0.0, 0.07]), so3.identity()))
    arm.vertices[:, 0] *= 1.15
    sleeve = _capsule(0.30, 0.036)
    sleeve.apply_transform(so3.compose(np.array([0.0, 0.0, 0.36]), so3.identity()))
    ev = np.vstack([arm.vertices, sleeve.vertices])
    ef = np.vstack([arm.faces, sleeve.faces + len(arm.vertices)])
    ea = np.vstack([np.tile(SKIN_ALBEDO, (len(arm.faces), 1)), np.tile(SLEEVE_ALBEDO, (len(sleeve.faces), 1))])
    return Demonstrator(rig, tuple(names), tuple(sjoint), V, F, vj, np.concatenate(fseg), tuple(ranges),
                        ev, ef, ea, radius)


# ---------------------------------------------------------------------------------------------
# inverse kinematics of one finger
# ---------------------------------------------------------------------------------------------
def finger_dofs(finger: str) -> list[int]:
    """Indices of the finger's 4 DOFs in the 20-vector."""
    i = FINGERS.index(finger)
    return [4 * i, 4 * i + 1, 4 * i + 2, 4 * i + 3]


def _rot(axis, angle) -> np.ndarray:
    x, y, z = axis
    c, s, C = np.cos(angle), np.sin(angle), 1.0 - np.cos(angle)
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


class FingerChain:
    """Fast forward kinematics of one finger's DOF joints and tip for a fixed wrist."""

    def __init__(self, hand: "Demonstrator", wrist, finger: str):
        rig = hand.rig
        chain = finger_chain(finger)
        dof_joints = chain[:3] if finger == "thumb" else chain[1:4]
        base = np.asarray(wrist, dtype=np.float64)
        if finger != "thumb":
            m = chain[0]
            base = base @ so3.compose(rig.rest_translations[JOINT_INDEX[m]], rig.rest_rotations[JOINT_INDEX[m]])
        self.base = base
        self.rest = [so3.compose(rig.rest_translations[JOINT_INDEX[j]], rig.rest_rotations[JOINT_INDEX[j]])
                     for j in dof_joints]
        self.tip_t = rig.rest_translations[JOINT_INDEX[chain[-1]]]
        self.tip_r = so3.to_matrix(rig.rest_rotations[JOINT_INDEX[chain[-1]]])
        self.axes = [rig.dofs[k].axis for k in finger_dofs(finger)]
        rest_w = rig.rest_world()
        tipj = JOINT_INDEX[chain[-1]]
        self.n_local = rest_w[tipj, :3, :3].T @ rig.tip_normals[FINGERS.index(finger)]

    def frames(self, x) -> list[np.ndarray]:
        """World transforms (4, 4) of the finger's three DOF joints for its 4 angles ``x``."""
        m = self.base.copy()
        rots = [_rot(self.axes[0], x[0]) @ _rot(self.axes[1], x[1]), _rot(self.axes[2], x[2]),
                _rot(self.axes[3], x[3])]
        out = []
        for rest, r in zip(self.rest, rots):
            loc = rest.copy()
            loc[:3, :3] = rest[:3, :3] @ r
            m = m @ loc
            out.append(m)
        return out

    def tip(self, x) -> tuple[np.ndarray, np.ndarray]:
        """(tip position (3,), tip skin normal (3,)) in world for the finger's 4 angles ``x``."""
        return self.tip_of(self.frames(x)[-1])

    def tip_of(self, m) -> tuple[np.ndarray, np.ndarray]:
        """(tip position, tip skin normal) for the last DOF joint's world transform ``m``."""
        return m[:3, :3] @ self.tip_t + m[:3, 3], m[:3, :3] @ self.tip_r @ self.n_local


def solve_finger(hand: Demonstrator, wrist, angles, finger: str, target, normal=None, *,
                 normal_weight: float = 0.004, prior_weight: float = 0.002):
    """Angles (20,) with ``finger``'s 4 DOFs changed so its tip joint reaches ``target (3,)``
    (world); if ``normal (3,)`` is given the tip's skin normal is turned against it (pressing).
    Returns (angles, residual distance in metres)."""
    from scipy.optimize import least_squares

    angles = np.array(angles, dtype=np.float64)
    idx = finger_dofs(finger)
    rig = hand.rig
    chain = FingerChain(hand, wrist, finger)
    lo = np.array([rig.dofs[k].lower for k in idx])
    hi = np.array([rig.dofs[k].upper for k in idx])
    x0 = np.clip(angles[idx], lo + 1e-6, hi - 1e-6)
    target = np.asarray(target, dtype=np.float64)

    def res(x):
        p, n = chain.tip(x)
        r = [p - target]
        if normal is not None:
            r.append(normal_weight * (n + np.asarray(normal)))
        r.append(prior_weight * (x - x0))
        return np.concatenate(r)

    sol = least_squares(res, x0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=300)
    angles[idx] = sol.x
    return angles, float(np.linalg.norm(chain.tip(sol.x)[0] - target))
