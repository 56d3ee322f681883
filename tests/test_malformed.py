"""Malformed inputs: ``hoconv copy BAD out.glb`` exits 2 with exactly one line on stderr naming
the file and the specific problem, prints no traceback and leaves nothing in the output folder.

Every input is built in code from one small valid asset (``base_tree``), changed in one place.
"""
from __future__ import annotations

import base64
import json
import os
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from hoconv.cli import main

JSON_CHUNK, BIN_CHUNK = 0x4E4F534A, 0x004E4942
FLOAT, UBYTE, USHORT = 5126, 5121, 5123


# ------------------------------------------------------------------------------------------------
# a small valid asset: skinned, animated triangle with a morph target given as a sparse accessor
# ------------------------------------------------------------------------------------------------
def base_tree() -> tuple[dict, bytes]:
    blobs = [
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes(),      # 0 positions
        np.array([0, 1, 2], np.uint16).tobytes(),                                 # 1 indices
        np.array([0.0, 1.0], np.float32).tobytes(),                               # 2 key times
        np.array([[0, 0, 0], [0, 0.5, 0]], np.float32).tobytes(),                 # 3 translations
        np.tile(np.eye(4, dtype=np.float32).reshape(1, 16), (2, 1)).tobytes(),    # 4 inverse binds
        np.array([[0, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0]], np.uint8).tobytes(), # 5 joints
        np.array([[1, 0, 0, 0]] * 3, np.float32).tobytes(),                       # 6 weights
        np.array([2], np.uint16).tobytes(),                                       # 7 sparse indices
        np.array([[0, 0, 0.25]], np.float32).tobytes(),                           # 8 sparse values
    ]
    buf, views = b"", []
    for b in blobs:
        buf += b"\0" * (-len(buf) % 4)
        views.append({"buffer": 0, "byteOffset": len(buf), "byteLength": len(b)})
        buf += b
    buf += b"\0" * (-len(buf) % 4)
    views[0]["target"] = views[5]["target"] = views[6]["target"] = 34962
    views[1]["target"] = 34963
    tree = {
        "asset": {"version": "2.0", "generator": "hoconv malformed-corpus base"},
        "scene": 0,
        "scenes": [{"nodes": [0, 3]}],
        "nodes": [
            {"name": "root", "children": [1]},
            {"name": "joint0", "children": [2]},
            {"name": "joint1", "translation": [0, 1, 0]},
            {"name": "tri", "mesh": 0, "skin": 0},
        ],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "JOINTS_0": 5, "WEIGHTS_0": 6}, "indices": 1,
                                    "targets": [{"POSITION": 7}]}], "weights": [0]}],
        "skins": [{"joints": [1, 2], "inverseBindMatrices": 4}],
        "animations": [{"samplers": [{"input": 2, "output": 3}],
                        "channels": [{"sampler": 0, "target": {"node": 1, "path": "translation"}}]}],
        "accessors": [
            {"bufferView": 0, "componentType": FLOAT, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
            {"bufferView": 1, "componentType": USHORT, "count": 3, "type": "SCALAR"},
            {"bufferView": 2, "componentType": FLOAT, "count": 2, "type": "SCALAR", "min": [0], "max": [1]},
            {"bufferView": 3, "componentType": FLOAT, "count": 2, "type": "VEC3"},
            {"bufferView": 4, "componentType": FLOAT, "count": 2, "type": "MAT4"},
            {"bufferView": 5, "componentType": UBYTE, "count": 3, "type": "VEC4"},
            {"bufferView": 6, "componentType": FLOAT, "count": 3, "type": "VEC4"},
            {"componentType": FLOAT, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [0, 0, 0.25],
             "sparse": {"count": 1, "indices": {"bufferView": 7, "componentType": USHORT},
                        "values": {"bufferView": 8}}},
        ],
        "bufferViews": views,
        "buffers": [{"byteLength": len(buf)}],
    }
    return tree, buf


