"""Structured-light RGB-D simulator: a capture source (``hoconv simulate``).

Modules: :mod:`.demonstrator` (tracking hand model + finger IK), :mod:`.contact` (signed
distances, grip solver), :mod:`.demos` (scripted demonstrations), :mod:`.sensor` (sensor model,
:class:`SensorParams`), :mod:`.recorder` (capture writer), :mod:`.preview` (contact sheet).
"""
from __future__ import annotations

from hoconv import hookimpl


class StructuredLightSource:
    """Capture source: ``objects()``, ``demos(object_id)``, ``record(object_id, demo, out_dir, **options)``
    (options: seed, noise, frames, force, sensor={param: value}, progress)."""

    name = "structured_light"

    def objects(self) -> list[str]:
        from .demos import DEMOS
        return list(DEMOS)

    def demos(self, object_id: str) -> dict:
        from .demos import DEMOS
        return {name: cls.description for name, cls in DEMOS.get(object_id, {}).items()}

    def record(self, object_id, demo, out_dir, **options) -> dict:
        from .recorder import record
        return record(object_id, demo, out_dir, **options)


@hookimpl
def hoconv_register_capture_sources():
    return [StructuredLightSource()]
