"""FBX <-> glTF through Blender.

Reading: Blender imports the FBX and exports a GLB (custom properties as extras); the GLB is loaded
by the glTF plugin into an :class:`FbxAsset` (a :class:`GltfAsset` whose ``path`` is the .fbx).
FBX custom properties cannot hold dicts, so the object tag is the string property ``hoconv``
holding JSON (``{"object": "phone"}``); it is parsed back into ``extras.hoconv``. hoconv's own
asset record (glTF ``asset.extras.hoconv``) travels as the JSON string property
``hoconv_asset`` of one object (the hand's armature, else the tagged object, else the first root).

Writing: the asset is written as a GLB, Blender imports it (glTF metres, +Y up -> Blender Z up)
and exports FBX (Y up, -Z forward, unit metres via FBX scale: ``FBX_SCALE_ALL``) with the
animation baked on every frame of the scene range (no key reduction), the armature, the skinned
mesh and the custom properties. Blender's glTF importer runs with its ``BLENDER`` bone heuristic
(a fixed bone-axis rotation its exporters undo), so the FBX joints carry exactly the glTF joint
frames (OpenXR: -Z along the bone, +Y out of the back of the hand) and a glTF -> FBX -> glTF round
trip keeps joint positions and rotations (measured: < 1 micrometre, < 1e-6). In Blender itself the
re-imported bones therefore point along each joint's +Y. Before Blender sees it, the written
animation is resampled on the frame grid with glTF's own interpolation (see :func:`_bake`).
"""
from __future__ import annotations

import json
import re
import shutil
import struct
import tempfile
from pathlib import Path

import numpy as np

from hoconv.errors import InputError

from hoconv_plugins.gltf import document
from hoconv_plugins.gltf.asset import GltfAsset

from . import blender

FBX_BINARY_MAGIC = b"Kaydara FBX Binary  \x00"
MIN_FBX_VERSION = 7100  # Blender's importer reads binary FBX 7.1 and later
COMMON_FPS = (24, 25, 30, 48, 50, 60, 90, 100, 120)
RECORD_PROP = "hoconv_asset"


class FbxAsset(GltfAsset):
    """An FBX read through Blender: the glTF view of it, ``path`` the .fbx file."""

    format = "fbx"
    kind = "gltf"  # the glTF model of the scene Blender exported

    def __init__(self, doc, path, info: dict | None = None):
        super().__init__(doc, path)
        self.info = dict(info or {})

    def summary(self) -> dict:
        s = super().summary()
        s["format"] = "fbx"
        s["converted_by"] = f"Blender {self.info.get('blender', '?')} (FBX -> glTF)"
        if s.get("generator"):
            s["generator"] = f"{s['generator']}, from FBX"
        s["fbx"] = {k: self.info[k] for k in ("fps", "takes", "version") if k in self.info}
        return s


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------
def sniff(path: Path) -> int:
    """The binary FBX version; InputError (one line) if the file is not a binary FBX Blender reads."""
    try:
        with open(path, "rb") as f:
            head = f.read(1024)
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", path) from None
    if not head:
        raise InputError("empty file, not an FBX", path)
    if head.startswith(FBX_BINARY_MAGIC):
        if len(head) < 27:
            raise InputError("truncated FBX header", path)
        version = struct.unpack("<I", head[23:27])[0]
        if version < MIN_FBX_VERSION:
            raise InputError(f"FBX version {version / 1000:.1f} is too old: Blender reads binary FBX 7.1 or "
                             f"later (re-export it from your DCC tool as FBX 2011 or newer)", path)
        _check_records(path, version)
        return version
    text = head.lstrip(b"\xef\xbb\xbf").lstrip()
    if text.startswith(b";") or b"FBXHeaderExtension" in head:
        raise InputError("ASCII FBX is not supported (Blender imports binary FBX only); "
                         "re-export it as binary FBX", path)
    raise InputError("not an FBX file (no 'Kaydara FBX Binary' header)", path)


