"""Hand skeleton contract (DESIGN.md section 7) and the hand data types.

The 26 OpenXR hand joints in lower snake case, their parents, and the paper's 26-DOF
parameterisation: wrist 6 (translation + rotation) + 4 per finger (2 at the finger's root joint,
flexion + abduction; 1 at each of the two outer joints, flexion).

Joint frames follow OpenXR: -Z points along the bone towards the fingertip, +Y out of the back of
the hand; +X completes a right-handed frame (towards the little finger on a right hand, towards the
thumb on a left hand). The left hand is the right hand mirrored by x -> -x.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import so3

FINGERS = ("thumb", "index", "middle", "ring", "little")

JOINTS: tuple[str, ...] = (
    "palm", "wrist",
    "thumb_metacarpal", "thumb_proximal", "thumb_distal", "thumb_tip",
    *(f"{f}_{p}" for f in FINGERS[1:] for p in ("metacarpal", "proximal", "intermediate", "distal", "tip")),
)
assert len(JOINTS) == 26

JOINT_INDEX = {name: i for i, name in enumerate(JOINTS)}


def _parent(name: str) -> str | None:
    if name == "wrist":
        return None
    if name == "palm":
        return "wrist"
    finger, part = name.split("_", 1)
    chain = ("metacarpal", "proximal", "distal", "tip") if finger == "thumb" else (
        "metacarpal", "proximal", "intermediate", "distal", "tip")
    i = chain.index(part)
    return "wrist" if i == 0 else f"{finger}_{chain[i - 1]}"


PARENTS: tuple[int, ...] = tuple(-1 if _parent(n) is None else JOINT_INDEX[_parent(n)] for n in JOINTS)

#: joints in an order where every parent comes before its children
TOPO_ORDER: tuple[int, ...] = tuple(sorted(range(26), key=lambda j: (JOINTS[j] != "wrist", j)))


def finger_chain(finger: str) -> list[str]:
    """Joint names of one finger from its root to its tip."""
    parts = ("metacarpal", "proximal", "distal", "tip") if finger == "thumb" else (
        "metacarpal", "proximal", "intermediate", "distal", "tip")
    return [f"{finger}_{p}" for p in parts]


def tip_joint(finger: str) -> str:
    return f"{finger}_tip"


def node_name(side: str, joint: str) -> str:
    """Output node name of a joint, e.g. ``right_index_tip``."""
    return f"{side}_{joint}"


def dof_layout() -> list[tuple[str, str]]:
    """The 20 finger DOFs as (joint, kind) with kind 'flex' or 'abduct', in pose-vector order.

    Each finger: root joint (thumb: metacarpal, others: proximal) flex + abduct, then the two outer
    joints flex. The full 26-vector is [tx, ty, tz, rx, ry, rz (rotation vector)] + these 20.
    """
    out = []
    for f in FINGERS:
        chain = finger_chain(f)
        root, a, b = (chain[0], chain[1], chain[2]) if f == "thumb" else (chain[1], chain[2], chain[3])
        out += [(root, "flex"), (root, "abduct"), (a, "flex"), (b, "flex")]
    return out


@dataclass(frozen=True)
class Dof:
    """One rotational degree of freedom: ``angle`` radians about ``axis`` in the joint's rest frame."""

    joint: str
    kind: str  # "flex" | "abduct"
    axis: tuple[float, float, float]
    lower: float
    upper: float

    @property
    def name(self) -> str:
        return f"{self.joint}.{self.kind}"


