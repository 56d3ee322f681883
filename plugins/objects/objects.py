"""The four bundled objects of the paper, built in code from watertight trimesh primitives.

An :class:`ObjectModel` is a small part tree (each part a node with a rest transform relative to
its parent, an optional watertight mesh in the part's own frame and an albedo), the articulations
that move parts, the object's named states and its named sites (e.g. the phone's keys).

Coordinates: metres, right-handed, +Y up (glTF). Every object's root frame sits on the surface it
rests on (y = 0 is the bottom), centred in x/z.

The same description is written three ways from this module, so that the glTF asset, the JSON
description and the simulator can never disagree:

* ``examples/objects/<id>.glb`` -- the asset; the root node's ``extras.hoconv`` holds
  :meth:`ObjectModel.description` (object id, articulations, states, sites);
* ``examples/objects/<id>.json`` -- the same description plus mesh statistics;
* :func:`get_object` -- the live Python model the simulator poses and ray-casts.

Articulation declaration (one dict per articulation, DESIGN.md section 5)::

    {"name": "hinge", "node": "phone_display", "type": "revolute" | "prismatic",
     "axis": [x, y, z],            # unit axis in the part's parent frame
     "range": [lower, upper],      # radians (revolute) or metres (prismatic)
     "states": {"closed": 0.0, "open": 2.72}}   # named values of this articulation

An articulation value ``a`` sets the part's local transform to ``rest @ motion(a)``, where motion is a
rotation by ``a`` about ``axis`` through the part's origin (revolute) or a translation by
``a * axis`` (prismatic). Object states (``"states"`` at the object level) name combinations of
articulation states (phone ``closed``/``open``, camera ``lens_in``/``lens_out``) or, for a rigid
object, motion states (cup ``still``/``moving``, decided from the object's speed).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import trimesh

from hoconv import so3

OBJECT_IDS = ("phone", "camera", "cup", "pestle")


@dataclass(frozen=True)
class Part:
    """One node. ``rest (4, 4)`` local to ``parent``; ``mesh`` in the part's frame (or None)."""

    name: str
    parent: str | None
    rest: np.ndarray
    mesh: trimesh.Trimesh | None = None
    albedo: tuple[float, float, float] = (0.5, 0.5, 0.5)  # linear RGB, 0..1
    role: str = "object"  # "object" (manipulated) | "prop" (passive, e.g. the mortar)


@dataclass(frozen=True)
class Articulation:
    name: str
    node: str
    type: str  # "revolute" | "prismatic"
    axis: tuple[float, float, float]
    range: tuple[float, float]
    states: dict = field(default_factory=dict)

    def motion(self, value: float) -> np.ndarray:
        """(4, 4) local motion for articulation ``value`` (radians or metres)."""
        m = np.eye(4)
        if self.type == "revolute":
            m[:3, :3] = so3.to_matrix(so3.from_axis_angle(self.axis, value))
        else:
            m[:3, 3] = np.asarray(self.axis, dtype=np.float64) * value
        return m

    def as_dict(self) -> dict:
        return {"name": self.name, "node": self.node, "type": self.type,
                "axis": [float(a) for a in self.axis], "range": [float(r) for r in self.range],
                "states": {k: float(v) for k, v in self.states.items()}}


