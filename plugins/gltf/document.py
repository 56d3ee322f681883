"""glTF 2.0 container: parse ``.glb`` / ``.gltf`` into the JSON tree + buffers, validate the
references and ranges hoconv depends on, serialise back byte-deterministically.

pygltflib is not used for the tree because it drops properties it does not model (unknown keys in
``asset``, nodes, ...); hoconv must keep everything it does not change, so the tree stays the
parsed JSON dict and only the container is handled here.
"""
from __future__ import annotations

import base64
import binascii
import copy
import json
import math
import struct
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoconv.errors import InputError

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

COMPONENT_DTYPES = {
    5120: np.dtype("i1"), 5121: np.dtype("u1"), 5122: np.dtype("<i2"),
    5123: np.dtype("<u2"), 5125: np.dtype("<u4"), 5126: np.dtype("<f4"),
}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_MAT_COLS = {"MAT2": 2, "MAT3": 3, "MAT4": 4}

IMAGE_MIME = {b"\x89PNG": "image/png", b"\xff\xd8\xff": "image/jpeg", b"RIFF": "image/webp"}


def _sniff_mime(data: bytes, uri: str = "") -> str:
    for magic, mime in IMAGE_MIME.items():
        if data.startswith(magic):
            return mime
    ext = uri.rsplit(".", 1)[-1].lower() if "." in uri else ""
    return {"png": "image/png", "jpg": "image/jpeg", "jpeg": "image/jpeg", "webp": "image/webp",
            "ktx2": "image/ktx2"}.get(ext, "application/octet-stream")


@dataclass
class GltfDocument:
    """The JSON tree, each buffer's bytes, and the bytes of images stored in external files."""

    json: dict
    buffers: list[bytes]
    external_images: dict[int, bytes] = field(default_factory=dict)
    path: Path | None = None

    def clone(self) -> "GltfDocument":
        # buffers are immutable bytes: share them
        return GltfDocument(copy.deepcopy(self.json), list(self.buffers),
                            dict(self.external_images), self.path)

    # -- accessors ------------------------------------------------------------------------------
    def accessor_layout(self, index: int) -> tuple[np.dtype, int, int, int]:
        """(component dtype, components per element, element byte size incl. column padding,
        stride)."""
        acc = self.json["accessors"][index]
        dt = COMPONENT_DTYPES[acc["componentType"]]
        ncomp = TYPE_SIZES[acc["type"]]
        elem = _element_size(acc["type"], dt.itemsize)
        stride = elem
        bv = acc.get("bufferView")
        if bv is not None:
            stride = self.json["bufferViews"][bv].get("byteStride") or elem
        return dt, ncomp, elem, stride

    def accessor_bytes(self, index: int) -> bytes:
        """The bytes that hold accessor ``index``'s elements (base data, strides included)."""
        acc = self.json["accessors"][index]
        if acc.get("bufferView") is None:
            return b""
        dt, ncomp, elem, stride = self.accessor_layout(index)
        bv = self.json["bufferViews"][acc["bufferView"]]
        start = bv.get("byteOffset", 0) + acc.get("byteOffset", 0)
        n = acc["count"]
        end = start + (stride * (n - 1) + elem if n else 0)
        return bytes(memoryview(self.buffers[bv["buffer"]])[start:end])

    def read_accessor(self, index: int, normalize: bool = True) -> np.ndarray:
        """(count, components) array of accessor ``index`` with sparse values applied; float64 if
        the accessor is float or normalized (and ``normalize``), else its integer dtype."""
        acc = self.json["accessors"][index]
        dt, ncomp, elem, stride = self.accessor_layout(index)
        n = acc["count"]
        if acc.get("bufferView") is None:
            out = np.zeros((n, ncomp), dtype=dt)
        else:
            bv = self.json["bufferViews"][acc["bufferView"]]
            start = bv.get("byteOffset", 0) + acc.get("byteOffset", 0)
            buf = self.buffers[bv["buffer"]]
            out = _strided(buf, start, n, dt, acc["type"], stride)
        sparse = acc.get("sparse")
        if sparse:
            out = out.copy()
            k = sparse["count"]
            si, sv = sparse["indices"], sparse["values"]
            ibv = self.json["bufferViews"][si["bufferView"]]
            idt = COMPONENT_DTYPES[si["componentType"]]
            idx = np.frombuffer(self.buffers[ibv["buffer"]], dtype=idt, count=k,
                                offset=ibv.get("byteOffset", 0) + si.get("byteOffset", 0))
            vbv = self.json["bufferViews"][sv["bufferView"]]
            vals = _strided(self.buffers[vbv["buffer"]], vbv.get("byteOffset", 0) + sv.get("byteOffset", 0),
                            k, dt, acc["type"], elem)
            out[idx.astype(np.int64)] = vals
        if dt.kind == "f":
            return out.astype(np.float64)
        if normalize and acc.get("normalized"):
            info = np.iinfo(dt)
            return np.maximum(out.astype(np.float64) / info.max, -1.0)
        return out

    # -- building -------------------------------------------------------------------------------
    def append_data(self, data: bytes, target: int | None = None, byte_stride: int | None = None) -> int:
        """Append ``data`` to buffer 0 (created if absent) as a new bufferView; return its index."""
        j = self.json
        if not j.get("buffers"):
            j["buffers"] = [{"byteLength": 0}]
            self.buffers = [b""]
        buf = self.buffers[0]
        pad = (-len(buf)) % 4
        offset = len(buf) + pad
        self.buffers[0] = buf + b"\0" * pad + data
        j["buffers"][0]["byteLength"] = len(self.buffers[0])
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if byte_stride:
            view["byteStride"] = byte_stride
        if target is not None:
            view["target"] = target
        j.setdefault("bufferViews", []).append(view)
        return len(j["bufferViews"]) - 1

    def add_accessor(self, array, component_type: int, type_: str, *, target: int | None = None,
                     minmax: bool = False, normalized: bool = False) -> int:
        """Append a tightly packed accessor holding ``array`` (count, components)."""
        dt = COMPONENT_DTYPES[component_type]
        arr = np.ascontiguousarray(np.asarray(array).reshape(len(array), -1), dtype=dt)
        if arr.shape[1] != TYPE_SIZES[type_]:
            raise ValueError(f"accessor of {type_} needs {TYPE_SIZES[type_]} components, got {arr.shape[1]}")
        view = self.append_data(arr.tobytes(), target=target)
        acc = {"bufferView": view, "componentType": component_type, "count": int(len(arr)), "type": type_}
        if normalized:
            acc["normalized"] = True
        if minmax:
            acc["min"] = [_jnum(v) for v in arr.min(axis=0)]
            acc["max"] = [_jnum(v) for v in arr.max(axis=0)]
        self.json.setdefault("accessors", []).append(acc)
        return len(self.json["accessors"]) - 1


