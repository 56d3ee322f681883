"""FBX reader/writer through Blender (bpy in its own interpreter, see :mod:`.blender`).

``.fbx`` in: Blender imports it and exports glTF, which the glTF plugin reads (node names, the
object's animation and the ``hoconv`` tag, a custom property holding JSON, are kept).
``.fbx`` out: the glTF the glTF plugin would write is imported into Blender and exported as FBX
with the object's animation, the hand's armature, skinned mesh and baked action.

Blender is found through ``HOCONV_BLENDER`` or installed on first use (``pip install bpy`` into a
private venv); :func:`ensure_blender` does that eagerly.
"""
from __future__ import annotations

from pathlib import Path

from hoconv import __version__, hookimpl
from hoconv.asset import FormatInfo

from .blender import BlenderError, blender_problem, ensure_blender, run_script

__all__ = ["BlenderError", "blender_problem", "ensure_blender", "run_script"]

EXTENSIONS = (".fbx",)


@hookimpl
def hoconv_asset_formats():
    return [FormatInfo("fbx", EXTENSIONS, True, True,
                       "FBX (binary 7.1+) through Blender; bpy is installed into a private venv on first use "
                       "or taken from HOCONV_BLENDER", asset_format="gltf")]


@hookimpl
def hoconv_read_asset(path, options):
    path = Path(path)
    if path.suffix.lower() not in EXTENSIONS:
        return None
    from .fbxio import read_fbx
    return read_fbx(path)


@hookimpl
def hoconv_write_asset(asset, path, options):
    path = Path(path)
    if path.suffix.lower() not in EXTENSIONS:
        return None
    from hoconv_plugins.gltf.asset import GltfAsset

    if not isinstance(asset, GltfAsset):
        return None
    from .fbxio import write_fbx
    write_fbx(asset, path)
    return True


@hookimpl
def hoconv_new_asset(format, options):
    if format != "fbx":
        return None
    from hoconv_plugins.gltf import document
    from hoconv_plugins.gltf.asset import GltfAsset

    doc = document.new_document(f"hoconv {__version__}")
    doc.json["scenes"] = [{"nodes": []}]
    doc.json["scene"] = 0
    return GltfAsset(doc, None)
