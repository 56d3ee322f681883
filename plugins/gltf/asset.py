"""GltfAsset: the glTF document behind the format-neutral :class:`hoconv.asset.Asset` API."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hoconv.asset import Asset
from hoconv.errors import InputError

from . import animation as anim
from .document import GltfDocument


class GltfAsset(Asset):
    format = "gltf"

    def __init__(self, doc: GltfDocument, path: Path | None = None):
        self.doc = doc
        self.path = path

    # -- names ----------------------------------------------------------------------------------
    def _nodes(self) -> list[dict]:
        return self.doc.json.get("nodes", []) or []

    def node_names(self) -> list[str]:
        return [n.get("name", f"#{i}") for i, n in enumerate(self._nodes())]

    def node_index(self, name: str) -> int:
        """Index of the node called ``name`` (or ``#<index>``); InputError if missing/ambiguous."""
        if isinstance(name, (int, np.integer)):
            return int(name)
        names = self.node_names()
        hits = [i for i, n in enumerate(names) if n == name]
        if not hits and name.startswith("#") and name[1:].isdigit() and int(name[1:]) < len(names):
            return int(name[1:])
        if not hits:
            raise InputError(f"no node named {name!r}", self.path)
        if len(hits) > 1:
            raise InputError(f"{len(hits)} nodes are named {name!r}; names must be unique", self.path)
        return hits[0]

    def node_parents(self) -> np.ndarray:
        return anim.parents(self.doc)

    def subtree(self, name) -> list[int]:
        nodes = self._nodes()
        out, stack = [], [self._index_of(name)]
        while stack:
            i = stack.pop()
            out.append(i)
            stack.extend(reversed(nodes[i].get("children", [])))
        return out

    def _index_of(self, node) -> int:
        return int(node) if isinstance(node, (int, np.integer)) else self.node_index(node)

    def rest_local(self, name) -> np.ndarray:
        return anim.node_rest_matrix(self._nodes()[self._index_of(name)])

    def mesh_triangles(self, name):
        node = self._nodes()[self._index_of(name)]
        if "mesh" not in node:
            return None
        vs, fs, n = [], [], 0
        for p in self.doc.json["meshes"][node["mesh"]].get("primitives", []):
            if p.get("mode", 4) != 4 or "POSITION" not in p.get("attributes", {}):
                continue
            v = self.doc.read_accessor(p["attributes"]["POSITION"]).astype(np.float64)
            f = self.doc.read_accessor(p["indices"]).reshape(-1, 3).astype(np.int64) if "indices" in p else \
                np.arange(len(v) - len(v) % 3).reshape(-1, 3)
            vs.append(v)
            fs.append(f + n)
            n += len(v)
        if not vs:
            return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
        return np.vstack(vs), np.vstack(fs)

    def check_keys(self) -> None:
        for a, an in enumerate(self.doc.json.get("animations", []) or []):
            for s in an.get("samplers", []):
                for acc in (s.get("input"), s.get("output")):
                    if acc is not None and not np.all(np.isfinite(self.doc.read_accessor(acc))):
                        name = an.get("name", f"#{a}")
                        raise InputError(f"animation {name!r} has NaN or infinite keys (accessor {acc})", self.path)

    def tagged_objects(self) -> list[tuple[str, dict]]:
        out = []
        for i, n in enumerate(self._nodes()):
            tag = (n.get("extras") or {}).get("hoconv") if isinstance(n.get("extras"), dict) else None
            if isinstance(tag, dict) and "object" in tag:
                out.append((n.get("name", f"#{i}"), tag))
        return out

    def animation_names(self) -> list[str]:
        return [a.get("name", f"#{i}") for i, a in enumerate(self.doc.json.get("animations", []) or [])]

    def _animation_ids(self, animation: str | None) -> list[int]:
        names = self.animation_names()
        if animation is None:
            return list(range(len(names)))
        if animation in names:
            return [names.index(animation)]
        raise InputError(f"no animation named {animation!r} (have: {', '.join(names) or 'none'})", self.path)

    def time_range(self, animation: str | None = None) -> tuple[float, float]:
        ids = self._animation_ids(animation)
        if not ids:
            return (0.0, 0.0)
        spans = [anim.duration(self.doc, a) for a in ids]
        return (min(s[0] for s in spans), max(s[1] for s in spans))

    def sample_world(self, nodes, times, animation: str | None = None) -> np.ndarray:
        ids = [self.node_index(n) if isinstance(n, str) else int(n) for n in nodes]
        return anim.world_matrices(self.doc, ids, times, self._animation_ids(animation))

    # -- inspect --------------------------------------------------------------------------------
    def summary(self) -> dict:
        t = self.doc.json
        par = anim.parents(self.doc)
        nodes = []
        for i, n in enumerate(self._nodes()):
            entry = {"index": i, "name": n.get("name", f"#{i}"),
                     "parent": None if par[i] < 0 else int(par[i]),
                     "children": len(n.get("children", []))}
            for key in ("mesh", "skin", "camera"):
                if key in n:
                    entry[key] = n[key]
            if isinstance(n.get("extras"), dict) and "hoconv" in n["extras"]:
                entry["hoconv"] = n["extras"]["hoconv"]
            nodes.append(entry)
        anims = []
        for i, a in enumerate(t.get("animations", []) or []):
            start, end = anim.duration(self.doc, i)
            interps = sorted({s.get("interpolation", "LINEAR") for s in a.get("samplers", [])})
            targets = sorted({self.node_names()[c["target"]["node"]] for c in a.get("channels", [])
                              if "node" in c["target"]})
            anims.append({"index": i, "name": a.get("name", f"#{i}"), "start": start, "end": end,
                          "duration": end - start, "channels": len(a.get("channels", [])),
                          "samplers": len(a.get("samplers", [])), "interpolations": interps,
                          "nodes": targets})
        skins = [{"index": i, "name": s.get("name", f"#{i}"), "joints": len(s["joints"]),
                  "joint_names": [self.node_names()[j] for j in s["joints"]]}
                 for i, s in enumerate(t.get("skins", []) or [])]
        meshes = []
        for i, m in enumerate(t.get("meshes", []) or []):
            verts = sum(t["accessors"][p["attributes"]["POSITION"]]["count"]
                        for p in m["primitives"] if "POSITION" in p["attributes"])
            meshes.append({"index": i, "name": m.get("name", f"#{i}"),
                           "primitives": len(m["primitives"]), "vertices": verts})
        extras = t.get("asset", {}).get("extras")
        return {
            "file": str(self.path) if self.path else None,
            "format": "gltf",
            "generator": t.get("asset", {}).get("generator"),
            "version": t.get("asset", {}).get("version"),
            "scenes": len(t.get("scenes", []) or []),
            "nodes": nodes, "meshes": meshes, "skins": skins, "animations": anims,
            "materials": len(t.get("materials", []) or []),
            "images": len(t.get("images", []) or []),
            "extensionsUsed": t.get("extensionsUsed", []),
            "extensionsRequired": t.get("extensionsRequired", []),
            "objects": [{"node": n, **tag} for n, tag in self.tagged_objects()],
            "hoconv": extras.get("hoconv") if isinstance(extras, dict) else None,
            "bytes": sum(len(b) for b in self.doc.buffers),
        }

    # -- attach hand ----------------------------------------------------------------------------
    def with_hand(self, rig, motion, *, animation=None, extras=None) -> "GltfAsset":
        from .handwriter import add_hand

        doc = self.doc.clone()
        add_hand(doc, rig, motion, animation=animation, extras=extras, path=self.path)
        return GltfAsset(doc, self.path)
