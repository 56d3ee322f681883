"""Helpers shared by the scripts hoconv runs inside Blender (bpy). Not imported by hoconv itself.

A script is run as ``python -I script.py -- JSON`` (bpy module) or ``blender --background
--python script.py -- JSON``; JSON is one object whose ``result`` names the file the script writes
its JSON answer to. A failure writes ``{"error": "one line"}`` and exits 1.
"""
from __future__ import annotations

import json
import sys
import time
import traceback

#: seconds spent in named steps of the script (reported in the result as "timings")
TIMINGS: dict = {}


class timed:
    """``with timed("import"): ...`` adds the block's wall time to TIMINGS."""

    def __init__(self, name):
        self.name = name

    def __enter__(self):
        self.t = time.perf_counter()

    def __exit__(self, *exc):
        TIMINGS[self.name] = TIMINGS.get(self.name, 0.0) + time.perf_counter() - self.t


class ScriptError(Exception):
    """A problem to report on one line (bad input file, missing data)."""


def args() -> dict:
    argv = sys.argv
    if "--" not in argv:
        raise SystemExit("usage: script.py -- JSON")
    return json.loads(argv[argv.index("--") + 1])


def write_result(path: str, data: dict):
    with open(path, "w") as f:
        json.dump(data, f)


def main(fn):
    """Run ``fn(args) -> dict`` and write its answer (or the error) to ``args['result']``."""
    t0 = time.perf_counter()
    a = args()
    try:
        try:
            import bpy
        except ImportError:
            raise ScriptError(f"{sys.executable} has no bpy module: HOCONV_BLENDER must name a blender "
                              f"executable or a Python with bpy installed") from None

        bpy.ops.wm.read_factory_settings(use_empty=True)
        TIMINGS["startup"] = time.perf_counter() - t0
        out = fn(a) or {}
        out.setdefault("blender", bpy.app.version_string)
        TIMINGS["script"] = time.perf_counter() - t0
        out["timings"] = dict(TIMINGS)
        write_result(a["result"], out)
    except ScriptError as e:
        write_result(a["result"], {"error": " ".join(str(e).split()), "kind": "input"})
        sys.stdout.flush()
        sys.exit(1)
    except Exception as e:  # noqa: BLE001 - everything is reported on one line
        traceback.print_exc()
        msg = " ".join(f"{type(e).__name__}: {e}".split())
        write_result(a["result"], {"error": msg[:400], "kind": "internal"})
        sys.stdout.flush()
        sys.exit(1)
    sys.stdout.flush()


def deterministic_fbx_export():
    """Make Blender's FBX exporter write a fixed creation time, so equal scenes give equal bytes."""
    import datetime as _dt

    from io_scene_fbx import export_fbx_bin

    fixed = _dt.datetime(1970, 1, 1, 0, 0, 0)

    class _FixedDatetime(_dt.datetime):
        @classmethod
        def now(cls, tz=None):
            return fixed

    class _Module:
        datetime = _FixedDatetime

    export_fbx_bin.datetime = _Module

    # object ids come from hash(key), randomised per process unless PYTHONHASHSEED is fixed
    import hashlib

    from io_scene_fbx import fbx_utils

    original = fbx_utils._key_to_uuid

    class _StableKey:
        def __init__(self, key):
            self.key = key

        def __hash__(self):
            return int.from_bytes(hashlib.blake2b(repr(self.key).encode(), digest_size=8).digest(), "little")

    def _key_to_uuid(uuids, key):
        if isinstance(key, int) and 0 <= key < 2**63:
            return original(uuids, key)
        return original(uuids, _StableKey(key))

    fbx_utils._key_to_uuid = _key_to_uuid


def props_to_json(idblock) -> None:
    """Custom properties that FBX cannot hold (groups, lists) -> JSON strings, in place."""
    for k in list(idblock.keys()):
        v = idblock[k]
        to_dict = getattr(v, "to_dict", None)
        to_list = getattr(v, "to_list", None)
        if to_dict is not None:
            idblock[k] = json.dumps(to_dict(), sort_keys=True, separators=(",", ":"), default=_plain)
        elif to_list is not None:
            lst = to_list()
            if len(lst) != 3:
                idblock[k] = json.dumps(lst, separators=(",", ":"), default=_plain)


def _plain(v):
    for name in ("to_dict", "to_list"):
        if hasattr(v, name):
            return getattr(v, name)()
    return str(v)


def gltf_from_blender(v):
    """Blender world (Z up) -> glTF (Y up): (x, y, z) -> (x, z, -y)."""
    return [v[0], v[2], -v[1]]


def import_fbx(path: str, anim_offset: float = 0.0, primary_bone_axis: str = "Y", secondary_bone_axis: str = "X"):
    """Import an FBX into the empty scene; returns the new objects. One-line ScriptError if
    Blender cannot read it."""
    import bpy

    before = set(bpy.data.objects)
    try:
        res = bpy.ops.import_scene.fbx(filepath=path, use_custom_props=True, use_custom_props_enum_as_string=True,
                                       use_anim=True, anim_offset=anim_offset, ignore_leaf_bones=False,
                                       automatic_bone_orientation=False, use_prepost_rot=True,
                                       primary_bone_axis=primary_bone_axis, secondary_bone_axis=secondary_bone_axis,
                                       use_image_search=False)
    except RuntimeError as e:
        # operator errors arrive as "Error: <message>" (+ traceback lines)
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        msg = next((ln for ln in reversed(lines) if not ln.startswith(("File ", "Traceback"))), str(e))
        msg = msg.removeprefix("Error: ").replace(f"Couldn't open file {path!r} ", "").strip()
        if msg.startswith("(") and msg.endswith(")"):
            msg = msg[1:-1]
        if msg.isdigit():
            msg = f"parse error at record {msg}"
        raise ScriptError(f"not a readable FBX (Blender: {msg})") from None
    if "FINISHED" not in res:
        raise ScriptError(f"Blender cannot read this FBX (importer returned {sorted(res)})")
    return [o for o in bpy.data.objects if o not in before]


def action_frame_range(objs):
    """(start, end) frames over the active actions of ``objs`` (None if nothing is animated)."""
    lo, hi = None, None
    for o in objs:
        ad = o.animation_data
        if ad is None or ad.action is None:
            continue
        s, e = ad.action.frame_range
        lo = s if lo is None else min(lo, s)
        hi = e if hi is None else max(hi, e)
    return None if lo is None else (lo, hi)
