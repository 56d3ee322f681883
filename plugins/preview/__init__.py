"""Contact-sheet preview renderer (``hoconv preview FILE -o sheet.png``).

The hook is cheap to import; Open3D and the renderer are imported only when a preview is made.
The reusable pieces live in :mod:`hoconv_plugins.preview.render` (meshes + camera -> images,
images -> contact sheet) and :mod:`hoconv_plugins.preview.gltf_scene` (glTF asset -> meshes).
"""
from __future__ import annotations

from hoconv import hookimpl
from hoconv.errors import UsageError

#: largest sheet the preview writes (pixels), to keep a typo in --frames/--size from eating memory
MAX_SHEET_PIXELS = 64_000_000


def sheet_options(options: dict) -> tuple[int, int, int]:
    """(frames, width, height) of a preview request, checked (UsageError on bad values)."""
    frames = int(options.get("frames", 8))
    w, h = (int(x) for x in options.get("size", (320, 240)))
    if frames < 1:
        raise UsageError("--frames must be at least 1")
    if w < 16 or h < 16:
        raise UsageError(f"--size {w}x{h} is too small (at least 16x16)")
    if frames * w * h > MAX_SHEET_PIXELS:
        raise UsageError(f"{frames} frames of {w}x{h} is too large a sheet "
                         f"(at most {MAX_SHEET_PIXELS // 1_000_000} M pixels)")
    return frames, w, h


@hookimpl
def hoconv_render_preview(asset, out_path, options):
    from hoconv_plugins.gltf.asset import GltfAsset

    if not isinstance(asset, GltfAsset):
        return None
    frames, w, h = sheet_options(options)
    from .gltf_scene import preview_sheet

    sheet = preview_sheet(asset, frames, (w, h))
    sheet.save(out_path, format="PNG")
    return True