@dataclass(frozen=True)
class ObjectModel:
    """A bundled object: parts (parents before children), articulations, states, sites.

    ``sites``: ``{site_name: (part_name, point (3,), normal (3,))}`` -- points on the surface in the
    part's frame, written as empty child nodes named ``site_name``; ``states``: object-level state
    names in order (an object state index in the ground truth indexes this tuple).
    """

    id: str
    description_text: str
    parts: tuple[Part, ...]
    articulations: tuple[Articulation, ...]
    states: tuple[str, ...]
    state_values: dict  # object state -> {articulation: value}; empty for rigid objects
    sites: dict

    def part(self, name: str) -> Part:
        for p in self.parts:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def root(self) -> str:
        return self.parts[0].name

    def part_world(self, pose, values: dict | None = None) -> dict[str, np.ndarray]:
        """``{part: (4, 4)}`` world transforms for object ``pose (4, 4)`` and articulation values."""
        values = values or {}
        by_node = {a.node: a for a in self.articulations}
        out = {}
        for p in self.parts:
            local = np.asarray(p.rest)
            a = by_node.get(p.name)
            if a is not None:
                local = local @ a.motion(values.get(a.name, 0.0))
            base = np.asarray(pose) if p.parent is None else out[p.parent]
            if p.role == "prop" and p.parent is None:
                base = np.eye(4)  # props stay where they are put (world = rest)
            out[p.name] = base @ local
        return out

    def site_world(self, name: str, pose, values: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(point (3,), outward normal (3,)) of a site in world coordinates."""
        part, point, normal = self.sites[name]
        m = self.part_world(pose, values)[part]
        return m[:3, :3] @ np.asarray(point) + m[:3, 3], m[:3, :3] @ np.asarray(normal)

    def meshes(self) -> list[tuple[str, trimesh.Trimesh]]:
        return [(p.name, p.mesh) for p in self.parts if p.mesh is not None]

    def description(self) -> dict:
        """The JSON-ready declaration stored in the root node's ``extras.hoconv``."""
        return {
            "object": self.id,
            "description": self.description_text,
            "articulations": [a.as_dict() for a in self.articulations],
            "states": list(self.states),
            "state_values": {k: {a: float(v) for a, v in d.items()} for k, d in self.state_values.items()},
            "sites": {k: {"node": k, "part": v[0], "point": [round(float(x), 6) for x in v[1]],
                          "normal": [round(float(x), 6) for x in v[2]]} for k, v in self.sites.items()},
            "parts": [{"name": p.name, "parent": p.parent, "role": p.role,
                       "mesh": p.mesh is not None} for p in self.parts],
            "units": "metres",
        }


# ---------------------------------------------------------------------------------------------
# primitives (each watertight)
# ---------------------------------------------------------------------------------------------
def _T(t=(0, 0, 0), q=None) -> np.ndarray:
    return so3.compose(np.asarray(t, dtype=np.float64), so3.identity() if q is None else q)


def _box(extents, center) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return m


def _rounded_box(extents, center, radius, sections=6) -> trimesh.Trimesh:
    """Box with rounded vertical edges: convex hull of cylinders at the corners (watertight)."""
    ex, ey, ez = (float(e) for e in extents)
    pts = []
    ang = np.linspace(0, 2 * np.pi, 4 * sections, endpoint=False)
    for sx in (-1, 1):
        for sz in (-1, 1):
            cx, cz = sx * (ex / 2 - radius), sz * (ez / 2 - radius)
            for y in (-ey / 2, ey / 2):
                pts += [[cx + radius * np.cos(a), y, cz + radius * np.sin(a)] for a in ang]
    m = trimesh.convex.convex_hull(np.array(pts))
    m.apply_translation(center)
    return m


def _revolve(profile, sections=48) -> trimesh.Trimesh:
    """Closed solid from a (r, y) profile revolved about +Y (profile: r >= 0, from axis to axis)."""
    m = trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=sections)
    # trimesh revolves about +Z with the profile in (r, z): turn z -> y
    m.apply_transform(_T(q=so3.from_axis_angle([1, 0, 0], -np.pi / 2)))
    m.fix_normals()
    return m


def _cylinder(radius, height, center, axis="y", sections=40) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)  # along z
    if axis == "y":
        m.apply_transform(_T(q=so3.from_axis_angle([1, 0, 0], -np.pi / 2)))
    elif axis == "x":
        m.apply_transform(_T(q=so3.from_axis_angle([0, 1, 0], np.pi / 2)))
    m.apply_translation(center)
    return m


def _partial_torus(R, r, a0, a1, n_arc=28, n_tube=16) -> trimesh.Trimesh:
    """Watertight tube of radius ``r`` along a circular arc of radius ``R`` in the xy plane from
    angle ``a0`` to ``a1`` (about +z), closed by flat caps."""
    arc = np.linspace(a0, a1, n_arc + 1)
    tube = np.linspace(0, 2 * np.pi, n_tube, endpoint=False)
    A, B = np.meshgrid(arc, tube, indexing="ij")
    rad = R + r * np.cos(B)
    v = np.stack([rad * np.cos(A), rad * np.sin(A), r * np.sin(B)], -1).reshape(-1, 3)
    faces = []
    for i in range(n_arc):
        for j in range(n_tube):
            a, b = i * n_tube + j, i * n_tube + (j + 1) % n_tube
            c, d = a + n_tube, b + n_tube
            faces += [[a, c, b], [b, c, d]]
    c0, c1 = len(v), len(v) + 1
    centres = np.array([[R * np.cos(a0), R * np.sin(a0), 0], [R * np.cos(a1), R * np.sin(a1), 0]])
    last = n_arc * n_tube
    for j in range(n_tube):
        faces.append([c0, j, (j + 1) % n_tube])
        faces.append([c1, last + (j + 1) % n_tube, last + j])
    m = trimesh.Trimesh(np.vstack([v, centres]), np.array(faces), process=True)
    m.fix_normals()
    return m


