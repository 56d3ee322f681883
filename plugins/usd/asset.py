"""UsdAsset: a USD stage behind the format-neutral :class:`hoconv.asset.Asset` API.

Conventions: hoconv works in metres, seconds, +Y up. A stage in other units or Z up is seen
through the similarity ``C = metersPerUnit * R`` (R = -90 degrees about X for Z-up): a prim's
stage-space world transform ``M`` is reported as ``C M C^-1``, so a Z-up centimetre stage of an
animation reads exactly like the same animation authored Y-up in metres (rigid transforms stay
rigid, translations come out in metres).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

from hoconv.asset import Asset
from hoconv.errors import InputError

DEFAULT_ANIMATION = "default"


# -- small conversions ------------------------------------------------------------------------------
def gf_to_np(m) -> np.ndarray:
    """(4, 4) column-vector matrix from a Gf.Matrix4d (USD is row-vector: p' = p M)."""
    return np.array(m, dtype=np.float64).reshape(4, 4).T


def np_to_gf(m) -> Gf.Matrix4d:
    return Gf.Matrix4d(np.asarray(m, dtype=np.float64).T.tolist())


def stage_to_hoconv(meters_per_unit: float, up_axis: str) -> np.ndarray:
    """(4, 4) C: stage coordinates -> hoconv coordinates (metres, +Y up)."""
    c = np.eye(4)
    if str(up_axis).upper() == "Z":
        c[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]  # -90 deg about X
    c[:3, :3] *= float(meters_per_unit)
    return c


def from_vt(value):
    """Plain Python (JSON-ready) from a USD metadata value; JSON strings ("[...]" / "{...}",
    how hoconv stores lists of dicts that USD dictionaries cannot hold) are decoded."""
    if isinstance(value, dict):
        return {str(k): from_vt(v) for k, v in value.items()}
    if isinstance(value, str):
        s = value.strip()
        if s[:1] in "[{" and s[-1:] in "]}":
            try:
                return json.loads(s)
            except ValueError:
                return value
        return value
    if isinstance(value, (bool, int, float)) or value is None:
        return value
    if isinstance(value, (list, tuple)):
        return [from_vt(v) for v in value]
    try:  # Vt arrays, Gf vectors
        return [from_vt(v) for v in list(value)]
    except TypeError:
        return str(value)


def to_vt(value):
    """A value USD dictionaries can hold: nested dicts stay dicts, scalars and homogeneous lists of
    strings / numbers stay native, anything else (lists of dicts, None, mixed lists) becomes a JSON
    string (decoded again by :func:`from_vt`)."""
    if isinstance(value, dict):
        return {str(k): to_vt(v) for k, v in value.items() if v is not None}
    if isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, (list, tuple, np.ndarray)):
        items = list(value.tolist() if isinstance(value, np.ndarray) else value)
        # typed Vt arrays: a plain Python list becomes an untyped value USD writes but cannot read
        if items and all(isinstance(v, str) for v in items):
            return Vt.StringArray(items)
        if items and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in items) \
                and all(-2**31 <= int(v) < 2**31 for v in items):
            return Vt.IntArray([int(v) for v in items])
        if items and all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in items):
            return Vt.DoubleArray([float(v) for v in items])
    return json.dumps(value, sort_keys=True, default=str)


def fan_triangulate(counts, indices) -> np.ndarray:
    """(F, 3) int64 triangles of polygons (``faceVertexCounts``, ``faceVertexIndices``), each
    polygon fanned from its first vertex; polygons with fewer than 3 vertices are dropped."""
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    if counts.size == 0 or counts.sum() > len(indices):
        return np.zeros((0, 3), np.int64)
    start = np.r_[0, np.cumsum(counts)[:-1]]
    ntri = np.maximum(counts - 2, 0)
    first = np.repeat(start, ntri)
    k = np.arange(int(ntri.sum())) - np.repeat(np.cumsum(ntri) - ntri, ntri) + 1
    return np.stack([indices[first], indices[first + k], indices[first + k + 1]], axis=1)