def _check_records(path: Path, version: int) -> None:
    """Walk the top-level records of a binary FBX: a truncated or garbled file fails here, before
    Blender is started."""
    size = Path(path).stat().st_size
    wide = version >= 7500
    hdr = 25 if wide else 13
    fmt = "<QQQB" if wide else "<IIIB"
    pos, count = 27, 0
    with open(path, "rb") as f:
        while True:
            f.seek(pos)
            raw = f.read(hdr)
            if len(raw) < hdr:
                raise InputError(f"truncated FBX (file ends inside a record header at byte {pos})", path)
            end, _nprops, _plen, _nlen = struct.unpack(fmt, raw)
            if end == 0:  # the null record that ends the top level
                if count == 0:
                    raise InputError("FBX holds no records", path)
                return
            if end <= pos or end > size:
                raise InputError(f"truncated or corrupt FBX (record at byte {pos} claims to end at byte {end}, "
                                 f"the file has {size} bytes)", path)
            pos, count = end, count + 1


def _parse_tag(value, where: str, path):
    if not isinstance(value, str):
        return value
    try:
        parsed = json.loads(value)
    except ValueError:
        raise InputError(f"{where}: custom property 'hoconv' is not JSON ({value[:60]!r}); "
                         f"write it as a JSON object string, e.g. '{{\"object\": \"phone\"}}'", path) from None
    return parsed


def _restore_extras(doc: document.GltfDocument, path) -> None:
    """JSON-string custom properties back into extras dicts; the asset record back into
    ``asset.extras.hoconv``."""
    record = None
    tree = doc.json
    for key in ("nodes", "meshes", "materials", "scenes", "skins", "cameras"):
        for i, item in enumerate(tree.get(key, []) or []):
            ex = item.get("extras")
            if not isinstance(ex, dict):
                continue
            where = f"{key[:-1]} {item.get('name', i)!r}"
            if "hoconv" in ex:
                ex["hoconv"] = _parse_tag(ex["hoconv"], where, path)
            if RECORD_PROP in ex:
                raw = ex.pop(RECORD_PROP)
                rec = _parse_tag(raw, where, path)
                if isinstance(rec, dict) and record is None:
                    record = rec
            if not ex:
                del item["extras"]
    if record is not None:
        asset = tree.setdefault("asset", {"version": "2.0"})
        ex = asset.get("extras")
        if not isinstance(ex, dict):
            ex = asset["extras"] = {}
        ex["hoconv"] = record


def read_fbx(path: Path) -> FbxAsset:
    version = sniff(path)
    with tempfile.TemporaryDirectory(prefix="hoconv-fbx-") as tmp:
        glb = Path(tmp) / "in.glb"
        info = blender.run_script("fbx_to_glb", {"input": str(Path(path).resolve()), "output": str(glb)},
                                  what="importing the FBX", path=path)
        if not glb.is_file():
            raise InputError("Blender wrote no glTF for this FBX", path)
        try:
            doc = document.load(glb)
        except InputError as e:
            raise InputError(f"the glTF Blender made of this FBX does not load: {e.message}", path) from None
    doc.path = Path(path)
    _restore_extras(doc, path)
    info["version"] = version
    return FbxAsset(doc, Path(path), info)


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------
def _record(doc) -> dict | None:
    ex = doc.json.get("asset", {}).get("extras")
    rec = ex.get("hoconv") if isinstance(ex, dict) else None
    return rec if isinstance(rec, dict) else None


def _pick_animation(doc) -> int | None:
    anims = doc.json.get("animations", []) or []
    if not anims:
        return None
    names = [a.get("name") for a in anims]
    for h in (_record(doc) or {}).get("hands", []) or []:
        if h.get("animation") in names:
            return names.index(h["animation"])
    return 0


def _times(doc, anim: int | None) -> np.ndarray:
    if anim is None:
        return np.zeros(0)
    a = doc.json["animations"][anim]
    ts = [doc.read_accessor(s["input"]).reshape(-1) for s in a.get("samplers", [])]
    return np.unique(np.concatenate(ts)) if ts else np.zeros(0)


#: how far the per-frame bake may stray from the glTF curves between frames
BAKE_TOL_M = 1e-5     # translation / scale: 0.01 mm
BAKE_TOL_RAD = 1e-4   # rotation: 0.01 mm at 10 cm


def _holds(times: np.ndarray, fps: int) -> bool:
    f = np.asarray(times, dtype=np.float64) * fps
    return bool(np.all(np.abs(f - np.round(f)) < 1e-4 * fps))