# ---------------------------------------------------------------------------------------------
# the objects
# ---------------------------------------------------------------------------------------------
KEY_LABELS = ("1", "2", "3", "4", "5", "6", "7", "8", "9", "*", "0", "#")
#: key label -> site node name (``key_0`` .. ``key_9``, ``key_star``, ``key_hash``)
KEY_NODE = {k: "key_" + {"*": "star", "#": "hash"}.get(k, k) for k in KEY_LABELS}

PHONE_BODY = (0.045, 0.008, 0.090)     # width x thickness x length of each half (m)
PHONE_GAP = 0.0007                     # keys stand 0.6 mm proud; the closed display clears them
PHONE_OPEN = 2.72                      # ~156 degrees


def _phone() -> ObjectModel:
    w, t, L = PHONE_BODY
    body = _rounded_box((w, t, L), (0, t / 2, 0), 0.004)
    # the display half: in the display part's frame the hinge is the origin, the half extends
    # along +z and sits above y = 0 when closed (axis -x so that opening lifts it)
    display = _rounded_box((w, t, L), (0, t / 2, L / 2), 0.004)
    keys, sites = [], {}
    kw, kl, kh = 0.0105, 0.0068, 0.0012  # key size; 0.6 mm proud of the face, 0.6 mm sunk in
    for i, label in enumerate(KEY_LABELS):
        row, col = divmod(i, 3)
        x, z = (col - 1) * 0.0125, -0.004 + row * 0.0098
        keys.append(_box((kw, kh, kl), (x, t + kh / 2 - 0.0006, z)))
        sites[KEY_NODE[label]] = ("phone_body", (x, t + 0.0006, z), (0.0, 1.0, 0.0))
    keypad = trimesh.util.concatenate(keys)
    # the thumb pushes the display open at its free edge (closed: the top face near +z end)
    sites["display_edge"] = ("phone_display", (0.0, t, L - 0.004), (0.0, 1.0, 0.0))
    sites["display_back"] = ("phone_display", (0.0, t, L * 0.55), (0.0, 1.0, 0.0))
    hinge = Articulation("hinge", "phone_display", "revolute", (-1.0, 0.0, 0.0), (0.0, 2.8),
                         {"closed": 0.0, "open": PHONE_OPEN})
    parts = (
        Part("phone", None, np.eye(4)),
        Part("phone_body", "phone", np.eye(4), body, (0.12, 0.13, 0.16)),
        Part("phone_keys", "phone_body", np.eye(4), keypad, (0.62, 0.64, 0.66)),
        Part("phone_display", "phone", _T((0.0, t + PHONE_GAP, -L / 2)), display, (0.20, 0.22, 0.30)),
    )
    return ObjectModel("phone", "clamshell phone: body with keypad, display half on a revolute hinge",
                       parts, (hinge,), ("closed", "open"),
                       {"closed": {"hinge": 0.0}, "open": {"hinge": PHONE_OPEN}}, sites)


CAMERA_BODY = (0.100, 0.058, 0.026)
LENS_TRAVEL = 0.018
BUTTON_TRAVEL = 0.0015


