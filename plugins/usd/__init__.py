"""Built-in USD reader/writer plugin (usd-core): .usd .usda .usdc .usdz in, and out by extension.

Reading keeps the whole stage (:class:`UsdAsset`); writing exports the (edited) root layer to the
output's format, so everything the input stage held is kept. The hand is UsdSkel (see
:mod:`.handwriter`).
"""
from __future__ import annotations

import shutil
from pathlib import Path

from hoconv import __version__, hookimpl
from hoconv.asset import FormatInfo

EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")


@hookimpl
def hoconv_asset_formats():
    return [FormatInfo("usd", EXTENSIONS, True, True,
                       "OpenUSD (usd-core); the hand as UsdSkel; .usd is written as crate")]


@hookimpl
def hoconv_read_asset(path, options):
    path = Path(path)
    if path.suffix.lower() not in EXTENSIONS:
        return None
    from .asset import UsdAsset
    from .stage import open_stage

    return UsdAsset(open_stage(path), path)


@hookimpl
def hoconv_write_asset(asset, path, options):
    path = Path(path)
    if path.suffix.lower() not in EXTENSIONS:
        return None
    from .asset import UsdAsset
    from .stage import export

    if not isinstance(asset, UsdAsset):
        return None
    if (path.suffix.lower() == ".usdz" and asset.path is not None and Path(asset.path).suffix.lower() == ".usdz"
            and asset.stage.GetRootLayer().realPath and not asset.stage.GetRootLayer().dirty
            and Path(asset.stage.GetRootLayer().realPath).resolve() == Path(asset.path).resolve()
            and Path(asset.path).is_file()):
        # an unedited package: copy it whole, so files packaged beside the root layer stay
        shutil.copyfile(asset.path, path)
        return True
    name = Path(asset.path).stem if asset.path is not None else "hoconv"
    export(asset.stage, path, asset.source_dir, usdz_root_name=name)
    return True


@hookimpl
def hoconv_convert_asset(asset, format, options):
    """glTF -> USD (metres, +Y up, 30 time codes/s, the hand's frame rate) and USD -> glTF."""
    from .asset import UsdAsset

    if format == "usd" and asset.kind == "gltf":
        from .from_gltf import dropped_by_usd, stage_from_gltf

        stage = stage_from_gltf(asset, time_codes_per_second=30.0,
                                identifier=f"{Path(asset.path).stem if asset.path else 'hoconv'}.usda")
        return UsdAsset(stage, asset.path, new=False), dropped_by_usd(asset)
    if format == "gltf" and isinstance(asset, UsdAsset):
        from .to_gltf import gltf_from_stage

        return gltf_from_stage(asset)
    return None


@hookimpl
def hoconv_new_asset(format, options):
    if format != "usd":
        return None
    from pxr import Usd, UsdGeom

    from .asset import UsdAsset

    stage = Usd.Stage.CreateInMemory("hoconv.usda")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetTimeCodesPerSecond(30.0)
    stage.SetFramesPerSecond(30.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    layer = stage.GetRootLayer()
    layer.customLayerData = {"hoconv": {"generator": f"hoconv {__version__}"}}
    return UsdAsset(stage, None, new=True)


@hookimpl
def hoconv_render_preview(asset, out_path, options):
    from .asset import UsdAsset

    if not isinstance(asset, UsdAsset):
        return None
    from hoconv_plugins.preview import sheet_options

    frames, w, h = sheet_options(options)
    from .preview import preview_sheet

    preview_sheet(asset, frames, (w, h)).save(out_path, format="PNG")
    return True