def _bake_deviation(doc, anim: int, fps: int, t0: float, t1: float) -> tuple[float, float]:
    """(translation/scale m, rotation rad): the largest difference between the animation's own
    curves and their per-frame samples at ``fps`` joined linearly (slerp), checked at 4 points per
    frame."""
    from hoconv import so3
    from hoconv_plugins.gltf.animation import PATH_SIZES, sample_sampler

    an = doc.json["animations"][anim]
    f0, f1 = int(np.floor(t0 * fps + 1e-6)), int(np.ceil(t1 * fps - 1e-6))
    frames = np.arange(f0, max(f1, f0) + 1) / fps
    fine = np.linspace(frames[0], frames[-1], 4 * (len(frames) - 1) + 1) if len(frames) > 1 else frames
    i = np.clip(np.searchsorted(frames, fine, side="right") - 1, 0, max(len(frames) - 2, 0))
    u = (fine - frames[i]) * fps if len(frames) > 1 else np.zeros_like(fine)
    j = np.minimum(i + 1, len(frames) - 1)
    dev_m = dev_r = 0.0
    for ch in an.get("channels", []):
        path = ch.get("target", {}).get("path")
        if "node" not in ch.get("target", {}) or path not in PATH_SIZES:
            continue
        sampler = an["samplers"][ch["sampler"]]
        at_frames = sample_sampler(doc, sampler, path, frames)
        true = sample_sampler(doc, sampler, path, fine)
        if path == "rotation":
            approx = so3.slerp(at_frames[i], at_frames[j], u)
            dot = np.clip(np.abs(np.sum(approx * true, axis=-1)), 0.0, 1.0)
            dev_r = max(dev_r, float(np.max(2.0 * np.arccos(dot))))
        else:
            approx = at_frames[i] + u[:, None] * (at_frames[j] - at_frames[i])
            dev_m = max(dev_m, float(np.max(np.abs(approx - true))))
    return dev_m, dev_r


def pick_fps(doc, anim: int | None, times: np.ndarray, default: int = 30) -> int:
    """The frame rate to bake at: among the common rates that put a frame on every key time (all
    common rates if none does), the lowest, but at least 30 (hoconv's default synthesis rate),
    whose per-frame bake stays within BAKE_TOL of the curves between frames (the highest such
    rate if none does)."""
    t = np.asarray(times, dtype=np.float64)
    if anim is None or len(t) < 2:
        return default
    holding = [f for f in COMMON_FPS if _holds(t, f)]
    cands = [f for f in (holding or list(COMMON_FPS)) if f >= 30] or [max(holding or COMMON_FPS)]
    t0, t1 = float(t.min()), float(t.max())
    for fps in cands:
        dm, dr = _bake_deviation(doc, anim, fps, t0, t1)
        if dm <= BAKE_TOL_M and dr <= BAKE_TOL_RAD:
            return fps
    return cands[-1]


def _bake(doc, fps: int, f0: int, f1: int) -> None:
    """Resample every node TRS channel of the (single) animation on the frame grid ``f0..f1`` with
    glTF's own interpolation (slerp for LINEAR rotations, STEP, CUBICSPLINE). Blender interpolates
    quaternion keys component-wise and FBX bakes per frame, so keys spaced wider than a frame would
    otherwise move between glTF and FBX; on the grid both agree at every frame."""
    from hoconv import so3
    from hoconv_plugins.gltf.animation import PATH_SIZES, sample_sampler

    an = doc.json["animations"][0]
    times = np.arange(f0, f1 + 1, dtype=np.float64) / fps
    t_acc = None
    new_samplers, new_channels = [], []
    for ch in an.get("channels", []):
        tgt = ch.get("target", {})
        sampler = an["samplers"][ch["sampler"]]
        if "node" not in tgt or tgt.get("path") not in PATH_SIZES:
            new_samplers.append(sampler)  # morph weights, pointers: as they are
            new_channels.append(dict(ch, sampler=len(new_samplers) - 1))
            continue
        path = tgt["path"]
        vals = sample_sampler(doc, sampler, path, times)
        if path == "rotation":
            vals = so3.continuous(so3.normalize(vals), axis=0)
        if t_acc is None:
            t_acc = doc.add_accessor(times.astype(np.float32)[:, None], 5126, "SCALAR", minmax=True)
        out = doc.add_accessor(vals.astype(np.float32), 5126, "VEC4" if path == "rotation" else "VEC3")
        new_samplers.append({"input": t_acc, "output": out, "interpolation": "LINEAR"})
        new_channels.append(dict(ch, sampler=len(new_samplers) - 1))
    an["samplers"], an["channels"] = new_samplers, new_channels


