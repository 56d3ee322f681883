"""The Python API for pipelines; the CLI is a thin layer over these functions."""
from __future__ import annotations

import os
from pathlib import Path

from .asset import Asset, atomic_output
from .errors import InputError, UnsupportedFormat, UsageError
from .plugin import get_plugin_manager
from .rig import list_rigs, load_rig  # noqa: F401  (re-exported)


def _formats():
    out = []
    for infos in get_plugin_manager().hook.hoconv_asset_formats():
        out.extend(infos or [])
    return out


def _exts(kind: str) -> str:
    exts = sorted({e for f in _formats() if getattr(f, kind) for e in f.extensions})
    return ", ".join(exts)


def read(path, **options) -> Asset:
    """Read an asset with the first reader plugin that handles its type."""
    path = Path(path)
    if not path.exists():
        raise InputError("no such file", path)
    asset = get_plugin_manager().hook.hoconv_read_asset(path=path, options=options)
    if asset is None:
        raise UnsupportedFormat(f"unsupported file type {path.suffix or '(none)'!r} (readable: {_exts('can_read')})", path)
    return asset


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _check_output(out: Path, src: Path | None, in_place: bool):
    if src is not None and not in_place and (_same_file(out, src) or out.resolve() == src.resolve()):
        raise UsageError("output is the input file; refusing to overwrite it (use --in-place)", out)
    if out.is_dir():
        raise UsageError("output is a directory", out)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError("output folder does not exist", out)
    if not any(out.suffix.lower() in f.extensions for f in _formats() if f.can_write):
        raise UnsupportedFormat(f"cannot write {out.suffix or '(no extension)'!r} files (writable: {_exts('can_write')})", out)


def output_kind(path) -> str | None:
    """The in-memory asset kind (``"gltf"``, ``"usd"``) the writer of ``path``'s extension takes."""
    suffix = Path(path).suffix.lower()
    kinds = [f.kind for f in _formats() if f.can_write and suffix in f.extensions]
    return kinds[0] if kinds else None


def as_kind(asset: Asset, kind: str | None, warnings: list | None = None) -> Asset:
    """``asset`` itself if it already is of ``kind`` (or ``kind`` is None), else the asset a
    ``hoconv_convert_asset`` plugin makes of it; what the conversion drops is appended to
    ``warnings`` (or printed to stderr when ``warnings`` is None)."""
    if kind is None or asset.kind == kind:
        return asset
    res = get_plugin_manager().hook.hoconv_convert_asset(asset=asset, format=kind, options={})
    if res is None:
        raise UnsupportedFormat(f"no plugin converts a {asset.kind} asset to {kind}", asset.path)
    new, notes = res
    if warnings is None:
        import sys
        for w in notes:
            print(f"hoconv: warning: {w}", file=sys.stderr)
    else:
        warnings.extend(notes)
    return new


def write(asset: Asset, path, *, in_place: bool = False, warnings: list | None = None, **options) -> Path:
    """Write ``asset`` to ``path`` atomically (temp file + rename); refuses to overwrite the file
    the asset was read from unless ``in_place``. An asset of another kind than the output's
    format takes is converted first (:func:`as_kind`)."""
    path = Path(path)
    _check_output(path, asset.path, in_place)
    asset = as_kind(asset, output_kind(path), warnings)
    with atomic_output(path) as tmp:
        ok = get_plugin_manager().hook.hoconv_write_asset(asset=asset, path=tmp, options=options)
        if not ok:
            raise UnsupportedFormat(f"no writer plugin can write a {asset.format} asset as {path.suffix!r}", path)
    return path


def copy(src, dst, *, in_place: bool = False, **options) -> Path:
    """Read ``src`` and write it to ``dst`` unchanged (format by extension)."""
    src, dst = Path(src), Path(dst)
    _check_output(dst, src, in_place)
    return write(read(src, **options), dst, in_place=in_place, **options)


def inspect(path) -> dict:
    """A JSON-ready summary of an asset (nodes, animations with durations, skins, hoconv tags)
    or of an object package (``.hopkg``: states, transitions and their hand-interval offsets)."""
    if Path(path).suffix.lower() == ".hopkg":
        from . import package
        return package.load(path).summary()
    return read(path).summary()


def new_asset(format: str = "gltf") -> Asset:
    asset = get_plugin_manager().hook.hoconv_new_asset(format=format, options={})
    if asset is None:
        raise UsageError(f"no plugin creates {format} assets")
    return asset


def rig_rom(rig, out, *, fps: float = 30.0, seconds_per_dof: float = 1.0) -> dict:
    """Write a range-of-motion clip of ``rig`` (a name, file or HandRig) to ``out``.
    Returns the clip's description (duration, frames, segments)."""
    from . import __version__
    from .rom import rom_motion

    rig = load_rig(rig)
    motion, segments = rom_motion(rig, fps=fps, seconds_per_dof=seconds_per_dof)
    info = {"rig": rig.name, "side": rig.side, "frames": len(motion.times),
            "duration": float(motion.times[-1]), "segments": segments}
    suffix = Path(out).suffix.lower()
    fmt = next((f.name for f in _formats() if f.can_write and suffix in f.extensions), None)
    if fmt is None:
        raise UnsupportedFormat(f"cannot write {suffix or '(no extension)'!r} files (writable: {_exts('can_write')})", out)
    asset = new_asset(fmt)
    asset = asset.with_hand(rig, motion, animation=f"{rig.name}_rom",
                            extras={"version": __version__, "rom": {k: info[k] for k in ("frames", "duration", "segments")}})
    write(asset, out)
    return info