def _jnum(v):
    v = v.item() if hasattr(v, "item") else v
    return int(v) if isinstance(v, (int, np.integer)) else float(v)


def _element_size(type_: str, comp: int) -> int:
    if type_ in _MAT_COLS:
        cols = _MAT_COLS[type_]
        col = cols * comp
        col += (-col) % 4
        return col * cols
    return TYPE_SIZES[type_] * comp


def _strided(buf: bytes, start: int, n: int, dt: np.dtype, type_: str, stride: int) -> np.ndarray:
    ncomp = TYPE_SIZES[type_]
    if type_ in _MAT_COLS and _element_size(type_, dt.itemsize) != ncomp * dt.itemsize:
        cols = _MAT_COLS[type_]
        colbytes = cols * dt.itemsize + (-(cols * dt.itemsize)) % 4
        out = np.empty((n, cols, cols), dtype=dt)
        for c in range(cols):
            out[:, c] = np.ndarray((n, cols), dtype=dt, buffer=buf, offset=start + c * colbytes,
                                   strides=(stride, dt.itemsize))
        return out.reshape(n, ncomp)
    if n == 0:
        return np.zeros((0, ncomp), dtype=dt)
    return np.ndarray((n, ncomp), dtype=dt, buffer=buf, offset=start, strides=(stride, dt.itemsize))


# ---------------------------------------------------------------------------------------------
# parsing
# ---------------------------------------------------------------------------------------------
def _fail(path, msg):
    raise InputError(msg, path)


def _reject_constant(name):
    raise ValueError(f"{name} is not valid JSON")


def _parse_json(raw: bytes, path, what: str) -> dict:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        _fail(path, f"{what} is not UTF-8 (byte {e.start})")
    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        tree = json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
    except RecursionError:
        _fail(path, f"{what} is not usable JSON: nested too deeply")
    except ValueError as e:
        msg = e.msg if isinstance(e, json.JSONDecodeError) else str(e)
        where = f" at line {e.lineno} column {e.colno}" if isinstance(e, json.JSONDecodeError) else ""
        _fail(path, f"{what} is not valid JSON: {msg}{where}")
    if not isinstance(tree, dict):
        _fail(path, f"{what} is not a JSON object")
    try:  # strings must be encodable (a lone surrogate such as "\ud800" is not)
        json.dumps(tree, ensure_ascii=False).encode("utf-8")
    except UnicodeEncodeError:
        _fail(path, f"{what} is not valid JSON text: a string holds a lone surrogate (\\ud800-\\udfff)")
    except RecursionError:
        _fail(path, f"{what} is not usable JSON: nested too deeply")
    return tree


def _finite_float(s: str) -> float:
    v = float(s)
    if not math.isfinite(v):
        raise ValueError(f"number {s} is out of range")
    return v


