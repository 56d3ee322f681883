"""glTF asset -> per-frame triangle meshes for :mod:`.render`.

Every mesh node of the default scene (``scene``, else scene 0; all root nodes if the file has no
scenes) is posed at each time with its animated world transform (all animations sampled together).
Skinned meshes are deformed by linear-blend skinning (``JOINTS_n``/``WEIGHTS_n``, any number of
sets); per glTF, a skinned mesh node's own transform is ignored. Primitive modes 4 (triangles),
5 (strip) and 6 (fan) are drawn, indexed or not; points and lines are skipped. Colours are the
material's ``baseColorFactor`` times ``COLOR_0`` if present; textures and alpha are ignored.
Morph targets are ignored as well (meshes are drawn in their base shape).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hoconv.errors import InputError

from hoconv_plugins.gltf import animation as anim

from .render import Framing, Mesh, contact_sheet, render_frames

TRIANGLE_MODES = (4, 5, 6)
_UNDECODABLE = ("KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_meshopt_compression")


@dataclass
class _Prim:
    positions: np.ndarray          # (V, 3) float64, mesh space
    triangles: np.ndarray          # (F, 3) int64
    color: np.ndarray              # (3,) linear RGB
    vertex_colors: np.ndarray | None
    joints: np.ndarray | None      # (V, K) int64 indices into the skin's joints
    weights: np.ndarray | None     # (V, K) float64, rows sum to 1 (or 0: unskinned vertex)


def _triangles(mode: int, idx: np.ndarray) -> np.ndarray:
    n = len(idx)
    if mode == 4:
        m = n - n % 3
        return idx[:m].reshape(-1, 3)
    if n < 3:
        return np.zeros((0, 3), dtype=np.int64)
    k = np.arange(n - 2)
    if mode == 5:  # strip (winding does not matter: the renderer is two-sided)
        return np.stack([idx[k], idx[k + 1], idx[k + 2]], axis=1)
    return np.stack([np.full(n - 2, idx[0]), idx[k + 1], idx[k + 2]], axis=1)  # fan


class GltfScene:
    """The drawable content of a :class:`~hoconv_plugins.gltf.asset.GltfAsset`."""

    def __init__(self, asset):
        self.asset = asset
        self.doc = doc = asset.doc
        self.path = asset.path
        j = doc.json
        used = set(j.get("extensionsRequired", []) or []) & set(_UNDECODABLE)
        if used:
            raise InputError(f"uses {', '.join(sorted(used))}; the preview cannot decode "
                             f"compressed meshes", self.path)
        self.items: list[tuple[int, int, int | None]] = []  # (node, mesh, skin)
        for i in self._scene_nodes():
            node = j["nodes"][i]
            if "mesh" in node:
                self.items.append((i, node["mesh"], node.get("skin")))
        if not self.items:
            raise InputError("has no meshes to preview", self.path)
        self.prims: dict[int, list[_Prim]] = {}
        skipped = 0
        for _, m, _ in self.items:
            if m not in self.prims:
                self.prims[m], sk = self._load_mesh(m)
                skipped += sk
        if not any(self.prims[m] for _, m, _ in self.items):
            raise InputError(f"has no meshes to preview: its mesh primitives are points or lines "
                             f"({skipped} skipped)", self.path)
        skins = j.get("skins", []) or []
        self.skin_joints: dict[int, list[int]] = {}
        self.skin_ibm: dict[int, np.ndarray] = {}
        for _, m, s in self.items:
            if s is None or s in self.skin_joints:
                continue
            joints = list(skins[s]["joints"])
            self.skin_joints[s] = joints
            if "inverseBindMatrices" in skins[s]:
                a = doc.read_accessor(skins[s]["inverseBindMatrices"])[: len(joints)]
                self.skin_ibm[s] = a.reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
            else:
                self.skin_ibm[s] = np.broadcast_to(np.eye(4), (len(joints), 4, 4))
        for _, m, s in self.items:
            if s is None:
                continue
            for k, p in enumerate(self.prims[m]):
                if p.joints is not None and p.joints.size:
                    bad = (p.joints >= len(self.skin_joints[s])) & (p.weights > 0)
                    if bad.any():
                        raise InputError(f"meshes[{m}].primitives[{k}] uses joint {int(p.joints[bad].max())} "
                                         f"but skins[{s}] has {len(self.skin_joints[s])} joints", self.path)
                    p.joints = np.where(p.joints < len(self.skin_joints[s]), p.joints, 0)
        # nodes whose world matrices a frame needs
        need = []
        for n, m, s in self.items:
            if s is None or not any(p.joints is not None for p in self.prims[m]):
                need.append(n)
            if s is not None:
                need.extend(self.skin_joints[s])
        self.nodes = sorted(set(need))
        self._slot = {n: k for k, n in enumerate(self.nodes)}

    # -- loading --------------------------------------------------------------------------------
    def _scene_nodes(self) -> list[int]:
        """Nodes of the default scene in depth-first order."""
        j = self.doc.json
        nodes = j.get("nodes", []) or []
        scenes = j.get("scenes", []) or []
        if scenes:
            roots = list(scenes[j.get("scene", 0)].get("nodes", []))
        else:
            par = anim.parents(self.doc)
            roots = [i for i in range(len(nodes)) if par[i] < 0]
        out, seen, stack = [], set(), list(reversed(roots))
        while stack:
            i = stack.pop()
            if i in seen:
                continue
            seen.add(i)
            out.append(i)
            stack.extend(reversed(nodes[i].get("children", [])))
        return out

    def _load_mesh(self, m: int) -> tuple[list[_Prim], int]:
        doc, j = self.doc, self.doc.json
        mats = j.get("materials", []) or []
        out, skipped = [], 0
        for k, p in enumerate(j["meshes"][m]["primitives"]):
            where = f"meshes[{m}].primitives[{k}]"
            attrs = p["attributes"]
            mode = p.get("mode", 4)
            if mode not in TRIANGLE_MODES or "POSITION" not in attrs:
                skipped += 1
                continue
            if (p.get("extensions") or {}).keys() & set(_UNDECODABLE):
                skipped += 1
                continue
            pos = doc.read_accessor(attrs["POSITION"]).astype(np.float64)[:, :3]
            nv = len(pos)
            if "indices" in p:
                idx = doc.read_accessor(p["indices"])[:, 0].astype(np.int64)
                if len(idx) and (idx.min() < 0 or idx.max() >= nv):
                    raise InputError(f"{where}.indices refer to vertex {int(idx.max())} of {nv}", self.path)
            else:
                idx = np.arange(nv, dtype=np.int64)
            tris = _triangles(mode, idx)
            mat = mats[p["material"]] if "material" in p else {}
            bcf = (mat.get("pbrMetallicRoughness") or {}).get("baseColorFactor", [1.0, 1.0, 1.0, 1.0])
            color = np.clip(np.asarray(bcf, dtype=np.float64)[:3], 0.0, 1.0)
            vcol = None
            if "COLOR_0" in attrs:
                c = doc.read_accessor(attrs["COLOR_0"]).astype(np.float64)
                if len(c) == nv:
                    vcol = np.clip(c[:, :3], 0.0, 1.0)
            joints, weights = self._skin_attrs(attrs, nv)
            out.append(_Prim(pos, tris, color, vcol, joints, weights))
        return out, skipped

    def _skin_attrs(self, attrs: dict, nv: int):
        js, ws = [], []
        s = 0
        while f"JOINTS_{s}" in attrs and f"WEIGHTS_{s}" in attrs:
            jv = self.doc.read_accessor(attrs[f"JOINTS_{s}"], normalize=False)
            wv = self.doc.read_accessor(attrs[f"WEIGHTS_{s}"]).astype(np.float64)
            if len(jv) != nv or len(wv) != nv:
                break
            js.append(jv.astype(np.int64))
            ws.append(wv)
            s += 1
        if not js:
            return None, None
        J, W = np.concatenate(js, axis=1), np.maximum(np.concatenate(ws, axis=1), 0.0)
        tot = W.sum(axis=1, keepdims=True)
        W = np.where(tot > 0, W / np.where(tot > 0, tot, 1.0), 0.0)
        return J, W

    # -- posing ---------------------------------------------------------------------------------
    def times(self, n: int) -> np.ndarray:
        t0, t1 = self.asset.time_range()
        if n == 1 or t1 <= t0:
            return np.full(n, t0, dtype=np.float64)
        return np.linspace(t0, t1, n)

    def worlds(self, times) -> np.ndarray:
        """(nodes, T, 4, 4) world matrices of the nodes a frame needs."""
        return self.asset.sample_world(self.nodes, np.asarray(times, dtype=np.float64))

    def meshes(self, worlds: np.ndarray, k: int) -> list[Mesh]:
        """The posed meshes of frame ``k`` given :meth:`worlds`."""
        # Morph targets (primitive "targets", node/mesh "weights" and their animation channels)
        # are ignored: every primitive is drawn in its base shape, then skinned or transformed.
        out = []
        for n, m, s in self.items:
            jm = None
            if s is not None:
                jw = worlds[[self._slot[x] for x in self.skin_joints[s]], k]  # (J, 4, 4)
                jm = (jw @ self.skin_ibm[s])[:, :3, :]  # (J, 3, 4)
            for p in self.prims[m]:
                if jm is not None and p.joints is not None:
                    v = np.zeros_like(p.positions)
                    for c in range(p.joints.shape[1]):  # influences (<= 4 per set), not vertices
                        M = jm[p.joints[:, c]]  # (V, 3, 4)
                        v += p.weights[:, c:c + 1] * (np.einsum("vab,vb->va", M[:, :, :3], p.positions)
                                                      + M[:, :, 3])
                    unskinned = p.weights.sum(axis=1) == 0
                    if unskinned.any():
                        v[unskinned] = p.positions[unskinned]
                else:
                    W = worlds[self._slot[n], k]
                    v = p.positions @ W[:3, :3].T + W[:3, 3]
                out.append(Mesh(v, p.triangles, p.color, p.vertex_colors))
        return out


def _fmt_time(t: float, step: float) -> str:
    dec = 2 if step >= 0.05 or step == 0 else 3
    return f"t = {t:.{dec}f} s"


def render_asset(asset, frames: int, size, *, supersample: int = 1, return_depth: bool = False):
    """Render ``frames`` evenly spaced frames of ``asset`` from one fixed camera that frames the
    whole animation. Returns ``(images, times)`` (images as :func:`.render.render_frames` gives
    them, so ``(image, depth)`` pairs with ``return_depth``)."""
    scene = GltfScene(asset)
    w, h = int(size[0]), int(size[1])
    times = scene.times(frames)
    worlds = scene.worlds(times)
    framing = Framing((w, h))
    for k in range(frames):
        for mesh in scene.meshes(worlds, k):
            framing.add(mesh.vertices)
    images = render_frames(lambda k: scene.meshes(worlds, k), framing.camera(), (w, h),
                           n_frames=frames, ground=framing.ground(), supersample=supersample,
                           return_depth=return_depth)
    return images, times


def preview_sheet(asset, frames: int, size, *, supersample: int = 1):
    """Render ``frames`` evenly spaced frames of ``asset`` and lay them out; returns a PIL image."""
    images, times = render_asset(asset, frames, size, supersample=supersample)
    step = (times[-1] - times[0]) / (frames - 1) if frames > 1 else 0.0
    labels = [_fmt_time(float(t), step) for t in times]
    name = Path(asset.path).name if asset.path else "(new asset)"
    t0, t1 = asset.time_range()
    anim_txt = f"{t0:.2f}-{t1:.2f} s" if t1 > t0 else "no animation"
    title = f"{name}  |  {frames} frame{'s' if frames != 1 else ''}, {anim_txt}"
    return contact_sheet(images, labels, title)
