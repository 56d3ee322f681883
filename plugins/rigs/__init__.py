"""Built-in hand rigs: the bundled rigs in the ``hoconv_rigs`` data package (``rigs/`` in the
source tree, rebuilt by ``python -m hoconv_plugins.rigs.build``) and the joint-name maps for
loading a user's own skinned hand (:mod:`hoconv_plugins.rigs.loader`)."""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

from hoconv import hookimpl


def data_dir() -> Path:
    """The folder of the ``hoconv_rigs`` data package."""
    import importlib.resources

    try:
        p = importlib.resources.files("hoconv_rigs")
        if isinstance(p, Path) and p.is_dir():
            return p
        path = Path(str(p))
        if path.is_dir():
            return path
    except (ModuleNotFoundError, NotADirectoryError, TypeError, ValueError):
        pass
    # editable installs may expose hoconv_rigs as a namespace whose path also holds a finder
    # placeholder, which importlib.resources (3.11) rejects: take the first real folder
    import hoconv_rigs

    for entry in getattr(hoconv_rigs, "__path__", []):
        if Path(entry).is_dir():
            return Path(entry)
    raise ModuleNotFoundError("the hoconv_rigs data package has no folder")


@lru_cache(maxsize=None)
def load_bundled(json_path: str):
    """The HandRig described by ``json_path`` (cached: loading a rig twice is free)."""
    from .io import load_rig_files

    return load_rig_files(Path(json_path))


def _entries():
    from hoconv.rig import RigEntry

    from .io import SCHEMA

    out = []
    for js in sorted(data_dir().glob("*.json")):
        try:
            data = json.loads(js.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if not isinstance(data, dict) or data.get("schema") != SCHEMA:
            continue
        an = data.get("anatomy") or {}
        anatomy = {k: an[k] for k in ("hand_length", "palm_width") if k in an}
        if isinstance(an.get("skin"), dict):
            anatomy["skin"] = {k: v for k, v in an["skin"].items() if isinstance(v, (int, float))}
        out.append(RigEntry(name=data["name"], side=data["side"], file=str(js.with_name(data["file"])),
                            description=data.get("description", ""),
                            loader=lambda p=str(js): load_bundled(p), anatomy=anatomy))
    return out


@hookimpl
def hoconv_register_rigs():
    return _entries()


def joint_map_paths() -> dict[str, Path]:
    """{map name: path} of the shipped joint-name maps."""
    d = data_dir() / "maps"
    return {p.stem: p for p in sorted(d.glob("*.json"))} if d.is_dir() else {}


@hookimpl
def hoconv_register_joint_maps():
    return {k: str(v) for k, v in joint_map_paths().items()}