def load(path: Path) -> GltfDocument:
    """Parse and validate a .glb or .gltf file. Raises InputError with a one-line message."""
    path = Path(path)
    if not path.exists():
        _fail(path, "no such file")
    if path.is_dir():
        _fail(path, "is a directory, not a glTF file")
    try:
        data = path.read_bytes()
    except OSError as e:
        _fail(path, f"cannot read: {e.strerror}")
    if not data:
        _fail(path, "empty file")
    bin_chunk = None
    if data[:4] == GLB_MAGIC:
        tree, bin_chunk = _parse_glb(data, path)
    elif path.suffix.lower() == ".glb":
        _fail(path, f"not a GLB file: magic is {data[:4]!r}, expected b'glTF'")
    else:
        if data.lstrip()[:1] != b"{" and not data.startswith(b"\xef\xbb\xbf{"):
            _fail(path, "not a glTF file (neither GLB magic nor a JSON object)")
        tree = _parse_json(data, path, "glTF JSON")
    doc = GltfDocument(tree, [], {}, path)
    _check_asset(tree, path)
    check_types(tree, path)
    _load_buffers(doc, bin_chunk, path)
    validate(doc, path)
    return doc


def _parse_glb(data: bytes, path) -> tuple[dict, bytes | None]:
    if len(data) < 12:
        _fail(path, f"truncated GLB: {len(data)} bytes, the header alone needs 12")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        _fail(path, f"unsupported GLB version {version} (hoconv reads glTF 2.0)")
    if length > len(data):
        _fail(path, f"truncated GLB: header says {length} bytes, file has {len(data)}")
    if length < len(data):
        _fail(path, f"GLB length mismatch: header says {length} bytes, file has {len(data)}")
    chunks = []
    off = 12
    while off < length:
        if off + 8 > length:
            _fail(path, f"truncated GLB: chunk header at byte {off} runs past the end")
        clen, ctype = struct.unpack_from("<II", data, off)
        if off + 8 + clen > length:
            _fail(path, f"truncated GLB: chunk at byte {off} declares {clen} bytes, only "
                        f"{length - off - 8} remain")
        if clen % 4:
            _fail(path, f"GLB chunk at byte {off} has length {clen}, not a multiple of 4")
        chunks.append((ctype, data[off + 8: off + 8 + clen]))
        off += 8 + clen
    if not chunks or chunks[0][0] != CHUNK_JSON:
        _fail(path, "GLB does not start with a JSON chunk")
    tree = _parse_json(chunks[0][1].rstrip(b" \0"), path, "GLB JSON chunk")
    bins = [c for t, c in chunks[1:] if t == CHUNK_BIN]
    if len(bins) > 1:
        _fail(path, "GLB has more than one BIN chunk")
    if chunks[1:] and chunks[1][0] != CHUNK_BIN and bins:
        _fail(path, "GLB BIN chunk is not the second chunk")
    return tree, (bins[0] if bins else None)


def _check_asset(tree: dict, path):
    asset = tree.get("asset")
    if not isinstance(asset, dict) or "version" not in asset:
        _fail(path, "missing required 'asset.version'")
    ver = str(asset["version"])
    major = ver.split(".")[0]
    if major != "2":
        _fail(path, f"glTF version {ver} is not supported (hoconv reads glTF 2.x)")
    min_ver = asset.get("minVersion")
    if min_ver is not None and str(min_ver) not in ("2.0",):
        _fail(path, f"requires glTF minVersion {min_ver}, hoconv supports 2.0")


def _resolve_uri(uri: str, path: Path, what: str) -> bytes:
    if uri.startswith("data:"):
        head, sep, payload = uri.partition(",")
        if not sep:
            _fail(path, f"{what} has a malformed data URI")
        if head.endswith(";base64"):
            try:
                return base64.b64decode(payload, validate=True)
            except (binascii.Error, ValueError):
                _fail(path, f"{what} has a data URI that is not valid base64")
        return urllib.parse.unquote_to_bytes(payload)
    parsed = urllib.parse.urlsplit(uri)
    if parsed.scheme and len(parsed.scheme) > 1:  # one letter: a Windows drive
        _fail(path, f"{what} refers to {uri!r}: only relative file paths and data URIs are read "
                    f"(no {parsed.scheme}: URIs)")
    rel = urllib.parse.unquote(parsed.path)
    if rel.startswith("/") or (len(rel) > 1 and rel[1] == ":"):
        _fail(path, f"{what} refers to absolute path {uri!r}: only paths inside the file's folder are read")
    try:
        base = path.parent.resolve()
        target = (base / rel).resolve()
        if target != base and base not in target.parents:
            _fail(path, f"{what} refers to {uri!r}, which is outside the file's folder")
        if not target.is_file():
            _fail(path, f"{what} refers to {uri!r}, which does not exist")
        return target.read_bytes()
    except (OSError, ValueError) as e:
        reason = getattr(e, "strerror", None) or str(e)
        _fail(path, f"{what} refers to {uri!r}, which cannot be read: {reason}")


