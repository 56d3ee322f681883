"""Tiny glTF assets built in code for tests."""
from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

from hoconv_plugins.gltf.document import GltfDocument, new_document, write_glb, write_gltf

FLOAT, USHORT = 5126, 5123


def cube_mesh(doc: GltfDocument, size: float = 0.1, name: str = "cube") -> int:
    """Append an indexed unit cube mesh (scaled by ``size``) and return its mesh index."""
    h = size / 2
    v = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)], dtype=np.float32)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.uint16)
    pos = doc.add_accessor(v, FLOAT, "VEC3", target=34962, minmax=True)
    idx = doc.add_accessor(f.reshape(-1, 1), USHORT, "SCALAR", target=34963)
    doc.json.setdefault("meshes", []).append({"name": name, "primitives": [{"attributes": {"POSITION": pos}, "indices": idx}]})
    return len(doc.json["meshes"]) - 1


def animated_cube(path: Path | None = None, *, interpolation: str = "LINEAR", unknown_extension: bool = False,
                  times=(0.0, 1.0, 2.0)) -> GltfDocument:
    """A cube node translated along +X (0 -> 1 -> 0.5 m) and rotated about Y by a 'move' animation."""
    doc = new_document("hoconv-tests")
    mesh = cube_mesh(doc)
    doc.json["nodes"] = [{"name": "cube", "mesh": mesh, "extras": {"hoconv": {"object": "cube"}, "note": "keep me"}}]
    doc.json["scenes"] = [{"nodes": [0], "name": "main"}]
    doc.json["scene"] = 0
    t = np.array(times, dtype=np.float32)[:, None]
    tin = doc.add_accessor(t, FLOAT, "SCALAR", minmax=True)
    n = len(times)
    if interpolation == "CUBICSPLINE":
        vals = np.zeros((n, 3, 3), dtype=np.float32)
        vals[:, 1, 0] = [0.0, 1.0, 0.5][:n]
        tr = doc.add_accessor(vals.reshape(-1, 3), FLOAT, "VEC3")
    else:
        tr = doc.add_accessor(np.array([[0, 0, 0], [1, 0, 0], [0.5, 0, 0]][:n], dtype=np.float32), FLOAT, "VEC3")
    doc.json["animations"] = [{"name": "move", "samplers": [{"input": tin, "output": tr, "interpolation": interpolation}],
                               "channels": [{"sampler": 0, "target": {"node": 0, "path": "translation"}}]}]
    if unknown_extension:
        doc.json["extensionsUsed"] = ["EXT_hoconv_test_unknown"]
        doc.json["extensionsRequired"] = ["EXT_hoconv_test_unknown"]
        doc.json["extensions"] = {"EXT_hoconv_test_unknown": {"payload": [1, 2, 3], "nested": {"a": None}}}
        doc.json["nodes"][0]["extensions"] = {"EXT_hoconv_test_unknown": {"tag": "x"}}
        doc.json["asset"]["unknownAssetKey"] = True
        doc.json["nodes"][0]["unknownNodeKey"] = {"deep": [1.5, "s"]}
        doc.json["meshes"][0]["extras"] = {"k": 1}
    if path is not None:
        (write_glb if Path(path).suffix == ".glb" else write_gltf)(doc, path)
    return doc