def glb_bytes(tree: dict | bytes, payload: bytes | None, *, version=2, length=None, magic=b"glTF") -> bytes:
    js = tree if isinstance(tree, bytes) else json.dumps(tree).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), JSON_CHUNK) + js
    if payload is not None:
        payload = payload + b"\0" * (-len(payload) % 4)
        body += struct.pack("<II", len(payload), BIN_CHUNK) + payload
    total = 12 + len(body) if length is None else length
    return struct.pack("<4sII", magic, version, total) + body


def write_glb(path: Path, tree, payload, **kw) -> Path:
    path.write_bytes(glb_bytes(tree, payload, **kw))
    return path


def gltf_with_data_uri(tree: dict, payload: bytes) -> dict:
    tree = json.loads(json.dumps(tree))
    tree["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(payload).decode()
    return tree


def write_gltf(path: Path, tree: dict, payload: bytes | None = None) -> Path:
    if payload is not None:
        tree = gltf_with_data_uri(tree, payload)
    path.write_text(json.dumps(tree))
    return path


def mutated_glb(mutate: Callable[[dict, bytearray], None]):
    """A case maker: the base GLB with ``mutate(tree, payload)`` applied."""
    def make(d: Path) -> Path:
        tree, payload = base_tree()
        payload = bytearray(payload)
        mutate(tree, payload)
        return write_glb(d / "bad.glb", tree, bytes(payload))
    return make


def external_bin(uri: str, *, create: dict[str, bytes] | None = None):
    """A case maker: a .gltf whose buffer is the external ``uri`` (files in ``create`` written)."""
    def make(d: Path) -> Path:
        tree, payload = base_tree()
        tree["buffers"][0]["uri"] = uri
        for name, data in (create or {}).items():
            p = d / name
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(payload if data is None else data)
        return write_gltf(d / "bad.gltf", tree)
    return make


# ------------------------------------------------------------------------------------------------
# the corpus
# ------------------------------------------------------------------------------------------------
@dataclass
class Case:
    id: str
    make: Callable[[Path], Path]    # builds the input in the given folder, returns its path
    expect: str | tuple[str, ...]   # distinctive substring(s) of the message
    path_in_message: bool = True    # the input path appears in the message


def _raw(name: str, data: bytes):
    def make(d: Path) -> Path:
        p = d / name
        p.write_bytes(data)
        return p
    return make


def _glb_raw(**kw):
    def make(d: Path) -> Path:
        tree, payload = base_tree()
        return write_glb(d / "bad.glb", tree, payload, **kw)
    return make


def _glb_file_fn(fn):
    def make(d: Path) -> Path:
        tree, payload = base_tree()
        p = d / "bad.glb"
        p.write_bytes(fn(glb_bytes(tree, payload)))
        return p
    return make


def _gltf_text(text: str | bytes, name="bad.gltf"):
    def make(d: Path) -> Path:
        p = d / name
        p.write_bytes(text.encode() if isinstance(text, str) else text)
        return p
    return make


def _gltf_mutated(mutate):
    def make(d: Path) -> Path:
        tree, payload = base_tree()
        tree = gltf_with_data_uri(tree, payload)
        mutate(tree)
        return write_gltf(d / "bad.gltf", tree)
    return make


def _set(fn):
    """mutated_glb for a tree-only change written as a lambda returning None."""
    return mutated_glb(lambda t, p: fn(t))


def _chunk_past_end(data: bytes) -> bytes:
    (jlen,) = struct.unpack_from("<I", data, 12)
    off = 20 + jlen  # BIN chunk header
    return data[:off] + struct.pack("<I", len(data)) + data[off + 4:]


def _bin_first(d: Path) -> Path:
    tree, payload = base_tree()
    js = json.dumps(tree).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(payload), BIN_CHUNK) + payload + struct.pack("<II", len(js), JSON_CHUNK) + js
    p = d / "bad.glb"
    p.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
    return p


def _bad_json_chunk(d: Path) -> Path:
    return write_glb(d / "bad.glb", b'{"asset": {"version": "2.0"},,}', None)


def _json_chunk_not_object(d: Path) -> Path:
    return write_glb(d / "bad.glb", b'[{"asset": {"version": "2.0"}}]', None)