def _load_buffers(doc: GltfDocument, bin_chunk: bytes | None, path):
    tree = doc.json
    buffers = tree.get("buffers", [])
    if not isinstance(buffers, list):
        _fail(path, "'buffers' is not a list")
    for i, b in enumerate(buffers):
        if not isinstance(b, dict) or not isinstance(b.get("byteLength"), int) or b["byteLength"] < 1:
            _fail(path, f"buffers[{i}] needs an integer byteLength >= 1")
        uri = b.get("uri")
        if uri is None:
            if i != 0 or bin_chunk is None:
                _fail(path, f"buffers[{i}] has no uri and there is no GLB BIN chunk for it")
            data = bin_chunk
        elif not isinstance(uri, str):
            _fail(path, f"buffers[{i}].uri is not a string")
        else:
            data = _resolve_uri(uri, path, f"buffers[{i}]")
        if len(data) < b["byteLength"]:
            _fail(path, f"buffers[{i}] declares {b['byteLength']} bytes but its data has {len(data)}")
        doc.buffers.append(data if len(data) == b["byteLength"] else data[: b["byteLength"]])
    for i, im in enumerate(tree.get("images", []) or []):
        if isinstance(im, dict) and isinstance(im.get("uri"), str) and not im["uri"].startswith("data:"):
            doc.external_images[i] = _resolve_uri(im["uri"], path, f"images[{i}]")
        elif isinstance(im, dict) and isinstance(im.get("uri"), str):
            _resolve_uri(im["uri"], path, f"images[{i}]")  # validates the data URI


# ---------------------------------------------------------------------------------------------
# validation of what hoconv relies on (the Khronos validator does the rest)
# ---------------------------------------------------------------------------------------------
def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _want(path, where: str, v, kind: str):
    ok = {
        "object": lambda: isinstance(v, dict),
        "list": lambda: isinstance(v, list),
        "string": lambda: isinstance(v, str),
        "bool": lambda: isinstance(v, bool),
        "int>=0": lambda: _is_int(v) and v >= 0,
        "int list": lambda: isinstance(v, list) and all(_is_int(x) for x in v),
        "string list": lambda: isinstance(v, list) and all(isinstance(x, str) for x in v),
        "number list": lambda: isinstance(v, list) and bool(v) and all(_is_num(x) for x in v),
        "object list": lambda: isinstance(v, list) and all(isinstance(x, dict) for x in v),
    }[kind]()
    if not ok and kind == "object list" and isinstance(v, list):
        i = next(i for i, x in enumerate(v) if not isinstance(x, dict))
        _fail(path, f"{where}[{i}] must be an object, not {_short_json(v[i])}")
    if not ok:
        _fail(path, f"{where} must be {'an' if kind[0] in 'aeiou' else 'a'} {kind}, not {_short_json(v)}")


def _short_json(v) -> str:
    try:
        text = json.dumps(v)
    except (TypeError, ValueError):
        text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


# (collection, {property: kind}) for the properties hoconv reads; kinds as in _want
_SHAPES = {
    "scenes": {"nodes": "int list", "name": "string"},
    "nodes": {"children": "int list", "name": "string", "mesh": "int>=0", "skin": "int>=0",
              "camera": "int>=0", "weights": "number list"},
    "meshes": {"primitives": "object list", "name": "string"},
    "skins": {"joints": "int list", "name": "string", "skeleton": "int>=0", "inverseBindMatrices": "int>=0"},
    "animations": {"channels": "object list", "samplers": "object list", "name": "string"},
    "accessors": {"bufferView": "int>=0", "byteOffset": "int>=0", "componentType": "int>=0",
                  "type": "string", "count": "int>=0", "normalized": "bool", "min": "number list",
                  "max": "number list", "sparse": "object", "name": "string"},
    "bufferViews": {"buffer": "int>=0", "byteOffset": "int>=0", "byteLength": "int>=0",
                    "byteStride": "int>=0", "name": "string"},
    "buffers": {"byteLength": "int>=0", "uri": "string", "name": "string"},
    "images": {"uri": "string", "bufferView": "int>=0", "mimeType": "string", "name": "string"},
    "textures": {"source": "int>=0", "sampler": "int>=0", "name": "string"},
    "materials": {"pbrMetallicRoughness": "object", "normalTexture": "object",
                  "occlusionTexture": "object", "emissiveTexture": "object", "name": "string"},
    "cameras": {"name": "string"},
    "samplers": {"name": "string"},
}


