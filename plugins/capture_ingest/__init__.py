"""Capture ingest: train an object package from an RGB-D capture (paper section III; issue 4).

Stages, one module each: :mod:`.capture` (layout checks, reading, back-projection),
:mod:`.skin` (hand segmentation by colour, cleaned with depth), :mod:`.handmodel` +
:mod:`.tracking` (graphical-model hand tracker with belief propagation and local refinement),
:mod:`.geometry` (background, object points, ICP, TSDF fusion), :mod:`.states` (distance matrix of
eq. (1), change points, states, transitions), :mod:`.intervals` (PCA hand transition intervals),
:mod:`.report` (figures), :mod:`.train` (the pipeline), :mod:`.evaluate` (against groundtruth/).
"""
from __future__ import annotations

from pathlib import Path

from hoconv import hookimpl


class CaptureIngestor:
    """Ingestor: ``train(capture_dir, out_file, report=None, progress=None)`` and
    ``evaluate(capture_dir, package_file)``."""

    name = "capture_ingest"

    def train(self, capture_dir, out_file, *, report=None, progress=None, **options) -> dict:
        from hoconv import package
        from .train import run
        pkg, rep = run(capture_dir, progress=progress, report_dir=report)
        package.save(pkg, out_file)
        return {"output": str(out_file), "object": pkg.object_id, "frames": rep["frames"],
                "seconds": rep["seconds"], "fps": rep["fps"], "stage_share": rep["stage_share"],
                "states": [s["name"] for s in pkg.states],
                "transitions": [{k: t[k] for k in ("from", "to", "duration")} | {"hand_intervals": len(t["hand_intervals"])}
                                for t in pkg.transitions]}

    def evaluate(self, capture_dir, package_file) -> dict:
        from .evaluate import evaluate
        return evaluate(capture_dir, package_file)


@hookimpl
def hoconv_register_ingestors():
    return [CaptureIngestor()]