def _plain(value):
    """Nested floats of a Gf value (vectors, quaternions, matrices) for a finiteness check."""
    if isinstance(value, Gf.Quatd | Gf.Quatf | Gf.Quath):
        return [value.GetReal(), *value.GetImaginary()]
    try:
        return [_plain(v) for v in value]
    except TypeError:
        return float(value)


class UsdAsset(Asset):
    format = "usd"

    def __init__(self, stage: Usd.Stage, path: Path | None = None, *, source_dir: Path | None = None,
                 new: bool = False):
        self.stage = stage
        self.path = path
        #: folder the root layer's relative asset paths are authored against
        self.source_dir = source_dir if source_dir is not None else (Path(path).resolve().parent if path else None)
        #: created by hoconv_new_asset (timeCodesPerSecond may follow the first hand motion)
        self.new = new
        self._index = None

    # -- stage conventions ----------------------------------------------------------------------
    @property
    def meters_per_unit(self) -> float:
        return float(UsdGeom.GetStageMetersPerUnit(self.stage))

    @property
    def up_axis(self) -> str:
        return str(UsdGeom.GetStageUpAxis(self.stage))

    @property
    def time_codes_per_second(self) -> float:
        return float(self.stage.GetTimeCodesPerSecond())

    def conversion(self) -> np.ndarray:
        """(4, 4) C: stage coordinates -> hoconv coordinates."""
        return stage_to_hoconv(self.meters_per_unit, self.up_axis)

    # -- nodes ----------------------------------------------------------------------------------
    def _prims(self) -> list:
        pred = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
        return [p for p in Usd.PrimRange.Stage(self.stage, pred) if p.IsA(UsdGeom.Xformable)]

    def _build_index(self):
        """[(name, kind, payload)]: Xformable prims ("prim", prim) and, after each Skeleton, its
        joints ("joint", (skeleton prim, joint index))."""
        if self._index is not None:
            return self._index
        entries = []
        for prim in self._prims():
            entries.append((prim.GetName(), "prim", prim))
            if prim.IsA(UsdSkel.Skeleton):
                joints = UsdSkel.Skeleton(prim).GetJointsAttr().Get() or []
                for k, j in enumerate(joints):
                    entries.append((str(j).rsplit("/", 1)[-1], "joint", (prim, k)))
        self._index = entries
        return entries

    def node_names(self) -> list[str]:
        return [e[0] for e in self._build_index()]

    def _resolve(self, node):
        """An index entry (name, kind, payload) for a prim name, a prim path, a joint name or ``#i``."""
        entries = self._build_index()
        if isinstance(node, (int, np.integer)):
            return entries[int(node)]
        name = str(node)
        if name.startswith("/"):
            prim = self.stage.GetPrimAtPath(name)
            if prim and prim.IsA(UsdGeom.Xformable):
                return (prim.GetName(), "prim", prim)
            raise InputError(f"no Xformable prim at {name!r}", self.path)
        hits = [e for e in entries if e[0] == name]
        if not hits and name.startswith("#") and name[1:].isdigit() and int(name[1:]) < len(entries):
            return entries[int(name[1:])]
        if not hits:
            raise InputError(f"no prim named {name!r}", self.path)
        if len(hits) > 1:
            prims = [h for h in hits if h[1] == "prim"]
            if len(prims) == 1 and len(hits) > 1 and all(h[1] == "joint" for h in hits if h is not prims[0]):
                return prims[0]
            where = ", ".join(str(h[2].GetPath()) if h[1] == "prim" else f"joint of {h[2][0].GetPath()}" for h in hits[:3])
            raise InputError(f"{len(hits)} prims are named {name!r} ({where}); give the prim path instead", self.path)
        return hits[0]

    # -- structure (what synthesis reads besides sample_world; mirrors GltfAsset.node_index) --
    def node_index(self, name) -> int:
        """Index into :meth:`node_names` of a prim name, prim path, joint name or ``#i``."""
        entry = self._resolve(name)
        for i, e in enumerate(self._build_index()):
            if e[1] == entry[1] and (e[2] == entry[2] if e[1] == "prim" else
                                     (e[2][0] == entry[2][0] and e[2][1] == entry[2][1])):
                return i
        raise InputError(f"no node {name!r}", self.path)

    def node_parents(self) -> np.ndarray:
        """(N,) index of each node's parent in :meth:`node_names` (-1 for roots). A joint's parent
        is its parent joint, a root joint's its Skeleton prim."""
        entries = self._build_index()
        prim_at = {e[2].GetPath(): i for i, e in enumerate(entries) if e[1] == "prim"}
        joint_at = {}
        out = np.full(len(entries), -1, dtype=np.int64)
        for i, (_, kind, payload) in enumerate(entries):
            if kind == "prim":
                p = payload.GetParent()
                while p and not p.IsPseudoRoot() and p.GetPath() not in prim_at:
                    p = p.GetParent()
                out[i] = prim_at.get(p.GetPath(), -1) if p else -1
            else:
                skel, k = payload
                joints = [str(j) for j in UsdSkel.Skeleton(skel).GetJointsAttr().Get()]
                joint_at[(skel.GetPath(), joints[k])] = i
                parent = joints[k].rsplit("/", 1)[0] if "/" in joints[k] else None
                out[i] = joint_at.get((skel.GetPath(), parent), prim_at[skel.GetPath()]) if parent else prim_at[skel.GetPath()]
        return out

    def rest_local(self, name) -> np.ndarray:
        """(4, 4) rest local transform of a prim (hoconv conventions): each xform op at its
        default value, or at its first time sample when it has no default."""
        kind, payload = self._resolve(name)[1:]
        c = self.conversion()
        if kind == "joint":
            skel, k = payload
            rest = UsdSkel.Skeleton(skel).GetRestTransformsAttr().Get()
            return c @ gf_to_np(rest[k]) @ np.linalg.inv(c)
        m = np.eye(4)
        for op in UsdGeom.Xformable(payload).GetOrderedXformOps():
            attr = op.GetAttr()
            src = attr.GetResolveInfo(Usd.TimeCode.Default()).GetSource()
            t = Usd.TimeCode.Default() if src == Usd.ResolveInfoSourceDefault else Usd.TimeCode.EarliestTime()
            m = m @ gf_to_np(op.GetOpTransform(t))
        return c @ m @ np.linalg.inv(c)

    def mesh_triangles(self, name) -> tuple[np.ndarray, np.ndarray] | None:
        """((V, 3), (F, 3)) of the prim's own UsdGeom.Mesh (polygons fan-triangulated), in its
        local frame in hoconv conventions (metres, +Y up); None if the prim is not a Mesh."""
        kind, prim = self._resolve(name)[1:]
        if kind != "prim" or not prim.IsA(UsdGeom.Mesh):
            return None
        mesh = UsdGeom.Mesh(prim)
        t = Usd.TimeCode.EarliestTime()
        pts = np.array(mesh.GetPointsAttr().Get(t) or [], dtype=np.float64).reshape(-1, 3)
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get(t) or [], dtype=np.int64)
        idx = np.array(mesh.GetFaceVertexIndicesAttr().Get(t) or [], dtype=np.int64)
        faces = fan_triangulate(counts, idx)
        if str(mesh.GetOrientationAttr().Get()) == "leftHanded":
            faces = faces[:, ::-1]
        c = self.conversion()
        return pts @ c[:3, :3].T, faces

    def check_keys(self) -> None:
        """InputError naming the prim and attribute of the first NaN / infinite time sample."""
        for prim in Usd.PrimRange.Stage(self.stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
            if not prim.IsA(UsdGeom.Xformable):
                continue
            for op in UsdGeom.Xformable(prim).GetOrderedXformOps():
                attr = op.GetAttr()
                for t in attr.GetTimeSamples():
                    v = np.asarray(_plain(attr.Get(t)), dtype=np.float64)
                    if not np.all(np.isfinite(v)):
                        raise InputError(f"{attr.GetPath()} has a NaN or infinite time sample at {t:g}", self.path)

    def tagged_objects(self) -> list[tuple[str, dict]]:
        out = []
        for prim in self._prims():
            tag = prim.GetCustomDataByKey("hoconv")
            if isinstance(tag, dict) and "object" in tag:
                out.append((prim.GetName(), from_vt(tag)))
        return out

    # -- time -----------------------------------------------------------------------------------
    def _sample_codes(self) -> list[float]:
        """[first, last] authored time sample over every attribute ([] if none); cached."""
        if getattr(self, "_codes", None) is None:
            self._codes = self._scan_sample_codes()
        return self._codes

    def _scan_sample_codes(self) -> list[float]:
        lo, hi = None, None
        for prim in Usd.PrimRange.Stage(self.stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
            for attr in prim.GetAttributes():
                n = attr.GetNumTimeSamples()
                if n:
                    ts = attr.GetTimeSamples()
                    lo = ts[0] if lo is None else min(lo, ts[0])
                    hi = ts[-1] if hi is None else max(hi, ts[-1])
        return [] if lo is None else [lo, hi]

    def time_code_range(self) -> tuple[float, float] | None:
        """(start, end) time codes: the stage's authored range, else its authored samples."""
        if self.stage.HasAuthoredTimeCodeRange():
            return (float(self.stage.GetStartTimeCode()), float(self.stage.GetEndTimeCode()))
        codes = self._sample_codes()
        return (float(codes[0]), float(codes[1])) if codes else None

    def _hand_animation_names(self) -> list[str]:
        names = []
        for prim in self.stage.Traverse():
            if prim.IsA(UsdSkel.Animation):
                tag = prim.GetCustomDataByKey("hoconv")
                if isinstance(tag, dict) and tag.get("animation") and tag["animation"] not in names:
                    names.append(str(tag["animation"]))
        return names

    def animation_names(self) -> list[str]:
        """USD has one timeline: ``["default"]`` when anything in the stage is time-sampled
        (an authored start/end alone, as DCCs write for still scenes, is not an animation)."""
        return [DEFAULT_ANIMATION] if self._sample_codes() else []

    def _check_animation(self, animation):
        if animation is None or animation == DEFAULT_ANIMATION or animation in self._hand_animation_names():
            return
        raise InputError(f"no animation named {animation!r} (a USD stage has one timeline: "
                         f"{DEFAULT_ANIMATION!r})", self.path)

    def time_range(self, animation: str | None = None) -> tuple[float, float]:
        self._check_animation(animation)
        rng = self.time_code_range()
        if rng is None:
            return (0.0, 0.0)
        tcps = self.time_codes_per_second
        return (rng[0] / tcps, rng[1] / tcps)

    # -- sampling -------------------------------------------------------------------------------
    def sample_world(self, nodes, times, animation: str | None = None) -> np.ndarray:
        """(N, T, 4, 4) world transforms in metres, +Y up (see the module docstring)."""
        self._check_animation(animation)
        times = np.atleast_1d(np.asarray(times, dtype=np.float64))
        entries = [self._resolve(n) for n in nodes]
        out = np.empty((len(entries), len(times), 4, 4))
        if not entries:
            return out
        c = self.conversion()
        ci = np.linalg.inv(c)
        tcps = self.time_codes_per_second
        skel_cache = UsdSkel.Cache()
        queries = {}
        for _, kind, payload in entries:
            if kind == "joint":
                skel = payload[0]
                if skel.GetPath() not in queries:
                    root = UsdSkel.Root.Find(skel)
                    if root:
                        skel_cache.Populate(root, Usd.PrimDefaultPredicate)
                    queries[skel.GetPath()] = skel_cache.GetSkelQuery(UsdSkel.Skeleton(skel))
        xf = UsdGeom.XformCache()
        for ti, t in enumerate(times):
            xf.SetTime(Usd.TimeCode(float(t) * tcps))
            joint_world = {}
            for ni, (_, kind, payload) in enumerate(entries):
                if kind == "prim":
                    m = gf_to_np(xf.GetLocalToWorldTransform(payload))
                else:
                    skel, k = payload
                    if skel.GetPath() not in joint_world:
                        q = queries[skel.GetPath()]
                        if not q:
                            raise InputError(f"skeleton {skel.GetPath()} is invalid", self.path)
                        joint_world[skel.GetPath()] = q.ComputeJointWorldTransforms(xf)
                    m = gf_to_np(joint_world[skel.GetPath()][k])
                out[ni, ti] = c @ m @ ci
        return out

    # -- inspect --------------------------------------------------------------------------------
    def hoconv_record(self) -> dict | None:
        rec = self.stage.GetRootLayer().customLayerData.get("hoconv")
        return from_vt(rec) if isinstance(rec, dict) else None

    def summary(self) -> dict:
        st = self.stage
        prims = self._prims()
        index_of = {p.GetPath(): i for i, p in enumerate(prims)}
        nodes = []
        for i, p in enumerate(prims):
            parent = p.GetParent()
            while parent and parent.GetPath() not in index_of and not parent.IsPseudoRoot():
                parent = parent.GetParent()
            entry = {"index": i, "name": p.GetName(), "path": str(p.GetPath()), "type": str(p.GetTypeName()),
                     "parent": index_of.get(parent.GetPath()) if parent else None,
                     "children": sum(1 for c in p.GetChildren() if c.GetPath() in index_of)}
            if p.IsA(UsdGeom.Mesh):
                entry["mesh"] = str(p.GetPath())
            if p.HasAPI(UsdSkel.BindingAPI):
                targets = UsdSkel.BindingAPI(p).GetSkeletonRel().GetTargets()
                if targets:
                    entry["skin"] = str(targets[0])
            if p.IsA(UsdGeom.Camera):
                entry["camera"] = str(p.GetPath())
            ops = UsdGeom.Xformable(p).GetOrderedXformOps()
            animated = [op.GetOpName() for op in ops if op.GetNumTimeSamples() > 0]
            if animated:
                entry["animated"] = animated
            tag = p.GetCustomDataByKey("hoconv")
            if isinstance(tag, dict):
                entry["hoconv"] = from_vt(tag)
            nodes.append(entry)
        skels = []
        for p in prims:
            if p.IsA(UsdSkel.Skeleton):
                sk = UsdSkel.Skeleton(p)
                joints = [str(j) for j in (sk.GetJointsAttr().Get() or [])]
                src = UsdSkel.BindingAPI(p).GetAnimationSourceRel().GetTargets() if p.HasAPI(UsdSkel.BindingAPI) else []
                skels.append({"index": len(skels), "name": p.GetName(), "path": str(p.GetPath()),
                              "joints": len(joints), "joint_names": [j.rsplit("/", 1)[-1] for j in joints],
                              "animation_source": str(src[0]) if src else None})
        meshes = []
        for p in prims:
            if p.IsA(UsdGeom.Mesh):
                pts = UsdGeom.Mesh(p).GetPointsAttr().Get()
                meshes.append({"index": len(meshes), "name": p.GetName(), "path": str(p.GetPath()),
                               "primitives": 1, "vertices": len(pts) if pts is not None else 0})
        anims = []
        rng = self.time_code_range()
        if rng is not None:
            tcps = self.time_codes_per_second
            animated_prims = [n["name"] for n in nodes if "animated" in n]
            samples = sum(1 for p in st.Traverse() for a in p.GetAttributes() if a.GetNumTimeSamples())
            anims.append({"index": 0, "name": DEFAULT_ANIMATION, "start": rng[0] / tcps, "end": rng[1] / tcps,
                          "duration": (rng[1] - rng[0]) / tcps, "channels": samples,
                          "samplers": samples, "interpolations": ["LINEAR" if st.GetInterpolationType() == Usd.InterpolationTypeLinear else "STEP"],
                          "nodes": animated_prims})
        layers = [lay.identifier for lay in st.GetLayerStack(includeSessionLayers=False)]
        materials = sum(1 for p in st.Traverse() if p.GetTypeName() == "Material")
        return {
            "file": str(self.path) if self.path else None,
            "format": "usd",
            "generator": None,
            "version": f"USD stage ({Path(self.path).suffix.lstrip('.') if self.path else 'new'})",
            "scenes": 1,
            "stage": {"defaultPrim": st.GetDefaultPrim().GetName() if st.GetDefaultPrim() else None,
                      "upAxis": self.up_axis, "metersPerUnit": self.meters_per_unit,
                      "timeCodesPerSecond": self.time_codes_per_second,
                      "framesPerSecond": float(st.GetFramesPerSecond()),
                      "startTimeCode": rng[0] if rng else None, "endTimeCode": rng[1] if rng else None,
                      "layers": layers},
            "prims": sum(1 for _ in st.Traverse()),
            "nodes": nodes, "meshes": meshes, "skins": skels, "skels": skels, "animations": anims,
            "materials": materials, "images": 0,
            "extensionsUsed": [], "extensionsRequired": [],
            "objects": [{"node": n, **tag} for n, tag in self.tagged_objects()],
            "hoconv": self.hoconv_record(),
        }

    # -- attach hand ----------------------------------------------------------------------------
    def with_hand(self, rig, motion, *, animation=None, extras=None) -> "UsdAsset":
        from .handwriter import add_hand
        from .stage import private_copy

        stage = private_copy(self.stage, self.path)
        add_hand(stage, rig, motion, animation=animation, extras=extras, path=self.path, new=self.new)
        return UsdAsset(stage, self.path, source_dir=self.source_dir, new=False)


def format_summary(s: dict) -> str:
    """Text form of :meth:`UsdAsset.summary` for ``hoconv inspect``."""
    st = s["stage"]
    lines = [f"{s['file']}: USD stage, upAxis {st['upAxis']}, metersPerUnit {st['metersPerUnit']:g}, "
             f"{st['timeCodesPerSecond']:g} time codes/s, defaultPrim {st['defaultPrim']!r}",
             f"  prims {s['prims']}, xformables {len(s['nodes'])}, meshes {len(s['meshes'])}, "
             f"materials {s['materials']}, skeletons {len(s['skels'])}, layers {len(st['layers'])}"]
    for n in s["nodes"]:
        bits = [n["type"]] + ([f"animated {', '.join(n['animated'])}"] if n.get("animated") else [])
        if "hoconv" in n:
            bits.append(f"hoconv {json.dumps(n['hoconv'], sort_keys=True)}")
        lines.append(f"    {n['path']}  ({'; '.join(bits)})")
    for a in s["animations"]:
        lines.append(f"  timeline: {a['start']:.3f}-{a['end']:.3f} s ({a['duration']:.3f} s), "
                     f"{a['channels']} time-sampled attributes")
    for k in s["skels"]:
        lines.append(f"  skeleton {k['path']}: {k['joints']} joints, animation {k['animation_source']}")
    for o in s["objects"]:
        lines.append(f"  hoconv object: prim {o['node']!r} -> {o.get('object')!r}")
    if s.get("hoconv"):
        lines.append(f"  hoconv record: {json.dumps(s['hoconv'], sort_keys=True)[:300]}")
    return "\n".join(lines)