def _carrier(doc, record) -> str | None:
    names = [n.get("name") for n in doc.json.get("nodes", []) or []]
    for h in (record or {}).get("hands", []) or []:
        if h.get("root") in names:
            return h["root"]
    for n in doc.json.get("nodes", []) or []:
        ex = n.get("extras")
        if isinstance(ex, dict) and isinstance(ex.get("hoconv"), dict) and "object" in ex["hoconv"] and n.get("name"):
            return n["name"]
    scenes = doc.json.get("scenes", []) or []
    roots = scenes[doc.json.get("scene", 0)].get("nodes", []) if scenes else []
    for r in roots:
        if names[r]:
            return names[r]
    return None


def _check_names(doc, path):
    seen = {}
    for i, n in enumerate(doc.json.get("nodes", []) or []):
        name = n.get("name")
        if name is None:
            continue
        if len(name.encode("utf-8")) > 63:
            raise InputError(f"node name {name[:40]!r}... is longer than Blender's 63-byte limit; "
                             f"FBX output would rename it", path)
        if name in seen:
            raise InputError(f"two nodes are named {name!r}; FBX output needs unique names", path)
        seen[name] = i


def final_name(tmp: Path) -> Path:
    """The file the core will rename ``tmp`` to (hoconv.asset.atomic_output names its temporary
    ``.<name>.<8 random chars><suffix>`` next to it), so messages name the user's file."""
    m = re.match(r"^\.(?P<name>.+)\.[A-Za-z0-9_]{8}(?P<suffix>\.[^.]+)$", tmp.name)
    if m and m["name"].lower().endswith(m["suffix"].lower()):
        return tmp.with_name(m["name"])
    return tmp


def write_fbx(asset: GltfAsset, out: Path) -> dict:
    """Write ``asset`` as FBX to ``out`` (the core's temporary file)."""
    doc = asset.doc.clone()
    _check_names(doc, asset.path)
    anim = _pick_animation(doc)
    dropped = []
    if anim is not None:
        anims = doc.json["animations"]
        dropped = [a.get("name", f"#{i}") for i, a in enumerate(anims) if i != anim]
        doc.json["animations"] = [anims[anim]]
        anim = 0
    times = _times(doc, anim)
    fps = pick_fps(doc, anim, times)
    t0 = float(times.min()) if len(times) else 0.0
    t1 = float(times.max()) if len(times) else 0.0
    f0 = int(np.floor(t0 * fps + 1e-6))
    f1 = max(int(np.ceil(t1 * fps - 1e-6)), f0)
    if anim is not None:
        _bake(doc, fps, f0, f1)
    record = _record(doc)
    carrier = _carrier(doc, record) if record is not None else None
    take = doc.json["animations"][0].get("name") if anim is not None else None
    with tempfile.TemporaryDirectory(prefix="hoconv-fbx-") as tmp:
        glb = Path(tmp) / "in.glb"
        fbx = Path(tmp) / "out.fbx"
        document.write_glb(doc, glb)
        info = blender.run_script("glb_to_fbx", {
            "input": str(glb), "output": str(fbx), "fps": fps, "fps_base": 1.0,
            "frame_start": f0, "frame_end": f1,
            "take": take or "",
            "record": None if carrier is None else json.dumps(record, sort_keys=True, separators=(",", ":")),
            "record_carrier": carrier,
        }, what="writing the FBX", path=final_name(out))
        if not fbx.is_file() or fbx.stat().st_size == 0:
            raise InputError("Blender wrote no FBX", final_name(out))
        shutil.copyfile(fbx, out)
    info.update(fps=fps, dropped_animations=dropped, take=take)
    return info