def _ro(a, dtype=np.float64) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class HandRig:
    """A skinned hand: skeleton in the 26-joint contract, DOFs with limits, skin mesh.

    Arrays: ``rest_translations (26, 3)`` and ``rest_rotations (26, 4)`` local to the parent,
    ``vertices (V, 3)`` bind pose in rig space (wrist at the origin), ``faces (F, 3)``,
    ``skin_joints (V, 4)`` joint indices into :data:`JOINTS`, ``skin_weights (V, 4)`` summing to 1.
    ``tip_normals (5, 3)``: outward skin normal at each fingertip pad, rig space.
    """

    name: str
    side: str
    rest_translations: np.ndarray
    rest_rotations: np.ndarray
    dofs: tuple[Dof, ...]
    vertices: np.ndarray
    faces: np.ndarray
    skin_joints: np.ndarray
    skin_weights: np.ndarray
    tip_normals: np.ndarray
    description: str = ""
    file: str = ""
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        for name in ("rest_translations", "rest_rotations", "vertices", "skin_weights", "tip_normals"):
            object.__setattr__(self, name, _ro(getattr(self, name)))
        for name in ("faces", "skin_joints"):
            object.__setattr__(self, name, _ro(getattr(self, name), np.int64))
        if self.side not in ("right", "left"):
            raise ValueError(f"rig {self.name}: side must be 'right' or 'left', not {self.side!r}")

    # -- kinematics -----------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return JOINTS

    @property
    def node_names(self) -> list[str]:
        return [node_name(self.side, j) for j in JOINTS]

    def rest_local(self) -> np.ndarray:
        """(26, 4, 4) rest local transforms."""
        return so3.compose(self.rest_translations, self.rest_rotations)

    def rest_world(self) -> np.ndarray:
        """(26, 4, 4) bind-pose joint transforms in rig space."""
        w = JOINT_INDEX["wrist"]
        wrist = so3.compose(self.rest_translations[w], self.rest_rotations[w])
        return forward_kinematics(wrist, self.rest_rotations[None], self.rest_translations)[0]

    def inverse_binds(self) -> np.ndarray:
        """(26, 4, 4) inverse bind matrices (rig space -> joint space): the rigid inverse
        ``[R^T, -R^T t]`` written out element by element (a general matrix inverse differs in
        the last bits between numpy/LAPACK builds, and golden files hold these bytes)."""
        w = self.rest_world()
        rt = np.swapaxes(w[:, :3, :3], 1, 2)
        t = w[:, :3, 3]
        out = np.zeros_like(w)
        out[:, :3, :3] = rt
        out[:, :3, 3] = -(rt[:, :, 0] * t[:, 0, None] + rt[:, :, 1] * t[:, 1, None] + rt[:, :, 2] * t[:, 2, None])
        out[:, 3, 3] = 1.0
        return out

    def dof_index(self) -> dict[str, int]:
        return {d.name: i for i, d in enumerate(self.dofs)}

    def local_rotations(self, angles) -> np.ndarray:
        """(T, 26, 4) local joint rotations from finger DOF angles (T, 20) in ``self.dofs`` order.

        A joint's local rotation is its rest rotation followed by its DOF rotations in listed
        order: ``rest * R(dof0) * R(dof1)``.
        """
        angles = np.atleast_2d(np.asarray(angles, dtype=np.float64))
        rot = np.broadcast_to(self.rest_rotations, (len(angles), 26, 4)).copy()
        for k, d in enumerate(self.dofs):
            j = JOINT_INDEX[d.joint]
            rot[:, j] = so3.multiply(rot[:, j], so3.from_axis_angle(d.axis, angles[:, k]))
        return rot

    def clamp(self, angles) -> np.ndarray:
        """Finger DOF angles (..., 20) clipped to the rig's limits."""
        lo = np.array([d.lower for d in self.dofs])
        hi = np.array([d.upper for d in self.dofs])
        return np.clip(angles, lo, hi)

    def world(self, wrist, local_rotations) -> np.ndarray:
        """(T, 26, 4, 4) joint world transforms for wrist world (T, 4, 4) and rotations (T, 26, 4)."""
        return forward_kinematics(wrist, local_rotations, self.rest_translations)

    def skin(self, joint_world) -> np.ndarray:
        """(T, V, 3) linear-blend-skinned vertices for joint world transforms (T, 26, 4, 4)."""
        joint_world = np.asarray(joint_world, dtype=np.float64)
        single = joint_world.ndim == 3
        if single:
            joint_world = joint_world[None]
        skin_m = joint_world @ self.inverse_binds()  # (T, 26, 4, 4)
        m = np.einsum("vk,tvkij->tvij", self.skin_weights, skin_m[:, self.skin_joints])
        v = np.einsum("tvij,vj->tvi", m[..., :3, :3], self.vertices) + m[..., :3, 3]
        return v[0] if single else v

    def anatomy(self) -> dict:
        """Segment lengths (m) and palm proportions, for reports and retargeting."""
        w = self.rest_world()[:, :3, 3]
        seg = {}
        for j, p in enumerate(PARENTS):
            if p >= 0 and JOINTS[j] != "palm":
                seg[JOINTS[j]] = float(np.linalg.norm(w[j] - w[p]))
        idx, lit = JOINT_INDEX["index_proximal"], JOINT_INDEX["little_proximal"]
        mid = JOINT_INDEX["middle_tip"]
        return {
            "segments": seg,
            "palm_width": float(np.linalg.norm(w[idx] - w[lit])),
            "hand_length": float(np.linalg.norm(w[mid] - w[JOINT_INDEX["wrist"]])),
        }


