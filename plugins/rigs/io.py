"""Rig files: ``<name>.glb`` (the bind-pose skinned hand, nodes named ``<side>_<joint>``) and
``<name>.json`` (DOFs with limits, tip sites and normals, anatomy figures).

JSON schema (``"schema": "hoconv.rig"``, ``"schema_version": 1``)::

    {
      "schema": "hoconv.rig", "schema_version": 1,
      "name": "adult_right", "side": "right", "description": "...", "file": "adult_right.glb",
      "units": "m", "space": "wrist at the origin, fingers -Z, back of the hand +Y",
      "joints": [the 26 joint names],
      "anatomy": {"hand_length": m, "palm_width": m, "segments": {joint: m},   # HandRig.anatomy():
                                        # joint centres (wrist -> middle_tip, index -> little MCP)
                  "skin": {"hand_length": m,        # wrist joint plane to the middle fingertip
                           "hand_breadth": m,       # across the knuckles
                           "palm_thickness": m, "middle_finger_length": m,
                           "pad_depth": {finger: m}}},   # distal bone axis to the pad surface
      "dofs": [{"joint": "thumb_metacarpal", "kind": "flex", "axis": [x, y, z],
                "lower": rad, "upper": rad, "lower_deg": deg, "upper_deg": deg}, ... 20],
      "tips": {"thumb": {"joint": "thumb_tip", "position": [x, y, z], "normal": [x, y, z]}, ...},
      "mesh": {"vertices": V, "faces": F, "max_influences": 4, ...checks},
      "build": {...how it was made}
    }

The glb holds the skeleton (rest translation/rotation of each joint node, relative to its parent),
the mesh with POSITION/NORMAL/JOINTS_0/WEIGHTS_0 (joint indices in :data:`hoconv.hand.JOINTS`
order) and the inverse bind matrices. Of the JSON, :func:`load_rig_files` reads ``name``,
``side``, ``description``, ``file``, ``dofs`` and ``tips.*.normal``; the rest is informative.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from hoconv.errors import RigError
from hoconv.hand import FINGERS, JOINT_INDEX, JOINTS, Dof, HandRig, tip_joint

SCHEMA = "hoconv.rig"
SCHEMA_VERSION = 1
GENERATOR = "hoconv rig builder"


def _floats(v) -> list[float]:
    return [float(x) for x in np.asarray(v, dtype=np.float64).ravel()]


def rig_json(rig: HandRig, file: str) -> dict:
    """The JSON sidecar of ``rig`` (see the module docstring)."""
    world = rig.rest_world()
    an = rig.anatomy()
    anatomy = {"hand_length": an["hand_length"], "palm_width": an["palm_width"],
               "segments": an["segments"]}
    if rig.meta.get("skin_anatomy"):
        anatomy["skin"] = rig.meta["skin_anatomy"]
    tips = {}
    for k, f in enumerate(FINGERS):
        j = JOINT_INDEX[tip_joint(f)]
        tips[f] = {"joint": tip_joint(f), "position": _floats(world[j, :3, 3]),
                   "normal": _floats(rig.tip_normals[k])}
    dofs = [{"joint": d.joint, "kind": d.kind, "axis": _floats(d.axis),
             "lower": float(d.lower), "upper": float(d.upper),
             "lower_deg": round(float(np.degrees(d.lower)), 6),
             "upper_deg": round(float(np.degrees(d.upper)), 6)} for d in rig.dofs]
    out = {
        "schema": SCHEMA, "schema_version": SCHEMA_VERSION,
        "name": rig.name, "side": rig.side, "description": rig.description, "file": file,
        "units": "m", "space": "wrist joint at the origin, fingers along -Z, back of the hand +Y",
        "joints": list(JOINTS),
        "anatomy": anatomy,
        "dofs": dofs,
        "tips": tips,
        "mesh": {"vertices": int(len(rig.vertices)), "faces": int(len(rig.faces)), "max_influences": 4,
                 **rig.meta.get("mesh_checks", {})},
    }
    if rig.meta.get("build"):
        out["build"] = rig.meta["build"]
    return out


def save_rig(rig: HandRig, directory) -> tuple[Path, Path]:
    """Write ``<name>.glb`` and ``<name>.json`` into ``directory``; return both paths. The bytes
    depend only on the rig (no time stamps, no absolute paths)."""
    from hoconv_plugins.gltf.document import new_document, write_glb
    from hoconv_plugins.gltf.handwriter import add_hand

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    glb = directory / f"{rig.name}.glb"
    js = directory / f"{rig.name}.json"
    doc = new_document(GENERATOR)
    doc.json["scenes"] = [{"nodes": []}]
    doc.json["scene"] = 0
    add_hand(doc, rig, None)
    tmp = glb.with_suffix(".glb.tmp")
    write_glb(doc, tmp)
    os.replace(tmp, glb)
    text = json.dumps(rig_json(rig, glb.name), indent=2, ensure_ascii=False, allow_nan=False) + "\n"
    tmp = js.with_suffix(".json.tmp")
    tmp.write_text(text, encoding="utf-8", newline="\n")
    os.replace(tmp, js)
    return glb, js


def read_rig_json(json_path) -> dict:
    json_path = Path(json_path)
    try:
        data = json.loads(json_path.read_text(encoding="utf-8"))
    except OSError as e:
        raise RigError(f"cannot read rig description: {e.strerror}", json_path) from None
    except ValueError as e:
        raise RigError(f"rig description is not valid JSON: {e}", json_path) from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise RigError(f"not a hoconv rig description (schema must be {SCHEMA!r})", json_path)
    if data.get("schema_version") != SCHEMA_VERSION:
        raise RigError(f"rig schema version {data.get('schema_version')!r} is not supported "
                       f"(this hoconv reads {SCHEMA_VERSION})", json_path)
    for key in ("name", "side", "file", "dofs", "tips"):
        if key not in data:
            raise RigError(f"rig description has no {key!r}", json_path)
    return data


def load_rig_files(json_path) -> HandRig:
    """A HandRig from a rig JSON and the glb it names (skeleton from the glb nodes' rest TRS, mesh
    and skin from the glb, DOFs and tip normals from the JSON)."""
    from hoconv_plugins.gltf.animation import node_rest_trs
    from hoconv_plugins.gltf.document import load

    json_path = Path(json_path)
    data = read_rig_json(json_path)
    side = data["side"]
    glb = json_path.with_name(data["file"])
    doc = load(glb)
    t = doc.json
    nodes = t.get("nodes", [])
    by_name = {n.get("name"): i for i, n in enumerate(nodes)}
    trans = np.zeros((26, 3))
    rots = np.zeros((26, 4))
    node_of = np.zeros(26, dtype=np.int64)
    for k, joint in enumerate(JOINTS):
        name = f"{side}_{joint}"
        if name not in by_name:
            raise RigError(f"rig file has no joint node {name!r}", glb)
        node_of[k] = by_name[name]
        tr, q, s = node_rest_trs(nodes[by_name[name]])
        if not np.allclose(s, 1.0, atol=1e-6):
            raise RigError(f"joint node {name!r} is scaled; rig joints must not be", glb)
        trans[k], rots[k] = tr, q
    skinned = [n for n in nodes if "mesh" in n and "skin" in n]
    if len(skinned) != 1:
        raise RigError(f"rig file must hold one skinned mesh node, found {len(skinned)}", glb)
    skin = t["skins"][skinned[0]["skin"]]
    joint_map = {node: k for k, node in enumerate(node_of)}
    try:
        remap = np.array([joint_map[n] for n in skin["joints"]], dtype=np.int64)
    except KeyError:
        raise RigError("the skin uses nodes that are not hand joints", glb) from None
    prims = t["meshes"][skinned[0]["mesh"]]["primitives"]
    if len(prims) != 1:
        raise RigError(f"rig mesh must have one primitive, found {len(prims)}", glb)
    attr = prims[0]["attributes"]
    verts = doc.read_accessor(attr["POSITION"])
    faces = doc.read_accessor(prims[0]["indices"]).reshape(-1, 3).astype(np.int64)
    sj = remap[doc.read_accessor(attr["JOINTS_0"]).astype(np.int64)]
    sw = doc.read_accessor(attr["WEIGHTS_0"])
    sj = np.where(sw > 0, sj, 0)
    dofs = []
    for d in data["dofs"]:
        dofs.append(Dof(str(d["joint"]), str(d["kind"]), tuple(float(x) for x in d["axis"]),
                        float(d["lower"]), float(d["upper"])))
    tip_normals = np.array([data["tips"][f]["normal"] for f in FINGERS], dtype=np.float64)
    meta = {"json": str(json_path), "anatomy": data.get("anatomy", {})}
    return HandRig(name=str(data["name"]), side=side, rest_translations=trans,
                   rest_rotations=rots, dofs=tuple(dofs), vertices=verts, faces=faces,
                   skin_joints=sj, skin_weights=sw, tip_normals=tip_normals,
                   description=str(data.get("description", "")), file=str(glb), meta=meta)