def _dir_input(name):
    def make(d: Path) -> Path:
        p = d / name
        p.mkdir()
        return p
    return make


def _symlink_escape(d: Path) -> Path:
    tree, payload = base_tree()
    outside = d.parent / f"{d.name}-outside.bin"
    outside.write_bytes(payload)
    (d / "link.bin").symlink_to(outside)
    tree["buffers"][0]["uri"] = "link.bin"
    return write_gltf(d / "bad.gltf", tree)


def _deep_json(d: Path) -> Path:
    p = d / "bad.gltf"
    depth = 100_000
    p.write_text('{"asset": {"version": "2.0"}, "extras": ' + "[" * depth + "]" * depth + "}")
    return p


def _unpadded_json_chunk(d: Path) -> Path:
    js = b'{"asset":{"version":"2.0"}}      '  # 33 bytes
    assert len(js) == 33
    p = d / "bad.glb"
    p.write_bytes(struct.pack("<4sII", b"glTF", 2, 20 + len(js)) + struct.pack("<II", len(js), JSON_CHUNK) + js)
    return p


def _no_bin_chunk(d: Path) -> Path:
    tree, _ = base_tree()
    return write_glb(d / "bad.glb", tree, None)


def _cycle(t):
    t["nodes"][2]["children"] = [0]  # root -> joint0 -> joint1 -> root


def _two_parents(t):
    t["nodes"][3]["children"] = [2]  # joint1 is a child of joint0 and of tri


def _misalign(t, p):
    t["bufferViews"][0]["byteOffset"] = 2
    t["bufferViews"][0]["byteLength"] = 36


def _sparse_out_of_range(t, p):
    off = t["bufferViews"][7]["byteOffset"]
    p[off:off + 2] = struct.pack("<H", 7)  # element 7 of 3