def check_types(tree: dict, path=None):
    """Check the JSON types of every property hoconv reads (so no bad type reaches the code)."""
    for key in ("extensionsUsed", "extensionsRequired"):
        if key in tree:
            _want(path, key, tree[key], "string list")
    if "scene" in tree:
        _want(path, "scene", tree["scene"], "int>=0")
    for coll, shape in _SHAPES.items():
        items = tree.get(coll)
        if items is None:
            continue
        if not isinstance(items, list):
            _fail(path, f"'{coll}' is not a list")
        for i, item in enumerate(items):
            if not isinstance(item, dict):
                _fail(path, f"{coll}[{i}] is not an object")
            for prop, kind in shape.items():
                if prop in item:
                    _want(path, f"{coll}[{i}].{prop}", item[prop], kind)
    for i, m in enumerate(tree.get("meshes", [])):
        for k, p in enumerate(m.get("primitives", [])):
            where = f"meshes[{i}].primitives[{k}]"
            for prop, kind in (("attributes", "object"), ("indices", "int>=0"), ("material", "int>=0"),
                               ("mode", "int>=0"), ("targets", "object list")):
                if prop in p:
                    _want(path, f"{where}.{prop}", p[prop], kind)
            for name, acc in (p.get("attributes") or {}).items():
                _want(path, f"{where}.attributes.{name}", acc, "int>=0")
            for q, target in enumerate(p.get("targets", [])):
                for name, acc in target.items():
                    _want(path, f"{where}.targets[{q}].{name}", acc, "int>=0")
    for i, a in enumerate(tree.get("accessors", [])):
        sp = a.get("sparse")
        if sp is None:
            continue
        _want(path, f"accessors[{i}].sparse.count", sp.get("count"), "int>=0")
        for part in ("indices", "values"):
            where = f"accessors[{i}].sparse.{part}"
            _want(path, where, sp.get(part), "object")
            for prop in ("bufferView", "byteOffset", "componentType"):
                if prop in sp[part]:
                    _want(path, f"{where}.{prop}", sp[part][prop], "int>=0")
    for i, an in enumerate(tree.get("animations", [])):
        for k, c in enumerate(an.get("channels", [])):
            if "target" in c:
                _want(path, f"animations[{i}].channels[{k}].target", c["target"], "object")
                if "node" in c["target"]:
                    _want(path, f"animations[{i}].channels[{k}].target.node", c["target"]["node"], "int>=0")
            if "sampler" in c:
                _want(path, f"animations[{i}].channels[{k}].sampler", c["sampler"], "int>=0")
        for k, smp in enumerate(an.get("samplers", [])):
            for prop in ("input", "output"):
                if prop in smp:
                    _want(path, f"animations[{i}].samplers[{k}].{prop}", smp[prop], "int>=0")
            if "interpolation" in smp:
                _want(path, f"animations[{i}].samplers[{k}].interpolation", smp["interpolation"], "string")
    for i, m in enumerate(tree.get("materials", [])):
        pbr = m.get("pbrMetallicRoughness") or {}
        for k in _TEXTURE_REFS:
            if k in pbr:
                _want(path, f"materials[{i}].pbrMetallicRoughness.{k}", pbr[k], "object")

_TEXTURE_REFS = ("baseColorTexture", "metallicRoughnessTexture")


def _index(path, where: str, value, collection: str, tree: dict):
    n = len(tree.get(collection, []) or [])
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < n:
        _fail(path, f"{where} = {value!r} is not a valid index into {collection} ({n} entries)")


def _list(path, tree, key) -> list:
    v = tree.get(key, [])
    if v is None:
        return []
    if not isinstance(v, list):
        _fail(path, f"'{key}' is not a list")
    for i, item in enumerate(v):
        if not isinstance(item, dict):
            _fail(path, f"{key}[{i}] is not an object")
    return v