def preview(path, out, *, frames: int = 8, size=(320, 240)) -> Path:
    """Render a contact sheet PNG of ``frames`` evenly spaced frames of the animated asset."""
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise UsageError("preview output must be a .png file", out)
    if frames < 1:
        raise UsageError("--frames must be at least 1")
    asset = read(path)
    with atomic_output(out) as tmp:
        ok = get_plugin_manager().hook.hoconv_render_preview(
            asset=asset, out_path=tmp, options={"frames": int(frames), "size": tuple(size)})
        if not ok:
            raise UnsupportedFormat(f"no preview plugin renders {asset.format} assets", path)
    return out


def convert(src, dst, **options) -> dict:
    """Object animation in, the same asset with a synthesised hand out (issue 5).

    Options: ``rig`` (name or file, default ``adult_right``), ``hand`` (``left``/``right``),
    ``package`` (file), ``packages`` (folders), ``contacts`` (JSON file or list), ``passes``
    (names, comma string or list), ``alpha`` (equation (3), default 10), ``object`` (node name),
    ``report`` (JSON file), ``allow_unreachable``, ``in_place``, ``fps`` (default 30), ``jobs``
    (processes to use, default every core; the output is the same for any number) and any pass
    option. Returns the report: package, passes, quality figures, per-step timings."""
    from . import parallel

    plugin = _synthesis()
    with parallel.using(options.pop("jobs", None)):
        return plugin.convert(src, dst, **options)


def _synthesis():
    try:
        from hoconv_plugins.synthesis import convert as mod
    except ImportError as e:  # pragma: no cover - the synthesis plugin ships with hoconv
        raise UsageError(f"the synthesis plugin is not installed ({e})")
    return mod


def demo(out="out", **options) -> dict:
    """The README's main job: convert every bundled example (simulating and building packages
    first if missing), write outputs + preview sheets, return the table of figures."""
    from hoconv_plugins.synthesis.demo import run_demo
    return run_demo(out, **options)


# --- simulate (issue 3) ------------------------------------------------------------------------
def capture_sources() -> dict:
    """``{name: source}`` of every capture source plugin (``hoconv_register_capture_sources``)."""
    out = {}
    for group in get_plugin_manager().hook.hoconv_register_capture_sources():
        for src in group or []:
            out[src.name] = src
    return out


def simulate(object_id=None, demo=None, out=None, *, source: str = "structured_light", list_only: bool = False,
             preview=None, **options):
    """Record a simulated capture of ``demo`` on ``object_id`` into the directory ``out``
    (options: seed, noise, frames, force, sensor={param: value}); with ``list_only`` return
    ``{object: {demo: description}}``. ``preview``: also write a capture contact sheet PNG."""
    sources = capture_sources()
    if source not in sources:
        raise UsageError(f"no capture source {source!r} (have: {', '.join(sorted(sources)) or 'none'})")
    src = sources[source]
    if list_only:
        return {o: src.demos(o) for o in src.objects()}
    if object_id is None or demo is None or out is None:
        raise UsageError("simulate needs OBJECT DEMO -o DIR (or --list)")
    if object_id not in src.objects():
        raise UsageError(f"unknown object {object_id!r} (choose: {', '.join(src.objects())})")
    if demo not in src.demos(object_id):
        raise UsageError(f"unknown demo {demo!r} for {object_id} (choose: {', '.join(src.demos(object_id))})")
    if preview is not None and Path(preview).suffix.lower() != ".png":
        raise UsageError("--preview must be a .png file", preview)
    info = src.record(object_id, demo, out, **options)
    if preview is not None:
        preview_capture(out, preview)
    return info


def preview_capture(capture_dir, out, *, frames: int = 4) -> Path:
    """Contact sheet PNG of a capture directory (depth false colour, holes black, + colour)."""
    from hoconv_plugins.structured_light.preview import capture_sheet
    out = Path(out)
    with atomic_output(out) as tmp:
        capture_sheet(capture_dir, tmp, frames=frames)
    return out


# --- train / evaluate-training (issue 4) ------------------------------------------------------
def ingestors() -> dict:
    """``{name: ingestor}`` of every capture ingestor plugin (``hoconv_register_ingestors``)."""
    out = {}
    for group in get_plugin_manager().hook.hoconv_register_ingestors():
        for ing in group or []:
            out[ing.name] = ing
    return out


def _ingestor(name: str):
    ings = ingestors()
    if name not in ings:
        raise UsageError(f"no capture ingestor {name!r} (have: {', '.join(sorted(ings)) or 'none'})")
    return ings[name]


def train(capture, out, *, report=None, ingestor: str = "capture_ingest", progress=None, **options) -> dict:
    """Train the object package ``out`` (.hopkg) from the capture directory ``capture``;
    ``report``: a folder for the figures (PNG) and every stage's numbers (JSON)."""
    capture, out = Path(capture), Path(out)
    if not capture.is_dir():
        raise InputError("capture is not a directory", capture)
    if out.suffix.lower() != ".hopkg":
        raise UsageError("train output must be a .hopkg file", out)
    if out.is_dir():
        raise UsageError("output is a directory", out)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError("output folder does not exist", out)
    return _ingestor(ingestor).train(capture, out, report=report, progress=progress, **options)


def evaluate_training(capture, package_file, *, ingestor: str = "capture_ingest") -> dict:
    """Compare a trained package with the capture's ``groundtruth/`` (simulated captures)."""
    capture = Path(capture)
    if not capture.is_dir():
        raise InputError("capture is not a directory", capture)
    return _ingestor(ingestor).evaluate(capture, Path(package_file))
# --- end train / evaluate-training --------------------------------------------------------------
