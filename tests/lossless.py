"""Round-trip losslessness check shared by the test suite (via conftest) and the benchmarks.

``compare(src, dst)`` returns a list of human-readable differences between two glTF files (empty
list: lossless); ``assert_lossless(src, dst)`` raises AssertionError listing them.

What "lossless" means here:

* The JSON trees are equal after parsing (dict equality; key order and whitespace do not matter).
  The JSON is parsed here independently of hoconv's reader and also cross-checked against it.
* The only tree differences allowed are those the output container requires:

  - ``buffers[*].uri`` may change or disappear (GLB BIN chunk, data URIs of a self-contained
    .gltf, external files);
  - a GLB must stand alone: its buffer 0 is the BIN chunk, other buffers and images are
    embedded (data URIs or bufferViews), nothing refers to external files;
  - when buffers are *merged* into a single buffer (one way for a GLB to stand alone when the
    source had several buffers or external images; a .gltf copy of such a GLB keeps the merged
    layout), ``buffers[0].byteLength`` and each
    bufferView's ``buffer`` / ``byteOffset`` may change, extra buffers must carry nothing but
    ``uri``/``byteLength``, and an image that was an external file may become
    ``bufferView`` + ``mimeType`` (the new bufferViews are appended after the source's);
  - an image that was an external file may become a data URI (either container).

* Every accessor's data bytes (``GltfDocument.accessor_bytes``), every bufferView's bytes and
  every image's bytes are equal.
"""
from __future__ import annotations

import base64
import json
import math
import struct
import urllib.parse
from pathlib import Path

from hoconv_plugins.gltf import document as gltf_document

__all__ = ["compare", "assert_lossless", "raw_json", "image_bytes", "LosslessError"]

MAX_REPORTED = 40


class LosslessError(AssertionError):
    pass


# ------------------------------------------------------------------------------------------------
# independent parsing of the JSON tree
# ------------------------------------------------------------------------------------------------
def raw_json(path) -> dict:
    """The JSON tree of a .glb / .gltf, parsed without hoconv's reader (NaN/Infinity rejected)."""
    data = Path(path).read_bytes()
    if data[:4] == b"glTF":
        (json_len,) = struct.unpack_from("<I", data, 12)
        text = data[20:20 + json_len].rstrip(b" \0").decode("utf-8")
    else:
        text = data.decode("utf-8-sig")

    def reject(name):
        raise ValueError(f"{path}: {name} in JSON")

    return json.loads(text, parse_constant=reject)


def is_glb(path) -> bool:
    with open(path, "rb") as f:
        return f.read(4) == b"glTF"