def validate(doc: GltfDocument, path=None):
    """Check indices, ranges and the node hierarchy; raise InputError on the first problem."""
    t = doc.json
    path = path or doc.path
    for key in ("scenes", "nodes", "meshes", "skins", "animations", "accessors", "bufferViews",
                "buffers", "images", "textures", "samplers", "materials", "cameras"):
        _list(path, t, key)
    if "scene" in t:
        _index(path, "scene", t["scene"], "scenes", t)
    for i, s in enumerate(_list(path, t, "scenes")):
        for n in s.get("nodes", []):
            _index(path, f"scenes[{i}].nodes", n, "nodes", t)
    for i, v in enumerate(_list(path, t, "bufferViews")):
        _index(path, f"bufferViews[{i}].buffer", v.get("buffer"), "buffers", t)
        off, ln = v.get("byteOffset", 0), v.get("byteLength")
        if not isinstance(ln, int) or ln < 1 or not isinstance(off, int) or off < 0:
            _fail(path, f"bufferViews[{i}] needs byteLength >= 1 and byteOffset >= 0")
        blen = t["buffers"][v["buffer"]]["byteLength"]
        if off + ln > blen:
            _fail(path, f"bufferViews[{i}] spans bytes {off}..{off + ln} but buffers[{v['buffer']}] "
                        f"has {blen}")
        stride = v.get("byteStride")
        if stride is not None and (not isinstance(stride, int) or not 4 <= stride <= 252 or stride % 4):
            _fail(path, f"bufferViews[{i}].byteStride {stride!r} must be a multiple of 4 in 4..252")
    for i, a in enumerate(_list(path, t, "accessors")):
        _check_accessor(doc, i, a, path)
    for i, m in enumerate(_list(path, t, "meshes")):
        prims = m.get("primitives")
        if not isinstance(prims, list) or not prims:
            _fail(path, f"meshes[{i}] has no primitives")
        for k, p in enumerate(prims):
            where = f"meshes[{i}].primitives[{k}]"
            if not isinstance(p, dict) or not isinstance(p.get("attributes"), dict):
                _fail(path, f"{where} has no attributes")
            for name, acc in p["attributes"].items():
                _index(path, f"{where}.attributes.{name}", acc, "accessors", t)
            if "indices" in p:
                _index(path, f"{where}.indices", p["indices"], "accessors", t)
            if "material" in p:
                _index(path, f"{where}.material", p["material"], "materials", t)
            for q, target in enumerate(p.get("targets", []) or []):
                for name, acc in target.items():
                    _index(path, f"{where}.targets[{q}].{name}", acc, "accessors", t)
    nodes = _list(path, t, "nodes")
    parent = {}
    for i, n in enumerate(nodes):
        for key, coll in (("mesh", "meshes"), ("skin", "skins"), ("camera", "cameras")):
            if key in n:
                _index(path, f"nodes[{i}].{key}", n[key], coll, t)
        for c in n.get("children", []):
            _index(path, f"nodes[{i}].children", c, "nodes", t)
            if c in parent:
                _fail(path, f"nodes[{c}] has two parents (nodes[{parent[c]}] and nodes[{i}])")
            parent[c] = i
        _check_trs(path, i, n)
    for i in range(len(nodes)):  # cycles
        seen, j = set(), i
        while j in parent:
            if j in seen:
                _fail(path, f"node hierarchy has a cycle through nodes[{j}]")
            seen.add(j)
            j = parent[j]
    for i, s in enumerate(_list(path, t, "skins")):
        joints = s.get("joints")
        if not isinstance(joints, list) or not joints:
            _fail(path, f"skins[{i}] has no joints")
        for j in joints:
            _index(path, f"skins[{i}].joints", j, "nodes", t)
        if "skeleton" in s:
            _index(path, f"skins[{i}].skeleton", s["skeleton"], "nodes", t)
        if "inverseBindMatrices" in s:
            _index(path, f"skins[{i}].inverseBindMatrices", s["inverseBindMatrices"], "accessors", t)
            acc = t["accessors"][s["inverseBindMatrices"]]
            if acc["type"] != "MAT4" or acc["count"] < len(joints):
                _fail(path, f"skins[{i}].inverseBindMatrices must be MAT4 with >= {len(joints)} elements")
    for i, an in enumerate(_list(path, t, "animations")):
        samplers = an.get("samplers", [])
        if not isinstance(samplers, list) or not isinstance(an.get("channels", []), list):
            _fail(path, f"animations[{i}] needs channel and sampler lists")
        for k, s in enumerate(samplers):
            where = f"animations[{i}].samplers[{k}]"
            if not isinstance(s, dict):
                _fail(path, f"{where} is not an object")
            _index(path, f"{where}.input", s.get("input"), "accessors", t)
            _index(path, f"{where}.output", s.get("output"), "accessors", t)
            interp = s.get("interpolation", "LINEAR")
            if interp not in ("LINEAR", "STEP", "CUBICSPLINE"):
                _fail(path, f"{where}.interpolation {interp!r} is not LINEAR, STEP or CUBICSPLINE")
            n_in = t["accessors"][s["input"]]["count"]
            n_out = t["accessors"][s["output"]]["count"]
            if n_in < 1 or n_out < n_in or n_out % n_in or (interp == "CUBICSPLINE" and n_out % (3 * n_in)):
                _fail(path, f"{where}: {n_out} output values do not fit {n_in} key times")
        for k, c in enumerate(an.get("channels", [])):
            where = f"animations[{i}].channels[{k}]"
            if not isinstance(c, dict) or not isinstance(c.get("target"), dict):
                _fail(path, f"{where} has no target")
            if not isinstance(c.get("sampler"), int) or not 0 <= c["sampler"] < len(samplers):
                _fail(path, f"{where}.sampler = {c.get('sampler')!r} is not a valid sampler index "
                            f"({len(samplers)} samplers)")
            if "node" in c["target"]:
                _index(path, f"{where}.target.node", c["target"]["node"], "nodes", t)
            if c["target"].get("path") not in ("translation", "rotation", "scale", "weights", "pointer"):
                _fail(path, f"{where}.target.path {c['target'].get('path')!r} is not a glTF path")
    for i, im in enumerate(_list(path, t, "images")):
        if "bufferView" in im:
            _index(path, f"images[{i}].bufferView", im["bufferView"], "bufferViews", t)
    for i, tx in enumerate(_list(path, t, "textures")):
        if "source" in tx:
            _index(path, f"textures[{i}].source", tx["source"], "images", t)
        if "sampler" in tx:
            _index(path, f"textures[{i}].sampler", tx["sampler"], "samplers", t)
    for i, m in enumerate(_list(path, t, "materials")):
        refs = [(f"materials[{i}].{k}", m.get(k)) for k in ("normalTexture", "occlusionTexture", "emissiveTexture")]
        pbr = m.get("pbrMetallicRoughness") or {}
        refs += [(f"materials[{i}].pbrMetallicRoughness.{k}", pbr.get(k)) for k in _TEXTURE_REFS]
        for where, ref in refs:
            if ref is not None:
                if not isinstance(ref, dict):
                    _fail(path, f"{where} is not an object")
                _index(path, f"{where}.index", ref.get("index"), "textures", t)


