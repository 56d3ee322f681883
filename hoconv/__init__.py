"""hoconv: data-driven hand animation for object-animation assets.

Pipeline API (the CLI is a thin layer over it)::

    import hoconv
    asset = hoconv.read("shot.glb")
    hoconv.write(asset, "shot_copy.glb")
    hoconv.copy("in.gltf", "out.glb")
"""
from __future__ import annotations

__version__ = "0.1.0"

from pluggy import HookimplMarker

hookimpl = HookimplMarker("hoconv")

from .errors import HoconvError, InputError, PackageError, RigError, UnsupportedFormat, UsageError  # noqa: E402
from .api import copy, inspect, list_rigs, load_rig, read, rig_rom, write, preview, convert  # noqa: E402

__all__ = [
    "__version__", "hookimpl", "read", "write", "copy", "inspect", "list_rigs", "load_rig",
    "rig_rom", "preview", "convert", "HoconvError", "InputError", "UsageError", "UnsupportedFormat",
    "RigError", "PackageError",
]