# ------------------------------------------------------------------------------------------------
# structural diff
# ------------------------------------------------------------------------------------------------
def _same_number(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return False
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
            return True
        return a == b
    return False


def _short(v, n=120) -> str:
    s = json.dumps(v, sort_keys=True, default=repr)
    return s if len(s) <= n else s[: n - 3] + "..."


def diff_json(a, b, where: str = "") -> list[str]:
    """Differences between two parsed JSON values, as 'pointer: a != b' lines."""
    out: list[str] = []
    _diff(a, b, where, out)
    return out


def _diff(a, b, where, out):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            p = f"{where}/{k}"
            if k not in b:
                out.append(f"{p}: missing in output (was {_short(a[k])})")
            elif k not in a:
                out.append(f"{p}: added in output ({_short(b[k])})")
            else:
                _diff(a[k], b[k], p, out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{where}: list length {len(a)} != {len(b)}")
        for i, (x, y) in enumerate(zip(a, b)):
            _diff(x, y, f"{where}/{i}", out)
    elif isinstance(a, bool) or isinstance(b, bool):
        if a is not b:
            out.append(f"{where}: {_short(a)} != {_short(b)}")
    elif _same_number(a, b):
        return
    elif type(a) is not type(b) and not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
        out.append(f"{where}: {_short(a)} != {_short(b)} (type {type(a).__name__} != {type(b).__name__})")
    elif a != b:
        out.append(f"{where}: {_short(a)} != {_short(b)}")


# ------------------------------------------------------------------------------------------------
# bytes
# ------------------------------------------------------------------------------------------------
def _view_bytes(doc, i: int) -> bytes:
    v = doc.json["bufferViews"][i]
    off = v.get("byteOffset", 0)
    return bytes(memoryview(doc.buffers[v["buffer"]])[off: off + v["byteLength"]])


def _data_uri_bytes(uri: str) -> bytes:
    head, _, payload = uri.partition(",")
    if head.endswith(";base64"):
        return base64.b64decode(payload, validate=True)
    return urllib.parse.unquote_to_bytes(payload)


def image_bytes(doc, i: int) -> bytes | None:
    """The encoded bytes of image ``i`` (bufferView, data URI or external file)."""
    im = doc.json["images"][i]
    if "bufferView" in im:
        return _view_bytes(doc, im["bufferView"])
    uri = im.get("uri")
    if isinstance(uri, str) and uri.startswith("data:"):
        return _data_uri_bytes(uri)
    return doc.external_images.get(i)


def _mergeable(doc) -> bool:
    """True if a self-contained writer may merge this document's buffers into one (several
    buffers, buffers with URIs, or external images)."""
    bufs = doc.json.get("buffers") or []
    return len(bufs) > 1 or any("uri" in b for b in bufs) or bool(doc.external_images)


# ------------------------------------------------------------------------------------------------
# the comparison
# ------------------------------------------------------------------------------------------------
def compare(src, dst) -> list[str]:
    """Differences between glTF files ``src`` and ``dst`` that a lossless copy must not have."""
    src, dst = Path(src), Path(dst)
    problems: list[str] = []
    a_doc = gltf_document.load(src)
    b_doc = gltf_document.load(dst)
    a_raw, b_raw = raw_json(src), raw_json(dst)
    # hoconv's reader must hand out exactly the parsed tree (nothing dropped or added)
    for name, doc, raw in (("input", a_doc, a_raw), ("output", b_doc, b_raw)):
        d = diff_json(raw, doc.json)
        if d:
            problems.append(f"hoconv's reader changed the {name} JSON tree: {d[0]}")
    a, b = json.loads(json.dumps(a_raw)), json.loads(json.dumps(b_raw))  # private copies
    dst_glb = is_glb(dst)
    # buffers merged into one (the GLB writer must do it; a .gltf copy of that GLB keeps it)
    # (a writer may instead keep every buffer at its index, embedding the others as data URIs)
    n_a_bufs, n_b_bufs = len(a_doc.json.get("buffers") or []), len(b_doc.json.get("buffers") or [])
    merged = _mergeable(a_doc) and n_b_bufs == 1 and not b_doc.external_images and (
        n_a_bufs > 1 or len(b_doc.json.get("bufferViews") or []) > len(a_doc.json.get("bufferViews") or []))
    if dst_glb:
        ext = [f"buffers[{i}]" for i, x in enumerate(b_doc.json.get("buffers") or [])
               if isinstance(x.get("uri"), str) and not x["uri"].startswith("data:")]
        ext += [f"images[{i}]" for i in sorted(b_doc.external_images)]
        if ext:
            problems.append(f"a GLB copy must stand alone, but {', '.join(ext)} refer to external files")

    # -- buffers -------------------------------------------------------------------------------
    a_bufs, b_bufs = a.pop("buffers", None), b.pop("buffers", None)
    if merged:
        if not b_bufs or len(b_bufs) != 1:
            problems.append(f"/buffers: merging into a GLB should give 1 buffer, got {len(b_bufs or [])}")
        else:
            keep = {k: v for k, v in a_bufs[0].items() if k not in ("uri", "byteLength")}
            got = {k: v for k, v in b_bufs[0].items() if k not in ("uri", "byteLength")}
            problems += diff_json(keep, got, "/buffers/0")
            for i, ab in enumerate(a_bufs[1:], 1):
                lost = {k: v for k, v in ab.items() if k not in ("uri", "byteLength")}
                if lost:
                    problems.append(f"/buffers/{i}: properties lost when merging buffers: {_short(lost)}")
    else:
        strip = lambda bufs: None if bufs is None else [{k: v for k, v in x.items() if k != "uri"} for x in bufs]  # noqa: E731
        problems += diff_json(strip(a_bufs), strip(b_bufs), "/buffers")

    # -- bufferViews: properties and bytes -------------------------------------------------------
    a_views, b_views = a.pop("bufferViews", None) or [], b.pop("bufferViews", None) or []
    n_src_views = len(a_views)
    moved_images = {}  # image index -> dst bufferView, for images that left an external file
    if len(b_views) < n_src_views:
        problems.append(f"/bufferViews: {n_src_views} in input, only {len(b_views)} in output")
    for i, (av, bv) in enumerate(zip(a_views, b_views)):
        if merged:
            av = {k: v for k, v in av.items() if k not in ("buffer", "byteOffset")}
            bv = {k: v for k, v in bv.items() if k not in ("buffer", "byteOffset")}
        d = diff_json(av, bv, f"/bufferViews/{i}")
        problems += d
        if not d and _view_bytes(a_doc, i) != _view_bytes(b_doc, i):
            problems.append(f"/bufferViews/{i}: data bytes differ ({_first_diff(_view_bytes(a_doc, i), _view_bytes(b_doc, i))})")

    # -- images ------------------------------------------------------------------------------------
    a_imgs, b_imgs = a.pop("images", None), b.pop("images", None)
    if (a_imgs is None) != (b_imgs is None) or len(a_imgs or []) != len(b_imgs or []):
        problems.append(f"/images: {len(a_imgs or [])} in input, {len(b_imgs or [])} in output")
    else:
        for i, (ai, bi) in enumerate(zip(a_imgs or [], b_imgs or [])):
            ai, bi = dict(ai), dict(bi)
            external = i in a_doc.external_images
            if external and merged and "bufferView" in bi:
                ai.pop("uri", None)
                if bi["bufferView"] < n_src_views:
                    problems.append(f"/images/{i}: moved image reuses source bufferView {bi['bufferView']}")
                else:
                    moved_images[i] = bi.pop("bufferView")
                if "mimeType" not in ai:
                    bi.pop("mimeType", None)  # the writer has to add one
                elif "mimeType" not in bi:
                    problems.append(f"/images/{i}/mimeType: missing in output")
            elif external:  # external file -> data URI (or, in a .gltf, still an external file)
                if not isinstance(bi.get("uri"), str):
                    problems.append(f"/images/{i}: external image neither moved into the GLB nor kept as a uri")
                elif dst_glb and not bi["uri"].startswith("data:"):
                    problems.append(f"/images/{i}: GLB output still refers to an external image file")
                ai.pop("uri", None)
                bi.pop("uri", None)
            problems += diff_json(ai, bi, f"/images/{i}")
            ab_, bb_ = image_bytes(a_doc, i), image_bytes(b_doc, i)
            if ab_ != bb_:
                problems.append(f"/images/{i}: image bytes differ ({_first_diff(ab_ or b'', bb_ or b'')})")
    extra_views = list(range(n_src_views, len(b_views)))
    if sorted(moved_images.values()) != extra_views:
        problems.append(f"/bufferViews: output adds views {extra_views}, but only {sorted(moved_images.values())} "
                        f"hold images moved into the GLB")
    for i, v in moved_images.items():
        view = b_views[v]
        unexpected = {k: x for k, x in view.items() if k not in ("buffer", "byteOffset", "byteLength")}
        if unexpected:
            problems.append(f"/bufferViews/{v}: image view has unexpected properties {_short(unexpected)}")

    # -- everything else must be identical ---------------------------------------------------------
    problems += diff_json(a, b)

    # -- accessor data ------------------------------------------------------------------------------
    a_acc = a_doc.json.get("accessors") or []
    b_acc = b_doc.json.get("accessors") or []
    for i in range(min(len(a_acc), len(b_acc))):
        x, y = a_doc.accessor_bytes(i), b_doc.accessor_bytes(i)
        if x != y:
            problems.append(f"/accessors/{i}: data bytes differ ({_first_diff(x, y)})")
        sp_a, sp_b = a_acc[i].get("sparse"), b_acc[i].get("sparse")
        if sp_a and sp_b:
            for part in ("indices", "values"):
                pa, pb = sp_a.get(part, {}), sp_b.get(part, {})
                if "bufferView" in pa and "bufferView" in pb:
                    xa = _view_bytes(a_doc, pa["bufferView"])[pa.get("byteOffset", 0):]
                    xb = _view_bytes(b_doc, pb["bufferView"])[pb.get("byteOffset", 0):]
                    if xa != xb:
                        problems.append(f"/accessors/{i}/sparse/{part}: data bytes differ")
    return problems


def _first_diff(x: bytes, y: bytes) -> str:
    if len(x) != len(y):
        return f"{len(x)} vs {len(y)} bytes"
    for k, (p, q) in enumerate(zip(x, y)):
        if p != q:
            return f"first difference at byte {k}: {p:#04x} vs {q:#04x}"
    return "equal"


def assert_lossless(src, dst) -> None:
    """Raise AssertionError listing every difference a lossless copy ``src -> dst`` must not have."""
    problems = compare(src, dst)
    if problems:
        shown = problems[:MAX_REPORTED]
        more = f"\n  ... and {len(problems) - len(shown)} more" if len(problems) > len(shown) else ""
        raise LosslessError(f"{dst} is not a lossless copy of {src}: {len(problems)} difference(s)\n  "
                            + "\n  ".join(shown) + more)
