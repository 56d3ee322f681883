"""The bundled objects of the paper (phone, camera, cup, pestle + mortar), built in code.

``python -m hoconv_plugins.objects.build`` writes ``examples/objects/<id>.glb`` and ``<id>.json``;
:func:`get_object` gives the live model the structured-light simulator poses. No hooks: the
simulator and (later) capture ingest import it directly.
"""
from __future__ import annotations

from .objects import OBJECT_IDS, Articulation, ObjectModel, Part, get_object  # noqa: F401