def _check_trs(path, i, n):
    for key, size in (("translation", 3), ("rotation", 4), ("scale", 3), ("matrix", 16)):
        if key in n:
            v = n[key]
            if (not isinstance(v, list) or len(v) != size
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
                _fail(path, f"nodes[{i}].{key} must be {size} finite numbers")


def _check_accessor(doc: GltfDocument, i: int, a: dict, path):
    t = doc.json
    where = f"accessors[{i}]"
    if a.get("componentType") not in COMPONENT_DTYPES:
        _fail(path, f"{where}.componentType {a.get('componentType')!r} is not a glTF component type")
    if a.get("type") not in TYPE_SIZES:
        _fail(path, f"{where}.type {a.get('type')!r} is not a glTF accessor type")
    count = a.get("count")
    if not isinstance(count, int) or count < 1:
        _fail(path, f"{where}.count must be an integer >= 1")
    dt, ncomp, elem, stride = None, None, None, None
    if "bufferView" in a:
        _index(path, f"{where}.bufferView", a["bufferView"], "bufferViews", t)
        dt, ncomp, elem, stride = doc.accessor_layout(i)
        bv = t["bufferViews"][a["bufferView"]]
        off = a.get("byteOffset", 0)
        if not isinstance(off, int) or off < 0:
            _fail(path, f"{where}.byteOffset must be >= 0")
        need = off + stride * (count - 1) + elem
        if need > bv["byteLength"]:
            _fail(path, f"{where} needs bytes 0..{need} of bufferViews[{a['bufferView']}], which has "
                        f"{bv['byteLength']}")
        if (bv.get("byteOffset", 0) + off) % dt.itemsize:
            _fail(path, f"{where} is not aligned to its {dt.itemsize}-byte component size")
    sparse = a.get("sparse")
    if sparse is not None:
        if not isinstance(sparse, dict) or not isinstance(sparse.get("count"), int) or not 1 <= sparse["count"] <= count:
            _fail(path, f"{where}.sparse.count must be in 1..{count}")
        k = sparse["count"]
        for part in ("indices", "values"):
            sp = sparse.get(part)
            if not isinstance(sp, dict):
                _fail(path, f"{where}.sparse.{part} is missing")
            _index(path, f"{where}.sparse.{part}.bufferView", sp.get("bufferView"), "bufferViews", t)
        si, sv = sparse["indices"], sparse["values"]
        if si.get("componentType") not in (5121, 5123, 5125):
            _fail(path, f"{where}.sparse.indices.componentType must be an unsigned integer type")
        isz = COMPONENT_DTYPES[si["componentType"]].itemsize
        ibv = t["bufferViews"][si["bufferView"]]
        if si.get("byteOffset", 0) + k * isz > ibv["byteLength"]:
            _fail(path, f"{where}.sparse.indices run past the end of bufferViews[{si['bufferView']}]")
        vsz = _element_size(a["type"], COMPONENT_DTYPES[a["componentType"]].itemsize)
        vbv = t["bufferViews"][sv["bufferView"]]
        if sv.get("byteOffset", 0) + k * vsz > vbv["byteLength"]:
            _fail(path, f"{where}.sparse.values run past the end of bufferViews[{sv['bufferView']}]")
        idx = np.frombuffer(doc.buffers[ibv["buffer"]], dtype=COMPONENT_DTYPES[si["componentType"]],
                            count=k, offset=ibv.get("byteOffset", 0) + si.get("byteOffset", 0))
        if idx.size and int(idx.max()) >= count:
            _fail(path, f"{where}.sparse.indices refer to element {int(idx.max())} of {count}")


# ---------------------------------------------------------------------------------------------
# serialising
# ---------------------------------------------------------------------------------------------
def _json_bytes(tree: dict) -> bytes:
    return json.dumps(tree, ensure_ascii=False, separators=(",", ":"), allow_nan=False).encode("utf-8")


def _data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def _merged_for_glb(doc: GltfDocument) -> tuple[dict, bytes | None]:
    """JSON tree and BIN payload for a GLB: all buffers merged into one, external images moved
    into it as bufferViews (the layout the Khronos validator prefers). Only used when no index
    or property can be lost: see :func:`_can_merge`."""
    tree = doc.json
    nbuf = len(tree.get("buffers", []) or [])
    single = nbuf <= 1 and not doc.external_images and not any(
        "uri" in b for b in tree.get("buffers", []) or [])
    if single:
        if nbuf == 0:
            return tree, None
        return tree, doc.buffers[0]
    tree = copy.deepcopy(tree)
    parts, offsets, size = [], [], 0
    for data in doc.buffers:
        pad = (-size) % 16
        parts.append(b"\0" * pad)
        size += pad
        offsets.append(size)
        parts.append(data)
        size += len(data)
    for v in tree.get("bufferViews", []):
        off = offsets[v["buffer"]] + v.get("byteOffset", 0)
        if off or "byteOffset" in v:
            v["byteOffset"] = off
        v["buffer"] = 0
    for i in sorted(doc.external_images):
        data = doc.external_images[i]
        pad = (-size) % 4
        parts.append(b"\0" * pad)
        size += pad
        im = tree["images"][i]
        mime = im.get("mimeType") or _sniff_mime(data, im["uri"])
        del im["uri"]
        tree.setdefault("bufferViews", []).append({"buffer": 0, "byteOffset": size, "byteLength": len(data)})
        im["bufferView"] = len(tree["bufferViews"]) - 1
        im["mimeType"] = mime
        parts.append(data)
        size += len(data)
    old = tree.get("buffers") or [{}]
    first = {k: v for k, v in old[0].items() if k != "uri"}
    first["byteLength"] = size
    tree["buffers"] = [first]
    return tree, b"".join(parts)



def _can_merge(doc: GltfDocument) -> bool:
    """Merging renumbers buffers: safe only if no extra buffer carries properties of its own and
    every extension in use is known not to refer to buffers by index."""
    bufs = doc.json.get("buffers", []) or []
    plain = all(set(b) <= {"uri", "byteLength"} for b in bufs[1:])
    return plain and all(_index_safe(e) for e in doc.json.get("extensionsUsed") or [])


_INDEX_SAFE_EXT = {"EXT_texture_webp", "EXT_texture_avif", "EXT_mesh_gpu_instancing", "EXT_lights_image_based"}


def _index_safe(ext) -> bool:
    """Extensions known not to refer to buffers by index (meshopt does; unknown ones might)."""
    return isinstance(ext, str) and ((ext.startswith("KHR_") and "meshopt" not in ext) or ext in _INDEX_SAFE_EXT)


def _glb_layout(doc: GltfDocument) -> tuple[dict, bytes | None]:
    """JSON tree and BIN payload for a GLB that stands alone.

    Merged into one buffer when that loses nothing (:func:`_can_merge`). Otherwise buffer 0
    becomes the BIN chunk; every other buffer and every image held in an external file
    is embedded as a data URI. No index changes, so extensions that refer to buffers by index
    (e.g. EXT_meshopt_compression) and every property of every buffer stay valid.
    """
    tree = doc.json
    bufs = tree.get("buffers", []) or []
    if not bufs and not doc.external_images:
        return tree, None
    if "uri" not in (bufs[0] if bufs else {}) and len(bufs) <= 1 and not doc.external_images:
        return tree, doc.buffers[0] if bufs else None
    if _can_merge(doc):
        return _merged_for_glb(doc)
    tree = copy.copy(tree)
    if bufs:
        tree["buffers"] = [dict(b) for b in bufs]
        tree["buffers"][0].pop("uri", None)
        for i in range(1, len(bufs)):
            tree["buffers"][i]["uri"] = _data_uri(doc.buffers[i], "application/octet-stream")
    if doc.external_images:
        tree["images"] = [dict(im) for im in tree["images"]]
        for i, data in sorted(doc.external_images.items()):
            im = tree["images"][i]
            im["uri"] = _data_uri(data, im.get("mimeType") or _sniff_mime(data, im["uri"]))
    return tree, (doc.buffers[0] if bufs else None)


def write_glb(doc: GltfDocument, out) -> None:
    """Write ``doc`` as GLB to the binary file object or path ``out``."""
    tree, payload = _glb_layout(doc)
    js = _json_bytes(tree)
    js += b" " * ((-len(js)) % 4)
    chunks = [struct.pack("<II", len(js), CHUNK_JSON), js]
    total = 12 + 8 + len(js)
    if payload is not None:
        pad = (-len(payload)) % 4
        chunks += [struct.pack("<II", len(payload) + pad, CHUNK_BIN), payload, b"\0" * pad]
        total += 8 + len(payload) + pad
    with open(out, "wb") as f:
        f.write(struct.pack("<4sII", GLB_MAGIC, 2, total))
        for c in chunks:
            f.write(c)


def write_gltf(doc: GltfDocument, out) -> None:
    """Write ``doc`` as a self-contained .gltf (buffers and external images as data URIs)."""
    tree = copy.copy(doc.json)
    if tree.get("buffers"):
        tree["buffers"] = [dict(b) for b in tree["buffers"]]
    if doc.external_images:
        tree["images"] = [dict(im) for im in tree["images"]]
    for i, b in enumerate(tree.get("buffers", []) or []):
        b["uri"] = _data_uri(doc.buffers[i], "application/octet-stream")
    for i, data in sorted(doc.external_images.items()):
        im = tree["images"][i]
        im["uri"] = _data_uri(data, im.get("mimeType") or _sniff_mime(data, im["uri"]))
    text = json.dumps(tree, ensure_ascii=False, indent=2, allow_nan=False) + "\n"
    with open(out, "w", encoding="utf-8", newline="\n") as f:
        f.write(text)


def new_document(generator: str) -> GltfDocument:
    return GltfDocument({"asset": {"version": "2.0", "generator": generator}}, [], {}, None)
