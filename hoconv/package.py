"""Object packages (DESIGN.md section 6): what training learned about one object, in one file.

``<object-id>.hopkg`` is a zip holding

* ``package.json`` — schema version, object id, articulations with their states and value ranges,
  states, transitions with per-transition hand intervals (offsets to the object transition's
  midpoint, seconds), the demonstrator's hand anatomy, provenance (capture, tool version,
  training metrics, SHA-256 of every other member);
* ``arrays.npz`` — every array, no pickled objects (written deterministically: fixed zip
  timestamps, sorted names);
* ``meshes/<state>.glb`` — the partial object mesh of each state.

Loading verifies the schema version and every checksum and refuses anything else with a
one-line :class:`hoconv.errors.PackageError`. The same package always gives the same bytes.

Content (what training writes and synthesis reads; hand arrays use the 26-joint / 20-DOF
layout of :mod:`hoconv.hand`, finger angles in ``hand.dof_layout()`` order, radians)::

    meta["object"]         object id, e.g. "phone"
    meta["articulations"]  [{name, node, type: revolute|prismatic, axis [3], range [lo, hi]}]
    meta["states"]         [{name, kind: "articulation"|"motion", ranges: {articulation: [lo, hi]}}]
                           (a rigid object such as the cup has kind "motion": "still" / "moving")
    meta["transitions"]    [{from, to, duration (s, object transition), count (observed),
                             hand_intervals: [{start, end (s relative to the object transition's
                             midpoint), key_poses: [frame offsets within the interval]}]}]
    meta["demonstrator"]   {anatomy (hand length, palm width, segment lengths), dofs (axes, limits)}
    meta["provenance"]     {capture, tool_version, metrics {...}, members {name: sha256}}
    arrays["demonstrator/rest_translations"] (26, 3), ["demonstrator/rest_rotations"] (26, 4)
    arrays["prior/<state>/angles"] (N, 20), ["prior/<state>/wrist"] (N, 4, 4) wrist in the
        object's frame, ["prior/<state>/joints"] (N, 26, 3) joint positions in the object's frame
        (every hand pose observed in that state: the pose prior for synthesis)
    arrays["transition/<k>/times"] (M,) seconds relative to the object midpoint of transition k,
        ["transition/<k>/angles"] (M, 20), ["transition/<k>/wrist"] (M, 4, 4) and
        ["transition/<k>/joints"] (M, 26, 3) in the object's frame (the observed hand transition)
    arrays["track/..."]    optional per-frame training outputs kept for evaluation

Lookup order (:func:`find_package`): ``--package FILE``, ``--packages DIR`` (repeatable),
``HOCONV_PACKAGE_PATH`` (os.pathsep-separated folders), the bundled packages, then the
``hoconv_find_package`` hook.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import PackageError

SCHEMA = "hoconv.package/1"
SUFFIX = ".hopkg"
_DATE = (1980, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class ObjectPackage:
    """One object's trained package. ``meta`` is package.json without ``provenance.members``;
    ``arrays`` maps names to read-only arrays; ``meshes`` maps state names to GLB bytes."""

    meta: dict
    arrays: dict = field(default_factory=dict)
    meshes: dict = field(default_factory=dict)
    path: Path | None = field(default=None, compare=False)
    sha256: str | None = field(default=None, compare=False)

    def __post_init__(self):
        ro = {}
        for k, v in self.arrays.items():
            a = np.array(v)
            if a.dtype == object:
                raise ValueError(f"package array {k!r} has dtype object; packages hold no pickles")
            a.setflags(write=False)
            ro[k] = a
        object.__setattr__(self, "arrays", ro)

    @property
    def object_id(self) -> str:
        return self.meta["object"]

    @property
    def states(self) -> list[dict]:
        return self.meta.get("states", [])

    @property
    def transitions(self) -> list[dict]:
        return self.meta.get("transitions", [])

    @property
    def articulations(self) -> list[dict]:
        return self.meta.get("articulations", [])

    def summary(self) -> dict:
        """JSON-ready description for ``hoconv inspect``."""
        return {
            "file": str(self.path) if self.path else None, "format": "hopkg", "schema": self.meta.get("schema"),
            "object": self.object_id, "sha256": self.sha256,
            "articulations": self.articulations, "states": self.states,
            "transitions": [{k: v for k, v in t.items() if k != "hand_intervals"} | {
                "hand_intervals": [{k: v for k, v in h.items() if not k.startswith("_")} for h in t.get("hand_intervals", [])]}
                for t in self.transitions],
            "arrays": {k: list(v.shape) for k, v in sorted(self.arrays.items())},
            "meshes": sorted(self.meshes),
            "provenance": {k: v for k, v in self.meta.get("provenance", {}).items() if k != "members"},
        }


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _zip_bytes(members: list[tuple[str, bytes]]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members:
            info = zipfile.ZipInfo(name, date_time=_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, data, compresslevel=6)
    return buf.getvalue()


def npz_bytes(arrays: dict) -> bytes:
    """A deterministic .npz (no pickles, fixed timestamps, sorted names)."""
    members = []
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        if a.dtype == object:
            raise ValueError(f"array {name!r} has dtype object")
        b = io.BytesIO()
        np.lib.format.write_array(b, a, allow_pickle=False)
        members.append((f"{name}.npy", b.getvalue()))
    return _zip_bytes(members)


def _read_npz(data: bytes, path) -> dict:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (ValueError, OSError, zipfile.BadZipFile) as e:
        raise PackageError(f"arrays.npz is corrupt: {e}", path) from None


def to_bytes(pkg: ObjectPackage) -> bytes:
    """The package file's bytes (deterministic)."""
    arrays = npz_bytes(pkg.arrays)
    members = [("arrays.npz", arrays)] + [(f"meshes/{k}.glb", pkg.meshes[k]) for k in sorted(pkg.meshes)]
    meta = json.loads(json.dumps(pkg.meta))
    meta["schema"] = SCHEMA
    meta.setdefault("provenance", {})["members"] = {n: _sha(d) for n, d in members}
    js = (json.dumps(meta, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()
    return _zip_bytes([("package.json", js)] + members)


def save(pkg: ObjectPackage, path) -> Path:
    """Write ``pkg`` to ``path`` atomically."""
    from .asset import atomic_output

    path = Path(path)
    data = to_bytes(pkg)
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)
    return path


def load(path) -> ObjectPackage:
    """Read and verify a package; PackageError with a one-line message on any problem."""
    path = Path(path)
    if not path.is_file():
        raise PackageError("no such package file", path)
    raw = path.read_bytes()
    try:
        z = zipfile.ZipFile(io.BytesIO(raw))
        names = set(z.namelist())
        if "package.json" not in names:
            raise PackageError("not a hoconv package (no package.json inside)", path)
        meta = json.loads(z.read("package.json"))
    except zipfile.BadZipFile:
        raise PackageError("not a hoconv package (not a zip file)", path) from None
    except (ValueError, UnicodeDecodeError) as e:
        raise PackageError(f"package.json is not valid JSON: {e}", path) from None
    if not isinstance(meta, dict):
        raise PackageError("package.json is not an object", path)
    schema = meta.get("schema")
    if schema != SCHEMA:
        raise PackageError(f"package schema {schema!r} is not supported (this hoconv reads {SCHEMA!r}); "
                           f"retrain with 'hoconv train'", path)
    members = (meta.get("provenance") or {}).get("members")
    if not isinstance(members, dict) or "arrays.npz" not in members:
        raise PackageError("package.json lists no member checksums", path)
    extra = names - set(members) - {"package.json"}
    if extra:
        raise PackageError(f"package holds unlisted member {sorted(extra)[0]!r}", path)
    data = {}
    for name, digest in members.items():
        if name not in names:
            raise PackageError(f"package member {name!r} is missing", path)
        try:
            data[name] = z.read(name)
        except (zipfile.BadZipFile, OSError, EOFError) as e:
            raise PackageError(f"package member {name!r} is corrupt: {e}", path) from None
        if _sha(data[name]) != digest:
            raise PackageError(f"package member {name!r} fails its SHA-256 check (corrupt or edited)", path)
    for key in ("object", "states", "transitions", "articulations"):
        if key not in meta:
            raise PackageError(f"package.json has no {key!r}", path)
    arrays = _read_npz(data["arrays.npz"], path)
    meshes = {n[len("meshes/"):-len(".glb")]: d for n, d in data.items() if n.startswith("meshes/") and n.endswith(".glb")}
    meta = dict(meta)
    meta["provenance"] = {k: v for k, v in meta["provenance"].items() if k != "members"}
    return ObjectPackage(meta, arrays, meshes, path, _sha(raw))


def bundled_dirs() -> list[Path]:
    """Folders of the packages that ship with hoconv (``examples/packages``)."""
    here = Path(__file__).resolve().parent.parent / "examples" / "packages"
    return [here] if here.is_dir() else []


def find_package(object_id: str, *, package=None, packages=(), options: dict | None = None) -> Path:
    """Path of the package for ``object_id`` in the documented lookup order."""
    if package:
        p = Path(package)
        if not p.is_file():
            raise PackageError("no such package file", p)
        return p
    dirs = [Path(d) for d in packages]
    env = os.environ.get("HOCONV_PACKAGE_PATH", "")
    dirs += [Path(d) for d in env.split(os.pathsep) if d]
    dirs += bundled_dirs()
    for d in dirs:
        cand = d / f"{object_id}{SUFFIX}"
        if cand.is_file():
            return cand
    from .plugin import get_plugin_manager
    hit = get_plugin_manager().hook.hoconv_find_package(object_id=object_id, options=options or {})
    if hit:
        return Path(hit)
    where = ", ".join(str(d) for d in dirs) or "no folders"
    raise PackageError(f"no package for object {object_id!r} (looked in {where}); train one with "
                       f"'hoconv train CAPTURE -o {object_id}{SUFFIX}' or pass --package FILE")
