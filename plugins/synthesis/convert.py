"""``hoconv IN OUT``: read, find the package, synthesise, measure, write (issue 5 item 7)."""
from __future__ import annotations

import time
from pathlib import Path

from hoconv import __version__
from hoconv.errors import PackageError, UsageError


def convert(src, dst, *, rig="adult_right", hand=None, package=None, packages=(), contacts=None, passes=None,
            alpha=None, object=None, report=None, allow_unreachable=False, fps=30.0, in_place=False,
            timings=None, progress=None, **pass_options) -> dict:
    """Convert ``src`` to ``dst``; returns the report (also written to ``report`` if given).
    ``progress``: a line naming the running step on stderr (default: on a terminal, not with -q)."""
    import json

    from hoconv import api, package as pkgmod
    from hoconv.asset import atomic_output
    from hoconv.progress import Progress
    from hoconv.rig import load_rig

    from . import metrics
    from .pipeline import check_finite, pass_order, registered_passes, synthesize
    from .track import find_object_node

    t_all = time.perf_counter()
    timings = {} if timings is None else timings
    src, dst = Path(src), Path(dst)
    if hand not in (None, "left", "right"):
        raise UsageError(f"--hand must be left or right, not {hand!r}")
    if report is not None and Path(report).suffix.lower() != ".json":
        raise UsageError("--report must be a .json file", report)
    api._check_output(dst, src, in_place)
    t = time.perf_counter()
    asset = api.read(src)
    timings["read"] = time.perf_counter() - t
    node, object_id = find_object_node(asset, object)
    path = pkgmod.find_package(object_id, package=package, packages=packages or ())
    pkg = pkgmod.load(path)
    if pkg.object_id != object_id:
        raise PackageError(f"package is for object {pkg.object_id!r}, the asset's object is {object_id!r}", path)
    the_rig = load_rig(rig, side=hand)
    opts = dict(pass_options)
    if alpha is not None:
        opts["alpha"] = alpha
    opts["allow_unreachable"] = bool(allow_unreachable)
    if hand:
        opts["hand"] = hand
    # a line naming the running step: track, every pass, metrics, write
    with Progress(len(pass_order(passes, registered_passes())) + 3, "convert", enabled=progress, rate=False) as bar:
        def stage(name):
            bar.desc = f"convert: {name:<11}"
            bar.update(1, force=True)

        motion, state = synthesize(asset, pkg, the_rig, passes=passes, contacts=contacts, object_name=node, fps=fps,
                                   timings=timings, stage=stage, **opts)
        check_finite(motion)
        stage("metrics")
        t = time.perf_counter()
        figures = metrics.compute(state, motion)
        timings["metrics"] = time.perf_counter() - t
        prov = pkg.meta.get("provenance", {})
        record = {
            "version": __version__,
            "object": object_id, "object_node": node,
            "package": {"id": object_id, "file": path.name, "sha256": pkg.sha256, "kind": prov.get("kind", "trained")},
            "passes": list(state.log.get("passes", [])),
            "options": {"rig": the_rig.name, "hand": the_rig.side, "alpha": float(opts.get("alpha", 10.0)), "fps": fps},
            "metrics": figures,
            "warnings": list(state.warnings),
        }
        stage("write")
        t = time.perf_counter()
        conv_warnings = []
        target = api.as_kind(asset, api.output_kind(dst), conv_warnings)  # e.g. in.usda -> out.glb
        record["warnings"] += conv_warnings
        anims = target.animation_names()
        out = target.with_hand(the_rig, motion, animation=anims[0] if anims else None, extras=record)
        api.write(out, dst, in_place=in_place)
        timings["write"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_all
    rep = dict(record, input=str(src), output=str(dst), timings={k: round(v, 4) for k, v in timings.items()})
    if report is not None:
        with atomic_output(Path(report)) as tmp:
            tmp.write_text(json.dumps(rep, indent=1, sort_keys=True, default=float) + "\n")
    return rep