def vertex_normals(vertices, faces) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals of a triangle mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 0, n / np.maximum(length, 1e-30), np.array([0.0, 1.0, 0.0]))


def weights_f32(w) -> np.ndarray:
    """(V, 4) skin weights as float32 rows whose float32 sum is exactly 1 (the largest weight
    absorbs the rounding), as glTF validators and USD skinning expect."""
    w = np.asarray(w, dtype=np.float64)
    w = w / w.sum(axis=1, keepdims=True)
    w32 = w.astype(np.float32)
    big = np.argmax(w32, axis=1)
    rows = np.arange(len(w32))
    w32[rows, big] = 0.0
    w32[rows, big] = np.float32(1.0) - w32.sum(axis=1, dtype=np.float32)
    return w32


def forward_kinematics(wrist, local_rotations, rest_translations) -> np.ndarray:
    """(T, 26, 4, 4) world transforms. ``wrist`` (T, 4, 4) or (4, 4) is the wrist joint's world
    transform; the wrist's entry in ``local_rotations`` is not used."""
    local_rotations = np.asarray(local_rotations, dtype=np.float64)
    T = local_rotations.shape[0]
    wrist = np.broadcast_to(np.asarray(wrist, dtype=np.float64), (T, 4, 4))
    local = so3.compose(np.broadcast_to(rest_translations, (T, 26, 3)), local_rotations)
    world = np.empty((T, 26, 4, 4))
    for j in TOPO_ORDER:
        p = PARENTS[j]
        if p < 0:
            world[:, j] = wrist
        else:
            world[:, j] = world[:, p] @ local[:, j]
    return world


@dataclass(frozen=True)
class HandMotion:
    """A hand animation: ``times (T,)``, wrist joint world transforms ``(T, 4, 4)``, local joint
    rotations ``(T, 26, 4)`` (xyzw, in :data:`JOINTS` order; the wrist's entry is ignored, its
    world transform is ``wrist``)."""

    times: np.ndarray
    wrist: np.ndarray
    rotations: np.ndarray

    def __post_init__(self):
        for name in ("times", "wrist", "rotations"):
            object.__setattr__(self, name, _ro(getattr(self, name)))
        T = len(self.times)
        if self.wrist.shape != (T, 4, 4) or self.rotations.shape != (T, 26, 4):
            raise ValueError(f"HandMotion shapes: times {self.times.shape}, wrist "
                             f"{self.wrist.shape}, rotations {self.rotations.shape}")
        if T and np.any(np.diff(self.times) <= 0):
            raise ValueError("HandMotion times must increase strictly")
