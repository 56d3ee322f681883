"""Built-in glTF 2.0 reader/writer plugin (.glb, .gltf with embedded or external resources)."""
from __future__ import annotations

from pathlib import Path

from hoconv import __version__, hookimpl
from hoconv.asset import FormatInfo

from . import document
from .asset import GltfAsset

EXTENSIONS = (".glb", ".gltf")


@hookimpl
def hoconv_asset_formats():
    return [FormatInfo("gltf", EXTENSIONS, True, True,
                       "glTF 2.0; .gltf is written self-contained (data URIs)")]


@hookimpl
def hoconv_read_asset(path, options):
    path = Path(path)
    if path.suffix.lower() not in EXTENSIONS:
        return None
    return GltfAsset(document.load(path), path)


@hookimpl
def hoconv_write_asset(asset, path, options):
    path = Path(path)
    if path.suffix.lower() not in EXTENSIONS or not isinstance(asset, GltfAsset):
        return None
    if path.suffix.lower() == ".glb":
        document.write_glb(asset.doc, path)
    else:
        document.write_gltf(asset.doc, path)
    return True


@hookimpl
def hoconv_new_asset(format, options):
    if format != "gltf":
        return None
    doc = document.new_document(f"hoconv {__version__}")
    doc.json["scenes"] = [{"nodes": []}]
    doc.json["scene"] = 0
    return GltfAsset(doc, None)