def rich_asset(dirpath: Path, vendor_extension: bool = False) -> Path:
    """A .gltf with external .bin buffers (two of them), an external PNG image, a texture, a
    material, a camera, two scenes, a sparse accessor, a skin and extras everywhere; with
    ``vendor_extension`` also an unknown extension (so a GLB copy cannot renumber buffers)."""
    dirpath = Path(dirpath)
    dirpath.mkdir(parents=True, exist_ok=True)
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=np.float32)
    uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], dtype=np.float32)
    idx = np.array([0, 1, 2, 2, 1, 3], dtype=np.uint16)
    joints = np.zeros((4, 4), dtype=np.uint8)
    joints[2:, 0] = 1
    weights = np.zeros((4, 4), dtype=np.float32)
    weights[:, 0] = 1.0
    ibm = np.tile(np.eye(4, dtype=np.float32).T.reshape(1, 16), (2, 1))
    ibm[1, 13] = -1.0  # joint 1 at y=1
    b0 = v.tobytes() + uv.tobytes() + idx.tobytes() + b"\0\0"
    b1 = joints.tobytes() + weights.tobytes() + ibm.tobytes()
    sparse_idx = np.array([1, 3], dtype=np.uint16).tobytes()
    sparse_val = np.array([[0, 0, 0.5], [0, 0, 0.25]], dtype=np.float32).tobytes()
    b1_off_sparse = len(b1)
    b1 += sparse_idx + sparse_val
    times = np.array([0, 0.5, 1.0], dtype=np.float32)
    rots = np.array([[0, 0, 0, 1], [0, 0, 0.3826834, 0.9238795], [0, 0, 0, 1]], dtype=np.float32)
    b1_off_anim = len(b1)
    b1 += times.tobytes() + rots.tobytes()
    (dirpath / "geometry.bin").write_bytes(b0)
    (dirpath / "skin data.bin").write_bytes(b1)
    png = _tiny_png()
    (dirpath / "tex.png").write_bytes(png)
    gl = {
        "asset": {"version": "2.0", "generator": "hoconv-tests rich", "copyright": "test", "extras": {"a": 1}},
        "extensionsUsed": ["VENDOR_unknown_thing"],
        "extensions": {"VENDOR_unknown_thing": {"table": [[1, 2], [3, 4]]}},
        "scene": 1,
        "scenes": [{"name": "first", "nodes": [0]}, {"name": "second", "nodes": [1, 2], "extras": {"s": 2}}],
        "nodes": [
            {"name": "quad", "mesh": 0, "extras": {"e": [1, 2]}},
            {"name": "skinned", "mesh": 0, "skin": 0},
            {"name": "root_joint", "children": [3], "translation": [0, 0, 0]},
            {"name": "tip_joint", "translation": [0, 1, 0], "extensions": {"VENDOR_unknown_thing": {"n": 1}}},
            {"name": "cam", "camera": 0, "matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 5, 1]},
        ],
        "cameras": [{"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.01, "aspectRatio": 1.5}}],
        "meshes": [{"name": "quad", "primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1, "JOINTS_0": 3, "WEIGHTS_0": 4},
                                                     "indices": 2, "material": 0, "mode": 4,
                                                     "targets": [{"POSITION": 6}]}],
                    "weights": [0.0], "extras": {"m": True}}],
        "materials": [{"name": "mat", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "baseColorFactor": [1, 0.5, 0.25, 1]},
                       "doubleSided": True}],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33648}],
        "images": [{"uri": "tex.png", "name": "tex"}],
        "skins": [{"joints": [2, 3], "inverseBindMatrices": 5, "skeleton": 2, "name": "skin"}],
        "accessors": [
            {"bufferView": 0, "componentType": FLOAT, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
            {"bufferView": 1, "componentType": FLOAT, "count": 4, "type": "VEC2"},
            {"bufferView": 2, "componentType": USHORT, "count": 6, "type": "SCALAR"},
            {"bufferView": 3, "componentType": 5121, "count": 4, "type": "VEC4"},
            {"bufferView": 4, "componentType": FLOAT, "count": 4, "type": "VEC4"},
            {"bufferView": 5, "componentType": FLOAT, "count": 2, "type": "MAT4"},
            {"componentType": FLOAT, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [0, 0, 0.5],
             "sparse": {"count": 2, "indices": {"bufferView": 6, "componentType": USHORT},
                        "values": {"bufferView": 7}}},
            {"bufferView": 8, "componentType": FLOAT, "count": 3, "type": "SCALAR", "min": [0], "max": [1]},
            {"bufferView": 9, "componentType": FLOAT, "count": 3, "type": "VEC4"},
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 48, "target": 34962},
            {"buffer": 0, "byteOffset": 48, "byteLength": 32, "target": 34962},
            {"buffer": 0, "byteOffset": 80, "byteLength": 12, "target": 34963},
            {"buffer": 1, "byteOffset": 0, "byteLength": 16},
            {"buffer": 1, "byteOffset": 16, "byteLength": 64},
            {"buffer": 1, "byteOffset": 80, "byteLength": 128},
            {"buffer": 1, "byteOffset": b1_off_sparse, "byteLength": 4},
            {"buffer": 1, "byteOffset": b1_off_sparse + 4, "byteLength": 24},
            {"buffer": 1, "byteOffset": b1_off_anim, "byteLength": 12},
            {"buffer": 1, "byteOffset": b1_off_anim + 12, "byteLength": 48},
        ],
        "buffers": [{"uri": "geometry.bin", "byteLength": len(b0)}, {"uri": "skin%20data.bin", "byteLength": len(b1)}],
        "animations": [{"name": "bend", "samplers": [{"input": 7, "output": 8}],
                        "channels": [{"sampler": 0, "target": {"node": 3, "path": "rotation"}}]}],
    }
    if not vendor_extension:
        del gl["extensionsUsed"], gl["extensions"], gl["nodes"][3]["extensions"]
    out = dirpath / "rich.gltf"
    out.write_text(json.dumps(gl, indent=1))
    return out


def _tiny_png() -> bytes:
    import zlib

    raw = b"\x00\xff\x80\x40" * 1  # 1x1 RGB, filter byte 0
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def data_uri(data: bytes) -> str:
    return "data:application/octet-stream;base64," + base64.b64encode(data).decode()
