"""Synthesis (paper section IV): object animation in, hand animation out.

Passes (one per module, each a factory ``name(**options) -> pass_fn`` with ``name`` and
``defaults`` attributes, registered through ``hoconv_register_passes``): :mod:`.keyposes`,
:mod:`.retarget`, :mod:`.interpolate`, :mod:`.blend`. :mod:`.track` reads the object track,
:mod:`.pipeline` runs the passes, :mod:`.metrics` measures the result, :mod:`.convert` is
``hoconv IN OUT``; :mod:`.oracle` builds ORACLE packages from simulator ground truth
(evaluation only).
"""
from __future__ import annotations

from hoconv import hookimpl


@hookimpl
def hoconv_register_passes():
    from .blend import blend
    from .interpolate import interpolate
    from .keyposes import keyposes
    from .retarget import retarget
    return [keyposes, retarget, interpolate, blend]
