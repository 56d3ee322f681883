"""Write the bundled objects as glTF assets with hoconv tags: ``examples/objects/<id>.glb`` + ``.json``.

    python -m hoconv_plugins.objects.build [OUT_DIR]

Deterministic: the same code writes the same bytes (float32 geometry, sorted JSON keys).
Node layout per object: the root node (``phone``, ``camera``, ``cup``, ``pestle``) carries
``extras.hoconv`` = :meth:`ObjectModel.description`; each part is a child node with its rest
transform (translation + rotation) and its mesh; each site is an empty child node of its part,
placed at the site point (``key_1`` ... ``key_hash``, ``button_top``, ...). Props (the mortar) are
top-level nodes tagged ``{"hoconv": {"prop": "<name>"}}`` so they are never taken for the object.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from hoconv import __version__, so3
from hoconv.asset import atomic_output
from hoconv_plugins.gltf.document import GltfDocument, new_document, write_glb

from .objects import OBJECT_IDS, ObjectModel, get_object

FLOAT, UINT = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
DEFAULT_OUT = Path(__file__).resolve().parents[2] / "examples" / "objects"


def _snap(x) -> np.ndarray:
    """float32 with float noise around zero (1e-17 from trigonometry, which numpy builds do not
    agree on) set to zero: the written bytes do not follow the numpy version."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(np.abs(x) < 1e-12, 0.0, x).astype(np.float32)


def _add_mesh(doc: GltfDocument, name: str, mesh, albedo) -> int:
    v = _snap(mesh.vertices)
    n = _snap(mesh.vertex_normals)
    f = np.asarray(mesh.faces, dtype=np.uint32).reshape(-1, 1)
    pos = doc.add_accessor(v, FLOAT, "VEC3", target=ARRAY_BUFFER, minmax=True)
    nor = doc.add_accessor(n, FLOAT, "VEC3", target=ARRAY_BUFFER)
    idx = doc.add_accessor(f, UINT, "SCALAR", target=ELEMENT_ARRAY_BUFFER)
    mats = doc.json.setdefault("materials", [])
    mats.append({"name": f"{name}_material", "pbrMetallicRoughness": {
        "baseColorFactor": [round(float(x), 4) for x in albedo] + [1.0], "metallicFactor": 0.0,
        "roughnessFactor": 0.7}})
    doc.json.setdefault("meshes", []).append({"name": name, "primitives": [
        {"attributes": {"POSITION": pos, "NORMAL": nor}, "indices": idx, "material": len(mats) - 1}]})
    return len(doc.json["meshes"]) - 1


def _trs(m) -> dict:
    t, q, _ = so3.decompose(m)
    out = {}
    if np.any(np.abs(t) > 1e-12):
        out["translation"] = [round(float(x), 7) for x in t]
    if abs(q[3] - 1.0) > 1e-12:
        out["rotation"] = [round(float(x), 7) for x in q]
    return out


def object_document(obj: ObjectModel) -> GltfDocument:
    doc = new_document(f"hoconv objects {__version__}")
    nodes: list[dict] = []
    index: dict[str, int] = {}
    roots = []
    for p in obj.parts:
        node = {"name": p.name, **_trs(p.rest)}
        if p.mesh is not None:
            node["mesh"] = _add_mesh(doc, p.name, p.mesh, p.albedo)
        if p.parent is None and p.role == "object":
            node["extras"] = {"hoconv": obj.description()}
        elif p.role == "prop":
            node["extras"] = {"hoconv": {"prop": p.name}}
        index[p.name] = len(nodes)
        nodes.append(node)
        if p.parent is None:
            roots.append(index[p.name])
        else:
            nodes[index[p.parent]].setdefault("children", []).append(index[p.name])
    for site, (part, point, _normal) in obj.sites.items():
        index[site] = len(nodes)
        nodes.append({"name": site, "translation": [round(float(x), 7) for x in point]})
        nodes[index[part]].setdefault("children", []).append(index[site])
    doc.json["nodes"] = nodes
    doc.json["scenes"] = [{"name": obj.id, "nodes": roots}]
    doc.json["scene"] = 0
    return doc


def object_json(obj: ObjectModel) -> dict:
    d = obj.description()
    d["meshes"] = {name: {"vertices": int(len(m.vertices)), "faces": int(len(m.faces)),
                          "watertight": bool(m.is_watertight),
                          "bounds": [[round(float(x), 5) for x in b] for b in m.bounds]}
                   for name, m in obj.meshes()}
    d["generator"] = f"hoconv objects {__version__}"
    return d


def build(out_dir=DEFAULT_OUT) -> list[Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for oid in OBJECT_IDS:
        obj = get_object(oid)
        with atomic_output(out_dir / f"{oid}.glb") as tmp:
            write_glb(object_document(obj), tmp)
        with atomic_output(out_dir / f"{oid}.json") as tmp:
            tmp.write_text(json.dumps(object_json(obj), indent=2, sort_keys=True) + "\n")
        written += [out_dir / f"{oid}.glb", out_dir / f"{oid}.json"]
    return written


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    for p in build(argv[0] if argv else DEFAULT_OUT):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