def _camera() -> ObjectModel:
    w, h, d = CAMERA_BODY
    body = _rounded_box((w, h, d), (0, h / 2, 0), 0.006)
    # fixed lens ring on the front face (+z), centred left of centre
    lx, ly = -0.012, h / 2
    ring = _cylinder(0.020, 0.005, (0, 0, 0), axis="z")
    ring.apply_translation((lx, ly, d / 2 + 0.0025 - 0.001))
    lens = _cylinder(0.0155, 0.016, (0, 0, 0), axis="z")
    lens.apply_translation((0, 0, -0.003))  # in the lens part frame: front at z=+0.005 when in
    glass = _cylinder(0.011, 0.002, (0, 0, 0.0055), axis="z")
    button = _cylinder(0.0055, 0.004, (0, 0, 0), axis="y")  # 2.5 mm proud when up, 1.5 mm sunk
    bx, bz = 0.030, 0.0
    sites = {"button_top": ("camera_button", (0.0, 0.002, 0.0), (0.0, 1.0, 0.0))}
    lens_a = Articulation("lens", "camera_lens", "prismatic", (0.0, 0.0, 1.0), (0.0, LENS_TRAVEL),
                          {"lens_in": 0.0, "lens_out": LENS_TRAVEL})
    button_a = Articulation("button", "camera_button", "prismatic", (0.0, -1.0, 0.0), (0.0, BUTTON_TRAVEL),
                            {"released": 0.0, "pressed": BUTTON_TRAVEL})
    parts = (
        Part("camera", None, np.eye(4)),
        Part("camera_body", "camera", np.eye(4), body, (0.55, 0.56, 0.58)),
        Part("camera_lens_ring", "camera_body", np.eye(4), ring, (0.08, 0.08, 0.09)),
        Part("camera_lens", "camera_body", _T((lx, ly, d / 2 + 0.004)), lens, (0.10, 0.10, 0.11)),
        Part("camera_lens_glass", "camera_lens", np.eye(4), glass, (0.03, 0.04, 0.07)),
        Part("camera_button", "camera_body", _T((bx, h + 0.0005, bz)), button, (0.70, 0.60, 0.25)),
    )
    return ObjectModel("camera", "compact digital camera: body, activation button (prismatic), "
                       "zoom lens on a prismatic joint", parts, (lens_a, button_a), ("lens_in", "lens_out"),
                       {"lens_in": {"lens": 0.0}, "lens_out": {"lens": LENS_TRAVEL}}, sites)


CUP_RADIUS, CUP_HEIGHT = 0.040, 0.095


def _cup() -> ObjectModel:
    R, H, wall, bottom = CUP_RADIUS, CUP_HEIGHT, 0.004, 0.006
    profile = [(0, 0), (R - 0.003, 0), (R, 0.003), (R, H), (R - wall, H), (R - wall, bottom), (0, bottom)]
    body = _revolve(profile, 56)
    # handle: a C-shaped partial torus (a circle revolved 200 degrees about an axis parallel to z)
    rr, Rh = 0.0055, 0.024
    handle = _partial_torus(Rh, rr, np.radians(-100), np.radians(100))  # C opening towards -x
    handle.apply_translation((R - 0.002, 0.052, 0.0))
    sites = {"handle_top": ("cup_handle", (R - 0.002 + Rh * np.cos(np.radians(50)),
                                           0.052 + Rh * np.sin(np.radians(50)) + rr, 0.0), (0.0, 1.0, 0.0))}
    parts = (
        Part("cup", None, np.eye(4)),
        Part("cup_body", "cup", np.eye(4), body, (0.82, 0.80, 0.74)),
        Part("cup_handle", "cup", np.eye(4), handle, (0.82, 0.80, 0.74)),
    )
    return ObjectModel("cup", "cup with a handle (rigid): states still / moving", parts, (), ("still", "moving"),
                       {}, sites)


def _pestle() -> ObjectModel:
    # pestle: a rounded club, 14 cm long, head radius 1.6 cm, handle radius 1.0 cm
    prof = [(0, 0), (0.010, 0.001), (0.0145, 0.006), (0.016, 0.015), (0.014, 0.030), (0.0105, 0.060),
            (0.0098, 0.120), (0.0085, 0.136), (0.004, 0.140), (0, 0.1405)]
    pestle = _revolve(prof, 40)
    # mortar: a bowl, outer radius 6.5 cm, 7 cm tall, cavity 5.2 cm radius
    mort = [(0, 0), (0.050, 0), (0.062, 0.020), (0.065, 0.045), (0.064, 0.070), (0.056, 0.070),
            (0.054, 0.050), (0.045, 0.030), (0.025, 0.020), (0, 0.018)]
    mortar = _revolve(mort, 56)
    parts = (
        Part("pestle", None, np.eye(4)),
        Part("pestle_mesh", "pestle", np.eye(4), pestle, (0.55, 0.52, 0.48)),
        Part("mortar", None, _T((0.16, 0.0, 0.04)), mortar, (0.45, 0.46, 0.47), role="prop"),
    )
    sites = {"pestle_head": ("pestle_mesh", (0.0, 0.0, 0.0), (0.0, -1.0, 0.0))}
    return ObjectModel("pestle", "pestle (manipulated) with its mortar (passive prop)", parts, (),
                       ("still", "moving"), {}, sites)


_BUILDERS = {"phone": _phone, "camera": _camera, "cup": _cup, "pestle": _pestle}


@lru_cache(maxsize=None)
def get_object(object_id: str) -> ObjectModel:
    """The bundled object ``object_id`` (KeyError if unknown)."""
    return _BUILDERS[object_id]()