CASES = [
    # -- the container -----------------------------------------------------------------------------
    Case("empty-glb", _raw("empty.glb", b""), "empty file"),
    Case("empty-gltf", _raw("empty.gltf", b""), "empty file"),
    Case("truncated-glb-header", _raw("bad.glb", b"glTF\x02\x00\x00\x00"), ("truncated GLB", "8 bytes")),
    Case("wrong-magic", _raw("bad.glb", b"GLTF\x02\x00\x00\x00\x0c\x00\x00\x00"), ("not a GLB file", "magic")),
    Case("json-in-glb", _gltf_text('{"asset": {"version": "2.0"}}', name="bad.glb"), "not a GLB file"),
    Case("glb-version-1", _glb_raw(version=1), "unsupported GLB version 1"),
    Case("header-length-too-big", _glb_file_fn(lambda b: b[:8] + struct.pack("<I", len(b) + 100) + b[12:]),
         "header says"),
    Case("header-length-too-small", _glb_file_fn(lambda b: b[:8] + struct.pack("<I", len(b) - 4) + b[12:]),
         "length mismatch"),
    Case("file-cut-short", _glb_file_fn(lambda b: b[:-40]), "truncated GLB"),
    Case("chunk-past-end", _glb_file_fn(_chunk_past_end), ("truncated GLB", "declares")),
    Case("chunk-length-not-4", _unpadded_json_chunk, "has length 33, not a multiple of 4"),
    Case("first-chunk-not-json", _bin_first, "does not start with a JSON chunk"),
    Case("two-bin-chunks", _glb_file_fn(lambda b: b[:8] + struct.pack("<I", len(b) + 12) + b[12:]
                                        + struct.pack("<II", 4, BIN_CHUNK) + b"\0" * 4),
         "more than one BIN chunk"),
    Case("missing-bin-chunk", _no_bin_chunk, "buffers[0] has no uri and there is no GLB BIN chunk for it"),
    # -- JSON ----------------------------------------------------------------------------------------
    Case("invalid-json-gltf", _gltf_text('{"asset": {"version": "2.0"}, "nodes": [}'), ("is not valid JSON", "line 1")),
    Case("invalid-json-glb-chunk", _bad_json_chunk, "GLB JSON chunk is not valid JSON"),
    Case("json-not-object-gltf", _gltf_text('[{"asset": {"version": "2.0"}}]'), "not a glTF file"),
    Case("json-not-object-glb", _json_chunk_not_object, "GLB JSON chunk is not a JSON object"),
    Case("nan-in-json", _gltf_text('{"asset": {"version": "2.0"}, "nodes": [{"translation": [NaN, 0, 0]}]}'),
         "NaN is not valid JSON"),
    Case("infinity-in-json", _gltf_text('{"asset": {"version": "2.0"}, "extras": -Infinity}'),
         "Infinity is not valid JSON"),
    Case("not-utf8", _gltf_text(b'{"asset": {"version": "2.0", "generator": "\xff\xfe"}}'), "not UTF-8"),
    Case("deeply-nested-json", _deep_json, ("JSON", "nest")),
    Case("json-lone-surrogate", _gltf_text('{"asset": {"version": "2.0"}, "nodes": [{"name": "\\ud800"}]}'),
         ("JSON", "surrogate")),
    Case("json-number-overflow", _gltf_text('{"asset": {"version": "2.0"}, "extras": {"big": 1e400}}'),
         ("JSON", "out of range")),
    # -- asset ---------------------------------------------------------------------------------------
    Case("missing-asset", _gltf_text('{"nodes": []}'), "asset.version"),
    Case("missing-asset-version", _gltf_text('{"asset": {"generator": "x"}}'), "asset.version"),
    Case("version-1.0", _gltf_text('{"asset": {"version": "1.0"}}'), "glTF version 1.0 is not supported"),
    Case("minversion-2.1", _gltf_text('{"asset": {"version": "2.1", "minVersion": "2.1"}}'), "minVersion 2.1"),
    # -- buffers and views ---------------------------------------------------------------------------
    Case("buffer-longer-than-data", _set(lambda t: t["buffers"][0].update(byteLength=t["buffers"][0]["byteLength"] + 400)),
         ("buffers[0] declares", "but its data has")),
    Case("buffer-bytelength-zero", _set(lambda t: t["buffers"][0].update(byteLength=0)), "byteLength >= 1"),
    Case("view-past-buffer", _set(lambda t: t["bufferViews"][8].update(byteLength=400)), ("bufferViews[8] spans bytes", "but buffers[0] has")),
    Case("view-buffer-index", _set(lambda t: t["bufferViews"][0].update(buffer=3)), "bufferViews[0].buffer = 3 is not a valid index"),
    Case("view-bad-stride", _set(lambda t: t["bufferViews"][0].update(byteStride=6)), "byteStride 6"),
    Case("accessor-past-view", _set(lambda t: t["accessors"][0].update(count=30)), ("accessors[0] needs bytes", "bufferViews[0]")),
    Case("accessor-offset-past-view", _set(lambda t: t["accessors"][3].update(byteOffset=16)), "accessors[3] needs bytes"),
    Case("accessor-misaligned", mutated_glb(_misalign), "accessors[0] is not aligned"),
    Case("accessor-componenttype", _set(lambda t: t["accessors"][1].update(componentType=5124)),
         "accessors[1].componentType 5124 is not a glTF component type"),
    Case("accessor-type", _set(lambda t: t["accessors"][0].update(type="VEC5")), "accessors[0].type 'VEC5'"),
    Case("accessor-count-zero", _set(lambda t: t["accessors"][0].update(count=0)), "accessors[0].count"),
    Case("accessor-view-index", _set(lambda t: t["accessors"][0].update(bufferView=42)), "accessors[0].bufferView = 42"),
    Case("sparse-indices-out-of-range", mutated_glb(_sparse_out_of_range), "accessors[7].sparse.indices refer to element 7"),
    Case("sparse-count-too-big", _set(lambda t: t["accessors"][7]["sparse"].update(count=9)), "accessors[7].sparse.count"),
    # -- references ----------------------------------------------------------------------------------
    Case("scene-index", _set(lambda t: t.update(scene=4)), "scene = 4 is not a valid index"),
    Case("scene-node-index", _set(lambda t: t["scenes"][0].update(nodes=[0, 17])), "scenes[0].nodes = 17"),
    Case("node-child-out-of-range", _set(lambda t: t["nodes"][1].update(children=[2, 99])),
         "nodes[1].children = 99 is not a valid index into nodes (4 entries)"),
    Case("node-child-negative", _set(lambda t: t["nodes"][1].update(children=[-1])), "nodes[1].children = -1"),
    Case("node-cycle", _set(_cycle), "cycle"),
    Case("node-self-child", _set(lambda t: t["nodes"][3].update(children=[3])), "cycle through nodes[3]"),
    Case("node-two-parents", _set(_two_parents), "nodes[2] has two parents"),
    Case("node-mesh-index", _set(lambda t: t["nodes"][3].update(mesh=5)), "nodes[3].mesh = 5"),
    Case("node-bad-translation", _set(lambda t: t["nodes"][2].update(translation=[0, 1])), "nodes[2].translation must be 3 finite numbers"),
    Case("node-not-object", _set(lambda t: t["nodes"].append(7)), "nodes[4] is not an object"),
    Case("mesh-attribute-index", _set(lambda t: t["meshes"][0]["primitives"][0]["attributes"].update(NORMAL=50)),
         "meshes[0].primitives[0].attributes.NORMAL = 50"),
    Case("mesh-no-primitives", _set(lambda t: t["meshes"][0].update(primitives=[])), "meshes[0] has no primitives"),
    Case("sampler-index-out-of-range", _set(lambda t: t["animations"][0]["channels"][0].update(sampler=5)),
         "animations[0].channels[0].sampler = 5 is not a valid sampler index (1 samplers)"),
    Case("sampler-input-index", _set(lambda t: t["animations"][0]["samplers"][0].update(input=33)),
         "animations[0].samplers[0].input = 33"),
    Case("sampler-output-count", _set(lambda t: t["animations"][0]["samplers"][0].update(output=0)),
         "3 output values do not fit 2 key times"),
    Case("sampler-interpolation", _set(lambda t: t["animations"][0]["samplers"][0].update(interpolation="SMOOTH")),
         "'SMOOTH' is not LINEAR, STEP or CUBICSPLINE"),
    Case("channel-target-node-out-of-range", _set(lambda t: t["animations"][0]["channels"][0]["target"].update(node=99)),
         "animations[0].channels[0].target.node = 99"),
    Case("channel-target-path", _set(lambda t: t["animations"][0]["channels"][0]["target"].update(path="position")),
         "target.path 'position' is not a glTF path"),
    Case("skin-joint-out-of-range", _set(lambda t: t["skins"][0].update(joints=[1, 99])), "skins[0].joints = 99"),
    Case("skin-ibm-too-short", _set(lambda t: t["skins"][0].update(joints=[0, 1, 2])), "inverseBindMatrices must be MAT4 with >= 3"),
    # -- wrong JSON types where a list / object / number is required (found by fuzzing) ----------------
    Case("children-not-list", _set(lambda t: t["nodes"][0].update(children=1)), "nodes[0].children"),
    Case("children-null", _set(lambda t: t["nodes"][1].update(children=None)), "nodes[1].children"),
    Case("scene-nodes-not-list", _set(lambda t: t["scenes"][0].update(nodes=True)), "scenes[0].nodes"),
    Case("targets-not-list", _set(lambda t: t["meshes"][0]["primitives"][0].update(targets=3)),
         "meshes[0].primitives[0].targets"),
    Case("target-not-object", _set(lambda t: t["meshes"][0]["primitives"][0].update(targets=[5])),
         "meshes[0].primitives[0].targets[0]"),
    Case("componenttype-list", _set(lambda t: t["accessors"][0].update(componentType=[5126])), "accessors[0].componentType"),
    Case("accessor-type-object", _set(lambda t: t["accessors"][0].update(type={"VEC3": 1})), "accessors[0].type"),
    Case("sparse-byteoffset-string", _set(lambda t: t["accessors"][7]["sparse"]["indices"].update(byteOffset="0")),
         "accessors[7].sparse.indices.byteOffset"),
    Case("sparse-byteoffset-negative", _set(lambda t: t["accessors"][7]["sparse"]["values"].update(byteOffset=-4)),
         "accessors[7].sparse.values.byteOffset"),
    Case("images-not-list", _set(lambda t: t.update(images=5)), "'images' is not a list"),
    Case("pbr-not-object", _set(lambda t: t.update(materials=[{"pbrMetallicRoughness": [1]}])),
         "materials[0].pbrMetallicRoughness"),
    # -- resources -------------------------------------------------------------------------------------
    Case("uri-http", external_bin("http://example.com/scene.bin"), ("buffers[0]", "no http: URIs")),
    Case("uri-https", external_bin("https://example.com/scene.bin"), ("buffers[0]", "no https: URIs")),
    Case("uri-file-scheme", external_bin("file:///etc/hostname"), "no file: URIs"),
    Case("uri-absolute-path", external_bin("/etc/hostname"), "absolute path '/etc/hostname'"),
    Case("uri-parent-escape", external_bin("../outside.bin"), "'../outside.bin', which is outside the file's folder"),
    Case("uri-nested-escape", external_bin("sub/../../x.bin", create={"sub/keep": b""}), "outside the file's folder"),
    Case("uri-symlink-escape", _symlink_escape, "outside the file's folder"),
    Case("uri-missing-bin", external_bin("scene.bin"), "'scene.bin', which does not exist"),
    Case("uri-bin-too-short", external_bin("scene.bin", create={"scene.bin": b"\0" * 8}), ("buffers[0] declares", "its data has 8")),
    Case("uri-nul-byte", external_bin("scene%00.bin"), ("buffers[0] refers to", "scene%00.bin")),
    Case("uri-name-too-long", external_bin("x" * 300 + ".bin"), "buffers[0] refers to"),
    Case("data-uri-bad-base64", _gltf_mutated(lambda t: t["buffers"][0].update(uri="data:application/octet-stream;base64,@@@not-base64@@@")),
         "data URI that is not valid base64"),
    Case("data-uri-no-comma", _gltf_mutated(lambda t: t["buffers"][0].update(uri="data:application/octet-stream;base64")),
         "malformed data URI"),
    Case("image-uri-escape", _gltf_mutated(lambda t: t.update(images=[{"uri": "../tex.png"}])), "images[0] refers to '../tex.png'"),
    # -- the input argument ------------------------------------------------------------------------------
    Case("directory-named-glb", _dir_input("scene.glb"), "is a directory"),
    Case("directory", _dir_input("scene"), ("unsupported file type",)),
    Case("missing-input", lambda d: d / "nope.glb", "no such file"),
    Case("unknown-extension", _gltf_text('{"asset": {"version": "2.0"}}', name="scene.txt"),
         ("unsupported file type '.txt'", "readable: ", ".glb, .gltf")),
]

