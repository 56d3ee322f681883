"""Rig registry: what ``hoconv rigs`` lists and how ``--rig NAME|FILE`` is resolved."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .errors import RigError
from .plugin import get_plugin_manager


@dataclass(frozen=True)
class RigEntry:
    """A hand rig a plugin offers. ``loader()`` returns the :class:`hoconv.hand.HandRig`."""

    name: str
    side: str
    file: str
    description: str
    loader: Callable = field(repr=False, compare=False)
    anatomy: dict = field(default_factory=dict, compare=False)

    def as_dict(self) -> dict:
        return {"name": self.name, "side": self.side, "file": self.file,
                "description": self.description, **({"anatomy": self.anatomy} if self.anatomy else {})}


def list_rigs() -> list[RigEntry]:
    """Every rig offered by every plugin, sorted by name; duplicate names are an error."""
    out: dict[str, RigEntry] = {}
    for entries in get_plugin_manager().hook.hoconv_register_rigs():
        for e in entries or []:
            if e.name in out:
                raise RigError(f"two plugins offer a rig named {e.name!r}")
            out[e.name] = e
    return [out[k] for k in sorted(out)]


def joint_maps() -> dict[str, Path]:
    maps: dict[str, Path] = {}
    for m in get_plugin_manager().hook.hoconv_register_joint_maps():
        maps.update({k: Path(v) for k, v in (m or {}).items()})
    return maps


def load_rig(spec, *, joint_map: str | None = None, side: str | None = None):
    """A HandRig from a registered rig name or a skinned glTF file (with ``joint_map``: a map
    name such as ``mixamo`` or a JSON file). ``side`` mirrors the rig if it differs."""
    from .hand import HandRig

    if isinstance(spec, HandRig):
        rig = spec
    else:
        spec = str(spec)
        entries = {e.name: e for e in list_rigs()}
        if spec in entries:
            rig = entries[spec].loader()
        elif Path(spec).suffix.lower() in (".glb", ".gltf"):
            from hoconv_plugins.rigs.loader import load_user_rig
            rig = load_user_rig(Path(spec), joint_map=joint_map, side=side)
        else:
            raise RigError(f"unknown rig {spec!r} (known: {', '.join(sorted(entries))}; or give a .glb/.gltf file)")
    if side and side != rig.side:
        from hoconv_plugins.rigs.mirror import mirror_rig
        rig = mirror_rig(rig)
    return rig