assert len(CASES) >= 25 and len({c.id for c in CASES}) == len(CASES)


def _expect(case):
    return (case.expect,) if isinstance(case.expect, str) else case.expect


def _check_failure(rc, out, err, case, bad, outdir, before, expect=True):
    assert rc == 2, f"exit {rc} (want 2); stderr: {err!r}"
    assert "Traceback" not in err, err
    assert err.endswith("\n") and err.count("\n") == 1, f"stderr is not exactly one line: {err!r}"
    assert err.startswith("hoconv: "), err
    assert "internal error" not in err, err
    if case.path_in_message:
        assert str(bad) in err, f"message does not name the input {bad}: {err!r}"
    for s in _expect(case) if expect else ():
        assert s in err, f"{s!r} not in {err!r}"
    assert out == "", out
    assert sorted(os.listdir(outdir)) == before, f"output folder changed: {sorted(os.listdir(outdir))}"


@pytest.fixture
def dirs(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    out.mkdir()
    return src, out


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_malformed_input(case, dirs, capsys):
    src, outdir = dirs
    bad = case.make(src)
    snapshot = {p: p.read_bytes() for p in src.rglob("*") if p.is_file() and not p.is_symlink()}
    target = outdir / "out.glb"
    capsys.readouterr()
    rc = main(["copy", str(bad), str(target)])
    out, err = capsys.readouterr()
    _check_failure(rc, out, err, case, bad, outdir, [])
    # the input folder is untouched
    assert {p: p.read_bytes() for p in src.rglob("*") if p.is_file() and not p.is_symlink()} == snapshot


SUBPROCESS_CASES = ["empty-glb", "glb-version-1", "nan-in-json", "node-cycle", "uri-parent-escape",
                    "missing-input", "deeply-nested-json"]


@pytest.mark.parametrize("case", [c for c in CASES if c.id in SUBPROCESS_CASES], ids=lambda c: c.id)
def test_malformed_input_console_script(case, dirs, hoconv_exe):
    src, outdir = dirs
    bad = case.make(src)
    proc = subprocess.run([hoconv_exe, "copy", str(bad), str(outdir / "out.glb")],
                          capture_output=True, text=True, timeout=120)
    _check_failure(proc.returncode, proc.stdout, proc.stderr, case, bad, outdir, [])


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_malformed_input_inspect(case, dirs, capsys):
    """``hoconv inspect`` reads through the same loader: same one-line exit-2 failure."""
    src, outdir = dirs
    bad = case.make(src)
    capsys.readouterr()
    rc = main(["inspect", str(bad)])
    out, err = capsys.readouterr()
    _check_failure(rc, out, err, case, bad, outdir, [])


INSPECT_ONLY = [  # the copy of these is fine (hoconv keeps what it does not use); inspect must not crash
    ("time-min-not-list", lambda t: t["accessors"][2].update(min=0), "accessors[2].min"),
    ("time-min-string", lambda t: t["accessors"][2].update(min=["a"]), "accessors[2].min"),
    ("time-max-empty", lambda t: t["accessors"][2].update(max=[]), "accessors[2].max"),
    ("node-name-list", lambda t: t["nodes"][1].update(name=["joint0"]), "nodes[1].name"),
    ("extensions-used-numbers", lambda t: t.update(extensionsUsed=[1]), "extensionsUsed"),
]


@pytest.mark.parametrize("mutate,expect", [c[1:] for c in INSPECT_ONLY], ids=[c[0] for c in INSPECT_ONLY])
def test_inspect_type_confusion(mutate, expect, dirs, capsys):
    src, outdir = dirs
    tree, payload = base_tree()
    mutate(tree)
    bad = write_glb(src / "bad.glb", tree, payload)
    capsys.readouterr()
    rc = main(["inspect", str(bad)])
    out, err = capsys.readouterr()
    # either a sensible summary (exit 0) or a one-line exit-2 message naming the problem; never exit 1
    assert rc in (0, 2), f"exit {rc}: {err!r}"
    assert "Traceback" not in err and "internal error" not in err, err
    if rc == 2:
        assert err.count("\n") == 1 and str(bad) in err and expect in err, err


def test_base_asset_is_valid(dirs, capsys, assert_lossless):
    src, outdir = dirs
    tree, payload = base_tree()
    for p in (write_glb(src / "ok.glb", tree, payload), write_gltf(src / "ok.gltf", tree, payload)):
        target = outdir / f"copy_{p.suffix[1:]}.glb"
        assert main(["copy", str(p), str(target)]) == 0, capsys.readouterr().err
        assert_lossless(p, target)


@pytest.mark.node
def test_base_asset_passes_khronos_validator(dirs):
    import clients

    src, _ = dirs
    tree, payload = base_tree()
    report = clients.validate(write_glb(src / "ok.glb", tree, payload))
    assert report["numErrors"] == 0, clients.describe_errors(report)


def test_failure_keeps_existing_output(dirs, capsys):
    src, outdir = dirs
    target = outdir / "out.glb"
    target.write_bytes(b"previous contents")
    bad = src / "bad.glb"
    bad.write_bytes(b"glTF\x01\x00\x00\x00\x0c\x00\x00\x00")
    assert main(["copy", str(bad), str(target)]) == 2
    assert target.read_bytes() == b"previous contents"
    assert sorted(os.listdir(outdir)) == ["out.glb"]


def test_verbose_shows_traceback(dirs, capsys):
    src, outdir = dirs
    bad = src / "bad.glb"
    bad.write_bytes(b"glTF\x01\x00\x00\x00\x0c\x00\x00\x00")
    assert main(["copy", "-v", str(bad), str(outdir / "out.glb")]) == 2
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err
    assert "InputError" in err
    last = err.rstrip("\n").splitlines()[-1]
    assert last.startswith("hoconv: ") and str(bad) in last and "unsupported GLB version 1" in last
    assert os.listdir(outdir) == []


def test_verbose_shows_traceback_console_script(dirs, hoconv_exe):
    src, outdir = dirs
    bad = src / "bad.gltf"
    bad.write_text('{"asset": {"version": "1.0"}}')
    proc = subprocess.run([hoconv_exe, "-v", "copy", str(bad), str(outdir / "out.glb")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback (most recent call last)" in proc.stderr
    assert proc.stderr.rstrip("\n").splitlines()[-1] == f"hoconv: {bad}: glTF version 1.0 is not supported (hoconv reads glTF 2.x)"


# ------------------------------------------------------------------------------------------------
# the output argument
# ------------------------------------------------------------------------------------------------
def _good(src: Path, name="scene.glb") -> Path:
    tree, payload = base_tree()
    return write_glb(src / name, tree, payload)


@pytest.mark.parametrize("spelling", ["same", "dot-segment", "symlink", "hardlink"])
def test_out_equal_in_is_refused(dirs, capsys, spelling):
    src, _ = dirs
    good = _good(src)
    before = good.read_bytes()
    out = {"same": good, "dot-segment": src / "." / "scene.glb",
           "symlink": src / "link.glb", "hardlink": src / "hard.glb"}[spelling]
    if spelling == "symlink":
        out.symlink_to(good)
    if spelling == "hardlink":
        os.link(good, out)
    listing = sorted(os.listdir(src))
    rc = main(["copy", str(good), str(out)])
    _, err = capsys.readouterr()
    assert rc == 2, err
    assert err.count("\n") == 1 and "output is the input file" in err and "--in-place" in err
    assert "Traceback" not in err
    assert good.read_bytes() == before
    assert sorted(os.listdir(src)) == listing  # no temp files


def test_out_equal_in_is_refused_console_script(dirs, hoconv_exe):
    src, _ = dirs
    good = _good(src)
    before = good.read_bytes()
    proc = subprocess.run([hoconv_exe, "copy", str(good), str(good)], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "output is the input file" in proc.stderr and str(good) in proc.stderr
    assert good.read_bytes() == before and os.listdir(src) == ["scene.glb"]


def test_in_place_is_allowed(dirs, capsys, assert_lossless):
    src, outdir = dirs
    good = _good(src)
    reference = outdir / "reference.glb"
    reference.write_bytes(good.read_bytes())
    assert main(["copy", "--in-place", str(good), str(good)]) == 0, capsys.readouterr().err
    assert sorted(os.listdir(src)) == ["scene.glb"]  # no temp file left behind
    assert_lossless(reference, good)


def test_output_folder_missing(dirs, capsys):
    src, outdir = dirs
    good = _good(src)
    target = outdir / "no" / "such" / "dir" / "out.glb"
    rc = main(["copy", str(good), str(target)])
    _, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "output folder does not exist" in err and str(target) in err
    assert not (outdir / "no").exists()


def test_output_is_directory(dirs, capsys):
    src, outdir = dirs
    good = _good(src)
    target = outdir / "dir.glb"
    target.mkdir()
    rc = main(["copy", str(good), str(target)])
    _, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1 and "output is a directory" in err
    assert os.listdir(target) == []


def test_output_unknown_extension(dirs, capsys):
    src, outdir = dirs
    good = _good(src)
    rc = main(["copy", str(good), str(outdir / "out.obj")])
    _, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1 and "cannot write '.obj' files" in err
    assert os.listdir(outdir) == []
